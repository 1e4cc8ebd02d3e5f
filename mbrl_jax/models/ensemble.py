"""Probabilistic ensemble of Gaussian MLPs (Chua et al. 2018, PETS; Lambert et al. 2019 sec. IV).

E members share one architecture (default 2 hidden layers of 250, swish); the ensemble is a
leading parameter axis ``[E, ...]`` created by ``jax.vmap`` over the member init, so one call runs
every member. Each member outputs a mean and a log-variance per target dim; the log-variance is
soft-clamped between learnable bounds (PETS appendix A.1):

    logvar = max_lv - softplus(max_lv - raw);  logvar = min_lv + softplus(logvar - min_lv)

All arithmetic here is in the normalised space of :class:`mbrl_jax.models.dynamics.Normalizer`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

Params = Any  # {'net': {... [E, ...] leaves}, 'max_logvar': [S], 'min_logvar': [S]}

ACTIVATIONS: dict[str, Callable] = {
    "swish": nn.swish,
    "relu": nn.relu,
    "tanh": jnp.tanh,
    "elu": nn.elu,
}


@dataclasses.dataclass(frozen=True)
class EnsembleSpec:
    """Static hyperparameters of the ensemble (hashable, safe to close over under jit).

    Attributes:
      in_dim: input width D (52 for the paper: H=4, S=9, A=4).
      out_dim: target width S (9).
      num_members: E.
      hidden: widths of the hidden layers.
      activation: name in :data:`ACTIVATIONS`.
      init_max_logvar / init_min_logvar: initial soft bounds (PETS: 0.5 / -10).
    """

    in_dim: int
    out_dim: int
    num_members: int = 5
    hidden: tuple[int, ...] = (250, 250)
    activation: str = "swish"
    init_max_logvar: float = 0.5
    init_min_logvar: float = -10.0

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"unknown activation '{self.activation}'; known: {sorted(ACTIVATIONS)}"
            )
        if self.num_members < 1:
            raise ValueError(f"num_members must be >= 1, got {self.num_members}")


class GaussianMLP(nn.Module):
    """One member: ``[M, D] -> ([M, S] mean, [M, S] raw log-variance)``."""

    hidden: tuple[int, ...]
    out_dim: int
    activation: str

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for i, width in enumerate(self.hidden):
            x = act(nn.Dense(width, name=f"hidden_{i}")(x))
        out = nn.Dense(2 * self.out_dim, name="out")(x)
        return out[..., : self.out_dim], out[..., self.out_dim :]


class Ensemble(NamedTuple):
    """Pure functions of an ensemble; build with :func:`make_ensemble`.

    Attributes:
      spec: the static hyperparameters.
      init: ``key -> params``.
      apply: ``(params, x) -> (mean, logvar)`` with ``x`` ``[E, M, D]`` (one batch per member)
        or ``[M, D]`` (the same batch for every member); outputs ``[E, M, S]``.
    """

    spec: EnsembleSpec
    init: Callable[[jax.Array], Params]
    apply: Callable[[Params, jax.Array], tuple[jax.Array, jax.Array]]


def soft_clamp_logvar(raw, max_logvar, min_logvar):
    """PETS soft bounds: a smooth clamp of ``raw`` into ``(min_logvar, max_logvar)``."""
    lv = max_logvar - jax.nn.softplus(max_logvar - raw)
    return min_logvar + jax.nn.softplus(lv - min_logvar)


def make_ensemble(spec: EnsembleSpec) -> Ensemble:
    """Builds the ensemble's ``init``/``apply`` for ``spec``."""
    module = GaussianMLP(
        hidden=tuple(spec.hidden), out_dim=spec.out_dim, activation=spec.activation
    )

    def init(key: jax.Array) -> Params:
        keys = jax.random.split(key, spec.num_members)
        dummy = jnp.zeros((1, spec.in_dim), jnp.float32)
        net = jax.vmap(lambda k: module.init(k, dummy))(keys)
        return {
            "net": net,
            "max_logvar": jnp.full((spec.out_dim,), spec.init_max_logvar, jnp.float32),
            "min_logvar": jnp.full((spec.out_dim,), spec.init_min_logvar, jnp.float32),
        }

    def apply(params: Params, x: jax.Array):
        in_axes = (0, 0) if x.ndim == 3 else (0, None)
        mean, raw = jax.vmap(module.apply, in_axes=in_axes)(params["net"], x)
        return mean, soft_clamp_logvar(raw, params["max_logvar"], params["min_logvar"])

    return Ensemble(spec=spec, init=init, apply=apply)


def member_weights(params: Params) -> list[tuple[jax.Array, jax.Array]]:
    """``[(W [E, in, out], b [E, out]), ...]`` per layer, input to output, for fused planners."""
    net = params["net"]["params"]
    names = sorted((k for k in net if k.startswith("hidden_")), key=lambda k: int(k.split("_")[1]))
    return [(net[k]["kernel"], net[k]["bias"]) for k in [*names, "out"]]


def gaussian_nll(mean, logvar, target):
    """Per-element Gaussian negative log-likelihood without the constant ``log 2π / 2``.

    ``0.5 * [(μ - y)² e^{-logvar} + logvar]``; summed over dims this is half the paper's eq. 1.
    """
    return 0.5 * ((mean - target) ** 2 * jnp.exp(-logvar) + logvar)


def ensemble_loss(ensemble: Ensemble, params: Params, x, y, weight=None, bound_penalty=0.01):
    """Mean Gaussian NLL over members, rows and dims, plus the PETS log-variance bound penalty.

    Args:
      x: ``[E, M, D]`` per-member inputs (bootstrapped batches).
      y: ``[E, M, S]`` normalised targets.
      weight: optional ``[E, M]`` row weights (0 for padding rows).
      bound_penalty: coefficient on ``sum(max_logvar) - sum(min_logvar)``.

    Returns:
      (scalar loss, aux dict with 'nll' and 'mse').
    """
    mean, logvar = ensemble.apply(params, x)
    nll = gaussian_nll(mean, logvar, y).sum(-1)  # [E, M]
    mse = ((mean - y) ** 2).mean(-1)
    if weight is None:
        weight = jnp.ones(nll.shape, nll.dtype)
    denom = jnp.maximum(weight.sum(), 1.0)
    nll = (nll * weight).sum() / denom
    mse = (mse * weight).sum() / denom
    penalty = bound_penalty * (params["max_logvar"].sum() - params["min_logvar"].sum())
    return nll + penalty, {"nll": nll, "mse": mse}
