"""MPC control: a pure batched policy for jitted simulation, and a stateful controller for a loop.

:func:`make_policy` returns a :class:`Policy`, ``(init, step)``:

* ``init(batch_size, params=None, norm=None) -> PolicyState`` (defaults: the params and normaliser
  given to :func:`make_policy`);
* ``step(policy_state, obs [B, S'], key) -> (policy_state, pwm [B, A])``, pure, for use inside
  another ``jit``/``lax.scan`` (flying B simulated flights at once).

The model's params and normaliser live in the :class:`PolicyState`, so swapping in a retrained
model (``state._replace(params=..., norm=...)``, same shapes) does not recompile anything.

:class:`MPCController` wraps the same step for one state in a Python loop (hardware, evaluation):
``reset()``, ``act(obs) -> np.ndarray[4]``, ``record(obs, action)`` for steps flown open loop (the
take-off ramp), all under one ``jit`` compiled on the first call and never again.

History convention (newest first): after observing ``s_t``, ``states = [s_t .. s_{t-H+1}]`` and
``past_actions = [a_{t-1} .. a_{t-H+1}]``; the plan chooses ``a_t``. Before ``H`` observations the
history is padded with the first observation and with ``p_eq``.

Offset estimation (``planner.offset_rate`` = ``a`` > 0; off at 0): the model predicts the average
robot of its data, and a robot with its own motor asymmetry settles at its own standing tilt
under an MPC without integral action. Each step then compares the observation (its predicted
dims) with the model's mean one-step prediction made one step before for the action planned
then, and keeps an exponential mean of that residual (of the dims in ``planner.offset_dims``,
all when empty), ``d <- (1 - a) d + a (s_t - ŝ_t)``
(per flight, zero at reset; steps flown open loop, e.g. the take-off ramp, are not counted).
Every predicted step of the plan's rollout adds ``d`` (the ``offset`` of
:class:`~mbrl_jax.planning.rollout.ModelProblem`).

Stale observations (``planner.stale_predict``): an observation whose 9 logged dims equal the
previous one's exactly carries no news (the IMU's noise never repeats; a lost log packet does,
:func:`mbrl_jax.data.prune.stale_states`). Its predicted dims are replaced by the model's mean
prediction ``ŝ_t + d`` made one step before (input-only channels, e.g. ``vbat``, are kept), the
offset is not updated from it, and the next step compares against the raw repeat it saw
(``PolicyState.raw``), so a run of lost packets is a run of predictions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data.dataset import STATE_DIM
from mbrl_jax.data.history import ordered_channels
from mbrl_jax.models.dynamics import DynamicsModel, Normalizer, wrap_degrees
from mbrl_jax.planning.base import PlannerState, PlanResult, batch_planner, p_eq_array
from mbrl_jax.planning.config import CostConfig
from mbrl_jax.planning.registry import make_model_planner
from mbrl_jax.planning.rollout import BATCHED_PROBLEM_AXES, ModelProblem, num_devices


class PolicyState(NamedTuple):
    """State of B MPC controllers sharing one model (a pytree).

    Attributes:
      params: ensemble parameters (shared, leaves ``[E, ...]``).
      norm: the model's normaliser (shared).
      states: ``[B, H, S']`` raw observation history, newest first.
      past_actions: ``[B, H-1, A]`` applied PWMs, newest first.
      planner: :class:`~mbrl_jax.planning.base.PlannerState` with leaves ``[B, T, A]``.
      count: ``[B]`` int32 observations seen since reset (0: the history is empty).
      last: :class:`~mbrl_jax.planning.base.PlanResult` of the last plan, leaves ``[B, ...]``.
      offset: ``[B, S]`` the running estimate ``d`` of the model's one-step residual (raw
        units; stays 0 with ``offset_rate = 0``).
      pred: ``[B, S]`` the model's mean prediction of the next observation for the action the
        last plan chose (used with ``offset_rate > 0``).
      has_pred: ``[B]`` bool, ``pred`` belongs to the step just before this observation.
      raw: ``[B, 9]`` the logged dims of the last observation as received (``stale_predict``
        compares against it).
    """

    params: Any
    norm: Normalizer
    states: jax.Array
    past_actions: jax.Array
    planner: PlannerState
    count: jax.Array
    last: PlanResult
    offset: jax.Array
    pred: jax.Array
    has_pred: jax.Array
    raw: jax.Array


class Policy(NamedTuple):
    """Pure batched MPC policy (see the module docstring).

    ``prepare(params, norm)`` is the rollout's :attr:`~mbrl_jax.planning.rollout.Rollout.prepare`:
    a state whose ``params`` are its result skips the model-only work in every step.
    """

    init: Callable[..., PolicyState]
    step: Callable[[PolicyState, jax.Array, jax.Array], tuple[PolicyState, jax.Array]]
    prepare: Callable | None = None


def _push(hist, new, count, pad):
    """``[B, K, X]`` history with ``new [B, X]`` in front; rows with ``count == 0`` are refilled."""
    if hist.shape[1] == 0:
        return hist
    shifted = jnp.concatenate([new[:, None], hist[:, :-1]], axis=1)
    fresh = jnp.broadcast_to(pad[:, None], hist.shape)
    return jnp.where((count == 0)[:, None, None], fresh, shifted)


def _observe(ps: PolicyState, obs) -> PolicyState:
    states = _push(ps.states, obs, ps.count, obs)
    return ps._replace(states=states, count=ps.count + 1)


def _act(ps: PolicyState, action) -> PolicyState:
    b = action.shape[0]
    pad = jnp.broadcast_to(action, (b, action.shape[-1]))
    return ps._replace(past_actions=_push(ps.past_actions, action, jnp.ones_like(ps.count), pad))


def record_step(ps: PolicyState, obs, action) -> PolicyState:
    """Feeds a step flown without planning (``obs [B, S']`` then ``action [B, A]`` applied)."""
    ps = _act(_observe(ps, jnp.asarray(obs, jnp.float32)), jnp.asarray(action, jnp.float32))
    return ps._replace(has_pred=jnp.zeros_like(ps.has_pred))


def reset_where(ps: PolicyState, done, planner_init: PlannerState) -> PolicyState:
    """Empties the history, planner state and offset of rows where ``done [B]`` (auto-reset)."""
    count = jnp.where(done, 0, ps.count)
    sel = lambda a, b: jnp.where(done.reshape(-1, *([1] * (a.ndim - 1))), b, a)
    return ps._replace(
        count=count,
        planner=jax.tree.map(sel, ps.planner, planner_init),
        offset=jnp.where(done[:, None], 0.0, ps.offset),
        has_pred=jnp.where(done, False, ps.has_pred),
    )


def make_policy(
    model: DynamicsModel, params, norm: Normalizer, planner_cfg, cost_cfg: CostConfig | None = None
) -> Policy:
    """Batched MPC policy of ``model`` with the planner and cost of the configs.

    Args:
      model: the dynamics model (its spec fixes H, S', A, E).
      params / norm: defaults for ``init``; never captured by ``step``.
      planner_cfg: a ``RandomShooterConfig`` / ``CEMConfig`` / ``MPPIConfig``; its
        ``offset_rate`` (0: off) turns on the offset estimation of the module docstring.
      cost_cfg: the cost (default: hover).

    Returns:
      :class:`Policy` ``(init, step)``.
    """
    spec = model.spec
    rate = float(getattr(planner_cfg, "offset_rate", 0.0))
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"planner.offset_rate must be in [0, 1] (0: off), got {rate}")
    stale_predict = bool(getattr(planner_cfg, "stale_predict", False))
    track = rate > 0.0 or stale_predict  # the one-step prediction is kept
    planner, rollout = make_model_planner(model, planner_cfg, cost_cfg)
    s_dim = spec.state_dim
    dims = tuple(int(i) for i in getattr(planner_cfg, "offset_dims", ()))
    if any(not 0 <= i < s_dim for i in dims):
        raise ValueError(
            f"planner.offset_dims must index the model's {s_dim} predicted dims, got {list(dims)}"
        )
    corrected = np.zeros(s_dim, bool)
    corrected[list(dims)] = True
    wrap = jnp.asarray(spec.wrap_mask)
    predict = jax.vmap(rollout.predict, in_axes=(BATCHED_PROBLEM_AXES, 0))
    bplanner = batch_planner(planner)
    p_eq = p_eq_array(planner_cfg, spec.action_dim)
    h, t_len, a_dim = spec.history, planner_cfg.horizon, spec.action_dim

    default_params, default_norm = params, norm
    del params, norm  # ``step`` must not close over them (retraining would not show)

    def init(batch_size: int, params=None, norm=None) -> PolicyState:
        b = int(batch_size)
        zeros = jnp.zeros((b, t_len, a_dim), jnp.float32)
        return PolicyState(
            params=default_params if params is None else params,
            norm=default_norm if norm is None else norm,
            states=jnp.zeros((b, h, spec.in_state_dim), jnp.float32),
            past_actions=jnp.broadcast_to(p_eq, (b, h - 1, a_dim)).astype(jnp.float32),
            planner=bplanner.init(b),
            count=jnp.zeros((b,), jnp.int32),
            last=PlanResult(action=zeros[:, 0], sequence=zeros, cost=jnp.zeros((b,), jnp.float32)),
            offset=jnp.zeros((b, s_dim), jnp.float32),
            pred=jnp.zeros((b, s_dim), jnp.float32),
            has_pred=jnp.zeros((b,), bool),
            raw=jnp.zeros((b, STATE_DIM), jnp.float32),
        )

    def step(ps: PolicyState, obs, key):
        obs = obs.astype(jnp.float32)
        fresh = ps.has_pred
        if stale_predict:
            logged = obs[:, :STATE_DIM]
            stale = ps.has_pred & (ps.count > 0) & jnp.all(logged == ps.raw, axis=1)
            fresh = ps.has_pred & ~stale
            guess = ps.pred + ps.offset  # the corrected one-step prediction
            held = obs.at[:, :s_dim].set(jnp.where(wrap, wrap_degrees(guess), guess))
            obs, ps = jnp.where(stale[:, None], held, obs), ps._replace(raw=logged)
        offset = None
        if rate > 0.0:
            resid = obs[:, :s_dim] - ps.pred
            resid = jnp.where(wrap, wrap_degrees(resid), resid)
            if dims:  # the others keep d = 0
                resid = jnp.where(jnp.asarray(corrected), resid, 0.0)
            offset = jnp.where(fresh[:, None], (1.0 - rate) * ps.offset + rate * resid, ps.offset)
        ps = _observe(ps, obs)
        problem = ModelProblem(ps.params, ps.norm, ps.states, ps.past_actions, offset)
        keys = jax.random.split(key, obs.shape[0])
        planner_state, result = bplanner.plan(ps.planner, problem, keys)
        if track:
            pred = predict(problem._replace(offset=None), result.action)
            ps = ps._replace(pred=pred, has_pred=jnp.ones_like(ps.has_pred))
        if rate > 0.0:
            ps = ps._replace(offset=offset)
        ps = _act(ps._replace(planner=planner_state, last=result), result.action)
        return ps, result.action

    return Policy(init=init, step=step, prepare=rollout.prepare)


def _own(tree):
    """Copies of a pytree's arrays: the controller's state is donated to every step, and must
    not take the caller's buffers with it."""
    return jax.tree.map(lambda x: jnp.array(x, copy=True), tree)


class MPCController:
    """One MPC controller for a host loop: holds the history and warm start, one PWM per call.

    Example::

        ctrl = MPCController(model, params, norm, RandomShooterConfig(), CostConfig(), seed=0)
        ctrl.reset()
        pwm = ctrl.act(obs)  # np.ndarray [4], float32 PWMs on the 256 grid

    :attr:`channels` names the model's extra channels (``zrange``, ``vbat``) that follow the 9
    logged dims of ``obs``, in state-vector order; the hardware loop builds ``obs`` from them.

    ``host_action`` (default: on with one GPU, off elsewhere): the compiled step writes the PWMs
    straight into pinned host memory (``out_shardings`` with ``memory_kind="pinned_host"``), so
    ``act`` returns without a separate device-to-host copy (benchmarks/dispatch_floor.py: one
    H200 call 0.123 ms with the copy, 0.052 ms with the output in pinned host memory).

    Every call is one device dispatch (traced once, on the first ``act``; see
    :attr:`trace_count`): the observation goes in as a host array, the history update, candidate
    sampling, rollout, cost, argmin and warm start run in one jitted function on the donated
    state, and the PWMs come back to the host. The model-only work (folding the normaliser into
    the weights, padding, casting) is done once per model, not per step (``state.params`` holds
    the rollout's :class:`~mbrl_jax.planning.rollout.PreparedModel`). Params can be swapped with
    :meth:`set_params` without recompiling.
    """

    def __init__(
        self,
        model: DynamicsModel,
        params,
        norm: Normalizer,
        planner_cfg,
        cost_cfg: CostConfig | None = None,
        seed: int = 0,
        host_action: bool | None = None,
    ):
        self._policy = make_policy(model, params, norm, planner_cfg, cost_cfg)
        self._planner_cfg = planner_cfg
        self._obs_dim = model.spec.in_state_dim
        self.channels = ordered_channels(model.spec.extra_channels)
        self.trace_count = 0
        self._seed = seed

        def act_fn(ps, key, obs):
            self.trace_count += 1  # Python side effect: runs once per trace only
            key, sub = jax.random.split(key)
            ps, action = self._policy.step(ps, obs[None], sub)
            return ps, key, action[0]

        n_dev = num_devices(getattr(planner_cfg, "devices", 1))
        if host_action is None:  # on by default on one GPU, where it saves the copy's sync
            host_action = jax.default_backend() == "gpu" and n_dev == 1
        if host_action and n_dev != 1:
            raise ValueError(f"host_action needs a plan on one device, not planner.devices={n_dev}")
        self.host_action = bool(host_action)
        out = None
        if self.host_action:  # the PWMs written by the compiled step into pinned host memory
            dev = jax.devices()[0]
            on_dev = jax.sharding.SingleDeviceSharding(dev)
            out = (
                on_dev,
                on_dev,
                jax.sharding.SingleDeviceSharding(dev, memory_kind="pinned_host"),
            )
        self._act = jax.jit(act_fn, donate_argnums=(0,), out_shardings=out)
        self._record = jax.jit(record_step, donate_argnums=(0,))
        self._prepare = jax.jit(self._policy.prepare)
        self._state = self._policy.init(1, self._prepare(params, norm), _own(norm))
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Empties the history and warm start (the model and compiled function are kept)."""
        init = self._policy.init(1, self._state.params, self._state.norm)
        self._state = init
        self._key = jax.random.key(self._seed if seed is None else seed)

    def set_params(self, params, norm: Normalizer) -> None:
        """Swaps in a retrained model of the same shapes (no recompilation)."""
        self._state = self._state._replace(params=self._prepare(params, norm), norm=_own(norm))

    def _obs(self, obs) -> np.ndarray:
        obs = np.asarray(obs, np.float32).reshape(-1)
        if obs.shape[0] != self._obs_dim:
            raise ValueError(f"obs must have {self._obs_dim} entries, got {obs.shape[0]}")
        return obs  # a host array: it travels with the one dispatch of ``act``

    def act(self, obs, key: jax.Array | None = None) -> np.ndarray:
        """Observes ``obs [S']`` (raw units), plans, and returns the PWMs ``[A]`` to apply."""
        if key is None:
            self._state, self._key, action = self._act(self._state, self._key, self._obs(obs))
        else:
            self._state, _, action = self._act(self._state, key, self._obs(obs))
        return np.asarray(action)

    def record(self, obs, action) -> None:
        """Feeds a step flown open loop (``obs`` observed, then ``action`` applied)."""
        a = np.asarray(action, np.float32).reshape(1, -1)
        self._state = self._record(self._state, self._obs(obs)[None], a)

    @property
    def state(self) -> PolicyState:
        return self._state

    @property
    def last_plan(self) -> PlanResult:
        """The last :class:`~mbrl_jax.planning.base.PlanResult` (leaves with a leading 1)."""
        return self._state.last
