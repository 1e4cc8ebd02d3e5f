# A CPU-friendly probabilistic ensemble: E=3 members of 2x128 (otherwise pe.yaml's layout, the
# schema's defaults). Schema: mbrl_jax.training.config.ModelConfig (registered as model/base_model).
defaults:
  - base_model
  - _self_

num_members: 3
hidden: [128, 128]
