"""Typed configuration: dataclass schemas registered with hydra's ConfigStore, frozen before use.

The hydra tree lives in ``conf/``; ``conf/config.yaml`` extends ``base_config`` (the
:class:`Config` schema below), and each group yaml extends its own schema (``base_<name>``), so
a wrong type or an unknown key fails with hydra's message before any work starts.

At run time :func:`freeze` turns the composed ``DictConfig`` into the schema's dataclass objects
(lists become tuples) whose attributes can no longer be set: nothing writes into a config at run
time, and a frozen config hashes, so it can be closed over or passed as a static jit argument.
Derived values (the model's input width, the number of control steps of a flight) come from pure
functions of the config, never from writing into it.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import os
import types
import typing
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from mbrl_jax.hardware.config import HardwareConfig
from mbrl_jax.planning.config import CEMConfig, CostConfig, MPPIConfig, RandomShooterConfig
from mbrl_jax.training.config import ModelConfig, TrainConfig
from sim.config import SimConfig
from sim.episode import TakeoffProfile

CONF_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "conf")


@dataclasses.dataclass
class ControlConfig:
    """Control loop rate; the planner's horizon is set beside it by each ``conf/control/*.yaml``."""

    name: str = "50hz"
    hz: float = 50.0


@dataclasses.dataclass
class ExperimentConfig:
    """The learning experiment of ``scripts/learn.py`` (Lambert et al. 2019 sec. VI).

    Attributes:
      name: label printed and saved with the results.
      num_rollouts: R, rollouts after the initial random-action data.
      flights_per_rollout: F, flights flown at once (batched sim and planner) per rollout.
      initial_points: transitions of random-action data for the initial model (paper: 124 at
        25 Hz, 394 at 50 Hz).
      retrain_from_scratch: re-initialise the ensemble before each retraining (the paper did);
        ``False`` warm-starts from the previous rollout's parameters.
      eval_multistep: horizon of the multi-step prediction plot.
      chunk_steps: control steps per compiled chunk of flying (early exit granularity).
      keep_checkpoints: how many rollout checkpoints to keep (``None``: all).

    What a flight is (liftoff, airborne-time cap, the termination limits) is the simulator's
    episode rule (``sim.liftoff_height``, ``sim.max_time_s``, ``sim.max_angle_deg``, ...,
    :mod:`sim.episode`); the open-loop takeoff is the root ``takeoff`` node.

      plots: write the figures after each rollout.
      note: printed at start (e.g. why the CPU default uses a smaller N and E).
    """

    name: str = "learn_hover"
    num_rollouts: int = 12
    flights_per_rollout: int = 10
    initial_points: int = 394
    retrain_from_scratch: bool = True
    eval_multistep: int = 12
    chunk_steps: int = 25
    keep_checkpoints: int | None = None
    plots: bool = True
    note: str = ""


@dataclasses.dataclass
class Config:
    """The whole configuration; group fields are filled by the defaults list of config.yaml."""

    model: ModelConfig = MISSING
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    planner: Any = MISSING
    cost: CostConfig = MISSING
    control: ControlConfig = MISSING
    sim: SimConfig = MISSING
    hardware: HardwareConfig = dataclasses.field(default_factory=HardwareConfig)
    takeoff: TakeoffProfile = dataclasses.field(default_factory=TakeoffProfile)
    experiment: ExperimentConfig = MISSING
    seed: int = 0
    resume: bool = False
    resume_dir: str | None = None
    progress: bool = True


def register() -> ConfigStore:
    """Stores every schema; idempotent. Called on import of this module."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    cs.store(group="model", name="base_model", node=ModelConfig)
    cs.store(group="planner", name="base_random_shooter", node=RandomShooterConfig)
    cs.store(group="planner", name="base_cem", node=CEMConfig)
    cs.store(group="planner", name="base_mppi", node=MPPIConfig)
    cs.store(group="cost", name="base_cost", node=CostConfig)
    cs.store(group="control", name="base_control", node=ControlConfig)
    cs.store(group="sim", name="base_sim", node=SimConfig)
    cs.store(group="hardware", name="base_hardware", node=HardwareConfig)
    cs.store(group="experiment", name="base_experiment", node=ExperimentConfig)
    return cs


register()

# ---------------------------------------------------------------------------------------------
# freezing

_FROZEN_CLASSES: dict[type, type] = {}


def _frozen_setattr(self, name, value):
    raise dataclasses.FrozenInstanceError(
        f"config is frozen: cannot set '{name}' on {type(self).__name__} at run time; derive the "
        "value with a function of the config instead"
    )


def _frozen_hash(self):
    return hash((type(self).__name__, *(getattr(self, f.name) for f in dataclasses.fields(self))))


def _frozen_class(cls: type) -> type:
    if cls not in _FROZEN_CLASSES:
        _FROZEN_CLASSES[cls] = type(
            cls.__name__,
            (cls,),
            {
                "__setattr__": _frozen_setattr,
                "__delattr__": _frozen_setattr,
                "__hash__": _frozen_hash,
                "__module__": cls.__module__,
                "__qualname__": cls.__qualname__,
            },
        )
    return _FROZEN_CLASSES[cls]


def _freeze_value(v):
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        for f in dataclasses.fields(v):
            object.__setattr__(v, f.name, _freeze_value(getattr(v, f.name)))
        if type(v) not in _FROZEN_CLASSES.values():
            object.__setattr__(v, "__class__", _frozen_class(type(v)))
        return v
    if isinstance(v, list | tuple):
        return tuple(_freeze_value(x) for x in v)
    if isinstance(v, dict):
        return tuple(sorted((k, _freeze_value(x)) for k, x in v.items()))
    return v


def freeze(cfg: DictConfig | Any) -> Any:
    """Composed ``DictConfig`` (or schema dataclass) -> frozen, hashable schema objects."""
    obj = OmegaConf.to_object(cfg) if isinstance(cfg, DictConfig) else cfg
    return _freeze_value(obj)


def to_yaml(cfg: Any) -> str:
    """The resolved config as YAML (for checkpoints and run directories)."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_yaml(cfg, resolve=True)
    return OmegaConf.to_yaml(OmegaConf.structured(_thaw(cfg)))


def _thaw(v, hint: Any = None):
    """Inverse of :func:`_freeze_value`; ``hint`` (the field's annotation) tells a frozen dict
    (a tuple of ``(key, value)`` pairs) from a frozen list."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        base = type(v).__mro__[1] if type(v) in _FROZEN_CLASSES.values() else type(v)
        hints = typing.get_type_hints(base)
        fields = dataclasses.fields(v)
        return base(**{f.name: _thaw(getattr(v, f.name), hints.get(f.name)) for f in fields})
    if isinstance(v, tuple):
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if origin in (typing.Union, types.UnionType):  # Optional[...]: the one that is not None
            hint = next((a for a in args if a is not type(None)), None)
            origin, args = typing.get_origin(hint), typing.get_args(hint)
        if hint is dict or origin in (dict, collections.abc.Mapping):
            value_hint = args[1] if len(args) == 2 else None
            return {k: _thaw(x, value_hint) for k, x in v}
        item_hint = args[0] if origin in (list, tuple, collections.abc.Sequence) and args else None
        return [_thaw(x, item_hint) for x in v]
    return v


def compose(overrides: list[str] | None = None, config_name: str = "config") -> DictConfig:
    """Composes the project's config outside a hydra main (tests, notebooks)."""
    from hydra import compose as _compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        return _compose(config_name=config_name, overrides=list(overrides or []))
