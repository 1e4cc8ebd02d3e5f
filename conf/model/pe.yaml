# Probabilistic ensemble at the paper's size (Lambert et al. 2019 sec. IV; PETS for E and the
# log-variance bounds): E=5 members of 2x250, the schema's defaults.
# Schema: mbrl_jax.training.config.ModelConfig (registered as model/base_model).
defaults:
  - base_model
  - _self_
