# The authors' Crazyflie 2.x (natolambert/dynamicslearn; mbrl_jax.hardware.config
# AUTHORS_EQUILIBRIUM_PWM): scripts/fly.py's vehicle with hardware=crazyflie. Measure your own
# robot's equilibrium (it drifts > 10% after a collision, paper appendix) and override
# vehicle.equilibrium_pwm, or add conf/vehicle/<yours>.yaml and pick it with vehicle=<yours>.
# Schema: VehicleConfig in mbrl_jax/config.py.
defaults:
  - base_vehicle
  - _self_

name: crazyflie
equilibrium_pwm: [36334, 36847, 39682, 33483]
pwm_max: 60000  # the host's safe command range on the robot
