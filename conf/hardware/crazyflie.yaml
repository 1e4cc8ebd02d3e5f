# A real Crazyflie 2.x over a Crazyradio, firmware with firmware/mbrl_app flashed.
# Schema: mbrl_jax/hardware/config.py (HardwareConfig); unknown keys fail.
defaults:
  - base_hardware

uri: radio://0/80/2M/E7E7E7E7E7
command_mode: app            # app | motor_power_param (stock firmware, slower)
arm: auto
equilibrium_pwm: [36334, 36847, 39682, 33483]   # the authors' robot; measure yours
sigma: 5000
pwm_min: 0
pwm_max: 60000
control_hz: ${control.hz}     # the root control rate: set it with control=25hz|50hz|75hz|100hz
max_flight_s: 6.0            # airborne time
liftoff_height: 0.05         # liftoff: this far above rest (mbrl_jax/hardware/airborne.py)
liftoff_window_s: 1.0        # no liftoff by then: NO_LIFTOFF, motors off
angle_limit_deg: 40          # paper: stop at |pitch| or |roll| > 40 deg
link_timeout_s: 0.1
max_frozen_samples: 10
max_missed_deadlines: 5
low_battery_v: 3.1
low_battery_samples: 5
pair_wait_frac: 0.5
flush_interval_s: 0.1
log_dir: flight_logs
connect_timeout_s: 20
estop_on_fault: true
reset_param: ""
toc_cache_dir: ""
height_sensor: auto         # auto | required | off: range.zrange of a Z-ranger v2 / Flow v2 deck
