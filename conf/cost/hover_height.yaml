# Height hold: the paper's hover terms (pitch, roll, rates) plus a target-height term on the
# predicted height sensor reading and a vertical-rate term between consecutive predicted heights:
#   hover(s') + height_weight*(zrange' - target_height)^2 + vz_weight*((zrange' - zrange)*hz)^2
# Needs the height channel: model.extra_channels=[zrange] (or experiment=hover_height).
# Schema: CostConfig in mbrl_jax/planning/config.py (target_height, height_weight, vz_weight:
# its defaults).
defaults:
  - base_cost
  - _self_

name: hover_height
# 0.1, not the paper's 1: with 1 the rate term makes any correction of the takeoff's hand-over
# (p50 10 deg tilt, 125 deg/s) cost more than it saves within a constant-PWM horizon, and even a
# planner scored by the true simulator tips to 12-13 deg RMS (benchmarks/oracle_mpc.py)
rate_weight: 0.1
p_eq: ${vehicle.equilibrium_pwm}
control_hz: ${control.hz}
