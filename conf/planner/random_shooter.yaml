# The paper's random shooter (Lambert et al. 2019 sec. V). Schema: mbrl_jax/planning/config.py.
defaults:
  - base_random_shooter
  - _self_

name: random_shooter
num_samples: 5000
horizon: 12
sigma: 5000.0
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
