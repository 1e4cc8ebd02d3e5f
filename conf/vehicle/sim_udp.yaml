# The simulated Crazyflie of sim/udp_crazyflie.py flown over cflib (scripts/fly.py with
# hardware=sim_udp): the robot's command range and, as equilibrium, the simulated body's hover PWM
# at a loaded 3.85 V (~1.03x sim.config pwm_for_thrust) on the 256 grid, so the open-loop takeoff
# leaves the floor (mbrl_jax.hardware.sim_server.SIM_EQUILIBRIUM_PWM, the same number for the tests' links).
# Schema: VehicleConfig in mbrl_jax/config.py.
defaults:
  - crazyflie
  - _self_

name: sim_udp
equilibrium_pwm: [37376, 37376, 37376, 37376]
