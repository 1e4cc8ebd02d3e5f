# The simulated Crazyflie 2.x (conf/sim/crazyflie.yaml), scripts/learn.py's vehicle: the schema's
# defaults. Schema: VehicleConfig in mbrl_jax/config.py; its equilibrium_pwm is derived there, the
# analytic hover point of the default simulated body (sim.pwm.hover_pwm: 36344.1 per motor).
defaults:
  - base_vehicle
  - _self_
