"""Training of the dynamics ensemble: configs, the jitted epoch, ``fit`` and checkpoints."""

from mbrl_jax.training.config import (
    ModelConfig,
    TrainConfig,
    TrainHyper,
    dynamics_spec,
    prune_rules,
    train_config_from_dict,
    train_hyper,
    validate_train_config,
)
from mbrl_jax.training.fit import (
    TrainResult,
    fit,
    fit_stacked,
    format_metrics,
    prepare_dataset,
    split_validation,
)
from mbrl_jax.training.trainer import (
    EvalData,
    TrainData,
    Trainer,
    TrainState,
    get_trainer,
    make_optimizer,
    make_trainer,
)

__all__ = [
    "EvalData",
    "ModelConfig",
    "TrainConfig",
    "TrainData",
    "TrainHyper",
    "TrainResult",
    "TrainState",
    "Trainer",
    "dynamics_spec",
    "fit",
    "fit_stacked",
    "format_metrics",
    "get_trainer",
    "make_optimizer",
    "make_trainer",
    "prepare_dataset",
    "prune_rules",
    "split_validation",
    "train_config_from_dict",
    "train_hyper",
    "validate_train_config",
]
