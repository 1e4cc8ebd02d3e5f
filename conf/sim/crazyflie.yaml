# Simulated Crazyflie 2.x (sim.config.SimConfig); every physical parameter, sources in sim/config.py.
# Hydra group `sim`. Frames: body x forward, y left, z up; motors M1 FR, M2 BR, M3 BL, M4 FL.
# Load with `sim.config.SimConfig(**OmegaConf.to_container(cfg))` or as the structured schema of group `sim`.

# integration
physics_hz: 500  # rigid-body substep rate; control_hz must divide it
estimator_hz: 250  # [BC] complementary filter rate (ATTITUDE_UPDATE_RATE)
gravity: 9.81

# rigid body
mass: 0.027  # [BC], MuJoCo Menagerie; 0.028 with decks, 0.0319 in [DM] cf2x_L250
inertia: [1.657171e-05, 8.30806e-07, 7.18277e-07, 8.30806e-07, 1.6655602e-05, 1.800197e-06, 7.18277e-07, 1.800197e-06, 2.9261652e-05]  # [F15]
rotor_xy: 0.0325  # rotor offset along x and y; arm 0.046 m = 0.0325 * sqrt(2) [BC]
leg_z: -0.015  # contact points below the COM (motor mounts); geometry estimate
leg_radius: 0.003

# actuation [F15]
thrust_poly: [2.130295e-11, 1.032633e-06, 0.000548456]
rpm_poly: [0.04076521, 380.8359]
torque_per_thrust: 0.005964552  # yaw drag torque / thrust [BC] thrustToTorque
motor_tau: 0.025
pwm_bits: 8  # only the high byte of the 16-bit PWM is effective [L19]
thrust_scale: [1.0, 1.0, 1.0, 1.0]
thrust_scale_std: 0.03  # per-motor random thrust asymmetry drawn at reset (fraction)
collision_shift: 0.0  # on a crash, one random motor's thrust scale shifts by this
rotor_drag: true
rotor_drag_xy: 9.1785e-07  # [F15] K_aero, N s/m per (rad/s of rotor speed)
rotor_drag_z: 1.0311e-06

# battery (1S LiPo 250 mAh)
battery_v_full: 4.2
battery_v_empty: 3.0
battery_v0_range: [3.95, 4.15]
battery_capacity_ah: 0.25  # Bitcraze 250 mAh cell
battery_r_int: 0.1  # ohm, internal resistance (sag under load); estimate
battery_amps_per_newton: 8.0  # ~2.1 A at hover thrust (7 min on 250 mAh); estimate
thrust_ref_voltage: 3.85
battery_enabled: true

# IMU [IMU], [BC]
gyro_noise_density_dps: 0.01  # deg/s/sqrt(Hz)
accel_noise_density_g: 0.0003  # g/sqrt(Hz)
gyro_vibration_dps: 1.0
accel_vibration: 0.5  # m/s^2
gyro_noise_growth: 0.0  # fractional growth of gyro noise per flight second
gyro_range_dps: 2000.0  # +-2000 deg/s [BC]
accel_range_g: 16.0  # +-16 g [BC]
gyro_lpf_hz: 80.0  # [BC] 2-pole Butterworth (lpf2p)
accel_lpf_hz: 30.0

# estimator [BC] sensfusion6 Mahony
estimator_kp: 0.4  # TWO_KP_DEF = 2 * 0.4
estimator_ki: 0.001  # TWO_KI_DEF = 2 * 0.001
estimator_init_error_deg: 0.0  # roll/pitch error of the estimate at reset

# radio / log block
quantisation: fp16  # 'fp16' | 'packed10' (authors' 3x10-bit packing) | 'none'
packed10_gyro_range_dps: 500.0  # full scale of a 10-bit signed gyro field; estimate
packed10_accel_range: 39.24  # m/s^2, full scale of a 10-bit accel field
obs_latency_s: 0.008  # sensor sample -> host; ~3 ms radio + log period phase
cmd_delay_s: 0.004  # host command -> motors
obs_drop_prob: 0.02  # a dropped log packet repeats the previous observation
cmd_drop_prob: 0.0  # a dropped command keeps the previous PWM

# room and episodes
room_size: [4.0, 4.0, 3.0]
body_radius: 0.05  # clearance used for wall/ceiling checks
max_angle_deg: 40.0  # [L19] stop at |pitch| or |roll| > 40 deg
max_time_s: 10.0
liftoff_height: 0.05  # above rest height: liftoff, the flight starts counting (sim/episode.py)
liftoff_window_s: 1.0  # no liftoff this long after the start ends the flight as no_liftoff
init_attitude_deg: 1.0  # std of initial roll/pitch
init_yaw_deg: 0.0  # std of initial yaw
init_xy: 0.0  # std of initial horizontal position

# floor contact of the fast backend (spring-damper per leg)
contact_stiffness: 400.0  # N/m per leg
contact_damping: 2.5  # N s/m per leg
contact_friction: 0.8
