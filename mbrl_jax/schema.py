"""Frozen config schemas: the two conversions between hydra's tree and the frozen dataclasses.

Every schema (``SimConfig``, ``TrainConfig``, ... and the root :class:`mbrl_jax.config.Config`)
is a ``@dataclasses.dataclass(frozen=True)`` whose sequence fields are tuples, so an attribute
can never be set at run time and a config hashes (a mapping field is declared ``hash=False``).

Hydra builds its nodes from the same classes. OmegaConf marks a node made from a frozen
dataclass read-only, which would refuse every YAML value and command-line override, so the
ConfigStore receives :func:`schema_node` (the class's node with that flag cleared: types and
keys are still checked). Going back, ``OmegaConf.to_object`` builds the schema objects with
lists and dicts inside; :func:`immutable` rebuilds them with tuples and read-only mappings.
:func:`plain` is the inverse (dicts and lists, for YAML and JSON).

This module imports nothing of the project, so every config module can use it.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf


def immutable(v: Any) -> Any:
    """Schema objects (any nesting) -> the same objects with tuples for lists and read-only
    mappings (``types.MappingProxyType``) for dicts. Dataclasses are rebuilt through their
    constructor (``dataclasses.replace``), never written into."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        fields = dataclasses.fields(v)
        return dataclasses.replace(v, **{f.name: immutable(getattr(v, f.name)) for f in fields})
    if isinstance(v, list | tuple):
        return tuple(immutable(x) for x in v)
    if isinstance(v, Mapping):
        return types.MappingProxyType({k: immutable(x) for k, x in v.items()})
    return v


def plain(v: Any) -> Any:
    """Schema objects or hydra nodes -> plain ``dict`` / ``list`` / scalars (field order kept)."""
    if isinstance(v, DictConfig | ListConfig):
        return OmegaConf.to_container(v, resolve=True)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, list | tuple):
        return [plain(x) for x in v]
    if isinstance(v, Mapping):
        return {k: plain(x) for k, x in v.items()}
    return v


def _clear_readonly(node: DictConfig | ListConfig) -> None:
    node._set_flag("readonly", None)
    children = node.keys() if isinstance(node, DictConfig) else range(len(node))
    for key in children:
        child = node._get_node(key)
        if isinstance(child, DictConfig | ListConfig):
            _clear_readonly(child)
        elif child is not None:
            child._set_flag("readonly", None)


def schema_node(cls: type) -> DictConfig:
    """The hydra ConfigStore node of a frozen schema class: its typed structure, writable by
    composition (YAML and overrides) so that :func:`immutable` of the result is the freeze."""
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):
        raise TypeError(f"{cls!r}: a config schema must be a frozen dataclass")
    node = OmegaConf.structured(cls)
    _clear_readonly(node)
    return node
