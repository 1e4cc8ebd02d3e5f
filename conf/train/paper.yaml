# Paper-faithful training (Lambert et al. 2019 sec. IV and the authors' dynamicslearn code):
# a random row split for validation, no early stopping, PWMs min-max scaled, and the authors'
# pruning thresholds per control step (tuned at one rate: at 25 Hz they drop 29% of real rows).
# Select with `python scripts/learn.py +train=paper` (epochs, lr and batch stay the paper's defaults
# or what experiment/ sets). Schema: mbrl_jax.training.config.TrainConfig.
weight_decay: 0.0
input_noise: 0.0
val_fraction: 0.1
val_split: rows
early_stopping: false
stop_metric: nll
patience: 5
bootstrap: true
action_scaling: minmax
prune: [dropped_packets, euler_jumps, accel_jumps, pwm_range]
prune_params:
  dropped_packets: {}
  euler_jumps: {max_jump_deg: 7.5}
  accel_jumps: {max_jump: 8.0}
  pwm_range: {low: 20000.0, high: 65500.0}
