"""Checkpoints of a trained dynamics model with orbax-checkpoint (``CheckpointManager``).

A checkpoint is one step directory ``<dir>/<step>/`` with two orbax items:

* ``state``: the pytree ``{'params', 'normalizer'[, 'opt_state']}`` (``StandardSave``);
* ``meta``: JSON (``JsonSave``): format name and version, the state convention the model was
  trained in (``state_convention``, :data:`mbrl_jax.data.dataset.STATE_CONVENTION`), the model
  spec, the train config the optimiser state belongs to, the resolved experiment config as a
  JSON string, the dataset fingerprint, the rollout index, the step and scalar metrics.

Atomicity is orbax's: a step is written under ``<step>.orbax-checkpoint-tmp-*`` and renamed when
complete, and only finalised steps are listed, so a save killed half-way is never picked as the
latest; leftovers are removed when the next writer opens the directory. Saves here are
synchronous (``save`` returns once the step is committed).

Restoring needs nothing but the directory: the spec rebuilds the model, the train config
rebuilds the optimiser's state structure, and the restored arrays are bitwise the saved ones, so
the restored model predicts identically. A directory that is not an mbrl_jax checkpoint, a step
whose files are damaged, or an unknown format version raises :class:`CheckpointError` with the
path and what is wrong (never a traceback from inside orbax). So does a checkpoint of another
state convention: those saved before ``state_convention`` existed were trained on the pitch of
the simulator's old log, positive nose down (the firmware's, and now the simulator's, is nose
up), and would predict it with the wrong sign.

Works with the ``orbax.checkpoint`` ``args`` API (0.5 and later; tested on 0.12.x).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from etils import epath

from mbrl_jax.data.dataset import STATE_CONVENTION
from mbrl_jax.models.dynamics import DynamicsModel, DynamicsSpec, Normalizer, make_dynamics
from mbrl_jax.models.ensemble import Params
from mbrl_jax.training.config import (
    TrainConfig,
    train_config_from_dict,
    validate_train_config,
)
from mbrl_jax.training.trainer import make_optimizer

FORMAT = "mbrl_jax.checkpoint"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint directory or step that cannot be read as an mbrl_jax checkpoint."""


class Checkpoint(NamedTuple):
    """A restored checkpoint.

    Attributes:
      step: the step it was saved under.
      params / normalizer: the model's pytrees, bitwise as saved.
      opt_state: Adam's state, or ``None`` when it was not saved.
      spec: the model spec; :meth:`model` rebuilds the model.
      train_config: the :class:`TrainConfig` the optimiser state belongs to (or ``None``).
      config_text: the resolved experiment config as saved (JSON, or the caller's text, e.g.
        YAML from :func:`mbrl_jax.config.to_yaml`), ``''`` if none.
      fingerprint: the training data's :meth:`TransitionDataset.fingerprint`.
      rollout: the rollout index it was saved after.
      metrics: scalar metrics saved with it.
    """

    step: int
    params: Params
    normalizer: Normalizer
    opt_state: Any
    spec: DynamicsSpec
    train_config: TrainConfig | None
    config_text: str
    fingerprint: str
    rollout: int
    metrics: dict[str, float]

    def model(self) -> DynamicsModel:
        return make_dynamics(self.spec)

    @property
    def config(self) -> Any:
        """The saved experiment config parsed back (JSON, or YAML text as saved by the caller);
        ``None`` if none was saved."""
        if not self.config_text:
            return None
        try:
            return json.loads(self.config_text)
        except json.JSONDecodeError:
            import yaml  # PyYAML comes with omegaconf

            return yaml.safe_load(self.config_text)


def _jsonable(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic | np.ndarray | jax.Array):
        return np.asarray(v).tolist()
    return v


def config_to_text(config: Any) -> str:
    """A resolved config as text: JSON for a dataclass, ``DictConfig`` or mapping; a string (e.g.
    YAML from :func:`mbrl_jax.config.to_yaml`, which turns dict fields of frozen configs back into
    mappings) as is."""
    if config is None:
        return ""
    if isinstance(config, str):
        return config
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(config, DictConfig | ListConfig):
            config = OmegaConf.to_container(config, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return json.dumps(_jsonable(config), sort_keys=True)


def spec_to_dict(spec: DynamicsSpec) -> dict:
    return _jsonable(spec)


def spec_from_dict(d: dict) -> DynamicsSpec:
    known = {f.name for f in dataclasses.fields(DynamicsSpec)}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in known}
    return DynamicsSpec(**kw)


def abstract_normalizer(spec: DynamicsSpec) -> Normalizer:
    f = lambda n: jax.ShapeDtypeStruct((n,), jnp.float32)
    s, a, t = spec.in_state_dim, spec.action_dim, spec.state_dim
    return Normalizer(f(s), f(s), f(a), f(a), f(t), f(t))


class CheckpointManager:
    """Saves and restores numbered checkpoints of one run in ``directory``.

    Args:
      directory: the run's checkpoint folder (created unless ``create=False``).
      max_to_keep: keep only the newest so many steps (``None``: all).
      create: create the folder if missing; with ``False`` a missing folder raises.
    """

    def __init__(
        self, directory: str | os.PathLike, *, max_to_keep: int | None = None, create: bool = True
    ):
        self.directory = os.path.abspath(os.fspath(directory))
        if os.path.exists(self.directory) and not os.path.isdir(self.directory):
            raise CheckpointError(f"{self.directory}: is a file, not a checkpoint directory")
        if not create and not os.path.isdir(self.directory):
            raise CheckpointError(f"{self.directory}: no such checkpoint directory")
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            create=create,
            enable_async_checkpointing=False,
            cleanup_tmp_directories=True,
        )
        try:
            self._mngr = ocp.CheckpointManager(self.directory, options=options)
        except Exception as e:  # orbax raises many types; surface one
            raise CheckpointError(
                f"{self.directory}: cannot open as checkpoints ({_one_line(e)})"
            ) from e

    # -- listing -------------------------------------------------------------------------------

    def all_steps(self) -> list[int]:
        """Finalised steps, ascending (half-written ones are never listed)."""
        if hasattr(self._mngr, "reload"):  # orbax >= 0.11: re-list the directory
            self._mngr.reload()
            return sorted(int(s) for s in self._mngr.all_steps())
        return sorted(int(s) for s in self._mngr.all_steps(read=True))

    def latest_step(self) -> int | None:
        steps = self.all_steps()
        return steps[-1] if steps else None

    # -- saving --------------------------------------------------------------------------------

    def save(
        self,
        step: int,
        *,
        params: Params,
        normalizer: Normalizer,
        spec: DynamicsSpec,
        opt_state: Any | None = None,
        train_config: TrainConfig | Any | None = None,
        config: Any = None,
        fingerprint: str = "",
        rollout: int = 0,
        metrics: dict[str, Any] | None = None,
    ) -> None:
        """Writes step ``step`` atomically and returns once it is committed.

        Args:
          params / normalizer / spec: the model.
          opt_state: Adam's state to resume from (needs ``train_config`` to restore).
          train_config: the :class:`TrainConfig` that built the optimiser.
          config: the resolved experiment config (dataclass, ``DictConfig``, mapping or text).
          fingerprint: ``TransitionDataset.fingerprint()`` of the training data.
          rollout: index of the rollout this model was trained after.
          metrics: scalars to keep beside the model (e.g. validation NLL).
        """
        if opt_state is not None and train_config is None:
            raise ValueError("saving opt_state needs the train_config that built the optimiser")
        state = {"params": params, "normalizer": Normalizer(*normalizer)}
        if opt_state is not None:
            state["opt_state"] = opt_state
        meta = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "state_convention": STATE_CONVENTION,
            "step": int(step),
            "spec": spec_to_dict(spec),
            "train_config": None if train_config is None else _jsonable(train_config),
            "has_opt_state": opt_state is not None,
            "config": config_to_text(config),
            "fingerprint": str(fingerprint),
            "rollout": int(rollout),
            "metrics": {k: float(np.asarray(v)) for k, v in (metrics or {}).items()},
        }
        if int(step) in self.all_steps():
            raise CheckpointError(f"{self.directory}: step {step} exists already")
        self._mngr.save(
            int(step),
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)
            ),
        )
        self._mngr.wait_until_finished()

    def save_result(self, step: int, result: Any, train_config: Any, **kwargs) -> None:
        """Saves a :class:`~mbrl_jax.training.fit.TrainResult` (params, normaliser, Adam state,
        spec, fingerprint and final validation NLL); ``kwargs`` go to :meth:`save`."""
        metrics = kwargs.pop("metrics", None)
        if metrics is None:
            metrics = {"val_nll": result.val_metrics["nll"]} if result.val_metrics else {}
        self.save(
            step,
            params=result.params,
            normalizer=result.normalizer,
            spec=result.spec,
            opt_state=result.opt_state,
            train_config=validate_train_config(train_config),
            fingerprint=kwargs.pop("fingerprint", result.fingerprint),
            metrics=metrics,
            **kwargs,
        )

    # -- restoring -----------------------------------------------------------------------------

    def read_meta(self, step: int) -> dict:
        """The ``meta`` item of a step, validated (raises :class:`CheckpointError`)."""
        where = os.path.join(self.directory, str(step))
        if step not in self.all_steps():
            raise CheckpointError(
                f"{where}: no such checkpoint step; steps in {self.directory}: {self.all_steps()}"
            )
        if not os.path.isdir(os.path.join(where, "meta")):
            raise CheckpointError(f"{where}: not an mbrl_jax checkpoint (no 'meta' item)")
        try:
            meta = self._mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
            meta = dict(meta["meta"])
        except Exception as e:
            raise CheckpointError(f"{where}: unreadable 'meta' item ({_one_line(e)})") from e
        if meta.get("format") != FORMAT:
            raise CheckpointError(
                f"{where}: 'meta' format is {meta.get('format')!r}, expected {FORMAT!r}"
            )
        if meta.get("version") != FORMAT_VERSION:
            raise CheckpointError(
                f"{where}: checkpoint format version {meta.get('version')!r}, this code reads "
                f"version {FORMAT_VERSION}"
            )
        if meta.get("state_convention") != STATE_CONVENTION:
            got = meta.get("state_convention")
            raise CheckpointError(
                f"{where}: trained on state convention {got!r}, this code's is "
                f"{STATE_CONVENTION!r}"
                + (" (saved before the logged pitch took the firmware's sign, positive nose "
                   "up: its model predicts the pitch negated; retrain it)" if got is None else "")
            )  # fmt: skip
        return meta

    def restore(self, step: int | None = None, *, spec: DynamicsSpec | None = None) -> Checkpoint:
        """Restores ``step`` (default: the latest) into a :class:`Checkpoint`.

        Args:
          step: the step to restore; ``None``: the latest finalised one.
          spec: the model the caller will use the parameters with (e.g. the one its config
            builds); a checkpoint of another model raises before any array is read.

        Raises:
          CheckpointError: no checkpoint, a foreign or damaged step, another format version, a
            model other than ``spec``, or arrays that do not fit the spec saved with them.
        """
        if step is None:
            step = self.latest_step()
            if step is None:
                raise CheckpointError(f"{self.directory}: no finalised checkpoint in directory")
        step, expected = int(step), spec
        meta = self.read_meta(step)
        where = os.path.join(self.directory, str(step))
        try:
            spec = spec_from_dict(meta["spec"])
            model = make_dynamics(spec)
            train_cfg = (
                train_config_from_dict(meta["train_config"]) if meta.get("train_config") else None
            )
        except Exception as e:
            raise CheckpointError(
                f"{where}: bad spec or train_config in 'meta' ({_one_line(e)})"
            ) from e
        if expected is not None and spec != expected:
            raise CheckpointError(f"{where}: {_spec_difference(spec, expected)}")
        abstract_params = jax.eval_shape(model.init, jax.random.key(0))
        target = {"params": abstract_params, "normalizer": abstract_normalizer(spec)}
        self._check_shapes(where, target)
        if meta.get("has_opt_state"):
            if train_cfg is None:
                raise CheckpointError(f"{where}: has an optimiser state but no train_config")
            target["opt_state"] = jax.eval_shape(make_optimizer(train_cfg).init, abstract_params)
        try:
            with _quiet_orbax():
                restored = self._mngr.restore(
                    step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target))
                )
            state = restored["state"]
        except Exception as e:
            raise CheckpointError(
                f"{where}: damaged or incompatible 'state' item ({_one_line(e)})"
            ) from e
        return Checkpoint(
            step=step,
            params=state["params"],
            normalizer=Normalizer(*state["normalizer"]),
            opt_state=state.get("opt_state"),
            spec=spec,
            train_config=train_cfg,
            config_text=meta.get("config", ""),
            fingerprint=meta.get("fingerprint", ""),
            rollout=int(meta.get("rollout", 0)),
            metrics=dict(meta.get("metrics", {})),
        )

    def _check_shapes(self, where: str, target: dict) -> None:
        """Raises :class:`CheckpointError` naming the first saved array whose shape is not the
        one ``target`` needs (a spec edited or copied from another run); reading the arrays
        would fail inside orbax with pages of TensorStore detail instead."""
        try:
            saved = ocp.StandardCheckpointHandler().metadata(epath.Path(where) / "state")
            saved = getattr(saved, "tree", saved)
            saved_shapes = {
                jax.tree_util.keystr(k): tuple(v.shape)
                for k, v in jax.tree_util.tree_leaves_with_path(saved)
                if getattr(v, "shape", None) is not None
            }
        except Exception:  # noqa: BLE001 - unreadable metadata: the restore below reports it
            return
        for k, v in jax.tree_util.tree_leaves_with_path(target):
            name = jax.tree_util.keystr(k)
            if name in saved_shapes and saved_shapes[name] != tuple(v.shape):
                raise CheckpointError(
                    f"{where}: 'state' array {_dotted(name)} has shape {saved_shapes[name]}, the "
                    f"model of its 'meta' spec needs {tuple(v.shape)} (arrays and spec disagree)"
                )

    # -- lifetime ------------------------------------------------------------------------------

    def close(self) -> None:
        self._mngr.close()

    def __enter__(self) -> CheckpointManager:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _one_line(e: BaseException) -> str:
    """``Type: message`` on one line, cut at 300 characters (orbax messages run to pages)."""
    text = " ".join(str(e).split())
    text = text if len(text) <= 300 else text[:297] + "..."
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _dotted(keystr: str) -> str:
    """``"['params']['net']"`` -> ``params.net``."""
    return ".".join(part.strip("'\"") for part in keystr.strip("[]").split("]["))


def _spec_difference(saved: DynamicsSpec, expected: DynamicsSpec) -> str:
    diff = [
        f"{f.name} {getattr(saved, f.name)!r} (config: {getattr(expected, f.name)!r})"
        for f in dataclasses.fields(DynamicsSpec)
        if getattr(saved, f.name) != getattr(expected, f.name)
    ]
    return "checkpoint of another model: " + ", ".join(diff)


class _quiet_orbax:  # noqa: N801 - a context manager used like a function
    """Silences orbax's warnings about restoring without explicit shardings (single host)."""

    def __enter__(self):
        self._logger = logging.getLogger("absl")
        self._level = self._logger.level
        self._logger.setLevel(logging.ERROR)

    def __exit__(self, *exc):
        self._logger.setLevel(self._level)
