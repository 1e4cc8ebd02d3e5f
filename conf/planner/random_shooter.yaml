# The paper's random shooter (Lambert et al. 2019 sec. V): the schema's defaults, its box the
# vehicle's random-action box. Schema: RandomShooterConfig in mbrl_jax/planning/config.py.
defaults:
  - base_random_shooter
  - _self_

p_eq: ${vehicle.equilibrium_pwm}
sigma: ${vehicle.sigma}
pwm_max: ${vehicle.pwm_max}  # search only what the vehicle accepts
