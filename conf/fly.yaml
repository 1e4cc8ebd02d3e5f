# scripts/fly.py's config: the root config (conf/config.yaml, the groups of scripts/learn.py) at
# the paper's sizes (experiment=paper: E=5 of 2x250, N=5000; fly.learn=true flies its 12
# rollouts of 10 flights), flying the vehicle named like the hardware link (hardware=crazyflie:
# conf/vehicle/crazyflie.yaml, the authors' robot; hardware=sim_udp: conf/vehicle/sim_udp.yaml;
# vehicle=<name> picks another), whose equilibrium centres every planner's and the cost's action
# box. On a robot every planner's sigma is the vehicle's random-action half-width (the random
# shooter's box, as for the random-action flights; CEM's and MPPI's noise std), where learn.py
# keeps CEM's and MPPI's own. fly.py's own fields are the root fly node (FlyConfig in
# mbrl_jax/config.py).
defaults:
  - config
  - override experiment: paper
  - override vehicle: ${hardware}
  - _self_

planner:
  sigma: ${vehicle.sigma}

hydra:
  run:
    dir: outputs/fly/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/fly/${now:%Y-%m-%d_%H-%M-%S}
