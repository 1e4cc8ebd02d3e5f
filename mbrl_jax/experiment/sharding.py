"""Spreading batched flights and plans over the devices of one host with JAX's sharding.

A 1-D device mesh with axis ``"batch"`` splits the leading (flight / world / state) axis of the
env state and of the planner's per-flight state across devices; the model's parameters and
normaliser are replicated. ``jax.jit`` then partitions the vmapped step by itself (XLA SPMD, NCCL
between GPUs where it needs to talk at all): no hand-written communication. On one device, or
on a CPU, every function here is the identity, so the same code runs everywhere.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


def use_cpu_devices(n: int) -> None:
    """Makes the CPU backend ``n`` virtual devices; call before any JAX work in the process.

    Each virtual device runs its programs on its own thread, so ``n`` = the number of cores lets
    a ``shard_map`` (a plan's candidates, ``PlannerConfig.devices``) or a batch mesh keep every
    core busy: XLA:CPU runs each elementwise fusion on a single thread. The GPU backend, where
    there is one, is not affected. Raises ``RuntimeError`` once the CPU backend has started with
    another count (a no-op when it already has ``n``).
    """
    if n < 1:
        raise ValueError(f"use_cpu_devices needs n >= 1, got {n}")
    try:
        jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError as e:
        if len(jax.devices("cpu")) == n:
            return
        raise RuntimeError(
            f"use_cpu_devices({n}) must run before JAX starts its CPU backend (first array or"
            f" jit call); it has {len(jax.devices('cpu'))} CPU device(s) now: {e}"
        ) from e


def usable_devices(batch: int, devices: list | None = None) -> list:
    """The most devices (a prefix of ``devices``) whose count divides ``batch``."""
    devices = list(jax.devices() if devices is None else devices)
    n = max(k for k in range(1, len(devices) + 1) if batch % k == 0)
    return devices[:n]


def batch_mesh(batch: int, devices: list | None = None) -> Mesh | None:
    """A mesh over the usable devices, or ``None`` when that is a single device."""
    devs = usable_devices(batch, devices)
    if len(devs) == 1:
        return None
    return Mesh(np.array(devs), (AXIS,))


def shard_batch(tree: Any, mesh: Mesh | None) -> Any:
    """Places every leaf (leading axis = batch) split along its first axis over ``mesh``."""
    if mesh is None:
        return tree
    sharded = NamedSharding(mesh, PartitionSpec(AXIS))
    return jax.tree.map(lambda x: jax.device_put(x, sharded), tree)


def replicate(tree: Any, mesh: Mesh | None) -> Any:
    """Places every leaf whole on every device of ``mesh``."""
    if mesh is None:
        return tree
    full = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda x: jax.device_put(x, full), tree)


def shard_policy_state(ps: Any, mesh: Mesh | None) -> Any:
    """A policy state with its per-flight fields sharded and its model replicated.

    Understands :class:`mbrl_jax.planning.controller.PolicyState` (fields ``params``/``norm`` are
    shared, the rest per flight); ``None`` (a stateless policy) passes through.
    """
    if mesh is None or ps is None:
        return ps
    if hasattr(ps, "params") and hasattr(ps, "norm"):
        shared = {"params", "norm"}
        return type(ps)(
            **{
                f: (replicate if f in shared else shard_batch)(getattr(ps, f), mesh)
                for f in ps._fields
            }
        )
    return shard_batch(ps, mesh)
