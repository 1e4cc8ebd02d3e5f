"""Small models and normalisers shared by the planning tests (CPU-sized)."""

import jax
import jax.numpy as jnp
import pytest

from mbrl_jax.models.dynamics import DynamicsSpec, Normalizer, make_dynamics


def make_norm(spec: DynamicsSpec, seed: int = 0) -> Normalizer:
    """A non-trivial normaliser (means/stds away from 0/1) so folding errors would show."""
    k = jax.random.split(jax.random.key(seed), 4)
    sx, s = spec.in_state_dim, spec.state_dim
    return Normalizer(
        state_mean=jax.random.normal(k[0], (sx,)),
        state_std=1.0 + jax.random.uniform(k[1], (sx,)) * 5.0,
        action_low=jnp.full((spec.action_dim,), 20000.0),
        action_high=jnp.full((spec.action_dim,), 60000.0),
        target_mean=jax.random.normal(k[2], (s,)) * 0.1,
        target_std=0.5 + jax.random.uniform(k[3], (s,)),
    )


def build(seed: int = 0, **spec_kw):
    """``(model, params, norm)`` of a small ensemble (hidden 32x32 unless given)."""
    spec_kw.setdefault("hidden", (32, 32))
    spec_kw.setdefault("num_members", 3)
    spec = DynamicsSpec(**spec_kw)
    model = make_dynamics(spec)
    params = model.init(jax.random.key(seed))
    return model, params, make_norm(spec, seed)


def history(spec: DynamicsSpec, seed: int = 1):
    """``([H, S'] states, [H-1, A] past PWMs)`` of plausible raw values."""
    k1, k2 = jax.random.split(jax.random.key(seed))
    states = jax.random.normal(k1, (spec.history, spec.in_state_dim)) * 3.0
    past = 36000.0 + 2000.0 * jax.random.normal(k2, (spec.history - 1, spec.action_dim))
    return states, past


@pytest.fixture(scope="module")
def small():
    return build()
