# The simulated Crazyflie with its IMU vibration noise fitted to the authors' real flights
# (benchmarks/sim_vs_real.py, --controller pd, seeds 0 1 2, 25 Hz; benchmarks/RESULTS.md
# "Simulator vs real"): the one-step ridge residual of every dim within 0.67-1.5 x the real
# one except pitch on one seed of three (0.62). Select with `sim=calibrated`. Not the default:
# the main job (scripts/learn.py) has not been measured with it.
defaults:
  - base_sim
  - _self_

max_angle_deg: ${vehicle.angle_limit_deg}
# [source] fitted to the authors' real flights (benchmarks/sim_vs_real.py): std at hover
# throttle of the white vibration noise per 500 Hz sample, before the firmware's lpf2p filters
gyro_vibration_dps: 12.0  # default 1.0: sim yaw-rate residual 0.2 x the real one
accel_vibration: 2.8  # m/s^2; default 0.5: sim x/y accelerometer residual 0.15 x the real one
