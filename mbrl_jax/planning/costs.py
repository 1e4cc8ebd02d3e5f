"""Planning costs: pure functions of predicted states and actions, kept in a registry.

A cost is a :class:`Cost`, a pair of pure functions evaluated on raw (logged-unit) states, so the
rollout can accumulate it inside its ``lax.scan`` without storing the trajectory:

* ``stage(next_state [..., S], action [..., A]) -> [...]``: the cost of step ``t`` on the predicted
  ``s_{t+1}`` and the action ``a_t`` that produced it;
* ``terminal(last_state [..., S]) -> [...]``: an extra cost on ``s_T``.

The trajectory cost is ``Σ_{t<T} stage(s_{t+1}, a_t) + terminal(s_T)`` (:func:`trajectory_cost`).
Build one from a :class:`~mbrl_jax.planning.config.CostConfig` with :func:`make_cost`; an unknown
name lists the known ones. State layout: rates ``0:3`` (deg/s), Euler ``3:6`` (deg), see
:mod:`mbrl_jax.data.dataset`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax.data.dataset import PITCH, RATES, ROLL, STATE_DIM, YAW
from mbrl_jax.planning.config import CostConfig


class Cost(NamedTuple):
    """Pure cost functions on raw states; see the module docstring for shapes.

    Attributes:
      stage, terminal: the cost (see the module docstring).
      state_weights: where the state part of ``stage`` is ``Σ_j w_j s_j²``, the ``[S]`` weights
        (and ``terminal`` is ``terminal_weight`` times it); the fused rollout kernel needs it.
      terminal_weight: the terminal factor of that form.
      action: the action part of ``stage``, ``[..., A] -> [...]`` (``None``: no action term).
    """

    stage: Callable[[jax.Array, jax.Array], jax.Array]
    terminal: Callable[[jax.Array], jax.Array]
    state_weights: tuple[float, ...] | None = None
    terminal_weight: float = 0.0
    action: Callable[[jax.Array], jax.Array] | None = None


def hover_state_cost(state, angle_weight=10.0, rate_weight=1.0, yaw_weight=0.0):
    """``[..., S] -> [...]``: ``λ (roll² + pitch²) + w_ω Σ ω² + w_ψ yaw²`` (Lambert et al. 2019)."""
    angles = angle_weight * (state[..., ROLL] ** 2 + state[..., PITCH] ** 2)
    rates = rate_weight * jnp.sum(state[..., RATES] ** 2, axis=-1)
    out = angles + rates
    if yaw_weight:
        out = out + yaw_weight * state[..., YAW] ** 2
    return out


def action_deviation_cost(action, p_eq, scale=1000.0):
    """``[..., A] -> [...]``: ``Σ_j ((a_j - p_eq_j) / scale)²``."""
    return jnp.sum(((action - jnp.asarray(p_eq, action.dtype)) / scale) ** 2, axis=-1)


def make_hover_cost(cfg: CostConfig) -> Cost:
    """The paper's hover cost, with the optional action and terminal terms of ``cfg``."""
    w = dict(angle_weight=cfg.angle_weight, rate_weight=cfg.rate_weight, yaw_weight=cfg.yaw_weight)
    p_eq = tuple(float(v) for v in cfg.p_eq)

    def action_cost(action):
        return cfg.action_weight * action_deviation_cost(action, p_eq, cfg.action_scale)

    def stage(state, action):
        c = hover_state_cost(state, **w)
        if cfg.action_weight:
            c = c + action_cost(action)
        return c

    def terminal(state):
        if not cfg.terminal_weight:
            return jnp.zeros(state.shape[:-1], state.dtype)
        return cfg.terminal_weight * hover_state_cost(state, **w)

    weights = [0.0] * STATE_DIM
    weights[RATES] = [cfg.rate_weight] * 3
    weights[ROLL] = weights[PITCH] = cfg.angle_weight
    weights[YAW] = cfg.yaw_weight
    return Cost(
        stage=stage,
        terminal=terminal,
        state_weights=tuple(float(v) for v in weights),
        terminal_weight=float(cfg.terminal_weight),
        action=action_cost if cfg.action_weight else None,
    )


def make_level_cost(cfg: CostConfig) -> Cost:
    """Attitude only: ``λ (roll² + pitch²)`` (+ terms of ``cfg``), no rate penalty."""
    return make_hover_cost(dataclasses.replace(cfg, rate_weight=0.0))


COSTS: dict[str, Callable[[CostConfig], Cost]] = {
    "hover": make_hover_cost,
    "level": make_level_cost,
}


def make_cost(cfg: CostConfig | None = None) -> Cost:
    """Looks ``cfg.name`` up in :data:`COSTS` and builds the cost."""
    cfg = CostConfig() if cfg is None else cfg
    if cfg.name not in COSTS:
        raise ValueError(f"unknown cost '{cfg.name}'; known: {sorted(COSTS)}")
    return COSTS[cfg.name](cfg)


def trajectory_cost(cost: Cost, states, actions):
    """Cost of whole trajectories.

    Args:
      states: ``[..., T, S]`` predicted ``s_1..s_T`` (raw units).
      actions: ``[..., T, A]`` the actions ``a_0..a_{T-1}`` that produced them.

    Returns:
      ``[...]`` total cost.
    """
    stage = cost.stage(states, actions).sum(-1)
    return stage + cost.terminal(states[..., -1, :])
