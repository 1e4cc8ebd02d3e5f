# mbrl_jax: the root config. Schemas: mbrl_jax/config.py (typed; unknown keys fail).
# Order matters: control/ sets planner.horizon (and sim.physics_hz where needed) after planner/
# and sim/; experiment/ comes last and may resize model, planner and sim. vehicle/ owns the
# vehicle's facts (equilibrium PWM, random-action box, PWM range, angle limit) that planner/,
# cost/, sim/ and hardware/ interpolate; learn.py flies the simulated Crazyflie.
defaults:
  - base_config
  - _self_
  - vehicle: sim_crazyflie
  - model: pe
  - planner: random_shooter
  - cost: hover
  - sim: crazyflie
  - hardware: crazyflie
  - control: 50hz
  - experiment: learn_hover

# the random-action flights of the initial data (ExploreProfile in mbrl_jax/hardware/pd.py):
# the paper's uniform PWMs in the planner's box unless a preset sets the PD, offset or cap
explore:
  sigma: ${planner.sigma}

seed: 0
resume: false
resume_dir: null
progress: true

hydra:
  run:
    dir: outputs/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
