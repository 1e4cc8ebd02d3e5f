"""Ensemble propagation for planning: one model step for many particles, in normalised space.

Names follow mbrl-lib / PETS (Chua et al. 2018, sec. 5):

* ``ts1`` (mbrl-lib ``random_model``): every particle is handed to a random member at every step
  (a fresh balanced permutation of all rows, so each member evaluates ``P·N / E`` rows);
* ``tsinf`` (``fixed_model``): particle ``p`` of every candidate stays with member ``p // (P / E)``;
* ``expectation``: every particle goes through every member; the next state is the members' mean
  (variance: the mean of the members' variances);
* ``mean``: every candidate goes through every member, each member propagating its own
  deterministic mean trajectory (P = E); the planner averages the cost over members. This is
  workload W of the benchmarks ("every candidate through every member").

``ts1``, ``tsinf`` and ``expectation`` sample the predicted Gaussian unless ``deterministic``.

The planner never calls :meth:`DynamicsModel.predict` in its loop. :func:`fuse` rewrites the
ensemble once per plan (inside the jit, so params and normaliser stay arguments) so that a step
works on normalised histories directly: the first layer is split into its state-history and
action-history blocks (so the action block can be computed once per candidate, not per particle,
and hoisted out of the loop when candidates are constant), and the output layer is folded with the
target and state statistics so it yields the next *normalised* state with no denormalise/normalise
round trip. Only the mean head is used by deterministic modes.

Shapes: ``E`` members, ``P`` particles per candidate, ``N`` candidates, ``H`` history, ``S`` = 9
predicted dims, ``S'`` = S + extra input channels (carried forward constant), ``A`` = 4, ``F`` first
hidden width, ``L`` last hidden width. Histories are flattened newest first: ``[..., H·S']``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax.models.dynamics import DynamicsSpec, Normalizer
from mbrl_jax.models.ensemble import ACTIVATIONS, Params, member_weights, soft_clamp_logvar

PROPAGATIONS = ("ts1", "tsinf", "expectation", "mean")
PRECISIONS = ("float32", "tf32", "bfloat16")


class FusedModel(NamedTuple):
    """The ensemble rewritten for normalised rollouts (a pytree; build with :func:`fuse`).

    Attributes:
      w_s: ``[E, H·S', F]`` first-layer block of the state history.
      w_a: ``[E, H·A, F]`` first-layer block of the action history.
      b_in: ``[E, F]``.
      hidden: ``((W [E, F, F'], b [E, F']), ...)`` the remaining hidden layers.
      w_mu, b_mu: ``[E, L, S]``, ``[E, S]`` mean head folded to the next normalised state's
        non-delta part (see :func:`fuse`).
      w_lv, b_lv: ``[E, L, S]``, ``[E, S]`` raw log-variance head (normalised targets).
      max_logvar, min_logvar: ``[S]`` soft bounds.
      noise_std: ``[S]`` std of the next normalised state per unit of normalised target std.
      delta: ``[S]`` 1.0 where a dim is predicted as a change of state.
      state_mean, state_std: ``[S']``.
      action_low, action_high: ``[A]``.
    """

    w_s: jax.Array
    w_a: jax.Array
    b_in: jax.Array
    hidden: tuple
    w_mu: jax.Array
    b_mu: jax.Array
    w_lv: jax.Array
    b_lv: jax.Array
    max_logvar: jax.Array
    min_logvar: jax.Array
    noise_std: jax.Array
    delta: jax.Array
    state_mean: jax.Array
    state_std: jax.Array
    action_low: jax.Array
    action_high: jax.Array


def fuse(spec: DynamicsSpec, params: Params, norm: Normalizer) -> FusedModel:
    """Rewrites ``params``/``norm`` for :class:`Propagator` steps (cheap; call inside the jit).

    With raw next state ``s' = δ ⊙ s + y``, ``y = (h W + b) σ_y + μ_y`` (target statistics) and
    normalised states ``ŝ = (s - μ_s) / σ_s``:
    ``ŝ' = δ ⊙ ŝ + h (W σ_y / σ_s) + (b σ_y + μ_y - (1 - δ) μ_s) / σ_s``.
    """
    layers = member_weights(params)
    s, h = spec.state_dim, spec.history
    w1, b1 = layers[0]
    w_out, b_out = layers[-1]
    sd = norm.state_std[:s]
    mu = norm.state_mean[:s]
    delta = jnp.asarray(spec.delta_mask, jnp.float32)
    scale = norm.target_std / sd
    return FusedModel(
        w_s=w1[:, : h * spec.in_state_dim],
        w_a=w1[:, h * spec.in_state_dim :],
        b_in=b1,
        hidden=tuple(layers[1:-1]),
        w_mu=w_out[..., :s] * scale,
        b_mu=(b_out[..., :s] * norm.target_std + norm.target_mean - (1.0 - delta) * mu) / sd,
        w_lv=w_out[..., s:],
        b_lv=b_out[..., s:],
        max_logvar=params["max_logvar"],
        min_logvar=params["min_logvar"],
        noise_std=scale,
        delta=delta,
        state_mean=norm.state_mean,
        state_std=norm.state_std,
        action_low=norm.action_low,
        action_high=norm.action_high,
    )


def pad_hidden(fm: FusedModel, multiple: int) -> FusedModel:
    """``fm`` with every hidden width zero-padded up to a multiple of ``multiple`` (exact).

    Padded units have zero weights in and out, so their pre-activation is 0, ``swish(0) = 0``
    (and ``relu``/``tanh`` alike) and they add nothing downstream. Matmul kernels run whole
    blocks: a ``[·, 256]·[256, 256]`` bf16 product took 2.65 ms on this project's 2-core CPU where
    the ``250`` one took 3.8 ms.
    """
    up = lambda d: -(-d // multiple) * multiple
    pad = lambda x, ax, d: jnp.pad(x, [(0, d - x.shape[ax]) if i == ax else (0, 0)
                                       for i in range(x.ndim)])  # fmt: skip
    f0 = up(fm.b_in.shape[-1])
    hidden, f = [], f0
    for w, b in fm.hidden:
        g = up(b.shape[-1])
        hidden.append((pad(pad(w, 1, f), 2, g), pad(b, 1, g)))
        f = g
    return fm._replace(
        w_s=pad(fm.w_s, 2, f0),
        w_a=pad(fm.w_a, 2, f0),
        b_in=pad(fm.b_in, 1, f0),
        hidden=tuple(hidden),
        w_mu=pad(fm.w_mu, 1, f),
        w_lv=pad(fm.w_lv, 1, f),
    )


def normalize_states(fm: FusedModel, states):
    """``[..., S'] raw -> [..., S']`` normalised."""
    return (states - fm.state_mean) / fm.state_std


def denormalize_states(fm: FusedModel, states_n):
    """``[..., k]`` normalised -> raw, for the first ``k <= S'`` dims."""
    k = states_n.shape[-1]
    return states_n * fm.state_std[:k] + fm.state_mean[:k]


def normalize_actions(fm: FusedModel, actions):
    """``[..., A]`` PWMs -> min-max scaled ``[-1, 1]`` (the normaliser's scaling)."""
    return 2.0 * (actions - fm.action_low) / (fm.action_high - fm.action_low) - 1.0


def make_dot(precision: str = "float32") -> Callable:
    """An ``einsum`` with the matmul precision of ``precision`` (see :data:`PRECISIONS`).

    ``float32``: full fp32 (``Precision.HIGHEST``); ``tf32``: the backend default (TF32 tensor cores
    on NVIDIA GPUs, fp32 on CPU); ``bfloat16``: bf16 operands, fp32 accumulation.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision '{precision}'; known: {list(PRECISIONS)}")
    if precision == "bfloat16":

        def dot(eq, x, w):
            return jnp.einsum(
                eq,
                x.astype(jnp.bfloat16),
                w.astype(jnp.bfloat16),
                preferred_element_type=jnp.float32,
            )

        return dot
    prec = jax.lax.Precision.HIGHEST if precision == "float32" else jax.lax.Precision.DEFAULT
    return lambda eq, x, w: jnp.einsum(eq, x, w, precision=prec)


class Propagator(NamedTuple):
    """One model step for a ``[P, N]`` block of particles; build with :func:`make_propagator`.

    Attributes:
      mode: the propagation name.
      particles: ``P`` rows per candidate (``E`` for ``mean``).
      action_block: ``(fm, a_hist [N, H·A]) -> [E, N, F]``, the first layer's action part per
        candidate (hoist it out of the loop when the action history does not change).
      randomness: ``(keys [T], num_candidates) -> xs``, everything random the T steps need,
        drawn at once (``ts1``: all T permutations in one batched sort); leaves lead with T.
      step: ``(fm, s_hist [P, N, H·S'], a_hist [N, H·A], act_pre [E, N, F], xs_t) -> [P, N, S']``
        normalised next states (extra channels copied from ``s_hist``); ``act_pre`` must equal
        ``action_block(fm, a_hist)`` where ``uses_action_block``, else it is ignored (pass
        ``None``); ``xs_t`` is step t's slice of ``randomness``.
      uses_action_block: whether ``step`` reads ``act_pre`` (``ts1`` and one-particle-per-member
        ``mean``/``tsinf`` take the action history in their own first-layer matmul).
    """

    mode: str
    particles: int
    action_block: Callable
    step: Callable
    randomness: Callable
    uses_action_block: bool


def tanh_rational(y):
    """``tanh`` to 1e-4 (absolute) for the bf16 rollouts: Lambert's [7/6] continued fraction.

    Exact to ~1e-7 near 0, saturated to exactly ±1 from |y| ≈ 4.97 on (max error 9.6e-5, below
    the 3.9e-3 relative rounding of the bf16 activations it feeds). One division and seven
    multiply-adds: 0.33 ns an element on the 2-core CPU against XLA's ``tanh`` at 0.45; W's bf16
    plan is 11% faster with it than with ``tanh`` (101 vs 112 ms, two virtual devices, the same
    argmin; benchmarks/RESULTS.md).
    """
    y = jnp.clip(y, -5.5, 5.5)
    y2 = y * y
    n = y * (135135.0 + y2 * (17325.0 + y2 * (378.0 + y2)))
    d = 135135.0 + y2 * (62370.0 + y2 * (3150.0 + y2 * 28.0))
    return jnp.clip(n / d, -1.0, 1.0)


def make_propagator(
    spec: DynamicsSpec,
    mode: str = "mean",
    num_particles: int | None = None,
    deterministic: bool = False,
    precision: str = "float32",
) -> Propagator:
    """Builds the step of ``mode`` for ``spec`` (see the module docstring for the modes).

    Long because the four steps (``mean``/``tsinf``, ``ts1``, ``expectation``) and the ``ts1``
    randomness are closures over one trunk, activation, precision and particle count, the parts
    they share; as module-level functions each would take all six.

    Returns:
      a :class:`Propagator` (its ``step``: ``[P, N, H·S']`` histories -> ``[P, N, S']``).
    """
    if mode not in PROPAGATIONS:
        raise ValueError(f"unknown propagation '{mode}'; known: {list(PROPAGATIONS)}")
    e, s, sx = spec.num_members, spec.state_dim, spec.in_state_dim
    p = e if mode == "mean" or num_particles is None else int(num_particles)
    if mode == "expectation" and deterministic:
        p = 1  # deterministic particles of one candidate would all be identical
    if p < 1:
        raise ValueError(f"num_particles must be >= 1, got {p}")
    if mode == "tsinf" and p % e:
        raise ValueError(f"tsinf needs num_particles ({p}) to be a multiple of E ({e})")
    sample = mode != "mean" and not deterministic
    act = ACTIVATIONS[spec.activation]
    if spec.activation == "swish":  # x σ(x) = x (1 + tanh(x/2)) / 2: XLA's tanh is cheaper
        tanh = tanh_rational if precision == "bfloat16" else jnp.tanh
        act = lambda x: x * (0.5 + 0.5 * tanh(0.5 * x))
    dot = make_dot(precision)

    def trunk(fm, pre):
        x = act(pre)
        for w, b in fm.hidden:
            x = act(dot("erk,ekh->erh", x, w) + b[:, None])
        return x

    def next_state(fm, h, cur, key):
        """``h [E, R, L]``, ``cur [E, R, S']`` -> ``[E, R, S']`` (sampled where ``sample``)."""
        nxt = fm.delta * cur[..., :s] + dot("erl,els->ers", h, fm.w_mu) + fm.b_mu[:, None]
        if sample:
            lv = dot("erl,els->ers", h, fm.w_lv) + fm.b_lv[:, None]
            lv = soft_clamp_logvar(lv, fm.max_logvar, fm.min_logvar)
            eps = jax.random.normal(key, nxt.shape, nxt.dtype)
            nxt = nxt + jnp.exp(0.5 * lv) * fm.noise_std * eps
        return jnp.concatenate([nxt, cur[..., s:sx]], axis=-1)

    def action_block(fm, a_hist):
        return dot("nk,ekf->enf", a_hist, fm.w_a)

    def step_fixed(fm, s_hist, a_hist, act_pre, key):
        _, n, hs = s_hist.shape
        g = p // e
        x = s_hist.reshape(e, g, n, hs)
        if g == 1:  # plain batched matmul over members (the common case, and workload W)
            # one K = H·(S'+A) matmul over [state, action] histories instead of adding the
            # hoisted [E, N, F] action block: reading that f32 block every step costs more than
            # the matmul's 16 extra rows (CPU, W in bf16: 190 vs 221 ms); ``act_pre`` is unused
            del act_pre
            xa = jnp.broadcast_to(a_hist, (e, n, a_hist.shape[-1])).astype(s_hist.dtype)
            w_in = jnp.concatenate([fm.w_s, fm.w_a], axis=1)
            pre = dot("enk,ekf->enf", jnp.concatenate([s_hist, xa], -1), w_in)
            pre = pre + fm.b_in[:, None]
        else:
            pre = dot("egnk,ekf->egnf", x, fm.w_s) + act_pre[:, None] + fm.b_in[:, None, None]
        h = trunk(fm, pre.reshape(e, g * n, -1))
        out = next_state(fm, h, x.reshape(e, g * n, hs)[..., :sx], key)
        return out.reshape(p, n, sx)

    def randomness_ts1(keys, n):
        rows = p * n
        if rows % e:
            raise ValueError(f"ts1 needs P*N ({p}*{n}) to be a multiple of E ({e})")
        k = jax.vmap(jax.random.split)(keys)
        perm = jax.vmap(lambda kk: jax.random.permutation(kk, rows))(k[:, 0])  # [T, rows]
        inv = jax.vmap(lambda q: jnp.zeros_like(q).at[q].set(jnp.arange(rows)))(perm)
        return perm, inv, k[:, 1]

    def step_ts1(fm, s_hist, a_hist, act_pre, xs_t):
        del act_pre
        perm, inv, k_noise = xs_t
        _, n, hs = s_hist.shape
        rows = p * n
        xs = s_hist.reshape(rows, hs)[perm].reshape(e, rows // e, hs)
        xa = a_hist[perm % n].reshape(e, rows // e, -1)
        pre = dot("erk,ekf->erf", xs, fm.w_s) + dot("erk,ekf->erf", xa, fm.w_a)
        h = trunk(fm, pre + fm.b_in[:, None])
        out = next_state(fm, h, xs[..., :sx], k_noise).reshape(rows, sx)
        return out[inv].reshape(p, n, sx)

    def step_expectation(fm, s_hist, a_hist, act_pre, key):
        del a_hist
        _, n, hs = s_hist.shape
        pre = dot("pnk,ekf->epnf", s_hist, fm.w_s) + act_pre[:, None] + fm.b_in[:, None, None]
        h = trunk(fm, pre.reshape(e, p * n, -1))
        cur = s_hist.reshape(p * n, hs)[:, :s]
        mu = fm.delta * cur + dot("erl,els->ers", h, fm.w_mu).mean(0) + fm.b_mu.mean(0)
        if sample:
            lv = dot("erl,els->ers", h, fm.w_lv) + fm.b_lv[:, None]
            var = jnp.exp(soft_clamp_logvar(lv, fm.max_logvar, fm.min_logvar)).mean(0)
            mu = mu + jnp.sqrt(var) * fm.noise_std * jax.random.normal(key, mu.shape, mu.dtype)
        out = jnp.concatenate([mu, s_hist.reshape(p * n, hs)[:, s:sx]], axis=-1)
        return out.reshape(p, n, sx)

    step = {"mean": step_fixed, "tsinf": step_fixed, "ts1": step_ts1}.get(mode, step_expectation)
    randomness = randomness_ts1 if mode == "ts1" else (lambda keys, n: keys)
    uses_block = mode != "ts1" and not (step is step_fixed and p // e == 1)  # g of step_fixed
    return Propagator(
        mode=mode,
        particles=p,
        action_block=action_block,
        step=step,
        randomness=randomness,
        uses_action_block=uses_block,
    )
