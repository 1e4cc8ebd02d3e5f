# Probabilistic ensemble at the paper's size (Lambert et al. 2019 sec. IV; PETS for E and bounds).
# Schema: mbrl_jax.training.config.ModelConfig (registered as model/base_model).
defaults:
  - base_model
  - _self_

num_members: 5
hidden: [250, 250]
activation: swish
history: 4
extra_channels: []       # [vbat] adds battery voltage to each history step (paper appendix)
delta_dims: [3, 4, 5]    # roll, pitch, yaw as a change of state; rates and accels absolute
init_max_logvar: 0.5     # PETS appendix A.1 (the authors' code starts at +1 / -1)
init_min_logvar: -10.0
state_dim: 9
action_dim: 4
