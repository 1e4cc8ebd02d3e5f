"""Fused rollout kernel (Pallas, Triton backend): all T steps of a tile of rows in one launch.

Propagation ``mean`` (every candidate through every member) makes every (member, candidate)
trajectory independent for the whole horizon. One kernel program takes one member ``e`` and a
tile of ``block_rows`` candidates and runs the whole rollout with the state history, the member's
weights and the accumulated cost on chip; the only traffic to HBM is the candidates in and one
cost per row out. The XLA path (:mod:`mbrl_jax.planning.rollout`) instead writes and reads every
layer's ``[E·N, 250]`` activations at every step.

Layout (every dim padded to a power of two, as Triton needs; zero padding is exact because
``swish(0) = 0`` and padded weights are zero):

* the state history is kept as H separate ``[rows, 16]`` lag tiles and shifted by renaming, so
  the first layer is ``Σ_k s_{t-k} W_s[k]`` (no concatenation, no data movement);
* the action part of the first layer: constant candidates (the random shooter) use the
  cumulative weights ``Σ_{k≤min(t,H-1)} W_a[k]``, time-varying ones keep action lags too; the
  known past actions' contribution is folded into a per-step bias outside the kernel;
* every hidden width is cut into ``split`` feature blocks, activations are kept as bf16 blocks,
  and the last hidden layer and the output head run as an in-kernel loop over its output
  blocks (``y += act(x W[:, q]) Wmu[q]``), so no whole ``[rows, F]`` f32 tile is live at once;
* the output layer is the folded mean head of :func:`mbrl_jax.models.propagation.fuse`, giving
  the next normalised state directly; the cost is the quadratic state form
  ``Σ_j w_j s_j²`` of :class:`~mbrl_jax.planning.costs.Cost` on raw states.

The pieces (:func:`layout`, :func:`prepare_model`, :func:`plan_operands`, :func:`launch`) are
public so that ``benchmarks/fused_variants.py`` can build other in-kernel loops on them; the
library holds one loop, :func:`make_fused_score`'s, at the launch shape :class:`Tile`.

Use it through :func:`mbrl_jax.planning.rollout.make_rollout` with ``backend='pallas'`` (or
``'auto'`` on a GPU). ``interpret=True`` runs the same kernel on any backend (slowly), for tests.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.models.ensemble import ACTIVATIONS
from mbrl_jax.models.propagation import fuse, normalize_actions, normalize_states
from mbrl_jax.planning.costs import Cost

KERNEL_PRECISIONS = ("bfloat16", "tf32", "float32")
# how the kernel evaluates swish: ``exp`` as ``x / (1 + exp(-x))`` (two MUFU ops an element:
# ex2 and rcp), ``tanh`` as ``h + h·tanh(h)``, ``h = x/2``, with PTX ``tanh.approx.f32`` (one),
# ``tanh2`` the same with ``tanh.approx.bf16x2`` (two elements per op). See :func:`_swish`.
ACTS = ("exp", "tanh", "tanh2")


class Tile(NamedTuple):
    """Launch shape of the fused kernel. The default is the lowest device time of
    ``benchmarks/fused_tune.py`` on W in bf16 (one H100/H200; benchmarks/RESULTS.md, v10, v14).

    Attributes:
      block_rows: candidates per kernel program (a power of two ≥ 16).
      num_warps, num_stages: Triton's launch shape.
      split: feature blocks per hidden width (a power of two), each matmul ``split²`` dots of
        ``[rows, F/split]·[F/split, F/split]``; halved until every padded width divides into
        blocks of ≥ 16 (a small model's widths).
      act: how swish is evaluated, one of :data:`ACTS` (see :func:`_swish`); other activations
        ignore it.
    """

    block_rows: int = 64
    num_warps: int = 4
    num_stages: int = 1
    split: int = 2
    act: str = "tanh"


class Layout(NamedTuple):
    """The static sizes of one kernel build (:func:`layout`).

    Attributes:
      e, h, s, sx, a: members, history, predicted state, input state and action widths.
      t_len: horizon; tm: rows per program.
      sp, ap, hp: state, action and history padded to powers of two.
      widths: padded hidden widths; split: feature blocks per width; chunks: ``widths // split``.
      cd: matmul operand dtype; prec: matmul precision.
    """

    e: int
    h: int
    s: int
    sx: int
    a: int
    t_len: int
    tm: int
    sp: int
    ap: int
    hp: int
    widths: tuple
    split: int
    chunks: tuple
    cd: object
    prec: object


def _pow2(n: int, lo: int = 16) -> int:
    return max(lo, 1 << (max(int(n), 1) - 1).bit_length())


def _pad(x, shape):
    return jnp.pad(x, [(0, s - d) for d, s in zip(x.shape, shape, strict=True)])


def _swish(impl: str, interpret: bool):
    """Swish for the kernel body. The multi-function unit (MUFU: 16 results per clock per SM on
    Hopper) is a floor of this kernel: W needs 3 x 256 activations per row-step, so with two MUFU
    ops each (``exp``) 25,000 rows x 12 steps take ~0.12 ms on 132 SMs, more than the matmuls'
    floor. ``tanh`` needs one op, ``tanh2`` half of one; their error (``tanh.approx``: ~2^-11
    relative; bf16: 2^-8) is below the bf16 rounding of the activations that follows.
    ``interpret=True`` (no GPU) evaluates the same formula with ``jnp.tanh``."""
    if impl == "exp":
        return lambda x: x / (1.0 + jnp.exp(-x))
    from jax.experimental.pallas import triton as plgpu

    if impl == "tanh":
        tanh = jnp.tanh if interpret else plgpu.approx_tanh
    else:

        def tanh(h):
            hb = h.astype(jnp.bfloat16)
            if interpret:
                return jnp.tanh(hb.astype(jnp.float32))
            [t] = plgpu.elementwise_inline_asm(
                "tanh.approx.bf16x2 $0, $1;",
                args=[hb],
                constraints="=r,r",
                pack=2,
                result_shape_dtypes=[jax.ShapeDtypeStruct(hb.shape, jnp.bfloat16)],
            )
            return t.astype(jnp.float32)

    def swish(x):
        h = 0.5 * x
        return h + h * tanh(h)

    return swish


def cuda_target(device_kind: str = "NVIDIA H100"):
    """Context in which ``jit(f).trace(...).lower(lowering_platforms=("cuda",))`` lowers the
    kernel for ``device_kind`` on a machine without a GPU (tests, ``fused_inspect.py``).

    JAX 0.12 asks the GPU for its compute capability while lowering Pallas' Triton kernels and,
    with none, reads it from the abstract device of the context mesh; older JAX needs nothing.
    Trace inside the context, but make eager arrays outside it.
    """
    if not hasattr(jax.sharding, "AbstractDevice"):
        return contextlib.nullcontext()
    device = jax.sharding.AbstractDevice(device_kind=device_kind, num_cores=None, platform="gpu")
    return jax.sharding.use_abstract_mesh(
        jax.sharding.AbstractMesh((1,), ("x",), abstract_device=device)
    )


class KernelModel(NamedTuple):
    """The kernel's model operands, computed once per model by ``score.prepare_model(params,
    norm)`` of :func:`make_fused_score` (a pytree; a problem may carry it instead of params).

    Attributes:
      state_mean, state_std: ``[S']``; action_low, action_high: ``[A]`` (the normaliser).
      w_a: ``[E, H, A, F]`` fp32 first-layer action weights per lag (for the warm-up bias).
      b_in: ``[E, F]`` fp32 first-layer bias.
      wa_cum, wa_lag: blocked action weights, cumulative over lags (constant candidates) and
        per lag (time-varying ones), in the matmul dtype.
      ws: blocked state-lag weights; hid: ``(W, b, ...)`` blocked hidden layers;
      wmu, bmu: the folded mean head; vec: ``[4, SP]`` delta mask, state mean/std, cost weights.
    """

    state_mean: jax.Array
    state_std: jax.Array
    action_low: jax.Array
    action_high: jax.Array
    w_a: jax.Array
    b_in: jax.Array
    wa_cum: jax.Array
    wa_lag: jax.Array
    ws: jax.Array
    hid: tuple
    wmu: jax.Array
    bmu: jax.Array
    vec: jax.Array


def supports(spec: DynamicsSpec, cost: Cost, propagation: str) -> bool:
    """Whether the kernel computes this rollout (mean propagation, quadratic state cost)."""
    return (
        propagation == "mean"
        and cost.state_weights is not None
        and cost.transition is None
        and spec.history >= 1
    )


def _compiler_params(num_warps: int, num_stages: int):
    try:
        from jax.experimental.pallas import triton as plgpu

        return plgpu.CompilerParams(num_warps=num_warps, num_stages=num_stages)
    except (ImportError, AttributeError):  # pragma: no cover - older/newer Pallas
        return None


def layout(spec: DynamicsSpec, horizon: int, precision: str, tile: Tile) -> Layout:
    """The kernel's sizes for ``spec`` at ``tile``; raises on a precision, act or split the
    kernel does not have. ``tile.split`` is halved until it fits every padded width."""
    if precision not in KERNEL_PRECISIONS:
        raise ValueError(f"unknown precision '{precision}'; known: {list(KERNEL_PRECISIONS)}")
    if tile.act not in ACTS:
        raise ValueError(f"unknown act '{tile.act}'; known: {list(ACTS)}")
    split = int(tile.split)
    if split < 1 or split & (split - 1):
        raise ValueError(f"split={split} must be a power of two")
    widths = tuple(_pow2(w) for w in spec.hidden)
    while split > 1 and any(w % split or w // split < 16 for w in widths):
        split //= 2
    return Layout(
        e=spec.num_members,
        h=spec.history,
        s=spec.state_dim,
        sx=spec.in_state_dim,
        a=spec.action_dim,
        t_len=int(horizon),
        tm=int(tile.block_rows),
        sp=_pow2(spec.in_state_dim),
        ap=_pow2(spec.action_dim),
        hp=_pow2(spec.history, 1),
        widths=widths,
        split=split,
        chunks=tuple(w // split for w in widths),
        cd=jnp.bfloat16 if precision == "bfloat16" else jnp.float32,
        prec=jax.lax.Precision.HIGHEST if precision == "float32" else jax.lax.Precision.DEFAULT,
    )


def blocked(w, rows: int, cols: int, split: int, rc: bool):
    """``[E, ..., R, C]`` -> padded ``[E, ..., (split,) R', split, C/split]`` feature blocks."""
    w = _pad(w, (*w.shape[:-2], rows, cols * split))
    w = w.reshape(*w.shape[:-1], split, cols)
    w = jnp.moveaxis(w, -2, -3)  # [..., split, R, C/split]
    if rc:  # rows blocked too: [..., q, p, R/split, C/split] -> [..., p, q, R/s, C/s]
        w = w.reshape(*w.shape[:-2], split, rows // split, cols)
        w = jnp.swapaxes(w, -4, -3)
    return w


def prepare_model(lay: Layout, spec: DynamicsSpec, cost: Cost, params, norm) -> KernelModel:
    """The model-only kernel operands (padded, folded, blocked, cast): cheap XLA ops on the
    weights, computed inside each plan's jit unless the problem carries them already."""
    e, h, s, sx, a, split = lay.e, lay.h, lay.s, lay.sx, lay.a, lay.split
    hp, sp, ap, widths, chunks, cd = lay.hp, lay.sp, lay.ap, lay.widths, lay.chunks, lay.cd
    fm = fuse(spec, params, norm)
    c1 = chunks[0]
    ws = fm.w_s.reshape(e, h, sx, -1)
    ws = blocked(_pad(ws, (e, hp, sx, ws.shape[-1])), sp, c1, split, False).astype(cd)
    wa = fm.w_a.reshape(e, h, a, -1)
    run = [wa[:, 0]]  # constant candidates: running sum over lags, elementwise (one fusion)
    for k in range(1, h):
        run.append(run[-1] + wa[:, k])
    wa_cum = blocked(_pad(jnp.stack(run, 1), (e, hp, a, wa.shape[-1])), ap, c1, split, False)
    wa_lag = blocked(_pad(wa, (e, hp, a, wa.shape[-1])), ap, c1, split, False)
    hid = []
    for i in range(1, len(widths)):
        w, b = fm.hidden[i - 1]
        hid += [
            blocked(w, widths[i - 1], chunks[i], split, True).astype(cd),
            _pad(b, (e, widths[i])).reshape(e, split, chunks[i]).astype(jnp.float32),
        ]
    wmu = _pad(fm.w_mu, (e, widths[-1], sp)).reshape(e, split, chunks[-1], sp).astype(cd)
    delta = jnp.concatenate([fm.delta, jnp.ones(sx - s)])  # extra channels: carried
    vec = jnp.stack(
        [
            _pad(delta, (sp,)),
            _pad(fm.state_mean[:s], (sp,)),
            _pad(fm.state_std[:s], (sp,)),
            _pad(jnp.asarray(cost.state_weights, jnp.float32), (sp,)),
        ]
    )
    return KernelModel(
        state_mean=fm.state_mean,
        state_std=fm.state_std,
        action_low=fm.action_low,
        action_high=fm.action_high,
        w_a=wa,
        b_in=fm.b_in,
        wa_cum=wa_cum.astype(cd),
        wa_lag=wa_lag.astype(cd),
        ws=ws,
        hid=tuple(hid),
        wmu=wmu,
        bmu=_pad(fm.b_mu, (e, sp)),
        vec=vec,
    )


class PlanOperands(NamedTuple):
    """The kernel operands of one plan (:func:`plan_operands`).

    Attributes:
      km: the model's :class:`KernelModel`; const: whether the candidates are constant in time.
      wa: the first layer's action weights for ``const`` (``km.wa_cum`` or ``km.wa_lag``).
      ab: ``[E, HP, split, F/split]`` first-layer bias of each warm-up step (past actions in).
      s0: ``[HP, SP]`` the normalised state history, newest first.
    """

    km: KernelModel
    const: bool
    wa: jax.Array
    ab: jax.Array
    s0: jax.Array


def plan_operands(lay: Layout, prepare: Callable, problem, actions) -> PlanOperands:
    """The operands of one plan: the model's (``prepare(params, norm)``, unless the problem
    carries a :class:`KernelModel`) and the history's (warm-up bias, first states)."""
    e, h, a = lay.e, lay.h, lay.a
    km = problem.params
    if not isinstance(km, KernelModel):
        km = prepare(problem.params, problem.norm)
    past = normalize_actions(km, problem.past_actions)  # [H-1, A]
    # the known past actions at warm-up step j: lag k > j holds a_{j-k} = past[k-j-1]; one
    # matmul over a static [H, H, A] selection (one kernel, not one per (j, k) pair)
    bias = jnp.broadcast_to(km.b_in[:, None], (e, h, km.b_in.shape[-1]))
    if h > 1:
        sel = jnp.stack(
            [
                jnp.stack([past[k - j - 1] if k > j else jnp.zeros(a) for k in range(h)])
                for j in range(h)
            ]
        )
        bias = bias + jnp.einsum("jka,ekaf->ejf", sel, km.w_a)  # [E, H, F]
    ab = _pad(bias, (e, lay.hp, lay.widths[0])).reshape(e, lay.hp, lay.split, lay.chunks[0])
    const = actions.shape[1] == 1
    s0 = _pad(normalize_states(km, problem.states), (lay.hp, lay.sp))
    return PlanOperands(km, const, km.wa_cum if const else km.wa_lag, ab.astype(jnp.float32), s0)


def launch(kernel: Callable, lay: Layout, tile: Tile, cost: Cost, ops: PlanOperands, actions,
           interpret: bool):  # fmt: skip
    """``[N]`` costs of ``actions [N, T|1, A]``: ``kernel(const, *refs)`` over the grid
    ``(E, N / block_rows)``, averaged over members, plus the action cost outside the kernel.

    The refs, in order: actions, ``ops.wa``, ``ops.ab``, ``ops.s0``, ``km.ws``, the hidden
    ``(W, b)`` pairs, ``km.wmu``, ``km.bmu``, ``km.vec``, an opaque int32 zero, the output.
    """
    tm, ap, t_len, e, km = lay.tm, lay.ap, lay.t_len, lay.e, ops.km
    n = actions.shape[0]
    npad = -(-n // tm) * tm
    a_n = normalize_actions(km, actions)
    if ops.const:
        a_in = _pad(a_n[:, 0], (npad, ap))
        a_spec = pl.BlockSpec((tm, ap), lambda m, i: (i, 0))
    else:
        tp = _pow2(t_len, 1)
        a_in = _pad(jnp.swapaxes(a_n, 0, 1), (tp, npad, ap))
        a_spec = pl.BlockSpec((tp, tm, ap), lambda m, i: (0, i, 0))
    full = lambda x: pl.BlockSpec((None, *x.shape[1:]), lambda m, i: (m,) + (0,) * (x.ndim - 1))
    shared = lambda x: pl.BlockSpec(x.shape, lambda m, i: (0,) * x.ndim)
    zero = jnp.zeros((16,), jnp.int32)  # an index offset opaque to the compiler
    hid = list(km.hid)
    operands = [a_in, ops.wa, ops.ab, ops.s0, km.ws, *hid, km.wmu, km.bmu, km.vec, zero]
    in_specs = [a_spec, full(ops.wa), full(ops.ab), shared(ops.s0), full(km.ws)]
    in_specs += [full(x) for x in hid] + [full(km.wmu), full(km.bmu), shared(km.vec), shared(zero)]
    out = pl.pallas_call(
        functools.partial(kernel, ops.const),
        out_shape=jax.ShapeDtypeStruct((e, npad), jnp.float32),
        grid=(e, npad // tm),
        in_specs=in_specs,
        out_specs=pl.BlockSpec((None, tm), lambda m, i: (m, i)),
        compiler_params=None if interpret else _compiler_params(tile.num_warps, tile.num_stages),
        interpret=interpret,
        name="fused_rollout",
    )(*operands)
    costs = out[:, :n].mean(0)
    if cost.action is not None:
        costs = costs + cost.action(actions).sum(-1) * (t_len if ops.const else 1)
    return costs


def activation(spec: DynamicsSpec, act: str, interpret: bool):
    """The kernel's activation function: ``spec``'s, swish in the form ``act``."""
    if spec.activation == "swish":  # x σ(x) written out: Triton lowers exp, division, tanh
        return _swish(act, interpret)
    return ACTIVATIONS[spec.activation]


def layout_dot(lay: Layout) -> Callable:
    """``dot(x, w)``: ``x`` cast to the layout's compute dtype, f32 accumulation, its precision."""

    def dot(x, w):
        return jnp.dot(x.astype(lay.cd), w, preferred_element_type=jnp.float32, precision=lay.prec)

    return dot


def kernel_refs(refs: tuple, n_hidden: int):
    """The kernel's refs after ``a, wa, ab, s0, ws``: ``(hidden [(w, b)...] flat, wmu, bmu,
    vec, zero, out)`` (:func:`launch`'s operand order)."""
    hid = refs[: 2 * (n_hidden - 1)]
    return (hid, *refs[2 * (n_hidden - 1) :])


def _kernel(lay: Layout, cost: Cost, act: Callable):
    """The kernel body of :func:`make_fused_score`: ``kernel(const, *refs)`` for :func:`launch`.

    The first H-1 (warm-up) steps and the terminal step are written out, the steps between run
    as a ``fori_loop``. With two or more hidden layers each layer is kept in ``split`` bf16
    blocks and the last hidden layer and the head loop over its output blocks; the first
    layer's action weights and bias are read at an opaque index inside the loop, so their
    loop-invariant products (``[rows, F]`` f32) are not hoisted into registers.
    """
    h, t_len, tm, sp, cd = lay.h, lay.t_len, lay.tm, lay.sp, lay.cd
    n_hidden = len(lay.widths)
    blocks = range(lay.split)
    bloop = n_hidden >= 2  # with one hidden layer: a plain loop over the blocks
    tw = 1.0 + cost.terminal_weight
    dot = layout_dot(lay)

    def kernel(const, a_ref, wa_ref, ab_ref, s0_ref, ws_ref, *refs):
        hid, wmu_ref, bmu_ref, vec_ref, zero_ref, o_ref = kernel_refs(refs, n_hidden)
        delta, mean, std, cw = (vec_ref[i] for i in range(4))

        def step(t, j, carry, step_w, za=0):
            """One model step for the tile; ``j = min(t, H-1)`` picks the warm-up weights;
            ``za``: 0 at run time, opaque to the compiler inside the loop."""
            s_lags, a_lags, total = carry
            if not const:
                a_lags = (a_ref[t], *a_lags[:-1])

            def first(q):
                """Block ``q`` of the first layer's activations, written out block by block."""
                if const:
                    v = dot(a_ref[...], wa_ref[j + za, q]) + ab_ref[j + za, q][None, :]
                else:
                    v = ab_ref[j + za, q][None, :]
                    for k in range(h):
                        v = v + dot(a_lags[k], wa_ref[k + za, q])
                for k in range(h):
                    v = v + dot(s_lags[k], ws_ref[k, q])
                # a bf16 block at once, so one f32 [rows, F/split] tile is live at a time
                return act(v).astype(cd) if bloop else act(v)

            x = [first(q) for q in blocks]
            for i in range(n_hidden - 1 - bloop):
                w, b = hid[2 * i], hid[2 * i + 1]
                x = [act(sum(dot(x[p], w[p, q]) for p in blocks) + b[q][None, :]) for q in blocks]
            if bloop:  # last hidden layer and head looped over its output blocks q
                w, b = hid[-2], hid[-1]

                def head(q, y):
                    hq = act(sum(dot(x[p], w[p, q]) for p in blocks) + b[q][None, :])
                    return y + dot(hq, wmu_ref[q])

                y = jax.lax.fori_loop(0, lay.split, head, jnp.zeros((tm, sp), jnp.float32))
            else:
                y = sum(dot(x[p], wmu_ref[p]) for p in blocks)
            new = delta[None, :] * s_lags[0] + y + bmu_ref[...][None, :]
            raw = new * std[None, :] + mean[None, :]
            total = total + step_w * jnp.sum(raw * raw * cw[None, :], axis=1)
            return (new, *s_lags[:-1]), a_lags, total

        s_lags = tuple(jnp.broadcast_to(s0_ref[k][None, :], (tm, sp)) for k in range(h))
        a_lags = () if const else tuple(jnp.zeros((tm, lay.ap), jnp.float32) for _ in range(h))
        carry = (s_lags, a_lags, jnp.zeros((tm,), jnp.float32))
        warm = min(h - 1, t_len)
        for t in range(warm):
            carry = step(t, t, carry, tw if t == t_len - 1 else 1.0)
        if t_len > warm:
            za = (lambda t: zero_ref[0] * t) if bloop else (lambda t: 0)
            body = lambda t, carry: step(t, h - 1, carry, 1.0, za(t))
            carry = jax.lax.fori_loop(warm, t_len - 1, body, carry)
            carry = step(t_len - 1, h - 1, carry, tw)
        o_ref[...] = carry[2]

    return kernel


def check_cost(cost: Cost) -> None:
    """Raises unless ``cost`` is the kernel's quadratic state form."""
    if cost.state_weights is None or cost.transition is not None:
        raise ValueError("the fused kernel needs a cost with quadratic state_weights")


def make_fused_score(
    spec: DynamicsSpec,
    cost: Cost,
    horizon: int,
    precision: str = "bfloat16",
    tile: Tile = Tile(),
    interpret: bool = False,
):
    """``score(problem, actions [N, T|1, A], key) -> [N]`` through the fused kernel.

    Same contract as :attr:`mbrl_jax.planning.rollout.Rollout.score` with propagation ``mean``.
    ``precision``: matmul operands in bf16 (fp32 accumulation), tf32, or fp32; ``tile``: the
    launch shape (:class:`Tile`). ``score.prepare_model(params, norm)`` computes the problem's
    :class:`KernelModel` once per model (a problem may carry it instead of params).
    """
    check_cost(cost)
    lay = layout(spec, horizon, precision, tile)
    kernel = _kernel(lay, cost, activation(spec, tile.act, interpret))
    prepare = functools.partial(prepare_model, lay, spec, cost)

    def score(problem, actions, key):
        del key  # propagation ``mean`` is deterministic
        ops = plan_operands(lay, prepare, problem, actions)
        return launch(kernel, lay, tile, cost, ops, actions, interpret)

    score.prepare_model = prepare
    return score
