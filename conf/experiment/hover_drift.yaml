# @package _global_
# Height hold with the onboard velocity estimate (beyond the paper): experiment=hover_height with
# the onboard velocity estimate (sim/velocity.py: the thrust vector integrated and corrected by
# each optical-flow frame, as the firmware's Kalman filter does) as two more predicted state
# channels, model.extra_channels=[zrange, vel_x, vel_y], and the height-hold cost's drift term
# on it (cost.drift_weight, per (m/s)^2). Add vel_z (the filter's climb rate, corrected by the
# height samples) to the channels and the vertical-rate term reads it instead of the height's
# steps (one seed: not better).
# Also, from the runs of benchmarks/RESULTS.md ("The onboard velocity estimate"): the flights
# climbed into the 3 m ceiling at heights and yaws the data never reached, so the model does
# not see the yaw (model.blind_inputs) and sees the height only as changes over its history
# (model.relative_inputs), and the height terms weigh 5x more (10 cm off the target now weighs
# like 2.2 deg of roll and pitch). Measured, 3 seeds: R5 8.5 / 3.3 / 8.9 s (mean 6.9 s, 80% /
# 0% / 80% of flights at the 10 s cap) against hover_height's 4.1-5.4 s (mean 4.7 s) and the
# drift term alone's 5.6 s; the seed spread is still wide.
# The hardware link does not log the estimate yet: fly.py refuses such a model with one line.
defaults:
  - hover_height
experiment:
  name: hover_drift
  note: "height hold + velocity estimate: experiment=hover_height with vel_x, vel_y channels, cost.drift_weight 3000, height terms x5, yaw blind, height relative"
model:
  extra_channels: [zrange, vel_x, vel_y]
  blind_inputs: [yaw]
  relative_inputs: [zrange]
cost:
  drift_weight: 3000.0
  height_weight: 5000.0
  vz_weight: 500.0
