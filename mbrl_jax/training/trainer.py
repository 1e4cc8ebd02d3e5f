"""The compiled core of ensemble training: one jitted epoch, one jitted evaluation.

:func:`make_trainer` closes over a model and the compile-relevant hyperparameters and returns a
:class:`Trainer` of pure functions over explicit pytrees (optax style):

* ``encode(norm, states, actions, next_states) -> (x, y)``: raw stacked rows to normalised
  inputs ``[N, D]`` and targets ``[N, S]``;
* ``make_train_data(x, y, n, key) -> TrainData``: the per-member bootstrap (each member its own
  resample, with replacement, of the ``n`` valid rows);
* ``init(params) -> TrainState``: Adam's state for some parameters; ``init_params(key)``: the
  model's jitted init;
* ``epoch(state, data, key, lr_scale=1.0) -> (state, metrics)``: one pass of every member over
  its bootstrap sample, a ``lax.scan`` over minibatches, all members at once through the
  ensemble's vmapped parameter axis; the key shuffles each member's sample; ``lr_scale`` (traced,
  so a schedule compiles once) multiplies the learning rate for this epoch;
* ``evaluate(params, norm, data) -> metrics``: validation NLL and per-dim RMSE in raw units.

Row counts are padded to a bucket (``TrainConfig.bucket_rows``) and carried as a traced ``n``
with zero-weight padding, so a dataset that grows between rollouts reuses the compiled epoch as
long as it stays in its bucket. Minibatches made only of padding skip the Adam step (``lax.cond``)
so they cost nothing and do not move the moments. Each traced function counts its traces in
``Trainer.traces`` (a diagnostic for recompilation tests; tracing is a Python side effect).

Shapes: ``E`` members, ``N`` padded training rows, ``V`` padded validation rows, ``B`` batch,
``D`` input width, ``S`` predicted state dims.
"""

from __future__ import annotations

import collections
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mbrl_jax.models.dynamics import (
    DynamicsModel,
    Normalizer,
    blind,
    normalize_input,
    normalize_target,
    raw_targets,
)
from mbrl_jax.models.ensemble import Params, ensemble_loss, gaussian_nll
from mbrl_jax.training.config import TrainHyper, train_hyper

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class TrainState(NamedTuple):
    """What one epoch carries to the next.

    Attributes:
      params: the ensemble's parameters (``[E, ...]`` leaves under ``'net'``).
      opt_state: optax state of :func:`make_optimizer`.
      epoch: ``[]`` int32, epochs completed (also folds into the shuffling key).
    """

    params: Params
    opt_state: optax.OptState
    epoch: jax.Array


class TrainData(NamedTuple):
    """Normalised, padded training rows and each member's bootstrap sample.

    Attributes:
      x: ``[N, D]`` normalised inputs; rows ``>= n`` are padding.
      y: ``[N, S]`` normalised targets.
      n: ``[]`` int32, number of valid rows.
      boot: ``[E, N]`` int32; member ``e``'s ``k``-th sample is row ``boot[e, k]`` for ``k < n``
        (entries ``>= n`` are 0 and carry zero weight).
      succ: ``[N, K-1]`` int32, the rows of the next ``K-1`` steps of each row's flight (-1
        where absent), for the multi-step loss (``TrainHyper.rollout_steps`` = K > 1); ``None``
        otherwise.
      norm: the normaliser of ``x`` and ``y`` (the multi-step loss converts predicted targets
        to next inputs with it); ``None`` without the multi-step loss.
    """

    x: jax.Array
    y: jax.Array
    n: jax.Array
    boot: jax.Array
    succ: jax.Array | None = None
    norm: Normalizer | None = None


class EvalData(NamedTuple):
    """Normalised, padded validation rows: ``x [V, D]``, ``y [V, S]``, ``mask [V]`` (1 = valid)."""

    x: jax.Array
    y: jax.Array
    mask: jax.Array


class Trainer(NamedTuple):
    """Pure training functions for one model and one :class:`TrainHyper` (see module doc)."""

    model: DynamicsModel
    hyper: TrainHyper
    optimizer: optax.GradientTransformation
    init: Callable[[Params], TrainState]
    init_params: Callable[[jax.Array], Params]
    encode: Callable[..., tuple[jax.Array, jax.Array]]
    make_train_data: Callable[..., TrainData]
    epoch: Callable[..., tuple[TrainState, dict]]
    evaluate: Callable[[Params, Normalizer, EvalData], dict]
    traces: collections.Counter


def make_optimizer(hyper: TrainHyper | Any) -> optax.GradientTransformation:
    """Adam (Kingma & Ba 2015) with optional L2 weight decay on the network weights.

    The structure is the same for every value of ``weight_decay`` (so a checkpoint's optimiser
    state restores into it): ``chain(add_decayed_weights(wd, mask=net), adam(lr))``.
    """
    if not isinstance(hyper, TrainHyper):
        hyper = train_hyper(hyper)
    net_only = lambda params: {k: k == "net" for k in params}
    return optax.chain(
        optax.add_decayed_weights(hyper.weight_decay, mask=net_only),
        optax.adam(hyper.lr),
    )


def bucket_size(n: int, bucket: int) -> int:
    """Smallest positive multiple of ``bucket`` that holds ``n`` rows."""
    return max(1, -(-int(n) // bucket)) * bucket


def make_trainer(model: DynamicsModel, cfg: Any = None) -> Trainer:
    """Builds the jitted training functions of ``model`` for a train config.

    Args:
      model: from :func:`mbrl_jax.models.dynamics.make_dynamics`.
      cfg: a :class:`~mbrl_jax.training.config.TrainConfig` (any accepted form) or a
        :class:`TrainHyper`; only its compile-relevant part is used.

    Returns:
      a :class:`Trainer`. Each call compiles anew: use :func:`get_trainer` to share compiled
      functions between fits of the same model object.
    """
    hyper = cfg if isinstance(cfg, TrainHyper) else train_hyper(cfg)
    spec = model.spec
    ensemble = model.ensemble
    tx = make_optimizer(hyper)
    traces: collections.Counter = collections.Counter()
    num_members = spec.num_members

    def init(params: Params) -> TrainState:
        return TrainState(params, tx.init(params), jnp.zeros((), jnp.int32))

    @jax.jit
    def encode(norm: Normalizer, states, actions, next_states):
        """``[N, H, S'], [N, H, A], [N, S]`` raw rows -> ``(x [N, D], y [N, S])`` normalised."""
        traces["encode"] += 1
        x = normalize_input(norm, states, actions)
        y = normalize_target(norm, raw_targets(spec, states[:, 0], next_states))
        return x, y

    @jax.jit
    def make_train_data(x, y, n, key, succ=None, norm=None) -> TrainData:
        """Pads nothing (``x`` is already bucketed); draws the ``[E, N]`` bootstrap indices.

        ``succ [N, K-1]`` and ``norm`` are required with the multi-step loss (K > 1), ignored
        without it."""
        traces["make_train_data"] += 1
        if hyper.rollout_steps > 1:
            if succ is None or norm is None:
                raise ValueError("rollout_steps > 1: make_train_data needs succ and norm")
            if succ.shape != (x.shape[0], hyper.rollout_steps - 1):
                raise ValueError(
                    f"succ: shape {succ.shape}, expected ({x.shape[0]}, {hyper.rollout_steps - 1})"
                )
        else:
            succ = norm = None
        rows = x.shape[0]
        n = jnp.asarray(n, jnp.int32)
        valid = jnp.arange(rows) < n
        if hyper.bootstrap:
            boot = jax.random.randint(key, (num_members, rows), 0, jnp.maximum(n, 1))
        else:
            boot = jnp.broadcast_to(jnp.arange(rows, dtype=jnp.int32), (num_members, rows))
        boot = jnp.where(valid, boot, 0).astype(jnp.int32)
        succ = None if succ is None else jnp.asarray(succ, jnp.int32)
        return TrainData(x=x, y=y, n=n, boot=boot, succ=succ, norm=norm)

    epoch = _make_epoch(ensemble, spec, tx, hyper, num_members, traces)
    evaluate = _make_evaluate(ensemble, traces)

    return Trainer(
        model=model,
        hyper=hyper,
        optimizer=tx,
        init=init,
        init_params=jax.jit(model.init),
        encode=encode,
        make_train_data=make_train_data,
        epoch=epoch,
        evaluate=evaluate,
        traces=traces,
    )


def _make_epoch(ensemble, spec, tx, hyper: TrainHyper, num_members: int, traces) -> Callable:
    """The jitted epoch of :class:`Trainer` (``traces['epoch']`` counts its traces).

    Args:
      ensemble: the model's ensemble (``apply`` for the loss). spec: the model's
        :class:`~mbrl_jax.models.dynamics.DynamicsSpec` (the multi-step loss's layout).
      tx: the optimizer.
      hyper: the compile-relevant hyperparameters. num_members: E. traces: the trace counter.

    Returns:
      ``epoch(state, data, key, lr_scale=1.0) -> (state, metrics)`` (:attr:`Trainer.epoch`).
    """
    bsz = hyper.batch_size

    def loss_fn(params, x, y, w, roll):
        loss, aux = ensemble_loss(
            ensemble, params, x, y, weight=w, bound_penalty=hyper.bound_penalty
        )
        if hyper.mse_weight > 0:  # the mean's squared error beside the NLL (mean over dims)
            loss = loss + hyper.mse_weight * aux["mse"]
        if roll is not None:
            loss = loss + hyper.rollout_weight * rollout_mse(ensemble, spec, params, x, *roll)
        return loss, aux

    def sgd_step(carry, rows, w, key, data: TrainData, lr_scale):
        """One Adam step of every member on its minibatch ``rows [E, B]`` with weights ``w``
        (``key`` draws the input noise, when ``hyper.input_noise > 0``; ``lr_scale`` the
        schedule's factor of the step)."""

        def update(c):
            p, o = c
            x, y = data.x[rows], data.y[rows]  # [E, B, D], [E, B, S]
            if hyper.input_noise > 0:
                x = x + hyper.input_noise * jax.random.normal(key, x.shape, x.dtype)
            roll = None
            if hyper.rollout_steps > 1:
                nxt = data.succ[rows]  # [E, B, K-1]
                at = jnp.maximum(nxt, 0)
                roll = (data.norm, data.x[at], data.y[at], w[..., None] * (nxt >= 0))
            (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, x, y, w, roll)
            updates, o = tx.update(grads, o, p)
            # Adam's step is linear in lr: scaling the update is the schedule, moments untouched
            updates = jax.tree.map(lambda u: u * lr_scale, updates)
            p = blind(spec, optax.apply_updates(p, updates))  # blind inputs stay unseen
            return (p, o), jnp.stack([loss, aux["nll"], aux["mse"]])

        def skip(c):
            return c, jnp.zeros(3, jnp.float32)

        count = w[0].sum()  # every member has the same number of valid rows per batch
        carry, metrics = jax.lax.cond(count > 0, update, skip, carry)
        return carry, (metrics, count)

    @jax.jit
    def epoch(state: TrainState, data: TrainData, key: jax.Array, lr_scale=1.0):
        """One pass of each member over its bootstrap sample in random order, at ``lr_scale``
        times the learning rate.

        Returns:
          the new state and ``{'loss', 'nll', 'mse'}``: row-weighted means over the epoch's
          minibatches of the loss (NLL + bound penalty), NLL and MSE in normalised units.
        """
        traces["epoch"] += 1
        rows_total = data.x.shape[0]
        nb = rows_total // bsz
        valid = jnp.arange(rows_total) < data.n
        u = jax.random.uniform(jax.random.fold_in(key, state.epoch), (num_members, rows_total))
        order = jnp.argsort(jnp.where(valid, u, 2.0), axis=1)  # valid positions first
        rows = jnp.take_along_axis(data.boot, order, axis=1)
        w = (order < data.n).astype(jnp.float32)
        rows = rows.reshape(num_members, nb, bsz).transpose(1, 0, 2)  # [nb, E, B]
        w = w.reshape(num_members, nb, bsz).transpose(1, 0, 2)

        keys = jax.random.split(jax.random.fold_in(key, state.epoch + (1 << 20)), nb)

        def body(carry, batch):
            return sgd_step(carry, *batch, data, lr_scale)

        (params, opt_state), (m, counts) = jax.lax.scan(
            body, (state.params, state.opt_state), (rows, w, keys)
        )
        total = jnp.maximum(counts.sum(), 1.0)
        mean = (m * counts[:, None]).sum(0) / total
        metrics = {"loss": mean[0], "nll": mean[1], "mse": mean[2]}
        return TrainState(params, opt_state, state.epoch + 1), metrics

    return epoch


def next_state_normalized(spec, norm: Normalizer, state_n, target_n):
    """``[..., S]`` normalised next state from a normalised state ``[..., S]`` and target.

    :func:`~mbrl_jax.models.dynamics.next_from_target` in normalised units, without wrapping
    (as the planners' fused rollout)."""
    s = spec.state_dim
    mean, std = norm.state_mean[:s], norm.state_std[:s]
    target = target_n * norm.target_std + norm.target_mean
    state = state_n * std + mean
    nxt = jnp.where(jnp.asarray(spec.delta_mask), state + target, target)
    return (nxt - mean) / std


def shift_input(spec, x_prev, x_logged, state_n):
    """The next normalised input ``[..., D]``: ``state_n [..., S]`` (predicted) becomes the
    newest state slot, the older slots move back by one step from ``x_prev``; the PWMs and the
    input-only channels of the newest slot come from ``x_logged``, the logged next input."""
    h, sp, s = spec.history, spec.in_state_dim, spec.state_dim
    lead = x_prev.shape[:-1]
    prev = x_prev[..., : h * sp].reshape(*lead, h, sp)
    slot0 = jnp.concatenate([state_n, x_logged[..., s:sp]], axis=-1)
    states = jnp.concatenate([slot0[..., None, :], prev[..., :-1, :]], axis=-2)
    return jnp.concatenate([states.reshape(*lead, h * sp), x_logged[..., h * sp :]], axis=-1)


def rollout_mse(ensemble, spec, params: Params, x, norm: Normalizer, xs, ys, ws):
    """Squared error of every member's own open-loop rollout over the steps after the first.

    Each member predicts ``s_{t+1}`` from its input, feeds its mean back as the newest state of
    the next input (:func:`shift_input`, the logged PWMs of the following row) and so on; step
    ``j`` is compared with the logged ``s_{t+j+1}`` in normalised *state* units (errors of
    integrated angles grow with ``j``; the state's spread, not the per-step change's, scales
    them).

    Args:
      x: ``[E, B, D]`` normalised inputs of the start rows.
      norm: the normaliser of ``x`` and ``ys``.
      xs: ``[E, B, K-1, D]`` the logged inputs of the next ``K-1`` rows of each start row.
      ys: ``[E, B, K-1, S]`` their normalised targets.
      ws: ``[E, B, K-1]`` weights (0 where the step is absent, or for padding).

    Returns:
      ``[]`` the weighted mean over members, rows and steps of the mean over dims.
    """
    s = spec.state_dim

    def predict(x_in):
        mean, _ = ensemble.apply(params, x_in)
        return next_state_normalized(spec, norm, x_in[..., :s], mean)

    def step(x_j, logged):
        """From ``x_j`` (history ending at ŝ_{t+j}): the error on s_{t+j+1}, and x_{j+1}."""
        x_cmp, y_cmp, w, x_shift = logged
        pred = predict(x_j)
        true = next_state_normalized(spec, norm, x_cmp[..., :s], y_cmp)
        return shift_input(spec, x_j, x_shift, pred), (((pred - true) ** 2).mean(-1) * w).sum()

    ahead = lambda a: jnp.moveaxis(a, 2, 0)  # [K-1, E, B, ...]: the step axis first
    x1 = shift_input(spec, x, xs[:, :, 0], predict(x))
    shifts = jnp.concatenate([xs[:, :, 1:], xs[:, :, -1:]], axis=2)  # the last is not used
    _, errs = jax.lax.scan(step, x1, (ahead(xs), ahead(ys), ahead(ws), ahead(shifts)))
    return errs.sum() / jnp.maximum(ws.sum(), 1.0)


def _make_evaluate(ensemble, traces) -> Callable:
    """The jitted validation metrics of :class:`Trainer` (``traces['evaluate']`` counts traces).

    Returns:
      ``evaluate(params, norm, data) -> dict`` (:attr:`Trainer.evaluate`).
    """

    @jax.jit
    def evaluate(params: Params, norm: Normalizer, data: EvalData) -> dict:
        """Validation metrics of every member on the valid rows of ``data``.

        Returns:
          ``nll`` []: mean over members and rows of the per-row NLL summed over dims, in
          normalised units without the constant (the training objective's NLL term; early
          stopping watches it); ``nll_member`` [E]: the same per member; ``nll_dim`` [S]: full
          Gaussian NLL per dim in raw units (nats, with ``log 2π / 2``), averaged over members;
          ``rmse`` [S]: RMSE of the ensemble-mean prediction of ``s_{t+1}`` in raw units;
          ``rmse_member`` [E, S]: each member's RMSE in raw units; ``mse`` []: the ensemble
          mean's squared error in normalised target units, mean over rows and dims.
        """
        traces["evaluate"] += 1
        mean, logvar = ensemble.apply(params, data.x)  # [E, V, S]
        w = data.mask[None, :, None]
        count = jnp.maximum(data.mask.sum(), 1.0)
        nll_elem = gaussian_nll(mean, logvar, data.y)
        nll_dim_member = (nll_elem * w).sum(1) / count  # [E, S]
        nll_member = nll_dim_member.sum(-1)
        raw_err = (mean - data.y) * norm.target_std  # [E, V, S]
        rmse_member = jnp.sqrt((raw_err**2 * w).sum(1) / count)
        ens_err = raw_err.mean(0)
        rmse = jnp.sqrt((ens_err**2 * w[0]).sum(0) / count)
        mse = ((ens_err / norm.target_std) ** 2 * w[0]).sum() / (count * ens_err.shape[-1])
        nll_dim = nll_dim_member.mean(0) + jnp.log(norm.target_std) + HALF_LOG_2PI
        return {
            "nll": nll_member.mean(),
            "nll_member": nll_member,
            "nll_dim": nll_dim,
            "rmse": rmse,
            "rmse_member": rmse_member,
            "mse": mse,
        }

    return evaluate


@functools.lru_cache(maxsize=32)
def _cached_trainer(model: DynamicsModel, hyper: TrainHyper) -> Trainer:
    return make_trainer(model, hyper)


def get_trainer(model: DynamicsModel, cfg: Any = None) -> Trainer:
    """:func:`make_trainer`, cached on (model object, compile-relevant hyperparameters).

    ``fit`` uses it, so repeated fits of the same model object (one per rollout) share compiled
    epochs: keep one model object for a whole run.
    """
    hyper = cfg if isinstance(cfg, TrainHyper) else train_hyper(cfg)
    return _cached_trainer(model, hyper)


def pad_rows(arrays: tuple[np.ndarray, ...], rows: int) -> tuple[np.ndarray, ...]:
    """Zero-pads each array's leading axis to ``rows`` (host side)."""
    out = []
    for a in arrays:
        a = np.asarray(a)
        pad = np.zeros((rows - a.shape[0], *a.shape[1:]), a.dtype)
        out.append(np.concatenate([a, pad]) if pad.shape[0] else a)
    return tuple(out)
