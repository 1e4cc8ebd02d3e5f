# The simulated Crazyflie of sim/udp_crazyflie.py, reached through cflib's unmodified udp:// driver.
# Start it first: python -m sim.udp_crazyflie --port 19850
defaults:
  - crazyflie

uri: udp://127.0.0.1:19850
reset_param: sim.reset       # put the simulated robot back on the ground before each flight
log_dir: flight_logs/sim_udp
# the simulated body is symmetric: ~1.03x its hover PWM at a loaded 3.85 V (sim.config
# pwm_for_thrust), on the 256 grid, so the open-loop ramp leaves the floor
equilibrium_pwm: [37376, 37376, 37376, 37376]
