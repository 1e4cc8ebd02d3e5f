# @package _global_
# Height hold with the onboard velocity estimate (beyond the paper): experiment=hover_height with
# the onboard velocity estimate (sim/velocity.py: the thrust vector integrated and corrected by
# each optical-flow frame, as the firmware's Kalman filter does) as two more predicted state
# channels, model.extra_channels=[zrange, vel_x, vel_y], and the height-hold cost's drift term
# on it (cost.drift_weight, per (m/s)^2). Add vel_z (the filter's climb rate, corrected by the
# height samples) to the channels and the vertical-rate term reads it instead of the height's
# steps. Measured (benchmarks/RESULTS.md, "The onboard velocity estimate"): R5 5.6 s mean over
# 3 seeds against hover_height's 4.7 s, within the seed spread; the flights climb into the
# 3 m ceiling (left_room) or land. Not the default.
# Why: flights of experiment=hover_height end by drifting out of the 4x4 m room; the raw flow as
# a channel (experiment=hover_flow) did not help, its 12-step prediction has no skill.
# The hardware link does not log the estimate yet: fly.py refuses such a model with one line.
defaults:
  - hover_height
experiment:
  name: hover_drift
  note: "height hold + velocity estimate: experiment=hover_height with vel_x, vel_y channels and cost.drift_weight 3000"
model:
  extra_channels: [zrange, vel_x, vel_y]
cost:
  drift_weight: 3000.0
