# @package _global_
# Height hold with the onboard velocity estimate (beyond the paper): experiment=hover_height with
# the onboard velocity estimate (sim/velocity.py: the thrust vector integrated and corrected by
# each optical-flow frame and height sample, as the firmware's Kalman filter does) as three more
# predicted state channels, model.extra_channels=[zrange, vel_x, vel_y, vel_z], the height-hold
# cost's drift term on the horizontal part (cost.drift_weight, per (m/s)^2) and its vertical-rate
# term on vel_z (smooth, where the height's 50 Hz steps carry ~0.7 m/s of noise).
# Why: flights of experiment=hover_height end by drifting out of the 4x4 m room; the raw flow as
# a channel (experiment=hover_flow) did not help, its 12-step prediction has no skill.
# The hardware link does not log the estimate yet: fly.py refuses such a model with one line.
defaults:
  - hover_height
experiment:
  name: hover_drift
  note: "height hold + velocity estimate: experiment=hover_height with vel_x, vel_y, vel_z channels and cost.drift_weight 3000"
model:
  extra_channels: [zrange, vel_x, vel_y, vel_z]
cost:
  drift_weight: 3000.0
