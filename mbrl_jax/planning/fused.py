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
* the output layer is the folded mean head of :func:`mbrl_jax.models.propagation.fuse`, giving
  the next normalised state directly; the cost is the quadratic state form
  ``Σ_j w_j s_j²`` of :class:`~mbrl_jax.planning.costs.Cost` on raw states.

Use it through :func:`mbrl_jax.planning.rollout.make_rollout` with ``backend='pallas'`` (or
``'auto'`` on a GPU). ``interpret=True`` runs the same kernel on any backend (slowly), for tests.
"""

from __future__ import annotations

import contextlib
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.models.ensemble import ACTIVATIONS
from mbrl_jax.models.propagation import fuse, normalize_actions, normalize_states
from mbrl_jax.planning.costs import Cost

KERNEL_PRECISIONS = ("bfloat16", "tf32", "float32")
# launch shape: rows per program, Triton warps and pipeline stages, blocks and loop: the lowest
# device time of ``benchmarks/fused_tune.py --breakdown`` on one H100 in bf16 (W's score:
# 64x4x1x2xbloop 0.442 ms, 64x4x1x4xnloop 0.488 ms; the resident-weight ``fori`` shape does not
# compile within 45 s; benchmarks/RESULTS.md). A dict so a benchmark can retune it for a run.
LOOPS = ("fori", "stream", "unroll", "nloop", "bloop", "cat")
# how the kernel evaluates swish: ``exp`` as ``x / (1 + exp(-x))`` (two MUFU ops an element:
# ex2 and rcp), ``tanh`` as ``h + h·tanh(h)``, ``h = x/2``, with PTX ``tanh.approx.f32`` (one),
# ``tanh2`` the same with ``tanh.approx.bf16x2`` (two elements per op). See :func:`_swish`.
ACTS = ("exp", "tanh", "tanh2")
TILE = {
    "block_rows": 64,
    "num_warps": 4,
    "num_stages": 1,
    "split": 2,
    "loop": "bloop",
    "act": "exp",
}


def _pow2(n: int, lo: int = 16) -> int:
    return max(lo, 1 << (max(int(n), 1) - 1).bit_length())


def _pad(x, shape):
    return jnp.pad(x, [(0, s - d) for d, s in zip(x.shape, shape, strict=True)])


def _join(tiles, stack=jnp.stack):
    """``[R, C]`` tiles (a power of two of them) -> one ``[R, n·C]`` by pairwise stacking along a
    new last axis, the one concatenation Triton has (``tt.join``); columns come out interleaved.
    ``stack=np.stack`` on index tiles gives that column order (see :func:`_join_perm`)."""
    while len(tiles) > 1:
        tiles = [stack([tiles[i], tiles[i + 1]], axis=-1) for i in range(0, len(tiles), 2)]
    x = tiles[0]
    return x.reshape(x.shape[0], -1)


def _join_perm(n: int, width: int):
    """Column ``j`` of ``_join`` of ``n`` tiles of ``width`` holds column ``perm[j]`` of their
    plain concatenation (``[int]``, length ``n·width``)."""
    import numpy as np

    return _join([np.arange(width)[None, :] + k * width for k in range(n)], np.stack)[0]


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


def make_fused_score(
    spec: DynamicsSpec,
    cost: Cost,
    horizon: int,
    precision: str = "bfloat16",
    block_rows: int | None = None,
    num_warps: int | None = None,
    num_stages: int | None = None,
    interpret: bool = False,
    split: int | None = None,
    loop: str | None = None,
    act: str | None = None,
):
    """``score(problem, actions [N, T|1, A], key) -> [N]`` through the fused kernel.

    Same contract as :attr:`mbrl_jax.planning.rollout.Rollout.score` with propagation ``mean``.
    ``precision``: matmul operands in bf16 (fp32 accumulation), tf32, or fp32. Launch shape
    arguments left ``None`` come from :data:`TILE`:

    * ``block_rows``, ``num_warps``, ``num_stages``: rows per program and Triton's launch shape;
    * ``split``: every hidden width is cut into ``split`` feature blocks, so each matmul is
      ``split²`` dots of ``[rows, F/split]·[F/split, F/split]``: smaller on-chip operands (a whole
      250x250 layer does not fit in shared memory next to its activations);
    * ``loop``: ``unroll`` writes all T steps out, ``fori`` runs them as a loop in the kernel
      (small code); in both, Triton hoists the weight loads and keeps all weights resident in
      shared memory (~176 KB in bf16 for 2x256). ``stream`` keeps the loads inside the loop
      (weights re-read from L2 every step), so shared memory holds only the blocks in use.
      ``nloop`` runs T as ``fori`` and, inside each step, the last hidden layer and the output
      head as a loop over ``split`` column blocks of that layer (``y += act(x W[:, q]) Wmu[q]``):
      its weight (the largest, 128 KB in bf16) is never resident, only one ``[F, F/split]``
      block is on chip at a time; the other layers are not blocked.
      ``bloop`` is ``nloop`` with every layer in ``split`` blocks (activations kept as bf16
      blocks), so no ``[rows, F]`` f32 tile is live at once: ``nloop`` needs 255 registers and
      spills at 64x4 (ptxas, sm_90a).
      ``cat`` is ``bloop`` with whole operands: the state lags are joined into one
      ``[rows, H·16]`` tile (one K=64 dot instead of H dots of K=16) and each layer's bf16 blocks
      into one ``[rows, F]`` tile (one K=F dot per output block instead of ``split`` dots), so
      far fewer serialised ``wgmma`` + wait pairs per step; the join interleaves columns, which
      the weights' rows are permuted for in ``prepare``.
    * ``act``: how swish is evaluated, one of :data:`ACTS` (see :func:`_swish`); other
      activations ignore it.
    """
    block_rows = TILE["block_rows"] if block_rows is None else block_rows
    num_warps = TILE["num_warps"] if num_warps is None else num_warps
    num_stages = TILE["num_stages"] if num_stages is None else num_stages
    split_given = split is not None
    split = int(split) if split_given else TILE["split"]
    loop = TILE["loop"] if loop is None else loop
    act_impl = TILE["act"] if act is None else act
    if act_impl not in ACTS:
        raise ValueError(f"unknown act '{act_impl}'; known: {list(ACTS)}")
    if cost.state_weights is None or cost.transition is not None:
        raise ValueError("the fused kernel needs a cost with quadratic state_weights")
    if precision not in KERNEL_PRECISIONS:
        raise ValueError(f"unknown precision '{precision}'; known: {list(KERNEL_PRECISIONS)}")
    if loop not in LOOPS:
        raise ValueError(f"unknown loop '{loop}'; known: {list(LOOPS)}")
    e, h, s, sx, a = (
        spec.num_members,
        spec.history,
        spec.state_dim,
        spec.in_state_dim,
        spec.action_dim,
    )
    t_len, tm = int(horizon), int(block_rows)
    sp, ap, hp = _pow2(sx), _pow2(a), _pow2(h, 1)
    widths = [_pow2(w) for w in spec.hidden]
    if not split_given:  # the tuned default, halved until it fits a small model's widths
        while split > 1 and any(w % split or w // split < 16 for w in widths):
            split //= 2
    nloop = loop == "nloop" and len(widths) >= 2  # with one hidden layer: same as ``fori``
    cat = loop == "cat"
    bloop = (loop == "bloop" or cat) and len(widths) >= 2
    nb = split if nloop else 1  # column blocks of the last hidden layer, looped in the kernel
    if nloop:
        if split < 1 or widths[-1] % split or widths[-1] // split < 16:
            raise ValueError(f"split={split} must divide {widths[-1]} into blocks of ≥ 16")
        split = 1
    if split < 1 or any(w % split or w // split < 16 for w in widths):
        raise ValueError(f"split={split} must divide every padded width {widths} into ≥ 16")
    chunks = [w // split for w in widths]
    cd = jnp.bfloat16 if precision == "bfloat16" else jnp.float32
    prec = jax.lax.Precision.HIGHEST if precision == "float32" else jax.lax.Precision.DEFAULT
    act = ACTIVATIONS[spec.activation]
    if spec.activation == "swish":  # x σ(x) written out: Triton lowers exp, division, tanh
        act = _swish(act_impl, interpret)
    n_hidden = len(widths)
    tw = 1.0 + cost.terminal_weight
    blocks = range(split)
    cb = widths[-1] // nb

    def dot(x, w):
        return jnp.dot(x.astype(cd), w, preferred_element_type=jnp.float32, precision=prec)

    def kernel(const, a_ref, wa_ref, ab_ref, s0_ref, ws_ref, *refs):
        hid = refs[: 2 * (n_hidden - 1)]
        wmu_ref, bmu_ref, vec_ref, zero_ref, o_ref = refs[2 * (n_hidden - 1) :]
        delta, mean, std, cw = (vec_ref[i] for i in range(4))

        def step(t, j, carry, step_w, z=0, za=0):
            """One model step for the tile; ``j = min(t, H-1)`` picks the warm-up weights.

            ``z``: an index offset that is 0 at run time but opaque to the compiler (``stream``),
            so the weight loads stay inside the loop instead of being hoisted into shared memory.
            ``za`` (``bloop``): the same for the first layer's action weights and bias only, so
            their loop-invariant products (``[rows, F]`` f32) are not hoisted into registers.
            """
            s_lags, a_lags, total = carry
            if not const:
                a_lags = (a_ref[t], *a_lags[:-1])
            if cat:
                return step_cat(j, s_lags, a_lags, total, step_w, z, za)

            def first(q):
                """Block ``q`` of the first layer's activations, written out block by block."""
                if const:
                    v = dot(a_ref[...], wa_ref[j + z + za, q]) + ab_ref[j + za, q][None, :]
                else:
                    v = ab_ref[j + za, q][None, :]
                    for k in range(h):
                        v = v + dot(a_lags[k], wa_ref[k + z + za, q])
                for k in range(h):
                    v = v + dot(s_lags[k], ws_ref[k + z, q])
                # bloop: a bf16 block at once, so one f32 [rows, F/split] tile is live at a time
                return act(v).astype(cd) if bloop else act(v)

            x = [first(q) for q in blocks]
            for i in range(n_hidden - 1 - nloop - bloop):
                w, b = hid[2 * i], hid[2 * i + 1]
                x = [
                    act(sum(dot(x[p], w[p + z, q]) for p in blocks) + b[q][None, :]) for q in blocks
                ]
            if nloop:  # last hidden layer and head, one column block of it at a time
                w, b, (xin,) = hid[-2], hid[-1], x
                xin = xin.astype(cd)

                def head(q, y):
                    cols = pl.ds(pl.multiple_of(q * cb, cb), cb)
                    hq = act(dot(xin, w[0, 0, :, cols]) + b[0, cols][None, :])
                    return y + dot(hq, wmu_ref[0, cols, :])

                y = jax.lax.fori_loop(0, nb, head, jnp.zeros((tm, sp), jnp.float32))
            elif bloop:  # last hidden layer and head looped over its output blocks q
                w, b = hid[-2], hid[-1]

                def head(q, y):
                    hq = act(sum(dot(x[p], w[p, q]) for p in blocks) + b[q][None, :])
                    return y + dot(hq, wmu_ref[q])

                y = jax.lax.fori_loop(0, split, head, jnp.zeros((tm, sp), jnp.float32))
            else:
                y = sum(dot(x[p], wmu_ref[p + z]) for p in blocks)
            new = delta[None, :] * s_lags[0] + y + bmu_ref[...][None, :]
            raw = new * std[None, :] + mean[None, :]
            total = total + step_w * jnp.sum(raw * raw * cw[None, :], axis=1)
            return (new, *s_lags[:-1]), a_lags, total

        def step_cat(j, s_lags, a_lags, total, step_w, z, za):
            """``step`` of ``cat``: joined lags, joined activation blocks, looped head."""
            xs = _join(list(s_lags))  # [rows, HP·SP]
            xa = a_ref[...] if const else _join(list(a_lags))

            def first(q):
                v = dot(xs, ws_ref[q + z]) + ab_ref[j + za, q][None, :]
                v = v + dot(xa, wa_ref[j + za, q] if const else wa_ref[q + za])
                return act(v).astype(cd)

            xb = [first(q) for q in blocks]
            if n_hidden == 1:
                y = sum(dot(xb[q], wmu_ref[q]) for q in blocks)
            else:
                x = _join(xb)
                for i in range(n_hidden - 2):
                    w, b = hid[2 * i], hid[2 * i + 1]
                    x = _join([act(dot(x, w[q]) + b[q][None, :]).astype(cd) for q in blocks])
                w, b = hid[-2], hid[-1]

                def head(q, y):
                    return y + dot(act(dot(x, w[q]) + b[q][None, :]), wmu_ref[q])

                y = jax.lax.fori_loop(0, split, head, jnp.zeros((tm, sp), jnp.float32))
            new = delta[None, :] * s_lags[0] + y + bmu_ref[...][None, :]
            raw = new * std[None, :] + mean[None, :]
            total = total + step_w * jnp.sum(raw * raw * cw[None, :], axis=1)
            return (new, *s_lags[:-1]), a_lags, total

        n_lags = hp if cat else h  # cat joins a power of two of lag tiles (extra ones: weight 0)
        s_lags = tuple(jnp.broadcast_to(s0_ref[k][None, :], (tm, sp)) for k in range(n_lags))
        a_lags = () if const else tuple(jnp.zeros((tm, ap), jnp.float32) for _ in range(n_lags))
        carry = (s_lags, a_lags, jnp.zeros((tm,), jnp.float32))
        if loop == "unroll":
            for t in range(t_len):
                carry = step(t, min(t, h - 1), carry, tw if t == t_len - 1 else 1.0)
        else:
            # warm-up steps (own weights) and the terminal step written out, a loop between
            warm = min(h - 1, t_len)
            for t in range(warm):
                carry = step(t, t, carry, tw if t == t_len - 1 else 1.0)
            if t_len > warm:
                opaque = lambda t, on: zero_ref[0] * t if on else 0
                body = lambda t, carry: step(
                    t, h - 1, carry, 1.0, opaque(t, loop == "stream"), opaque(t, bloop)
                )
                carry = jax.lax.fori_loop(warm, t_len - 1, body, carry)
                carry = step(t_len - 1, h - 1, carry, tw)
        o_ref[...] = carry[2]

    def blocked(w, rows, cols, rc):
        """``[E, ..., R, C]`` -> padded ``[E, ..., (split,) R', split, C/split]`` feature blocks."""
        w = _pad(w, (*w.shape[:-2], rows, cols * split))
        w = w.reshape(*w.shape[:-1], split, cols)
        w = jnp.moveaxis(w, -2, -3)  # [..., split, R, C/split]
        if rc:  # rows blocked too: [..., q, p, R/split, C/split] -> [..., p, q, R/s, C/s]
            w = w.reshape(*w.shape[:-2], split, rows // split, cols)
            w = jnp.swapaxes(w, -4, -3)
        return w

    def prepare_model(params, norm) -> KernelModel:
        """The model-only kernel operands (padded, folded, blocked, cast): cheap XLA ops on the
        weights, computed inside each plan's jit unless the problem carries them already."""
        fm = fuse(spec, params, norm)
        c1 = chunks[0]
        ws = fm.w_s.reshape(e, h, sx, -1)
        if cat:  # rows in the joined lags' column order: [E, split, HP·SP, F/split]
            ws = _pad(ws, (e, hp, sp, ws.shape[-1])).reshape(e, hp * sp, -1)
            ws = blocked(ws[:, _join_perm(hp, sp)], hp * sp, c1, False).astype(cd)
        else:
            ws = blocked(_pad(ws, (e, hp, sx, ws.shape[-1])), sp, c1, False).astype(cd)
        wa = fm.w_a.reshape(e, h, a, -1)
        run = [wa[:, 0]]  # constant candidates: running sum over lags, elementwise (one fusion)
        for k in range(1, h):
            run.append(run[-1] + wa[:, k])
        wa_cum = blocked(_pad(jnp.stack(run, 1), (e, hp, a, wa.shape[-1])), ap, c1, False)
        if cat:  # joined action lags: [E, split, HP·AP, F/split]
            wl = _pad(wa, (e, hp, ap, wa.shape[-1])).reshape(e, hp * ap, -1)
            wa_lag = blocked(wl[:, _join_perm(hp, ap)], hp * ap, c1, False)
        else:
            wa_lag = blocked(_pad(wa, (e, hp, a, wa.shape[-1])), ap, c1, False)
        hid = []
        for i in range(1, n_hidden):
            w, b = fm.hidden[i - 1]
            if cat:  # rows in the joined blocks' order: [E, split, F_in, F_out/split]
                w = _pad(w, (e, widths[i - 1], w.shape[-1]))[:, _join_perm(split, chunks[i - 1])]
            hid += [
                blocked(w, widths[i - 1], chunks[i], not cat).astype(cd),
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

    def prepare(problem, actions):
        """Kernel operands of one plan: the model's (``prepare_model``, unless the problem
        carries a :class:`KernelModel`) and the history's (warm-up bias, first states)."""
        km = problem.params
        if not isinstance(km, KernelModel):
            km = prepare_model(problem.params, problem.norm)
        c1 = chunks[0]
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
        ab = _pad(bias, (e, hp, widths[0])).reshape(e, hp, split, c1).astype(jnp.float32)
        const = actions.shape[1] == 1
        wa = km.wa_cum if const else km.wa_lag
        s0 = _pad(normalize_states(km, problem.states), (hp, sp))
        return km, const, wa, ab, s0, km.ws, list(km.hid), km.wmu, km.bmu, km.vec

    def score(problem, actions, key):
        del key  # propagation ``mean`` is deterministic
        n = actions.shape[0]
        npad = -(-n // tm) * tm
        fm, const, wa, ab, s0, ws, hid, wmu, bmu, vec = prepare(problem, actions)
        a_n = normalize_actions(fm, actions)
        if const:
            a_in = _pad(a_n[:, 0], (npad, ap))
            a_spec = pl.BlockSpec((tm, ap), lambda m, i: (i, 0))
        else:
            tp = _pow2(t_len, 1)
            a_in = _pad(jnp.swapaxes(a_n, 0, 1), (tp, npad, ap))
            a_spec = pl.BlockSpec((tp, tm, ap), lambda m, i: (0, i, 0))
        full = lambda x: pl.BlockSpec((None, *x.shape[1:]), lambda m, i: (m,) + (0,) * (x.ndim - 1))
        shared = lambda x: pl.BlockSpec(x.shape, lambda m, i: (0,) * x.ndim)
        zero = jnp.zeros((16,), jnp.int32)  # the opaque 0 of ``stream``
        operands = [a_in, wa, ab, s0, ws, *hid, wmu, bmu, vec, zero]
        in_specs = [a_spec, full(wa), full(ab), shared(s0), full(ws)]
        in_specs += [full(x) for x in hid] + [full(wmu), full(bmu), shared(vec), shared(zero)]
        out = pl.pallas_call(
            functools.partial(kernel, const),
            out_shape=jax.ShapeDtypeStruct((e, npad), jnp.float32),
            grid=(e, npad // tm),
            in_specs=in_specs,
            out_specs=pl.BlockSpec((None, tm), lambda m, i: (m, i)),
            compiler_params=None if interpret else _compiler_params(num_warps, num_stages),
            interpret=interpret,
            name="fused_rollout",
        )(*operands)
        costs = out[:, :n].mean(0)
        if cost.action is not None:
            costs = costs + cost.action(actions).sum(-1) * (t_len if const else 1)
        return costs

    score.prepare = prepare  # the XLA part alone, for benchmarks/fused_tune.py --breakdown
    score.prepare_model = prepare_model
    return score
