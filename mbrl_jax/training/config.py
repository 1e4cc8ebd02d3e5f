"""Model and training configs: plain typed dataclasses (hydra ConfigStore schemas ``model/`` and
``train``, registered by :mod:`mbrl_jax.config`), and the pure functions that derive from them.

Defaults are the paper's (Lambert et al. 2019 sec. IV): an ensemble of 2x250 swish MLPs over a
4-step history, Euler angles predicted as a change of state, trained with Adam at lr 5e-4, batch
32, 60 epochs. Nothing here imports hydra or jax; a config is read once, at factory time.

Both schemas are frozen dataclasses (:mod:`mbrl_jax.schema`); the functions here take the
dataclass itself (built directly or by :func:`mbrl_jax.config.freeze`) and refuse other forms
with a ``TypeError``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

from mbrl_jax.data.dataset import ACTION_DIM, EULER, STATE_DIM, STATE_NAMES
from mbrl_jax.data.history import CHANNELS, ordered_channels, predicted_channels
from mbrl_jax.data.prune import DEFAULT_RULES, RULES
from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.schema import immutable

NORMALIZER_MODES = ("recompute", "keep")
VAL_SPLITS = ("flights", "rows")
STOP_METRICS = ("nll", "mse")
ACTION_SCALINGS = ("minmax", "standard")
LR_SCHEDULES = ("constant", "cosine")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """The probabilistic ensemble and its input/output layout (``conf/model/*.yaml``).

    Attributes:
      num_members: E, ensemble members (PETS: 5).
      hidden: hidden layer widths (paper: two of 250).
      activation: ``swish`` (paper, beta=1), ``relu``, ``tanh`` or ``elu``.
      history: H, steps of (state, action) history in the input (paper: 4, best of 1..10).
      extra_channels: extra per-step state channels: ``vbat`` (battery volts, input only: the
        appendix's battery test) and ``zrange`` (the height sensor in metres, predicted: the model's
        state grows to ``state_dim + 1``; see :mod:`mbrl_jax.data.history`).
      delta_dims: state dims predicted as a change of state (paper: the Euler angles 3, 4, 5);
        the others are predicted as the absolute next value.
      extra_target: how the predicted extra channels are learnt: ``delta`` (a change of state,
        like the angles) or ``absolute``.
      init_max_logvar / init_min_logvar: initial soft log-variance bounds, in normalised target
        units (PETS appendix A.1: 0.5 / -10; the authors' code starts at +1 / -1).
      state_dim / action_dim: the predicted state and the action widths (9 and 4 for the
        Crazyflie; other values for toy systems).
      blind_inputs: state dims or channels the network does not see as inputs, by name
        (``dataset.STATE_NAMES`` or an extra channel, e.g. ``[yaw]``): their first-layer weights
        are held at 0 (:func:`mbrl_jax.models.dynamics.blind`); they are still predicted.
      relative_inputs: state dims or channels (by name, e.g. ``[zrange]``) the network sees
        only as changes over the history, not their level (first-layer weights at a zero sum
        over the history; needs ``history >= 2``).
    """

    num_members: int = 5
    hidden: tuple[int, ...] = (250, 250)
    activation: str = "swish"
    history: int = 4
    extra_channels: tuple[str, ...] = ()
    delta_dims: tuple[int, ...] = tuple(range(EULER.start, EULER.stop))
    extra_target: str = "delta"
    init_max_logvar: float = 0.5
    init_min_logvar: float = -10.0
    state_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    blind_inputs: tuple[str, ...] = ()
    relative_inputs: tuple[str, ...] = ()


EXTRA_TARGETS = ("delta", "absolute")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How :func:`mbrl_jax.training.fit` trains a model (the ``train`` node of the config).

    Attributes:
      epochs: passes over each member's bootstrap sample (paper: 60).
      batch_size: rows per member per Adam step (paper: 32).
      lr: Adam learning rate (paper: 5e-4).
      weight_decay: L2 coefficient on the network weights (not on the log-variance bounds),
        added to the gradient before Adam (default 1e-4; the paper: 0).
      input_noise: standard deviation of Gaussian noise added to the normalised inputs of each
        training minibatch (a smoothness regulariser; 0 = off, the paper).
      mse_weight: coefficient of the ensemble members' mean squared error (normalised units,
        mean over dims) added to the NLL; the NLL alone (0, the paper) lets a member explain a
        hard row by a larger variance instead of a better mean.
      bound_penalty: coefficient on ``sum(max_logvar) - sum(min_logvar)`` (PETS: 0.01).
      bootstrap: each member trains on its own resample (with replacement) of the training rows;
        ``False`` gives every member all rows (members still differ by init and shuffling).
      val_fraction: share held out for validation; 0 disables validation and early stopping.
      val_split: ``flights``: whole flights are held out (about ``val_fraction`` of the
        stacked rows; neighbouring steps of one flight are nearly the same sample, so a random
        row split measures interpolation, not prediction on a new flight); ``rows``: random
        (s, a, s') tuples, the paper's split. Stacked data without flight ids split by rows.
      early_stopping: stop when the validation ``stop_metric`` has not improved by
        ``min_delta`` for ``patience`` epochs and return the best epoch's parameters (off: all
        ``epochs`` run and the last parameters are returned, as in the paper). On by default:
        on the real flights of ``benchmarks/real_data.py`` it improves the 12-step open-loop
        error most (RESULTS.md).
      patience / min_delta: see ``early_stopping``.
      stop_metric: what early stopping (and the best epoch) watches: ``nll`` (the training
        objective) or ``mse`` (the ensemble mean's squared error in normalised target units,
        mean over dims: what one-step prediction and planning use).
      bucket_rows: the training and validation rows are padded to a multiple of this (with a
        zero weight), so a dataset that grows between rollouts reuses the compiled epoch until it
        crosses a bucket boundary. Must be a multiple of ``batch_size``.
      normalizer: ``recompute`` (default): statistics from this fit's training split, even when
        warm-starting from previous parameters (the data grows ~20x over a run and its spread
        changes from random to on-policy actions; the warm start is re-fitted within a few
        epochs); ``keep``: reuse the normaliser passed to ``fit`` (computed when none is given).
      min_std: floor on normaliser standard deviations (constant channels).
      action_scaling: ``minmax``: each PWM channel to [-1, 1] over its training range (the
        authors'); ``standard``: mean 0, std 1 per channel (a few takeoff or stop PWMs then do
        not squeeze every other command into a small interval).
      prune: names of the pruning rules of :mod:`mbrl_jax.data.prune` applied by ``fit``, in
        order (all four by default, as the authors' code); ``[]`` prunes nothing.
      prune_params: keyword arguments per rule name (thresholds); rules not listed use the
        function defaults. ``conf/train/paper.yaml`` holds the authors' per-step thresholds.
      control_hz: the rate for rate-dependent pruning thresholds; ``None`` (default) reads it
        from the dataset's timestamps.
      progress: show a tqdm bar over epochs.
      lr_schedule: ``constant`` (the paper's Adam) or ``cosine``: epoch ``k`` of ``epochs`` steps
        at ``lr * (1 + cos(pi k / epochs)) / 2`` (Loshchilov & Hutter 2017, one value an epoch),
        so the last epochs take small steps and the returned parameters sit near a minimum
        instead of wherever constant-step Adam's noise left them (see :func:`lr_scale`).
      rollout_steps: K, the horizon of the multi-step loss: each training row is also rolled
        forward K-1 more steps open loop (every member feeding back its own mean prediction,
        with the logged PWMs of the following rows of its flight), and the squared error of
        each predicted state against the logged one, in normalised state units (mean over
        dims and steps), is added to the loss times ``rollout_weight``. Rows whose flight
        ends (or is pruned) before step K contribute the steps they have. 1 (default, the
        paper): the one-step loss only.
      rollout_weight: coefficient of the multi-step term (unused when ``rollout_steps`` is 1).
    """

    epochs: int = 60
    batch_size: int = 32
    lr: float = 5e-4
    weight_decay: float = 1e-4
    input_noise: float = 0.0
    mse_weight: float = 0.0
    bound_penalty: float = 0.01
    bootstrap: bool = True
    val_fraction: float = 0.1
    val_split: str = "flights"
    early_stopping: bool = True
    patience: int = 10
    min_delta: float = 0.0
    stop_metric: str = "mse"
    bucket_rows: int = 1024
    normalizer: str = "recompute"
    min_std: float = 1e-3
    action_scaling: str = "minmax"
    prune: tuple[str, ...] = tuple(DEFAULT_RULES)
    prune_params: dict[str, dict[str, Any]] = dataclasses.field(
        default_factory=lambda: {k: dict(v) for k, v in DEFAULT_RULES.items()},
        hash=False,  # a mapping does not hash; equality still compares it
    )
    control_hz: float | None = None
    progress: bool = True
    lr_schedule: str = "constant"
    rollout_steps: int = 1
    rollout_weight: float = 1.0


@dataclasses.dataclass(frozen=True)
class TrainHyper:
    """The part of a :class:`TrainConfig` that shapes compiled code (hashable: a cache key)."""

    lr: float = 5e-4
    batch_size: int = 32
    weight_decay: float = 0.0
    input_noise: float = 0.0
    mse_weight: float = 0.0
    bound_penalty: float = 0.01
    bootstrap: bool = True
    rollout_steps: int = 1
    rollout_weight: float = 1.0


def train_config_from_dict(fields: Mapping[str, Any]) -> TrainConfig:
    """A mapping of :class:`TrainConfig` fields (a checkpoint's JSON) -> a validated, immutable
    :class:`TrainConfig`. Raises ``ValueError`` naming unknown keys or the first bad value."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"TrainConfig: unknown keys {unknown}; known: {sorted(known)}")
    return validate_train_config(immutable(TrainConfig(**fields)))


def _expect(cfg: Any, cls: type) -> None:
    if not isinstance(cfg, cls):
        raise TypeError(
            f"expected a {cls.__name__} (build one, or freeze the composed config with "
            f"mbrl_jax.config.freeze), got {type(cfg).__name__}"
        )


def validate_train_config(cfg: TrainConfig | None = None) -> TrainConfig:
    """``cfg`` (``None``: the defaults), checked. Raises ``TypeError`` for anything but a
    :class:`TrainConfig` and ``ValueError`` naming the first field with an invalid value."""
    if cfg is None:
        return TrainConfig()
    _expect(cfg, TrainConfig)
    checks = [
        ("epochs", cfg.epochs >= 1, ">= 1"),
        ("batch_size", cfg.batch_size >= 1, ">= 1"),
        ("lr", cfg.lr > 0, "> 0"),
        ("weight_decay", cfg.weight_decay >= 0, ">= 0"),
        ("input_noise", cfg.input_noise >= 0, ">= 0"),
        ("mse_weight", cfg.mse_weight >= 0, ">= 0"),
        ("val_fraction", 0.0 <= cfg.val_fraction < 1.0, "in [0, 1)"),
        ("val_split", cfg.val_split in VAL_SPLITS, f"one of {list(VAL_SPLITS)}"),
        (
            "action_scaling",
            cfg.action_scaling in ACTION_SCALINGS,
            f"one of {list(ACTION_SCALINGS)}",
        ),
        ("control_hz", cfg.control_hz is None or cfg.control_hz > 0, "None or > 0"),
        ("patience", cfg.patience >= 1, ">= 1"),
        ("stop_metric", cfg.stop_metric in STOP_METRICS, f"one of {list(STOP_METRICS)}"),
        ("min_std", cfg.min_std > 0, "> 0"),
        (
            "bucket_rows",
            cfg.bucket_rows >= cfg.batch_size and cfg.bucket_rows % cfg.batch_size == 0,
            f"a positive multiple of batch_size ({cfg.batch_size})",
        ),
        ("normalizer", cfg.normalizer in NORMALIZER_MODES, f"one of {list(NORMALIZER_MODES)}"),
        ("lr_schedule", cfg.lr_schedule in LR_SCHEDULES, f"one of {list(LR_SCHEDULES)}"),
        ("rollout_steps", cfg.rollout_steps >= 1, ">= 1"),
        ("rollout_weight", cfg.rollout_weight >= 0, ">= 0"),
    ]
    for name, ok, what in checks:
        if not ok:
            raise ValueError(f"TrainConfig.{name} = {getattr(cfg, name)!r}: must be {what}")
    for rule in list(cfg.prune) + list(cfg.prune_params):
        if rule not in RULES:
            raise ValueError(f"TrainConfig.prune: unknown rule '{rule}'; known: {sorted(RULES)}")
    return cfg


def train_hyper(cfg: TrainConfig | None) -> TrainHyper:
    """The compile-relevant hyperparameters of a train config."""
    cfg = validate_train_config(cfg)
    return TrainHyper(
        lr=float(cfg.lr),
        batch_size=int(cfg.batch_size),
        weight_decay=float(cfg.weight_decay),
        input_noise=float(cfg.input_noise),
        mse_weight=float(cfg.mse_weight),
        bound_penalty=float(cfg.bound_penalty),
        bootstrap=bool(cfg.bootstrap),
        rollout_steps=int(cfg.rollout_steps),
        rollout_weight=float(cfg.rollout_weight),
    )


def lr_scale(cfg: TrainConfig, epoch: int) -> float:
    """The factor on ``cfg.lr`` in epoch ``epoch`` (0-based) of a fit of ``cfg.epochs``."""
    if cfg.lr_schedule == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * epoch / cfg.epochs))
    return 1.0


def prune_rules(cfg: TrainConfig | None) -> dict[str, dict[str, Any]]:
    """``{rule: kwargs}`` in the order of ``cfg.prune``, for :func:`mbrl_jax.data.prune.prune`."""
    cfg = validate_train_config(cfg)
    return {name: dict(cfg.prune_params.get(name, {})) for name in cfg.prune}


def dynamics_spec(model_cfg: ModelConfig | None = None) -> DynamicsSpec:
    """A :class:`ModelConfig` (``None``: the defaults) -> the model's static :class:`DynamicsSpec`.

    Raises ``TypeError`` for anything but a ``ModelConfig`` and ``ValueError`` naming the first
    field that cannot build a model."""
    m = ModelConfig() if model_cfg is None else model_cfg
    _expect(m, ModelConfig)
    extra = tuple(str(c) for c in m.extra_channels)
    _check_extra(extra)
    predicted = predicted_channels(extra)
    if m.extra_target not in EXTRA_TARGETS:
        raise ValueError(
            f"ModelConfig.extra_target = '{m.extra_target}': expected one of {EXTRA_TARGETS}"
        )
    delta = tuple(int(d) for d in m.delta_dims)
    bad = [d for d in delta if not 0 <= d < m.state_dim]
    if bad:
        raise ValueError(f"ModelConfig.delta_dims: {bad} outside [0, {m.state_dim})")
    if m.extra_target == "delta":  # the predicted channels sit right after the logged dims
        delta = delta + tuple(range(m.state_dim, m.state_dim + len(predicted)))
    spec = DynamicsSpec(
        history=int(m.history),
        extra_channels=extra,
        delta_dims=delta,
        num_members=int(m.num_members),
        hidden=tuple(int(h) for h in m.hidden),
        activation=str(m.activation),
        init_max_logvar=float(m.init_max_logvar),
        init_min_logvar=float(m.init_min_logvar),
        state_dim=m.state_dim + len(predicted),
        action_dim=int(m.action_dim),
        blind_dims=_input_dims(m, extra, m.blind_inputs, "blind_inputs"),
        relative_dims=_input_dims(m, extra, m.relative_inputs, "relative_inputs"),
    )
    validate_spec(spec)
    return spec


def _input_dims(m: ModelConfig, extra: tuple[str, ...], given, field: str) -> tuple[int, ...]:
    """Input names of ``ModelConfig.<field>`` -> indices into the input state ``[S']``."""
    logged = STATE_NAMES if m.state_dim == STATE_DIM else ()
    names = [*logged, *ordered_channels(extra)]
    dims = []
    for n in given:
        if n not in names:
            raise ValueError(f"ModelConfig.{field}: unknown input '{n}'; known: {names}")
        d = names.index(n)
        dims.append(d if d < len(logged) else m.state_dim + d - len(logged))
    return tuple(dims)


def validate_spec(spec: DynamicsSpec) -> None:
    """Raises ``ValueError`` naming the first field of a spec that cannot build a model."""
    if spec.history < 1:
        raise ValueError(f"ModelConfig.history = {spec.history}: must be >= 1")
    if spec.num_members < 1:
        raise ValueError(f"ModelConfig.num_members = {spec.num_members}: must be >= 1")
    if not spec.hidden or min(spec.hidden) < 1:
        raise ValueError(f"ModelConfig.hidden = {list(spec.hidden)}: need widths >= 1")
    bad = [d for d in spec.delta_dims if not 0 <= d < spec.state_dim]
    if bad:
        raise ValueError(f"ModelConfig.delta_dims: {bad} outside [0, {spec.state_dim})")
    if spec.init_min_logvar >= spec.init_max_logvar:
        raise ValueError("ModelConfig.init_min_logvar must be < init_max_logvar")
    _check_extra(spec.extra_channels)


def _check_extra(extra) -> None:
    for c in extra:
        if c not in CHANNELS:
            raise ValueError(
                f"ModelConfig.extra_channels: unknown channel '{c}'; known: {sorted(CHANNELS)}"
            )
    if len(set(extra)) != len(extra):
        raise ValueError(f"ModelConfig.extra_channels: a channel named twice in {list(extra)}")
