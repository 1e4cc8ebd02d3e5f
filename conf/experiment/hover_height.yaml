# @package _global_
# Height-aware hovering (beyond the paper): the CPU default's sizes with the height sensor as a
# predicted state channel (model.extra_channels=[zrange]) and the height-hold cost, planned by
# MPPI (N=400) on a model first trained on 1600 random-action points.
# Why MPPI and 1600 points (benchmarks/RESULTS.md, "What the learned model lacks"): even with the
# true simulator as the model the paper's constant-PWM shooter cannot hold the takeoff's
# hand-over level (benchmarks/oracle_mpc.py), and MPPI on a model of 394 points tips over in
# 0.1-0.6 s; with 1600 the last rollout holds 2-3 deg RMS and the flights end by drifting out of
# the 4x4 m room after ~3 s. The paper's planner and data: planner=random_shooter
# experiment.initial_points=394. For the paper's sizes on a GPU: experiment=hover_height_paper.
# planner.offset_rate: each simulated robot has its own motor asymmetry (sim.thrust_scale_std)
# that the model of the average robot cannot know; the MPC's online estimate of the model's
# one-step residual (an exponential mean at rate 0.2, added to the rollout's predictions) removes
# the per-flight standing tilt that drifted the flights out of the room (0 turns it off).
defaults:
  - learn_hover
  - override /cost: hover_height
  - override /planner: mppi
experiment:
  name: hover_height
  initial_points: 1600
  note: "height hold: CPU default sizes (E=3 of 2x128), MPPI N=400, 1600 random-action points, height channel zrange, cost=hover_height, MPC offset estimate 0.2"
model:
  extra_channels: [zrange]
planner:
  offset_rate: 0.2
