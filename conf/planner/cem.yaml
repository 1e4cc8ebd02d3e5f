# Cross-entropy method over time-varying sequences (PETS): the schema's defaults.
# Schema: CEMConfig in mbrl_jax/planning/config.py.
defaults:
  - base_cem
  - _self_

p_eq: ${vehicle.equilibrium_pwm}
pwm_max: ${vehicle.pwm_max}  # search only what the vehicle accepts
