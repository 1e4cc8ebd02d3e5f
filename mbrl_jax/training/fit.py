"""High-level training: a transition dataset in, a trained ensemble with its normaliser out.

:func:`fit` runs the paper's pipeline (Lambert et al. 2019 sec. IV) once per retraining:

1. prune the logged rows with the rules named in ``cfg.prune`` (:mod:`mbrl_jax.data.prune`);
2. stack each surviving row with its ``H-1`` predecessors of the same flight into ξ_t
   (``model.spec.history``, ``model.spec.extra_channels``), never across flights or pruned gaps
   (a row without a reading of one of the model's channels is such a gap);
3. hold out whole flights (``cfg.val_split='flights'``, default) or random stacked (s, a, s')
   tuples (``'rows'``, the paper's) for validation;
4. compute the normaliser once, from the training split (or keep the one passed in, see
   ``TrainConfig.normalizer``);
5. train with :mod:`mbrl_jax.training.trainer` (jitted epochs in a plain Python loop with a tqdm
   bar, validation after each epoch, optional early stopping that keeps the best parameters).

:func:`fit_stacked` starts at step 3 for data that are already stacked (or whose state layout is
not the Crazyflie's, e.g. a toy system with ``DynamicsSpec(state_dim=2, action_dim=1)``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from mbrl_jax.data.dataset import TransitionDataset
from mbrl_jax.data.history import Stacked, future_rows, stack_history, unread_rows
from mbrl_jax.data.prune import prune
from mbrl_jax.models.dynamics import DynamicsModel, DynamicsSpec, Normalizer, fit_normalizer
from mbrl_jax.models.ensemble import Params
from mbrl_jax.training.config import (
    TrainConfig,
    lr_scale,
    prune_rules,
    validate_train_config,
)
from mbrl_jax.training.trainer import (
    EvalData,
    Trainer,
    TrainState,
    bucket_size,
    get_trainer,
    pad_rows,
)


class TrainResult(NamedTuple):
    """What one fit returns.

    Attributes:
      params: trained parameters (the best validation epoch's with early stopping, else the
        last epoch's).
      normalizer: the statistics the parameters expect (store them together).
      opt_state: Adam's state at the returned parameters (for checkpoints and resumption).
      history: per-epoch metrics as numpy arrays: ``train_loss``, ``train_nll``, ``train_mse``
        ``[epochs]``; with validation also ``val_nll``, ``val_mse`` ``[epochs]``, ``val_rmse``,
        ``val_nll_dim`` ``[epochs, S]`` (see :func:`~mbrl_jax.training.trainer.make_trainer`'s
        ``evaluate`` for the units).
      val_metrics: validation metrics of the returned parameters (empty without validation).
      best_epoch: 1-based epoch the returned parameters come from.
      epochs_run: epochs trained (fewer than ``cfg.epochs`` when stopped early).
      num_train / num_val: stacked rows in each split.
      prune_removed: ``{rule: rows it removed}``, and ``{'no_<channel>': rows}`` without a
        reading of a channel the model observes, gaps for it (``{}`` for :func:`fit_stacked`).
      fingerprint: the input dataset's :meth:`TransitionDataset.fingerprint` (``''`` for stacked
        input).
      spec: the model's spec.
    """

    params: Params
    normalizer: Normalizer
    opt_state: Any
    history: dict[str, np.ndarray]
    val_metrics: dict[str, np.ndarray]
    best_epoch: int
    epochs_run: int
    num_train: int
    num_val: int
    prune_removed: dict[str, int]
    fingerprint: str
    spec: DynamicsSpec


def select_rows(data: Stacked, index: np.ndarray) -> Stacked:
    """The stacked rows at ``index``."""
    return Stacked(*(np.asarray(f)[index] for f in data))


def split_validation(
    data: Stacked, fraction: float, key: jax.Array, groups: np.ndarray | None = None
) -> tuple[Stacked, Stacked]:
    """Held-out rows for validation: random (s, a, s') tuples, or whole groups (flights).

    Args:
      data: ``m`` stacked rows.
      fraction: share of the rows to hold out.
      key: PRNG key of the draw.
      groups: ``[m]`` group (flight) of each row; when given and there are at least 2 groups,
        whole groups in random order are held out until they hold ``>= fraction * m`` rows (at
        least one group is held out and one kept).

    Returns:
      ``(train, val)``; without groups ``val`` has ``round(fraction * m)`` rows (at least 1 when
      ``fraction`` > 0 and ``m >= 2``) and ``train`` keeps at least one row.
    """
    m = len(data.rows)
    if groups is not None and fraction > 0:
        groups = np.asarray(groups)
        if groups.shape != (m,):
            raise ValueError(f"groups: shape {groups.shape}, expected ({m},)")
        ids, counts = np.unique(groups, return_counts=True)
        if ids.size >= 2:
            u = np.asarray(jax.random.uniform(key, (bucket_size(ids.size, 1024),)))[: ids.size]
            order = np.argsort(u, kind="stable")
            need = fraction * m
            k = int(np.searchsorted(np.cumsum(counts[order]), need) + 1)
            held = ids[order[: min(max(k, 1), ids.size - 1)]]
            is_val = np.isin(groups, held)
            return select_rows(data, np.flatnonzero(~is_val)), select_rows(
                data, np.flatnonzero(is_val)
            )
    n_val = int(round(fraction * m))
    if fraction > 0 and m >= 2:
        n_val = min(max(n_val, 1), m - 1)
    else:
        n_val = 0
    # uniform keys drawn at a bucketed length, so a growing dataset does not compile a new sort
    u = np.asarray(jax.random.uniform(key, (bucket_size(m, 1024),)))[:m]
    perm = np.argsort(u, kind="stable")
    return select_rows(data, np.sort(perm[n_val:])), select_rows(data, np.sort(perm[:n_val]))


def next_rows(dataset: TransitionDataset, rows: np.ndarray) -> np.ndarray:
    """``[m]`` int64: the dataset row of the step after each of ``rows`` in its flight, -1 where
    the flight ends there or the next step is missing (pruned, a gap)."""
    return future_rows(dataset, 1)[np.asarray(rows, np.int64), 0]


def successor_table(
    data: Stacked, part: Stacked, successors: np.ndarray, steps: int, size: int
) -> np.ndarray:
    """``[size, steps]`` int32: the positions in ``part`` of the next ``steps`` steps of each of
    its rows (-1 where absent from ``part``; rows ``>= len(part.rows)`` are padding, all -1).

    Args:
      data: the stacked rows ``successors`` belongs to (``rows`` ascending).
      part: a subset of ``data`` (a split; ``rows`` ascending).
      successors: ``[len(data.rows)]`` dataset row of each row's next step, -1 none
        (:func:`next_rows`).
      steps: how many steps ahead. size: the padded row count.
    """
    rows = np.asarray(part.rows, np.int64)
    succ = np.asarray(successors, np.int64)[np.searchsorted(data.rows, rows)]
    pos = np.clip(np.searchsorted(rows, succ), 0, max(len(rows) - 1, 0))
    ok = (succ >= 0) & (rows[pos] == succ) if len(rows) else np.zeros(0, bool)
    nxt = np.where(ok, pos, -1)
    table = np.full((size, steps), -1, np.int32)
    cur = np.arange(len(rows))
    for k in range(steps):
        cur = np.where(cur >= 0, nxt[np.maximum(cur, 0)], -1)
        table[: len(rows), k] = cur
    return table


def _eval_data(trainer: Trainer, norm: Normalizer, data: Stacked, bucket: int) -> EvalData:
    n = len(data.rows)
    rows = bucket_size(n, bucket)
    s, a, ns = pad_rows((data.states, data.actions, data.next_states), rows)
    x, y = trainer.encode(norm, s, a, ns)
    return EvalData(x=x, y=y, mask=(jnp.arange(rows) < n).astype(jnp.float32))


def fit_stacked(
    model: DynamicsModel,
    data: Stacked,
    cfg: TrainConfig | None,
    key: jax.Array,
    init_params: Params | None = None,
    *,
    init_normalizer: Normalizer | None = None,
    init_opt_state: Any | None = None,
    val_data: Stacked | None = None,
    groups: np.ndarray | None = None,
    successors: np.ndarray | None = None,
) -> TrainResult:
    """Trains ``model`` on stacked rows (steps 3-5 of the module doc).

    Args:
      model: the dynamics model; reuse one object across fits to reuse compiled epochs.
      data: ``Stacked`` rows, ``states [m, H, S']``, ``actions [m, H, A]``, ``next_states [m, S]``.
      cfg: a :class:`TrainConfig` (``None``: the defaults).
      key: PRNG key for the split, the init, the bootstrap and the shuffling.
      init_params: warm start from these parameters (default: a fresh init).
      init_normalizer: with ``cfg.normalizer == 'keep'``, reuse it instead of recomputing.
      init_opt_state: resume Adam's moments (default: fresh; only meaningful with init_params).
      val_data: an explicit validation set; then ``cfg.val_fraction`` is ignored.
      groups: ``[m]`` flight of each row, for ``cfg.val_split == 'flights'`` (without it the
        split is by rows).
      successors: ``[m]`` dataset row of each row's next step in its flight, -1 none
        (:func:`next_rows`; ``data.rows`` index the same dataset): required by the multi-step
        loss (``cfg.rollout_steps > 1``), which follows them; :func:`fit` passes them.

    Returns:
      a :class:`TrainResult`.
    """
    cfg = validate_train_config(cfg)
    spec = model.spec
    trainer = get_trainer(model, cfg)
    k_split, k_init, k_boot, k_epoch = jax.random.split(key, 4)
    if val_data is None:
        by_flight = groups if cfg.val_split == "flights" else None
        train, val = split_validation(data, cfg.val_fraction, k_split, by_flight)
    else:
        train, val = data, val_data
    n, n_val = len(train.rows), len(val.rows)
    if n == 0:
        raise ValueError("no training rows left (after pruning, history stacking and the split)")

    if cfg.normalizer == "keep" and init_normalizer is not None:
        norm = init_normalizer
    else:
        norm = fit_normalizer(spec, train, min_std=cfg.min_std, action_scaling=cfg.action_scaling)

    rows = bucket_size(n, cfg.bucket_rows)
    x, y = trainer.encode(norm, *pad_rows((train.states, train.actions, train.next_states), rows))
    succ = None
    if cfg.rollout_steps > 1:
        if successors is None:
            raise ValueError("rollout_steps > 1 needs the rows' successors (fit passes them)")
        succ = successor_table(data, train, successors, cfg.rollout_steps - 1, rows)
    tdata = trainer.make_train_data(x, y, jnp.asarray(n, jnp.int32), k_boot, succ, norm)
    vdata = _eval_data(trainer, norm, val, cfg.bucket_rows) if n_val else None

    params = trainer.init_params(k_init) if init_params is None else init_params
    state = trainer.init(params)
    if init_opt_state is not None:
        state = TrainState(params, init_opt_state, state.epoch)
    state, history, best_epoch, epochs_run, val_metrics = _train_epochs(
        trainer, cfg, state, tdata, vdata, norm, k_epoch
    )
    return TrainResult(
        params=state.params,
        normalizer=norm,
        opt_state=state.opt_state,
        history=history,
        val_metrics=val_metrics,
        best_epoch=best_epoch,
        epochs_run=epochs_run,
        num_train=n,
        num_val=n_val,
        prune_removed={},
        fingerprint="",
        spec=spec,
    )


def _train_epochs(trainer: Trainer, cfg: TrainConfig, state: TrainState, tdata, vdata, norm,
                  k_epoch):  # fmt: skip
    """The epoch loop of :func:`fit_stacked`: train, evaluate, keep the best, stop early.

    Args:
      trainer: the compiled epoch and evaluation. cfg: the training config.
      state: the initial :class:`TrainState`. tdata: the train data of ``trainer``.
      vdata: the validation data, or ``None`` (no validation, no early stopping).
      norm: the normaliser. k_epoch: the epochs' PRNG key.

    Returns:
      ``(state, history {name: [epochs] or [epochs, S]}, best_epoch, epochs_run,
      val_metrics)``: with early stopping and validation, the state and metrics of the best
      epoch by ``cfg.stop_metric``; otherwise the last.
    """
    history: dict[str, list] = {"train_loss": [], "train_nll": [], "train_mse": []}
    if vdata is not None:
        history.update(val_nll=[], val_mse=[], val_rmse=[], val_nll_dim=[])
    best = (np.inf, 0, state, {})  # (val score, epoch, state, val metrics)
    stale, last_vm = 0, {}
    bar = tqdm(range(cfg.epochs), desc="train", disable=not cfg.progress, leave=False)
    epochs_run = 0
    for ep in bar:
        state, m = trainer.epoch(state, tdata, k_epoch, lr_scale(cfg, ep))
        m = jax.device_get(m)
        epochs_run = ep + 1
        history["train_loss"].append(m["loss"])
        history["train_nll"].append(m["nll"])
        history["train_mse"].append(m["mse"])
        postfix = {"loss": f"{float(m['loss']):.3f}"}
        if vdata is not None:
            vm = last_vm = jax.device_get(trainer.evaluate(state.params, norm, vdata))
            history["val_nll"].append(vm["nll"])
            history["val_mse"].append(vm["mse"])
            history["val_rmse"].append(vm["rmse"])
            history["val_nll_dim"].append(vm["nll_dim"])
            postfix["val_nll"] = f"{float(vm['nll']):.3f}"
            score = float(vm[cfg.stop_metric])
            if score < best[0] - cfg.min_delta:
                best, stale = (score, epochs_run, state, vm), 0
            else:
                stale += 1
        bar.set_postfix(postfix)
        if cfg.early_stopping and vdata is not None and stale >= cfg.patience:
            break
    bar.close()
    history = {k: np.asarray(v) for k, v in history.items()}
    if cfg.early_stopping and vdata is not None:
        _, best_epoch, state, val_metrics = best
        return state, history, best_epoch, epochs_run, val_metrics
    return state, history, epochs_run, epochs_run, last_vm


def prepare_dataset(
    dataset: TransitionDataset, spec: DynamicsSpec, cfg: TrainConfig | None
) -> tuple[Stacked, dict[str, int]]:
    """Steps 1-2 of the module doc: pruned, history-stacked rows and ``{rule: rows removed}``."""
    stacked, removed, _, _ = _prepare(dataset, spec, cfg)
    return stacked, removed


def _prepare(dataset: TransitionDataset, spec: DynamicsSpec, cfg: TrainConfig | None):
    """:func:`prepare_dataset` plus the ``[m]`` flight id and :func:`next_rows` of each stacked
    row (in the pruned dataset, which ``stacked.rows`` index)."""
    cfg = validate_train_config(cfg)
    pruned, removed = prune(dataset, prune_rules(cfg), control_hz=cfg.control_hz)
    stacked = stack_history(pruned, spec.history, tuple(spec.extra_channels))
    if stacked.next_states.shape[-1] != spec.state_dim:
        raise ValueError(
            f"the model predicts {spec.state_dim} state dims, the data gives "
            f"{stacked.next_states.shape[-1]} (9 logged + predicted channels "
            f"{list(spec.predicted_channels)}): build the spec with training.dynamics_spec"
        )
    removed |= unread_rows(pruned, tuple(spec.extra_channels))
    return stacked, removed, pruned.flight_ids[stacked.rows], next_rows(pruned, stacked.rows)


def fit(
    model: DynamicsModel,
    dataset: TransitionDataset,
    cfg: TrainConfig | None,
    key: jax.Array,
    init_params: Params | None = None,
    *,
    init_normalizer: Normalizer | None = None,
    init_opt_state: Any | None = None,
) -> TrainResult:
    """Prunes, stacks, splits, normalises and trains (the whole module doc).

    Args:
      model: the dynamics model (its spec fixes the history length and extra channels).
      dataset: all logged transitions so far (the paper retrains on all data each rollout).
      cfg: a :class:`TrainConfig` (``None``: the defaults).
      key: PRNG key.
      init_params: warm start (default: fresh init, as the paper).
      init_normalizer: reused only with ``cfg.normalizer == 'keep'``.
      init_opt_state: resume Adam's moments.

    Returns:
      a :class:`TrainResult` with ``prune_removed`` and the dataset's ``fingerprint`` filled in.
    """
    cfg = validate_train_config(cfg)
    stacked, removed, flights, successors = _prepare(dataset, model.spec, cfg)
    if len(stacked.rows) == 0:
        raise ValueError(
            f"no row of {len(dataset)} has a full history of {model.spec.history} steps after "
            f"pruning (removed per rule: {removed})"
        )
    result = fit_stacked(
        model,
        stacked,
        cfg,
        key,
        init_params,
        init_normalizer=init_normalizer,
        init_opt_state=init_opt_state,
        groups=flights,
        successors=successors,
    )
    return result._replace(prune_removed=removed, fingerprint=dataset.fingerprint())


def format_metrics(metrics: dict[str, np.ndarray], names: tuple[str, ...] | None = None) -> str:
    """A one-table text report of per-dim validation RMSE (raw units) and NLL (nats)."""
    rmse, nll_dim = np.asarray(metrics["rmse"]), np.asarray(metrics["nll_dim"])
    names = names or tuple(f"s{i}" for i in range(rmse.size))
    lines = [f"{'dim':>8} {'rmse':>10} {'nll':>8}"]
    lines += [f"{n:>8} {r:10.4f} {v:8.3f}" for n, r, v in zip(names, rmse, nll_dim, strict=True)]
    lines.append(f"{'all':>8} {'':>10} {float(metrics['nll']):8.3f}  (val nll, normalised)")
    return "\n".join(lines)
