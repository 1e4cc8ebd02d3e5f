# A real Crazyflie 2.x over a Crazyradio, firmware with firmware/mbrl_app flashed: the schema's
# defaults, with the vehicle's facts from the vehicle node (conf/vehicle/; scripts/fly.py flies
# the vehicle named like this link) and the rate from control.hz (control=25hz|50hz|75hz|100hz).
# Schema: mbrl_jax/hardware/config.py (HardwareConfig); unknown keys fail.
defaults:
  - base_hardware
  - _self_

equilibrium_pwm: ${vehicle.equilibrium_pwm}
sigma: ${vehicle.sigma}
pwm_min: ${vehicle.pwm_min}
pwm_max: ${vehicle.pwm_max}
angle_limit_deg: ${vehicle.angle_limit_deg}
control_hz: ${control.hz}
