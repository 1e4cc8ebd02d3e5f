# Cross-entropy method over time-varying sequences (PETS). Schema: mbrl_jax/planning/config.py.
defaults:
  - base_cem
  - _self_

name: cem
num_samples: 1000
horizon: 12
iterations: 5
num_elites: 100
alpha: 0.1
sigma: 5000.0
min_sigma: 64.0
p_eq: [36344.1, 36344.1, 36344.1, 36344.1]
pwm_min: 20000.0
pwm_max: 65535.0
propagation: mean
num_particles: 5
deterministic: false
quantize: true
return_mean_elites: false
precision: float32
backend: xla
chunk: -1
devices: 1  # split each plan over this many devices (0: all; see use_cpu_devices)
