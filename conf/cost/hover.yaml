# The paper's hover cost: angle_weight*(roll^2+pitch^2) + rate_weight*(wx^2+wy^2+wz^2), the
# schema's defaults. Schema: CostConfig in mbrl_jax/planning/config.py.
defaults:
  - base_cost
  - _self_

p_eq: ${vehicle.equilibrium_pwm}
