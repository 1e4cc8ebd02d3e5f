# @package _global_
# Height hold with the onboard velocity estimate (beyond the paper): experiment=hover_height with
# the onboard velocity estimate (sim/velocity.py: the thrust vector integrated and corrected by
# each optical-flow frame, as the firmware's Kalman filter does) as two more predicted state
# channels, model.extra_channels=[zrange, vel_x, vel_y], and the height-hold cost's drift term
# on it (cost.drift_weight, per (m/s)^2).
# The height (2026-12-22): the filter's climb rate vel_z (corrected by the height samples) is a
# channel too, and the height term reads the height projected 0.4 s ahead at that predicted climb
# rate (cost.height_lookahead_s: the 0.24 s horizon alone cannot see where a climb is heading).
# The climb rate from the height's own steps is too noisy for it (the 40 Hz sensor's ~8 mm at
# 0.5 m make ~0.2 m/s over the 4-step history). 3 seeds, R5: vel_z alone 10.0 / 10.0 / 8.2 s,
# 100% / 100% / 80% of flights at the 10 s cap, |h-h*| 8-12 cm; with the lookahead 10.0 / 10.0 /
# 8.3 s, 100% / 100% / 80%, |h-h*| 3.8-4.3 cm, RMS pitch & roll 1.3-1.8 deg; the lookahead
# alone no better than before (R5 8.5 / 3.3 / 8.9 s, 19-39 cm).
# Also, from the runs of benchmarks/RESULTS.md ("The onboard velocity estimate"): the flights
# climbed into the 3 m ceiling at heights and yaws the data never reached, so the model does
# not see the yaw (model.blind_inputs) and sees the height only as changes over its history
# (model.relative_inputs), and the height terms weigh 5x more (10 cm off the target now weighs
# like 2.2 deg of roll and pitch). Measured then, 3 seeds: R5 8.5 / 3.3 / 8.9 s (mean 6.9 s) against
# hover_height's 4.1-5.4 s (mean 4.7 s) and the drift term alone's 5.6 s.
# On a robot the hardware link logs the estimate with a Flow v2 deck (the Kalman filter's
# kalman.statePX/PY/PZ, turned into the heading frame); without one fly.py refuses such a model
# before arming with one line naming the deck.
# 7 rollouts (2026-12-22, after the pitch took the firmware's sign; 3 seeds): R5 100% of flights
# at the 10 s cap in all three, R7 100 / 80 / 100%, 4.3-4.9 cm from the target height; the two
# more rollouts are for robots slower to learn: a laggy radio (20 ms / 12 ms, 8% of packets
# lost) first hovers at R7 (100% at the cap).
# The takeoff with attitude feedback (2026-12-24): the attitude PD's torques on the observed
# state added to the open-loop ramp (sim.episode.TakeoffProfile kp / kd / kd_yaw; the hardware
# loop flies the same). Open loop, unequal motors tilt the body by the square of the time it
# flies uncontrolled (a 10% weak motor: 20 deg at the hand-over, and the learning never
# recovered: R7 60% / 20% at the cap). With it, 3 seeds of the nominal robot: 100% at the cap
# from R3 on (R2 80 / 100 / 100% from 2,225-2,378 trained points; open loop R3-R4 from
# 3,044-5,117), and the weak motor, the laggy radio: 100% from R3 (benchmarks/RESULTS.md,
# "The takeoff with attitude feedback").
# The random-action flights around the attitude PD (2026-12-24, `explore`: ExploreProfile in
# mbrl_jax/hardware/pd.py): per-step PWMs uniform in +-3000 around the PD's command (kp 150,
# kd 15: 300 / 20 tips a sustained flight over within 2 s), plus one collective offset per
# flight in +-2500 (now +-5000: below), each flight ended at 1.8 s airborne. The paper's random
# actions tip the body over in ~0.5 s and hold little of how the collective moves the height:
# the first model flew too high or too low (24-59 cm off at its first hovering rollout, R2, on
# CPU; 11-43 cm at the paper's sizes). With these flights the first model, trained on the 1600
# random points alone, hovers (benchmarks/RESULTS.md, "Random-action flights around the
# attitude PD").
# The planner inside the data (2026-12-24, planner.data_box 1: every candidate PWM clipped to the
# training data's range, the normaliser's min..max per motor): the first model, trained on
# the random-action flights around the PD (PWMs ~28,000-56,000), was asked by MPPI about PWMs
# of 20,000-65,000 it had never seen, and a plan that the extrapolated model promised kept
# level tipped the body over within 0.6 s in some seeds. CPU, seeds 0-5: R1 with every flight
# at the 10 s cap in 5 of 6 (without: 3 of 6), every flight from R2 on at the cap (4 seeds run
# to R7; benchmarks/RESULTS.md, "The planner inside the data").
# The collective offset +-5000 (2026-12-24, was +-2500): the first model, trained on the 1600
# random points alone, flew high (CPU R1 12-44 cm off the 0.5 m target in 6 of 6 seeds; at the
# paper's sizes 2 of 6 seeds climbed out of the room). With +-5000: paper's sizes (one H100),
# R1 meets every item-4 target in 5 of 6 seeds (the preset: 3 of 6), every flight of R1-R6 at
# the cap in seeds 0-2; CPU R1 height error lower in 6 of 6 seeds, and on the 9 robot variants
# the first >= 80% rollout as early or earlier (benchmarks/RESULTS.md, "explore.collective=5000
# at the paper's sizes" and "... on the CPU default and its robots").
defaults:
  - hover_height
experiment:
  name: hover_drift
  num_rollouts: 7
  note: "height hold + velocity estimate: experiment=hover_height with vel_x, vel_y, vel_z channels, cost.drift_weight 3000, height terms x5 on the height 0.4 s ahead, yaw blind, height relative"
model:
  extra_channels: [zrange, vel_x, vel_y, vel_z]
  blind_inputs: [yaw]
  relative_inputs: [zrange]
planner:
  data_box: 1.0
cost:
  drift_weight: 3000.0
  height_weight: 5000.0
  vz_weight: 500.0
  height_lookahead_s: 0.4
takeoff:
  kp: 300.0
  kd: 20.0
  kd_yaw: 10.0
explore:
  sigma: 3000.0  # the sim's planner.sigma, set here so a robot's random flights (fly.py) match
  kp: 150.0
  kd: 15.0
  kd_yaw: 10.0
  collective: 5000.0
  max_s: 1.8
