# The paper's hover cost: angle_weight*(roll^2+pitch^2) + rate_weight*(wx^2+wy^2+wz^2).
# Schema: CostConfig in mbrl_jax/planning/config.py.
defaults:
  - base_cost
  - _self_

name: hover
angle_weight: 10.0
rate_weight: 1.0
yaw_weight: 0.0
action_weight: 0.0
action_scale: 1000.0
terminal_weight: 0.0
p_eq: [36344.1, 36344.1, 36344.1, 36344.1]
