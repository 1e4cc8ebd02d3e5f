# MPPI with filtered noise (Williams et al. 2017; PDDM). Schema: mbrl_jax/planning/config.py.
defaults:
  - base_mppi
  - _self_

name: mppi
num_samples: 1000
horizon: 12
iterations: 3
temperature: 10.0
sigma: 3000.0
beta: 0.7
p_eq: [36344.1, 36344.1, 36344.1, 36344.1]
pwm_min: 20000.0
pwm_max: 65535.0
propagation: mean
num_particles: 5
deterministic: false
quantize: true
precision: float32
backend: xla
chunk: -1
devices: 1  # split each plan over this many devices (0: all; see use_cpu_devices)
