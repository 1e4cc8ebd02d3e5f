"""The fused kernel's other in-kernel loops, for the launch-shape sweep (``fused_tune.py``).

The library (:mod:`mbrl_jax.planning.fused`) holds one loop, ``bloop``, at the tuned
:class:`~mbrl_jax.planning.fused.Tile`. This module builds the loops it was chosen from on the
library's pieces (:func:`~mbrl_jax.planning.fused.layout`, ``prepare_model``, ``plan_operands``,
``launch``), so every shape of the sweeps in benchmarks/RESULTS.md can still be timed:

* ``unroll`` writes all T steps out, ``fori`` runs them as a loop in the kernel (small code);
  in both, Triton hoists the weight loads and keeps all weights resident in shared memory
  (~176 KB in bf16 for 2x256);
* ``stream`` keeps the loads inside the loop (weights re-read from L2 every step, at an index
  offset opaque to the compiler), so shared memory holds only the blocks in use;
* ``nloop`` runs T as ``fori`` and, inside each step, the last hidden layer and the output head
  as a loop over ``split`` column blocks of that layer (``y += act(x W[:, q]) Wmu[q]``): its
  weight (the largest, 128 KB in bf16) is never resident; the other layers are not blocked;
* ``bloop`` is ``nloop`` with every layer in ``split`` blocks (activations kept as bf16 blocks):
  the library's loop, built by :func:`mbrl_jax.planning.fused.make_fused_score` itself;
* ``cat`` is ``bloop`` with whole operands: the state lags are joined into one ``[rows, H·16]``
  tile (one K=64 dot instead of H dots of K=16) and each layer's bf16 blocks into one
  ``[rows, F]`` tile (one K=F dot per output block instead of ``split`` dots); the join
  interleaves columns, which the weights' rows are permuted for (:func:`cat_model`).

A shape is ``rows x warps x stages x split x loop [x act]``, e.g. ``64x4x1x2xbloopxtanh``
(:func:`parse_shape`); the act defaults to ``exp``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from mbrl_jax.planning import fused
from mbrl_jax.planning.fused import Tile

LOOPS = ("fori", "stream", "unroll", "nloop", "bloop", "cat")
_library_score = fused.make_fused_score  # ``bloop``, kept before any :func:`use_tile`


class Shape(NamedTuple):
    """A launch shape of the sweep: the library's :class:`Tile` and an in-kernel loop."""

    tile: Tile
    loop: str

    def __str__(self) -> str:
        t = self.tile
        return f"{t.block_rows}x{t.num_warps}x{t.num_stages}x{t.split}x{self.loop}x{t.act}"


def parse_shape(text: str) -> Shape:
    """``rows x warps x stages x split x loop [x act]`` -> :class:`Shape` (act default ``exp``)."""
    parts = text.split("x")
    if len(parts) not in (5, 6):
        raise ValueError(f"shape '{text}' is not rows x warps x stages x split x loop [x act]")
    rows, warps, stages, split, loop = parts[:5]
    if loop not in LOOPS:
        raise ValueError(f"unknown loop '{loop}'; known: {list(LOOPS)}")
    act = parts[5] if len(parts) == 6 else "exp"
    return Shape(Tile(int(rows), int(warps), int(stages), int(split), act), loop)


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
    return _join([np.arange(width)[None, :] + k * width for k in range(n)], np.stack)[0]


def cat_model(lay: fused.Layout, km: fused.KernelModel) -> fused.KernelModel:
    """The library's :class:`KernelModel` with rows in ``cat``'s joined order: the state lags
    ``[E, split, HP·SP, F/split]``, the action lags ``[E, split, HP·AP, F/split]``, each hidden
    weight ``[E, split, F_in, F_out/split]`` (cumulative action weights and biases as they are)."""
    e, split = lay.e, lay.split

    def lags(w, width):  # [E, HP, split, width, c] -> [E, split, HP·width (joined order), c]
        w = jnp.moveaxis(w, 1, 2).reshape(e, split, lay.hp * width, -1)
        return w[:, :, _join_perm(lay.hp, width)]

    hid = list(km.hid)
    for i in range(1, len(lay.widths)):  # [E, p, q, F_in/split, c] -> [E, q, F_in (joined), c]
        w = jnp.swapaxes(hid[2 * (i - 1)], 1, 2).reshape(e, split, lay.widths[i - 1], -1)
        hid[2 * (i - 1)] = w[:, :, _join_perm(split, lay.chunks[i - 1])]
    return km._replace(ws=lags(km.ws, lay.sp), wa_lag=lags(km.wa_lag, lay.ap), hid=tuple(hid))


def make_variant_score(spec, cost, horizon, precision="bfloat16", shape="64x4x1x2xbloopxtanh",
                       interpret=False):  # fmt: skip
    """``score(problem, actions, key) -> [N]`` of the fused kernel with the loop of ``shape``
    (a :class:`Shape` or its text); ``score.prepare_model`` as the library's, and
    ``score.prepare(problem, actions)``: the XLA part alone (for ``fused_tune.py --breakdown``).
    ``bloop`` is the library's :func:`~mbrl_jax.planning.fused.make_fused_score`."""
    shape = parse_shape(shape) if isinstance(shape, str) else shape
    fused.check_cost(cost)
    tile, loop = shape
    nloop = loop == "nloop" and len(spec.hidden) >= 2  # with one hidden layer: ``fori``
    lay = fused.layout(spec, horizon, precision, tile._replace(split=1) if nloop else tile)
    nb = tile.split if nloop else 1  # column blocks of the last hidden layer, looped in-kernel
    if nloop and (lay.widths[-1] % nb or lay.widths[-1] // nb < 16):
        raise ValueError(f"split={nb} must divide {lay.widths[-1]} into blocks of ≥ 16")
    lib = fused.prepare_model
    if loop == "cat":
        prepare = lambda params, norm: cat_model(lay, lib(lay, spec, cost, params, norm))
    else:
        prepare = lambda params, norm: lib(lay, spec, cost, params, norm)
    if loop == "bloop":
        score = _library_score(spec, cost, horizon, precision, tile, interpret)
    else:
        act = fused.activation(spec, tile.act, interpret)
        kernel = _variant_kernel(lay, cost, act, loop, nb)

        def score(problem, actions, key):
            del key
            ops = fused.plan_operands(lay, prepare, problem, actions)
            return fused.launch(kernel, lay, tile, cost, ops, actions, interpret)

        score.prepare_model = prepare
    score.prepare = lambda problem, actions: fused.plan_operands(lay, prepare, problem, actions)
    return score


def _variant_kernel(lay: fused.Layout, cost, act, loop: str, nb: int):
    """The kernel body of ``loop`` (not ``bloop``): ``kernel(const, *refs)`` for
    :func:`mbrl_jax.planning.fused.launch`; ``nb``: ``nloop``'s column blocks."""
    h, t_len, tm, sp, ap, hp = lay.h, lay.t_len, lay.tm, lay.sp, lay.ap, lay.hp
    cd, split = lay.cd, lay.split
    n_hidden = len(lay.widths)
    nloop = loop == "nloop" and n_hidden >= 2
    cat = loop == "cat"
    bloop = cat and n_hidden >= 2  # cat: the first layer's action operands at an opaque index
    blocks = range(split)
    cb = lay.widths[-1] // nb
    tw = 1.0 + cost.terminal_weight
    dot = fused.layout_dot(lay)

    def kernel(const, a_ref, wa_ref, ab_ref, s0_ref, ws_ref, *refs):
        hid, wmu_ref, bmu_ref, vec_ref, zero_ref, o_ref = fused.kernel_refs(refs, n_hidden)
        delta, mean, std, cw = (vec_ref[i] for i in range(4))

        def step(t, j, carry, step_w, z=0, za=0):
            """One model step for the tile; ``j = min(t, H-1)`` picks the warm-up weights.

            ``z``: an index offset that is 0 at run time but opaque to the compiler (``stream``),
            so the weight loads stay inside the loop instead of being hoisted into shared memory.
            ``za`` (``cat``): the same for the first layer's action weights and bias only.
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
                return act(v)

            x = [first(q) for q in blocks]
            for i in range(n_hidden - 1 - nloop):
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

    return kernel


def use_tile(shape: str) -> Shape:
    """Makes every fused score built afterwards in this process (``make_rollout`` with backend
    ``pallas``, hence every planner and controller) use ``shape``; returns the parsed shape.

    A benchmark's process-wide switch: it replaces :func:`fused.make_fused_score` (the library
    has no mutable launch shape of its own)."""
    parsed = parse_shape(shape)

    def build(spec, cost, horizon, precision="bfloat16", tile=None, interpret=False):
        del tile  # the shape given here wins
        return make_variant_score(spec, cost, horizon, precision, parsed, interpret)

    fused.make_fused_score = build
    return parsed
