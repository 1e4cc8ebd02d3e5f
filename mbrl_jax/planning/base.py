"""Shared planner types and helpers: the ``init``/``plan`` pair, the returned action, batching.

A planner is an optimiser of action sequences over a ``score`` function
``(problem, actions [N, T, A] | [N, 1, A], key) -> [N]`` costs (lower is better), such as
:func:`mbrl_jax.planning.rollout.make_rollout`'s. It is a :class:`Planner`, two pure functions:

* ``init() -> PlannerState``: the state before the first plan (``[T, A]`` sequences at ``p_eq``);
* ``plan(state, problem, key) -> (state, PlanResult)``: one MPC step, jit-compiled as a whole
  (iterations inside via ``lax.scan``), with the returned state warm-starting the next call.

:func:`batch_planner` maps ``plan`` over B independent states (``vmap``), sharing the model.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax.planning.rollout import BATCHED_PROBLEM_AXES
from sim import pwm


class PlannerState(NamedTuple):
    """Warm-start state of a planner.

    Attributes:
      mean: ``[T, A]`` the previous solution (CEM's elite mean, MPPI's nominal sequence, the random
        shooter's best candidate), shifted by one step before the next plan.
      std: ``[T, A]`` sampling standard deviation (CEM resets it every plan).
    """

    mean: jax.Array
    std: jax.Array


class PlanResult(NamedTuple):
    """Outcome of one plan.

    Attributes:
      action: ``[A]`` the PWMs to apply now (as the firmware applies them, on the 256 grid
        inside ``[pwm_min, pwm_max]``, when the config quantises: :func:`sim.pwm.quantize`).
      sequence: ``[T, A]`` the chosen sequence.
      cost: ``[]`` its predicted cost.
    """

    action: jax.Array
    sequence: jax.Array
    cost: jax.Array


class Planner(NamedTuple):
    """Pure planner functions (see the module docstring)."""

    init: Callable[[], PlannerState]
    plan: Callable[[PlannerState, Any, jax.Array], tuple[PlannerState, PlanResult]]
    config: Any


def p_eq_array(cfg, action_dim: int = 4) -> jax.Array:
    """``[A]`` float32 equilibrium PWMs of a config (a scalar is broadcast)."""
    p = jnp.asarray(list(cfg.p_eq) if hasattr(cfg.p_eq, "__len__") else cfg.p_eq, jnp.float32)
    return jnp.broadcast_to(p, (action_dim,))


def search_bounds(cfg, problem):
    """``(lo, hi)`` each candidate PWM is clipped to: ``[pwm_min, pwm_max]`` (floats), and with
    ``cfg.data_box = k > 0`` also the model's training interval (``problem.norm``'s
    ``action_low..action_high``) scaled by ``k`` about its centre (``[A]`` arrays)."""
    lo, hi = float(cfg.pwm_min), float(cfg.pwm_max)
    k = float(cfg.data_box)
    if k <= 0:
        return lo, hi
    norm = problem.norm
    mid = 0.5 * (norm.action_high + norm.action_low)
    half = 0.5 * k * (norm.action_high - norm.action_low)
    return jnp.maximum(lo, mid - half), jnp.minimum(hi, mid + half)


def shift_sequence(seq, fill):
    """``[T, A]`` -> ``[a_1, ..., a_{T-1}, fill]``: the previous solution moved one step on."""
    return jnp.concatenate([seq[1:], jnp.broadcast_to(fill, seq[:1].shape)], axis=0)


def initial_state(cfg, action_dim: int = 4) -> PlannerState:
    """``mean`` at ``p_eq`` and ``std`` at ``sigma``, both ``[T, A]``."""
    p_eq = p_eq_array(cfg, action_dim)
    mean = jnp.broadcast_to(p_eq, (cfg.horizon, action_dim))
    return PlannerState(mean=mean, std=jnp.full_like(mean, float(cfg.sigma)))


def finish(cfg, state: PlannerState, seq, cost) -> tuple[PlannerState, PlanResult]:
    """Packs a chosen sequence ``[T, A]`` into the result (quantising the action) and state."""
    action = seq[0]
    if cfg.quantize:
        action = pwm.quantize(action, cfg.pwm_min, cfg.pwm_max)
    return state, PlanResult(action=action, sequence=seq, cost=cost)


def batch_planner(planner: Planner, problem_axes=BATCHED_PROBLEM_AXES) -> Planner:
    """``plan`` over B states: state ``[B, T, A]``, problem states ``[B, ...]``, keys ``[B]``.

    ``init`` becomes ``init(batch_size)``. Model params and normaliser are shared (not batched).
    """

    def init(batch_size: int) -> PlannerState:
        one = planner.init()
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (batch_size, *x.shape)), one)

    plan = jax.vmap(planner.plan, in_axes=(0, problem_axes, 0))
    return Planner(init=init, plan=plan, config=planner.config)
