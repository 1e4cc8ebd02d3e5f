# MPPI with filtered noise (Williams et al. 2017; PDDM): the schema's defaults.
# Schema: MPPIConfig in mbrl_jax/planning/config.py.
defaults:
  - base_mppi
  - _self_

p_eq: ${vehicle.equilibrium_pwm}
pwm_max: ${vehicle.pwm_max}  # search only what the vehicle accepts
