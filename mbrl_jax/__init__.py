"""mbrl_jax: deep model-based RL for low-level Crazyflie control in JAX."""

__version__ = "0.1.0"
