# scripts/fly.py's config: the root config (conf/config.yaml, the groups of scripts/learn.py) at
# the paper's sizes (experiment=paper: E=5 of 2x250, N=5000; fly.learn=true flies its 12
# rollouts of 10 flights), with the planner's and the cost's action box on the flown robot's:
# p_eq is hardware.equilibrium_pwm and the planner's sigma hardware.sigma (the random shooter's
# half-width, as for the random-action flights; CEM's and MPPI's noise std). fly.py's own fields
# are the root fly node (FlyConfig in mbrl_jax/config.py).
defaults:
  - config
  - override experiment: paper
  - _self_

planner:
  p_eq: ${hardware.equilibrium_pwm}
  sigma: ${hardware.sigma}
cost:
  p_eq: ${hardware.equilibrium_pwm}

hydra:
  run:
    dir: outputs/fly/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/fly/${now:%Y-%m-%d_%H-%M-%S}
