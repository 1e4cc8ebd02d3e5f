# @package _global_
# Height-aware hovering (beyond the paper): the CPU default's sizes with the height sensor as a
# predicted state channel (model.extra_channels=[zrange]) and the height-hold cost.
# For the paper's sizes on a GPU: experiment=hover_height model=pe planner.num_samples=5000
defaults:
  - learn_hover
  - override /cost: hover_height
experiment:
  name: hover_height
  note: "height hold: CPU default sizes (E=3 of 2x128, N=400), height channel zrange, cost=hover_height"
model:
  extra_channels: [zrange]
