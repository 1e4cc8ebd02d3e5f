"""Model rollouts of candidate action sequences: ``lax.scan`` over the horizon, particles batched.

:func:`make_rollout` turns a dynamics model, a cost and a propagation mode into a ``score``
function ``(problem, actions, key) -> costs`` that the planners minimise. One call predicts all
particles of all candidates through the ensemble for T steps. The rolling H-step history lives in
the scan carry as fixed-size arrays ``[P, N, H·S']`` / ``[N, (H-1)·A]`` that are shifted by one
slot per step (no growing arrays). Predicted extra channels (the height ``zrange``) are part of
the predicted state and fed back like it; input-only channels (battery voltage) are carried
forward constant from the newest observation.

Candidates constant over the horizon (the paper's random shooter) are passed as ``[N, 1, A]``:
after the first ``H - 1`` steps their whole action history equals the candidate, so the
first-layer action block ``W_a · [a, a, a, a]`` is computed once, outside the loop, for the
propagations that use it (``mean`` with one particle per member instead reads the action history
in one matmul with the states: cheaper than adding the hoisted block each step; see
:mod:`mbrl_jax.models.propagation`).

Shapes: ``N`` candidates, ``T`` horizon, ``A`` = 4 PWMs, ``H`` history, ``S'`` state input width,
``P`` particles per candidate (``E`` for propagation ``mean``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from mbrl_jax.models.dynamics import DynamicsModel, DynamicsSpec, Normalizer
from mbrl_jax.models.propagation import (
    FusedModel,
    Propagator,
    denormalize_states,
    fuse,
    make_propagator,
    normalize_actions,
    normalize_states,
    pad_hidden,
)
from mbrl_jax.planning import fused
from mbrl_jax.planning.costs import Cost

# hidden widths are zero-padded to a multiple of this inside the rollout (exact; W padded from
# 250 to 256 plans 11% faster in bf16 and 4% in fp32 on the 2-core CPU, benchmarks/RESULTS.md)
HIDDEN_MULTIPLE = 64


class ModelProblem(NamedTuple):
    """What a plan needs besides the candidates (a pytree; batch it over B states with vmap).

    Attributes:
      params: ensemble parameters (leaves ``[E, ...]``), or the :class:`PreparedModel` that the
        rollout's ``prepare(params, norm)`` made of them (the model-only work done once, not in
        every plan; ``norm`` is then unused).
      norm: the model's :class:`~mbrl_jax.models.dynamics.Normalizer`.
      states: ``[H, S']`` raw state history, newest (``s_t``) first.
      past_actions: ``[H-1, A]`` raw PWMs ``a_{t-1} .. a_{t-H+1}``, newest first.
      offset: ``[S]`` raw disturbance added to every predicted step's state (the controller's
        online estimate of the model's one-step residual, ``planner.offset_rate``), or ``None``
        (no offset: the rollout is then exactly the model's).
    """

    params: Any
    norm: Normalizer
    states: jax.Array
    past_actions: jax.Array
    offset: jax.Array | None = None


# vmap ``in_axes`` for a ModelProblem batched over states, shared model
BATCHED_PROBLEM_AXES = ModelProblem(params=None, norm=None, states=0, past_actions=0, offset=0)


class PreparedModel(NamedTuple):
    """A model rewritten for one rollout's plans (a pytree; from :attr:`Rollout.prepare`).

    Attributes:
      xla: the folded, padded :class:`~mbrl_jax.models.propagation.FusedModel` of the scan.
      kernel: the fused kernel's :class:`~mbrl_jax.planning.fused.KernelModel`, or ``None``
        where the rollout does not use the kernel.
    """

    xla: FusedModel
    kernel: Any = None


class Rollout(NamedTuple):
    """Pure rollout functions; build with :func:`make_rollout`.

    Attributes:
      score: ``(problem, actions [N, T, A] or [N, 1, A], key) -> [N]`` mean cost over particles.
      trajectories: same arguments ``-> [P, N, T, S]`` predicted raw states ``s_1..s_T``.
      propagator: the model step.
      horizon: T.
      prepare: ``(params, norm) -> PreparedModel``, the model-only part of every plan (folding
        the normaliser, padding, blocking and casting the weights); a problem carrying its result
        as ``params`` skips that work in each plan: fewer kernels a control step. Call it again
        after retraining.
      predict: ``(problem, action [A]) -> [S]`` the ensemble's mean one-step prediction of the
        raw next state for ``action`` applied after the problem's history (``problem.offset``
        is not added: this is the model's own prediction, whose residual the offset estimates).
    """

    score: Callable
    trajectories: Callable
    propagator: Propagator
    horizon: int
    prepare: Callable | None = None
    predict: Callable | None = None


def make_rollout(
    model: DynamicsModel | DynamicsSpec,
    cost: Cost,
    horizon: int,
    propagation: str = "mean",
    num_particles: int | None = None,
    deterministic: bool = False,
    precision: str = "float32",
    backend: str = "xla",
    chunk: int = -1,
    devices: int = 1,
) -> Rollout:
    """Builds the scan-over-horizon rollout of ``model`` under ``cost``.

    Composes :func:`make_propagate` (one chunk of candidates), :func:`chunked` (``lax.map`` over
    chunks of them), the fused kernel where it applies (:func:`_kernel_score`) and
    :func:`split_candidates` (the candidates over devices).

    Args:
      model: the dynamics model (or its spec); its weights come in through each call's problem.
      cost: stage/terminal cost on raw states (:mod:`mbrl_jax.planning.costs`).
      horizon: T model steps.
      propagation, num_particles, deterministic, precision: see
        :func:`mbrl_jax.models.propagation.make_propagator`.
      backend: ``xla`` (this module's scan), ``pallas`` (the fused kernel of
        :mod:`mbrl_jax.planning.fused`, propagation ``mean`` with a quadratic state cost), or
        ``auto`` (``pallas`` where it applies, the default device is a GPU and the precision is
        ``bfloat16`` or ``tf32``).
      chunk: candidates per chunk of the XLA rollout (``lax.map`` over chunks, so a chunk's
        activations stay in cache; 10-20% faster on a 2-core CPU); ``0``: all at once; ``-1``:
        ``5000 / (P·devices)`` on a CPU (W on one device: 1000 candidates, 14% faster than 500 in
        bf16; on two: 500 each, 250-1250 within noise), all at once elsewhere. Chunks are made
        equal (the count rounded up, the size spread evenly).
      devices: split the candidates of each ``score`` call over this many local devices of the
        default backend with ``shard_map`` (``0``: all; ``1``: no split); the model and history
        are replicated, each device scores ``ceil(N / devices)`` candidates (the last one padded)
        with its own fold of the key. On a 2-core CPU with two virtual devices
        (:func:`mbrl_jax.experiment.sharding.use_cpu_devices`) a plan of W in bf16 takes
        110-120 ms against 159 ms on one device (benchmarks/RESULTS.md): XLA:CPU runs each
        elementwise fusion on one thread, one device per core runs two.
    """
    if backend not in ("auto", "xla", "pallas"):
        raise ValueError(f"unknown backend '{backend}'; known: ['auto', 'pallas', 'xla']")
    spec = model.spec if isinstance(model, DynamicsModel) else model
    prop = make_propagator(spec, propagation, num_particles, deterministic, precision)
    t_len = int(horizon)
    if t_len < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    propagate = make_propagate(spec, prop, cost, t_len)

    def score_all(problem: ModelProblem, actions, key):
        return propagate(problem, actions, key, collect=False)[0]

    n_dev = num_devices(devices)
    score = chunked(score_all, _chunk_size(chunk, prop.particles, n_dev))
    kernel = None
    # ``auto`` leaves fp32 to the scan: fp32 dots at HIGHEST are three TF32 products in Triton
    # (the fp32 kernel of W does not compile within 600 s offline, nor fit the H100's shared
    # memory)
    auto = backend == "auto" and jax.default_backend() == "gpu" and precision != "float32"
    use_kernel = backend == "pallas" or auto
    if use_kernel and fused.supports(spec, cost, prop.mode):
        kernel = fused.make_fused_score(
            spec, cost, t_len, precision=precision, interpret=jax.default_backend() != "gpu"
        )
        score = _kernel_score(kernel)
    elif backend == "pallas":
        raise ValueError("backend 'pallas' needs propagation 'mean' and a quadratic state cost")
    if n_dev > 1:
        score = split_candidates(score, n_dev)

    def trajectories(problem: ModelProblem, actions, key):
        ys = propagate(problem, actions, key, collect=True)[1]  # [T, P, N, S]
        return jnp.transpose(ys, (1, 2, 0, 3))

    def prepare(params, norm) -> PreparedModel:
        if isinstance(params, PreparedModel):
            return params
        km = kernel.prepare_model(params, norm) if kernel is not None else None
        return PreparedModel(xla=_xla_model(spec, params, norm), kernel=km)

    predict = make_predict(spec, precision)
    return Rollout(score, trajectories, prop, t_len, prepare, predict)


def _xla_model(spec: DynamicsSpec, params, norm) -> FusedModel:
    """The scan's model: normaliser folded in, hidden widths padded to :data:`HIDDEN_MULTIPLE`."""
    return pad_hidden(fuse(spec, params, norm), HIDDEN_MULTIPLE)


def _problem_model(spec: DynamicsSpec, problem: ModelProblem) -> FusedModel:
    """The :class:`FusedModel` of ``problem.params``: prepared already, or made here."""
    given = problem.params
    return given.xla if isinstance(given, PreparedModel) else _xla_model(spec, given, problem.norm)


def make_propagate(spec: DynamicsSpec, prop: Propagator, cost: Cost, horizon: int) -> Callable:
    """The XLA rollout of one chunk of candidates: all at once, ``lax.scan`` over the horizon.

    Args:
      spec: the model's spec.
      prop: the model step (:func:`~mbrl_jax.models.propagation.make_propagator`).
      cost: stage/terminal (and optional transition) cost on raw states.
      horizon: T.

    Returns:
      ``propagate(problem, actions [N, T, A] or [N, 1, A], key, collect) -> (costs [N],
      states [T, P, N, S] or None)``: the mean cost over particles and, with ``collect``, the
      predicted raw states ``s_1..s_T``.
    """
    h, s, sx, a_dim = spec.history, spec.state_dim, spec.in_state_dim, spec.action_dim
    p, t_len = prop.particles, horizon

    def propagate(problem: ModelProblem, actions, key, collect: bool):
        fm = _problem_model(spec, problem)
        n, t_in, _ = actions.shape
        if t_in not in (1, t_len):
            raise ValueError(f"actions must be [N, {t_len}, A] or [N, 1, A], got {actions.shape}")
        s0 = normalize_states(fm, problem.states).reshape(-1)
        s_hist = jnp.broadcast_to(s0, (p, n, h * sx))
        past = normalize_actions(fm, problem.past_actions).reshape(-1)
        a_prev = jnp.broadcast_to(past, (n, (h - 1) * a_dim))
        a_norm = normalize_actions(fm, actions)
        keys = prop.randomness(jax.random.split(key, t_len), n)
        # the raw offset in normalised units: (raw + d - mean) / std = normalised + d / std
        d_n = None if problem.offset is None else problem.offset / fm.state_std[:s]

        def body(carry, xs, act_pre=None):
            s_hist, a_prev, acc = carry
            a_n, a_raw, k = xs
            a_hist = jnp.concatenate([a_n, a_prev], axis=-1)
            if act_pre is None and prop.uses_action_block:
                act_pre = prop.action_block(fm, a_hist)
            nxt = prop.step(fm, s_hist, a_hist, act_pre, k)
            if d_n is not None:
                nxt = nxt.at[..., :s].add(d_n.astype(nxt.dtype))
            raw = denormalize_states(fm, nxt[..., :s])
            acc = acc + cost.stage(raw, a_raw)
            if cost.transition is not None:
                acc = acc + cost.transition(denormalize_states(fm, s_hist[..., :s]), raw)
            s_hist = jnp.concatenate([nxt, s_hist[..., : (h - 1) * sx]], axis=-1)
            return (s_hist, a_hist[:, : (h - 1) * a_dim], acc), (raw if collect else None)

        carry = (s_hist, a_prev, jnp.zeros((p, n), jnp.float32))
        if t_in == t_len and t_len > 1:
            xs = (jnp.swapaxes(a_norm, 0, 1), jnp.swapaxes(actions, 0, 1), keys)
            carry, ys = jax.lax.scan(body, carry, xs)
        else:
            carry, ys = _scan_constant(body, carry, fm, prop, a_norm[:, 0], actions[:, 0], keys,
                                       h, t_len, collect)  # fmt: skip
        s_hist, _, acc = carry
        last = denormalize_states(fm, s_hist[..., :s])
        return (acc + cost.terminal(last)).mean(0), ys

    return propagate


def _scan_constant(body, carry, fm, prop, a_n, a_raw, keys, h: int, t_len: int, collect: bool):
    """The horizon scan of candidates constant over it (``[N, 1, A]``).

    ``min(H - 1, T)`` warm-up steps fill the action history with the candidate; the rest scan
    with the first-layer action block ``W_a · [a, ..., a]`` hoisted out of the loop.

    Args:
      body: the scan step ``(carry, (a_n [N, A], a_raw [N, A], key), act_pre) -> (carry, y)``.
      carry: the initial carry. fm: the scan's model. prop: the model step.
      a_n, a_raw: ``[N, A]`` the candidates, normalised and raw.
      keys: the per-step randomness (leading axis T). h: history H. t_len: T.
      collect: concatenate the steps' outputs (``[T, ...]``) or return ``None``.

    Returns:
      ``(carry, ys)`` as :func:`jax.lax.scan` over all T steps.
    """
    warm = min(h - 1, t_len)
    ys = []
    if warm:
        ks = jax.tree.map(lambda x: x[:warm], keys)
        carry, y = jax.lax.scan(lambda c, k: body(c, (a_n, a_raw, k)), carry, ks)
        ys.append(y)
    if t_len > warm:
        a_full = jnp.tile(a_n, (1, h))
        pre = prop.action_block(fm, a_full) if prop.uses_action_block else None
        ks = jax.tree.map(lambda x: x[warm:], keys)
        carry, y = jax.lax.scan(lambda c, k: body(c, (a_n, a_raw, k), pre), carry, ks)
        ys.append(y)
    return carry, (jnp.concatenate(ys, axis=0) if collect else None)


def _chunk_size(chunk: int, particles: int, n_dev: int) -> int:
    """Candidates per chunk: ``chunk``, or for ``-1`` 5000 rows per device on a CPU (else 0)."""
    if chunk >= 0:
        return chunk
    cpu_rows = 5000  # rows (candidates x particles) per chunk on a CPU; measured best on W
    return max(1, cpu_rows // (particles * n_dev)) if jax.default_backend() == "cpu" else 0


def chunked(score: Callable, chunk: int) -> Callable:
    """``score`` over equal chunks of at most ``chunk`` candidates (``lax.map``; 0: no chunks).

    Args:
      score: ``(problem, actions [n, ...], key) -> [n]``.
      chunk: the most candidates per call of ``score``; ``N`` candidates go in
        ``m = ceil(N / chunk)`` chunks of ``ceil(N / m)`` (the last padded with its last
        candidate; 2500 candidates in 3 x 834, not 3 x 1000), each with its own split of the key.

    Returns:
      ``(problem, actions [N, ...], key) -> [N]``.
    """

    def score_chunked(problem: ModelProblem, actions, key):
        n = actions.shape[0]
        if not chunk or n <= chunk:
            return score(problem, actions, key)
        m = -(-n // chunk)
        cc = -(-n // m)
        parts = _pad_rows(actions, m * cc).reshape(m, cc, *actions.shape[1:])
        keys = jax.random.split(key, m)
        out = jax.lax.map(lambda xs: score(problem, *xs), (parts, keys))
        return out.reshape(-1)[:n]

    return score_chunked


def _kernel_score(kernel) -> Callable:
    """The fused kernel's ``score``, taking a problem whose params may be a :class:`PreparedModel`.

    Raises (when called): ``ValueError`` for a prepared model without kernel operands, or a
    problem with an offset (the kernel adds none).
    """

    def score(problem: ModelProblem, actions, key):
        given = problem.params
        if isinstance(given, PreparedModel):
            if given.kernel is None:
                raise ValueError("this PreparedModel has no kernel operands: make it with the"
                                 " prepare of the rollout that scores it")  # fmt: skip
            problem = problem._replace(params=given.kernel)
        if problem.offset is not None:
            raise ValueError("the fused kernel (backend 'pallas') adds no offset: set "
                             "planner.backend=xla with planner.offset_rate > 0")  # fmt: skip
        return kernel(problem, actions, key)

    return score


def make_predict(spec: DynamicsSpec, precision: str = "float32") -> Callable:
    """The ensemble's mean one-step prediction (:attr:`Rollout.predict`).

    Returns:
      ``predict(problem, action [A]) -> [S]`` the mean over members of the raw next state for
      ``action`` applied after the problem's history (``problem.offset`` is not added).
    """
    h, s, sx = spec.history, spec.state_dim, spec.in_state_dim
    mean_prop = make_propagator(spec, "mean", precision=precision)

    def predict(problem: ModelProblem, action):
        fm = _problem_model(spec, problem)
        s_n = normalize_states(fm, problem.states).reshape(-1)
        s_hist = jnp.broadcast_to(s_n, (mean_prop.particles, 1, h * sx))
        a_all = jnp.concatenate([action[None], problem.past_actions], axis=0)
        a_hist = normalize_actions(fm, a_all).reshape(1, -1)
        pre = mean_prop.action_block(fm, a_hist) if mean_prop.uses_action_block else None
        nxt = mean_prop.step(fm, s_hist, a_hist, pre, None)  # [E, 1, S']
        return denormalize_states(fm, nxt[:, 0, :s]).mean(0)

    return predict


AXIS = "candidates"


def _pad_rows(actions, rows: int):
    """``actions`` padded to ``rows`` along axis 0 by repeating its last candidate."""
    extra = rows - actions.shape[0]
    if extra <= 0:
        return actions
    return jnp.concatenate([actions, jnp.broadcast_to(actions[-1:], (extra, *actions.shape[1:]))])


def num_devices(devices: int) -> int:
    """The local devices a plan of ``planner.devices = devices`` is split over (0: all of them);
    raises ``ValueError`` naming what this process has when there are not so many."""
    have = jax.local_device_count()
    if devices < 0 or devices > have:
        raise ValueError(
            f"devices={devices}: this process has {have} local {jax.default_backend()} device(s)"
            " (0 = all; on a CPU, mbrl_jax.experiment.sharding.use_cpu_devices(n) before any"
            " JAX work makes n virtual ones)"
        )
    return devices or have


def split_candidates(score: Callable, n_dev: int) -> Callable:
    """``score`` with its candidates split over ``n_dev`` local devices (``shard_map``).

    Args:
      score: ``(problem, actions [n, ...], key) -> [n]``.
      n_dev: devices; each scores ``ceil(N / n_dev)`` candidates (the last padded with its last
        candidate) with ``fold_in(key, device index)``; the problem is replicated.

    Returns:
      ``(problem, actions [N, ...], key) -> [N]``.
    """
    mesh = Mesh(np.array(jax.local_devices()[:n_dev]), (AXIS,))

    def local(problem, actions, key):
        return score(problem, actions, jax.random.fold_in(key, jax.lax.axis_index(AXIS)))

    split = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(PartitionSpec(), PartitionSpec(AXIS), PartitionSpec()),
        out_specs=PartitionSpec(AXIS),
        check_vma=False,
    )

    def sharded(problem: ModelProblem, actions, key):
        n = actions.shape[0]
        return split(problem, _pad_rows(actions, -(-n // n_dev) * n_dev), key)[:n]

    return sharded
