# @package _global_
# Height-aware hovering at the paper's sizes (E=5 of 2x250, N=5000, 12 rollouts of 10 flights, a
# GPU): experiment=paper with the height channel and the height-hold cost.
# benchmarks/hover_height_gpu.sh runs it for 3 seeds. The XLA rollout in fp32 (paper.yaml flies
# the bf16 kernel), as measured in benchmarks/RESULTS.md.
defaults:
  - paper
  - override /cost: hover_height
experiment:
  name: hover_height_paper
  note: "height hold at paper size: E=5 x (250, 250), N=5000, height channel zrange, cost=hover_height"
model:
  extra_channels: [zrange]
planner:
  precision: float32
  backend: xla
