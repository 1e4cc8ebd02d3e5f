"""The learned forward model in raw units: history in, next-state distribution out.

Glue between the dataset (raw logged units), the normaliser and the ensemble. Per-dim target type
follows Lambert et al. 2019 sec. IV: Euler angles are predicted as a change of state, rates and
accelerations as the absolute next value ("predicting their deltas diverged").

Shapes: ``H`` history length, ``S`` predicted state dims (the 9 logged ones, plus the predicted
extra channels such as the height ``zrange``), ``S'`` = S + input-only channels (e.g. battery
voltage), ``A`` = 4 PWMs, ``E`` members, ``...`` any batch shape.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data.dataset import EULER, STATE_DIM, YAW
from mbrl_jax.data.history import Stacked, input_channels, ordered_channels, predicted_channels
from mbrl_jax.models.ensemble import Ensemble, EnsembleSpec, Params, make_ensemble

DELTA_DEFAULT = tuple(range(EULER.start, EULER.stop))  # roll, pitch, yaw


@dataclasses.dataclass(frozen=True)
class DynamicsSpec:
    """Static description of the model's input/output layout.

    Attributes:
      history: H, steps of (state, action) history in the input.
      extra_channels: names of extra per-step channels (:data:`mbrl_jax.data.history.CHANNELS`):
        a predicted one (``'zrange'``) is one of the ``state_dim`` predicted dims, placed after
        the logged ones; an input one (``'vbat'``) only widens the input (``in_state_dim``).
      delta_dims: state dims predicted as a change ``s_{t+1} - s_t``; the rest are absolute.
      num_members, hidden, activation, init_max_logvar, init_min_logvar: the ensemble's.
      state_dim: predicted state width, the predicted extra channels included (10 for the
        Crazyflie's 9 logged dims and ``zrange``; :func:`mbrl_jax.training.dynamics_spec` adds
        them to ``ModelConfig.state_dim``).
      action_dim: A.
      wrap_dims: delta dims that are angles in degrees (yaw), wrapped at ±180; indices at or
        past ``state_dim`` are ignored (toy systems).
      blind_dims: state dims (of ``S'``) whose value the network never sees: their first-layer
        weights are zero at init and held at zero by training (:func:`blind`), so every
        inference path (XLA, fused kernels, the prepared model) ignores them unchanged. Yaw,
        say: the dynamics do not depend on the heading, and a flight that turns further than
        the data did would otherwise feed the network an angle it never saw. A blind dim can
        still be predicted.
      relative_dims: state dims (of ``S'``) the network sees only as changes over the history:
        the first-layer weights of a dim's ``H`` history columns are held at a zero sum
        (:func:`blind`), so adding a constant to the dim's whole history changes nothing. The
        height, say: its steps give the climb rate, and the model stays valid at heights the
        data never reached (at the cost of the ground effect's dependence on the height).
        Needs ``history >= 2``.
    """

    history: int = 4
    extra_channels: tuple[str, ...] = ()
    delta_dims: tuple[int, ...] = DELTA_DEFAULT
    num_members: int = 5
    hidden: tuple[int, ...] = (250, 250)
    activation: str = "swish"
    init_max_logvar: float = 0.5
    init_min_logvar: float = -10.0
    state_dim: int = STATE_DIM
    action_dim: int = 4
    wrap_dims: tuple[int, ...] = (YAW,)
    blind_dims: tuple[int, ...] = ()
    relative_dims: tuple[int, ...] = ()

    def __post_init__(self):
        bad = [d for d in self.delta_dims if not 0 <= d < self.state_dim]
        if bad:
            raise ValueError(
                f"DynamicsSpec.delta_dims {list(bad)} outside [0, state_dim={self.state_dim})"
            )
        for name in ("blind_dims", "relative_dims"):
            dims = getattr(self, name)
            if any(not 0 <= d < self.in_state_dim for d in dims):
                raise ValueError(
                    f"DynamicsSpec.{name} {list(dims)} outside [0, "
                    f"in_state_dim={self.in_state_dim})"
                )
        if self.relative_dims and self.history < 2:
            raise ValueError("DynamicsSpec.relative_dims need history >= 2 (changes over it)")
        if self.base_state_dim < 1:
            raise ValueError(
                f"DynamicsSpec.state_dim={self.state_dim} leaves no logged dims besides the "
                f"predicted channels {list(self.predicted_channels)}"
            )

    @property
    def predicted_channels(self) -> tuple[str, ...]:
        return predicted_channels(self.extra_channels)

    @property
    def input_channels(self) -> tuple[str, ...]:
        return input_channels(self.extra_channels)

    @property
    def base_state_dim(self) -> int:
        """Logged state dims (9), without the predicted extra channels."""
        return self.state_dim - len(self.predicted_channels)

    @property
    def in_state_dim(self) -> int:
        return self.state_dim + len(self.input_channels)

    def channel_index(self, name: str) -> int:
        """Index of an extra channel in the state vector (``[..., S']``; a predicted one is also
        its index in the predicted ``[..., S]``); ``ValueError`` when the model lacks it."""
        order = ordered_channels(self.extra_channels)
        if name not in order:
            raise ValueError(f"the model has no '{name}' channel (extra_channels: {list(order)})")
        return self.base_state_dim + order.index(name)

    @property
    def in_dim(self) -> int:
        return self.history * (self.in_state_dim + self.action_dim)

    @property
    def blind_input_mask(self) -> np.ndarray:
        """``[in_dim]`` bool, the input columns of :attr:`blind_dims` (every history step)."""
        m = np.zeros(self.in_dim, bool)
        for h in range(self.history):
            m[[h * self.in_state_dim + d for d in self.blind_dims]] = True
        return m

    @property
    def wrap_mask(self) -> np.ndarray:
        """Delta dims that are angles in degrees wrapping at ±180 (of ``wrap_dims``)."""
        m = np.zeros(self.state_dim, bool)
        m[[d for d in self.wrap_dims if d < self.state_dim]] = True
        return m & self.delta_mask

    @property
    def delta_mask(self) -> np.ndarray:
        m = np.zeros(self.state_dim, bool)
        m[list(self.delta_dims)] = True
        return m

    def ensemble_spec(self) -> EnsembleSpec:
        return EnsembleSpec(
            in_dim=self.in_dim,
            out_dim=self.state_dim,
            num_members=self.num_members,
            hidden=tuple(self.hidden),
            activation=self.activation,
            init_max_logvar=self.init_max_logvar,
            init_min_logvar=self.init_min_logvar,
        )


class Normalizer(NamedTuple):
    """Statistics computed once from training data and stored with the model (a pytree).

    States are standardised, PWMs min-max scaled to [-1, 1] (the authors' scaling), targets
    standardised. Shapes: ``state_*`` [S'], ``action_*`` [A], ``target_*`` [S].
    """

    state_mean: jax.Array
    state_std: jax.Array
    action_low: jax.Array
    action_high: jax.Array
    target_mean: jax.Array
    target_std: jax.Array


def wrap_degrees(x):
    """Angles in degrees to ``[-180, 180)``."""
    return x - 360.0 * jnp.floor((x + 180.0) / 360.0)  # exact for angles already in range


def raw_targets(spec: DynamicsSpec, state, next_state):
    """``[..., S]`` training target in raw units: delta on ``delta_dims``, absolute elsewhere.

    Deltas of ``wrap_dims`` (yaw) are wrapped to [-180, 180): a step from 179° to -179° is +2°,
    not a -358° outlier.
    """
    mask = jnp.asarray(spec.delta_mask)
    delta = next_state - state[..., : spec.state_dim]
    delta = jnp.where(jnp.asarray(spec.wrap_mask), wrap_degrees(delta), delta)
    return jnp.where(mask, delta, next_state)


def next_from_target(spec: DynamicsSpec, state, target):
    """Inverse of :func:`raw_targets`: ``[..., S]`` next state from the current one and a target.

    ``wrap_dims`` come back in [-180, 180), as the Crazyflie logs them. (The planners' fused
    rollout works in normalised units and does not wrap: yaw costs near ±180° would need it.)
    """
    mask = jnp.asarray(spec.delta_mask)
    nxt = state[..., : spec.state_dim] + target
    nxt = jnp.where(jnp.asarray(spec.wrap_mask), wrap_degrees(nxt), nxt)
    return jnp.where(mask, nxt, target)


def fit_normalizer(
    spec: DynamicsSpec, data: Stacked, min_std: float = 1e-3, action_scaling: str = "minmax"
) -> Normalizer:
    """Computes the statistics from stacked training data (host side, float64 accumulations).

    ``action_scaling``: ``minmax`` maps each PWM channel's training range to [-1, 1] (the
    authors'); ``standard`` gives each channel mean 0 and std 1 (stored as the interval
    ``[mean - std, mean + std]``, so :func:`normalize_input` is the same for both).
    """
    s = np.asarray(data.states, np.float64).reshape(-1, spec.in_state_dim)
    a = np.asarray(data.actions, np.float64).reshape(-1, spec.action_dim)
    s0 = np.asarray(data.states, np.float64)[:, 0, : spec.state_dim]
    nxt = np.asarray(data.next_states, np.float64)
    t = np.where(spec.delta_mask, nxt - s0, nxt)  # raw_targets on the host: no per-shape compile
    if action_scaling == "minmax":
        lo, hi = a.min(0), a.max(0)
    elif action_scaling == "standard":
        lo, hi = a.mean(0) - a.std(0), a.mean(0) + a.std(0)
    else:
        raise ValueError(f"action_scaling '{action_scaling}': expected 'minmax' or 'standard'")
    hi = np.where(hi - lo < 1.0, lo + 1.0, hi)  # a motor held constant: avoid a zero range
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    return Normalizer(
        state_mean=f32(s.mean(0)),
        state_std=f32(np.maximum(s.std(0), min_std)),
        action_low=f32(lo),
        action_high=f32(hi),
        target_mean=f32(t.mean(0)),
        target_std=f32(np.maximum(t.std(0), min_std)),
    )


def normalize_input(norm: Normalizer, state_hist, action_hist):
    """``[..., H, S'], [..., H, A] -> [..., D]`` normalised ξ in the paper's order."""
    s = (state_hist - norm.state_mean) / norm.state_std
    a = 2.0 * (action_hist - norm.action_low) / (norm.action_high - norm.action_low) - 1.0
    lead = s.shape[:-2]
    return jnp.concatenate([s.reshape(*lead, -1), a.reshape(*lead, -1)], axis=-1)


def normalize_target(norm: Normalizer, target):
    return (target - norm.target_mean) / norm.target_std


def denormalize_target(norm: Normalizer, mean, logvar):
    """Normalised (mean, logvar) -> raw target (mean, variance)."""
    return mean * norm.target_std + norm.target_mean, jnp.exp(logvar) * norm.target_std**2


class DynamicsModel(NamedTuple):
    """A spec with its ensemble functions; params and normaliser travel separately (pytrees)."""

    spec: DynamicsSpec
    ensemble: Ensemble

    def init(self, key: jax.Array) -> Params:
        return blind(self.spec, self.ensemble.init(key))

    def predict(self, params: Params, norm: Normalizer, state_hist, action_hist, per_member=False):
        """One-step prediction from a raw history.

        Args:
          state_hist: ``[..., H, S']`` newest first, the same history for every member; or, with
            ``per_member=True``, ``[E, ..., H, S']``, one history per member.
          action_hist: ``[..., H, A]`` (or ``[E, ..., H, A]``) newest first; ``[..., 0, :]`` is a_t.

        Returns:
          ``(mean [E, ..., S], var [E, ..., S])`` of ``s_{t+1}`` in raw units.
        """
        x = normalize_input(norm, state_hist, action_hist)
        e = self.spec.num_members
        if per_member:
            out_lead = x.shape[1:-1]
            flat = x.reshape(e, -1, x.shape[-1])
        else:
            out_lead = x.shape[:-1]
            flat = x.reshape(-1, x.shape[-1])
        mean_n, logvar_n = self.ensemble.apply(params, flat)
        mean_t, var_t = denormalize_target(norm, mean_n, logvar_n)
        mean_t = mean_t.reshape(e, *out_lead, -1)
        var_t = var_t.reshape(e, *out_lead, -1)
        return next_from_target(self.spec, state_hist[..., 0, :], mean_t), var_t


def blind(spec: DynamicsSpec, params: Params) -> Params:
    """``params`` with the first-layer weights of ``spec.blind_dims`` set to 0 and those of
    each of ``spec.relative_dims`` moved to a zero sum over its history columns (the projection
    onto that constraint); ``params`` itself when there are none. Training applies it after
    every update, so the constraint holds whatever the loss's gradient: the network's output
    does not depend on a blind input, nor on the level of a relative one."""
    if not spec.blind_dims and not spec.relative_dims:
        return params
    net = params["net"]["params"]
    first = net["hidden_0"]
    w = first["kernel"]  # [E, in, out]
    if spec.blind_dims:
        w = w * jnp.asarray(~spec.blind_input_mask, jnp.float32)[:, None]
    for d in spec.relative_dims:
        cols = np.arange(spec.history) * spec.in_state_dim + d
        w = w.at[:, cols].add(-w[:, cols].mean(axis=1, keepdims=True))
    first = {**first, "kernel": w}
    return {**params, "net": {**params["net"], "params": {**net, "hidden_0": first}}}


def make_dynamics(spec: DynamicsSpec) -> DynamicsModel:
    return DynamicsModel(spec=spec, ensemble=make_ensemble(spec.ensemble_spec()))
