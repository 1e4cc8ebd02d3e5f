"""Workload W of the planner benchmarks (issue 2) and the problems they plan on.

W: one random-shooter plan, N=5000 candidates, T=12, E=5 members of 52→250→250→18, every
candidate through every member (propagation ``mean``), hover cost, argmin. :class:`Case` varies
one axis of it at a time (``mpc_throughput.py --matrix``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mbrl_jax.models.dynamics import DynamicsSpec, Normalizer, make_dynamics


@dataclasses.dataclass(frozen=True)
class Case:
    n: int = 5000
    t: int = 12
    e: int = 5
    b: int = 1
    planner: str = "random_shooter"
    propagation: str = "mean"

    @property
    def is_w(self) -> bool:
        return self == Case()


def make_problem(spec: DynamicsSpec, seed: int = 0):
    """Random-init ensemble, a plausible normaliser and a hover-like history."""
    model = make_dynamics(spec)
    params = model.init(jax.random.key(seed))
    k = jax.random.split(jax.random.key(seed + 1), 3)
    s, sx = spec.state_dim, spec.in_state_dim
    norm = Normalizer(
        state_mean=jnp.zeros(sx).at[8].set(9.81),
        state_std=jnp.concatenate([jnp.full(3, 20.0), jnp.full(3, 5.0), jnp.full(sx - 6, 2.0)]),
        action_low=jnp.full(4, 20000.0),
        action_high=jnp.full(4, 65535.0),
        target_mean=0.1 * jax.random.normal(k[0], (s,)),
        target_std=jnp.concatenate([jnp.full(3, 20.0), jnp.full(3, 1.0), jnp.full(s - 6, 2.0)]),
    )
    states = jax.random.normal(k[1], (spec.history, sx)) * jnp.asarray(norm.state_std) * 0.3
    past = 36344.0 + 500.0 * jax.random.normal(k[2], (spec.history - 1, 4))
    return model, params, norm, states, past
