# The simulated Crazyflie of sim/udp_crazyflie.py, reached through cflib's unmodified udp://
# driver; its equilibrium is conf/vehicle/sim_udp.yaml. Start it first:
#   python -m sim.udp_crazyflie --port 19850
# Schema: mbrl_jax/hardware/config.py (HardwareConfig).
defaults:
  - crazyflie
  - _self_

uri: udp://127.0.0.1:19850
reset_param: sim.reset       # put the simulated robot back on the ground before each flight
log_dir: flight_logs/sim_udp
