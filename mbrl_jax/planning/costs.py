"""Planning costs: pure functions of predicted states and actions, kept in a registry.

A cost is a :class:`Cost`, a pair of pure functions evaluated on raw (logged-unit) states, so the
rollout can accumulate it inside its ``lax.scan`` without storing the trajectory:

* ``stage(next_state [..., S], action [..., A]) -> [...]``: the cost of step ``t`` on the predicted
  ``s_{t+1}`` and the action ``a_t`` that produced it;
* ``terminal(last_state [..., S]) -> [...]``: an extra cost on ``s_T``.

* ``transition(state [..., S], next_state [..., S]) -> [...]`` (optional): a term of two
  consecutive states (``hover_height``'s vertical rate from two predicted heights).

The trajectory cost is ``Σ_{t<T} stage(s_{t+1}, a_t) + transition(s_t, s_{t+1}) + terminal(s_T)``
(:func:`trajectory_cost`). Build one from a :class:`~mbrl_jax.planning.config.CostConfig` and the
model's spec with :func:`make_cost`; an unknown name lists the known ones. State layout: rates
``0:3`` (deg/s), Euler ``3:6`` (deg), see :mod:`mbrl_jax.data.dataset`; a predicted extra
channel (the height ``zrange``, m) at :meth:`~mbrl_jax.models.dynamics.DynamicsSpec.channel_index`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax.data.dataset import PITCH, RATES, ROLL, STATE_DIM, YAW
from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.planning.config import CostConfig, missing_cost_channels


class Cost(NamedTuple):
    """Pure cost functions on raw states; see the module docstring for shapes.

    Attributes:
      stage, terminal: the cost (see the module docstring).
      state_weights: where the state part of ``stage`` is ``Σ_j w_j s_j²``, the ``[S]`` weights
        (and ``terminal`` is ``terminal_weight`` times it); the fused rollout kernel needs it.
      terminal_weight: the terminal factor of that form.
      action: the action part of ``stage``, ``[..., A] -> [...]`` (``None``: no action term).
      transition: the term of consecutive states (``None``: none); a cost with one is not of the
        fused kernel's form.
    """

    stage: Callable[[jax.Array, jax.Array], jax.Array]
    terminal: Callable[[jax.Array], jax.Array]
    state_weights: tuple[float, ...] | None = None
    terminal_weight: float = 0.0
    action: Callable[[jax.Array], jax.Array] | None = None
    transition: Callable[[jax.Array, jax.Array], jax.Array] | None = None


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


def _attitude_cost(cfg: CostConfig, rate_weight: float) -> Cost:
    """``λ (roll² + pitch²) + rate_weight Σ ω² + w_ψ yaw²`` (+ the action and terminal terms of
    ``cfg``), with the rate weight given apart so a cost can set it without editing ``cfg``."""
    w = dict(angle_weight=cfg.angle_weight, rate_weight=rate_weight, yaw_weight=cfg.yaw_weight)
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
    weights[RATES] = [rate_weight] * 3
    weights[ROLL] = weights[PITCH] = cfg.angle_weight
    weights[YAW] = cfg.yaw_weight
    return Cost(
        stage=stage,
        terminal=terminal,
        state_weights=tuple(float(v) for v in weights),
        terminal_weight=float(cfg.terminal_weight),
        action=action_cost if cfg.action_weight else None,
    )


def make_hover_cost(cfg: CostConfig, spec: DynamicsSpec | None = None) -> Cost:
    """The paper's hover cost, with the optional action and terminal terms of ``cfg``.

    Its state weights cover the 9 logged dims; a model predicting more (``zrange``) has them
    at weight 0."""
    del spec  # reads the logged dims only
    return _attitude_cost(cfg, float(cfg.rate_weight))


def make_level_cost(cfg: CostConfig, spec: DynamicsSpec | None = None) -> Cost:
    """Attitude only: ``λ (roll² + pitch²)`` (+ terms of ``cfg``), no rate penalty whatever
    ``cfg.rate_weight`` says (``cfg`` may be a frozen config: it is read, never copied)."""
    del spec  # reads the logged dims only
    return _attitude_cost(cfg, 0.0)


def flow_speed(state, kf: tuple[int, int], kh: int, k_flow: float):
    """``(v_x, v_y)`` the speed over the floor (m/s) that a state's optical flow gives: the
    firmware's flow model (:mod:`sim.flow`) solved for it, ``v_x = h (flow_x / k + wy)``,
    ``v_y = h (flow_y / k - wx)``, with the gyro in deg/s, ``h`` the height reading (dim ``kh``),
    the flow at dims ``kf`` and ``k`` counts a frame per rad/s. The body's own rotation is taken
    out (it is the rate term's business). Plain arithmetic: ``jnp`` or ``numpy`` states."""
    rad = math.pi / 180.0
    vx = (state[..., kf[0]] / k_flow + rad * state[..., 1]) * state[..., kh]
    vy = (state[..., kf[1]] / k_flow - rad * state[..., 0]) * state[..., kh]
    return vx, vy


def make_hover_height_cost(cfg: CostConfig, spec: DynamicsSpec | None = None) -> Cost:
    """Hover at a height: the paper's hover terms plus a height and a vertical-rate term.

    ``stage = hover(s') + w_h (h' - h*)² (+ action term)``, ``transition = w_v ((h' - h) f)²``,
    ``terminal = terminal_weight · (hover(s_T) + w_h (h_T - h*)²)``, with ``h`` the predicted
    height sensor reading (``zrange``, m), ``h*`` = ``cfg.target_height``, ``w_h`` / ``w_v`` =
    ``cfg.height_weight`` / ``cfg.vz_weight`` and ``f`` = ``cfg.control_hz``. With
    ``cfg.flow_weight`` ``w_f > 0`` the stage adds ``w_f |v'|²``, the horizontal speed over the
    floor from the predicted optical flow (:mod:`sim.flow`), ``v_x = h (flow_x / k + wy)``,
    ``v_y = h (flow_y / k - wx)`` (rates in rad/s, ``k`` = ``cfg.flow_counts_per_rad``): the
    drift the other terms cannot see. With ``cfg.drift_weight`` ``w_d > 0`` it adds
    ``w_d (vel_x'² + vel_y'²)``, the predicted onboard velocity estimate (:mod:`sim.velocity`).
    A model with the estimate's climb rate ``vel_z`` pays the vertical-rate term on it,
    ``w_v vel_z'²`` in the stage, instead of on the height's steps (no transition term).
    With ``cfg.height_lookahead_s`` ``τ > 0`` the height term is paid on the height projected
    ``τ`` ahead at the predicted climb rate, ``w_h (h' + τ ḣ' - h*)²`` with ``ḣ' = (h' - h) f``
    (or ``vel_z'``), in the transition (the stage with ``vel_z``): a body climbing past the
    target pays now for where it is heading, which a horizon of ``T / f`` seconds (0.24 s at
    the paper's 12 steps at 50 Hz) is too short to see; ``τ = 0`` is the plain height term.

    Raises:
      ValueError: ``spec`` is missing or its model lacks ``zrange`` (or, with ``flow_weight``,
        ``flow_x`` / ``flow_y``; with ``drift_weight``, ``vel_x`` / ``vel_y``) (one line).
    """
    if spec is None:
        raise ValueError("cost 'hover_height' needs the model's spec to find its height channel")
    msg = missing_cost_channels(cfg, spec.extra_channels)
    if msg:
        raise ValueError(msg)
    k = spec.channel_index("zrange")
    hover = make_hover_cost(cfg)
    target, w_h, w_v = float(cfg.target_height), float(cfg.height_weight), float(cfg.vz_weight)
    hz, w_f = float(cfg.control_hz), float(cfg.flow_weight)
    k_flow = float(cfg.flow_counts_per_rad)
    kf = (spec.channel_index("flow_x"), spec.channel_index("flow_y")) if w_f else ()
    w_d = float(cfg.drift_weight)
    kv = (spec.channel_index("vel_x"), spec.channel_index("vel_y")) if w_d else ()
    kz = spec.channel_index("vel_z") if "vel_z" in spec.predicted_channels else None
    tau = float(cfg.height_lookahead_s)

    def height_cost(state):
        return w_h * (state[..., k] - target) ** 2

    def projected_height_cost(height, climb):
        return w_h * (height + tau * climb - target) ** 2

    def flow_cost(state):
        if not w_f:
            return 0.0
        vx, vy = flow_speed(state, kf, k, k_flow)
        return w_f * (vx**2 + vy**2)

    def drift_cost(state):
        if not w_d:
            return 0.0
        return w_d * (state[..., kv[0]] ** 2 + state[..., kv[1]] ** 2)

    def stage(state, action):
        extra = flow_cost(state) + drift_cost(state)
        if kz is not None and w_v:
            extra = extra + vz_stage(state)
        if not tau:
            extra = extra + height_cost(state)
        elif kz is not None:  # the fused climb rate: the projection needs one state only
            extra = extra + projected_height_cost(state[..., k], state[..., kz])
        return hover.stage(state, action) + extra

    def transition(state, next_state):  # only without vel_z: the climb from the height's steps
        climb = (next_state[..., k] - state[..., k]) * hz
        out = w_v * climb**2
        if tau:
            out = out + projected_height_cost(next_state[..., k], climb)
        return out

    def vz_stage(state):  # the fused climb rate instead of the height's steps
        return w_v * state[..., kz] ** 2

    def terminal(state):
        if not cfg.terminal_weight:
            return jnp.zeros(state.shape[:-1], state.dtype)
        return hover.terminal(state) + cfg.terminal_weight * height_cost(state)

    return Cost(
        stage=stage,
        terminal=terminal,
        terminal_weight=float(cfg.terminal_weight),
        action=hover.action,
        transition=transition if kz is None and (w_v or tau) else None,
    )


COSTS: dict[str, Callable[[CostConfig, DynamicsSpec | None], Cost]] = {
    "hover": make_hover_cost,
    "level": make_level_cost,
    "hover_height": make_hover_height_cost,
}


def make_cost(cfg: CostConfig | None = None, spec: DynamicsSpec | None = None) -> Cost:
    """Looks ``cfg.name`` up in :data:`COSTS` and builds the cost for a model of ``spec`` (a
    cost reading an extra channel, ``hover_height``, needs it)."""
    cfg = CostConfig() if cfg is None else cfg
    if cfg.name not in COSTS:
        raise ValueError(f"unknown cost '{cfg.name}'; known: {sorted(COSTS)}")
    return COSTS[cfg.name](cfg, spec)


def trajectory_cost(cost: Cost, states, actions, first_state=None):
    """Cost of whole trajectories.

    Args:
      states: ``[..., T, S]`` predicted ``s_1..s_T`` (raw units).
      actions: ``[..., T, A]`` the actions ``a_0..a_{T-1}`` that produced them.
      first_state: ``[..., S]`` ``s_0``, the observed state (needed by a ``transition`` term).

    Returns:
      ``[...]`` total cost.
    """
    stage = cost.stage(states, actions).sum(-1)
    if cost.transition is not None:
        if first_state is None:
            raise ValueError("this cost has a transition term: pass first_state (s_0)")
        prev = jnp.concatenate([first_state[..., None, :], states[..., :-1, :]], axis=-2)
        stage = stage + cost.transition(prev, states).sum(-1)
    return stage + cost.terminal(states[..., -1, :])
