# A CPU-friendly probabilistic ensemble: E=3 members of 2x128 (same layout as pe.yaml).
# Schema: mbrl_jax.training.config.ModelConfig (registered as model/base_model).
defaults:
  - base_model
  - _self_

num_members: 3
hidden: [128, 128]
activation: swish
history: 4
extra_channels: []
delta_dims: [3, 4, 5]
init_max_logvar: 0.5
init_min_logvar: -10.0
state_dim: 9
action_dim: 4
