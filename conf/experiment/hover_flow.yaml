# @package _global_
# Height hold with the Flow v2 deck's optical flow (beyond the paper): experiment=hover_height
# with the flow as two more predicted state channels (model.extra_channels=[zrange, flow_x,
# flow_y], sim/flow.py) and the height-hold cost's drift term on the horizontal speed the
# predicted flow gives (cost.flow_weight, per (m/s)^2).
# Why: flights of experiment=hover_height end by drifting out of the 4x4 m room (nothing in an
# IMU + height state sees horizontal velocity); with the true simulator as the model the same
# term on the simulated flow reading doubles the airborne time (2.1 -> 4.0 s of 8, 5.8 s at
# flow_weight 30000; benchmarks/oracle_mpc.py --flow-weight).
# Measured with the learned model (benchmarks/RESULTS.md, "The optical flow as a drift signal"):
# NOT better than experiment=hover_height yet: R5 1.9 s against 4.7 s (3 seeds) at 3000, 4.5 s
# at cost.flow_weight=300; kept as the lever to improve.
# The hardware link does not log the flow yet: fly.py refuses such a model with one line.
defaults:
  - hover_height
experiment:
  name: hover_flow
  note: "height hold + optical flow: experiment=hover_height with flow_x, flow_y channels and cost.flow_weight 3000"
model:
  extra_channels: [zrange, flow_x, flow_y]
cost:
  flow_weight: 3000.0
