"""Propagation modes against a plain loop over ``DynamicsModel.predict``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.models.propagation import make_propagator
from mbrl_jax.planning.config import CostConfig
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.rollout import ModelProblem, make_rollout

from .conftest import build, history

N, T = 6, 5
COST = make_cost(CostConfig())


def reference(model, params, norm, states, past, actions, mode):
    """``[E or 1, N, T, S]`` by repeated ``predict``: per-member (``mean``) or averaged."""
    spec = model.spec
    e, n = spec.num_members, actions.shape[0]
    lead = (e, n) if mode == "mean" else (n,)
    s_hist = jnp.broadcast_to(states, (*lead, *states.shape))
    a_prev = jnp.broadcast_to(past, (n, *past.shape))
    out = []
    for t in range(actions.shape[1]):
        a_hist = jnp.concatenate([actions[:, t, None], a_prev], axis=1)
        if mode == "mean":
            a_b = jnp.broadcast_to(a_hist, (e, *a_hist.shape))
            mean, _ = model.predict(params, norm, s_hist, a_b, per_member=True)
        else:
            mean, _ = model.predict(params, norm, s_hist, a_hist)
            mean = mean.mean(0)
        nxt = jnp.concatenate([mean, s_hist[..., 0, spec.state_dim :]], axis=-1)
        s_hist = jnp.concatenate([nxt[..., None, :], s_hist[..., :-1, :]], axis=-2)
        a_prev = a_hist[:, :-1]
        out.append(mean)
    traj = jnp.stack(out, axis=-2)
    return traj if mode == "mean" else traj[None]


def actions_for(seed=2, n=N, t=T):
    return 36000.0 + 3000.0 * jax.random.normal(jax.random.key(seed), (n, t, 4))


def trajectories(model, params, norm, mode, actions, key=0, **kw):
    roll = make_rollout(model, COST, actions.shape[1], propagation=mode, **kw)
    states, past = history(model.spec)
    problem = ModelProblem(params, norm, states, past)
    return jax.jit(roll.trajectories)(problem, actions, jax.random.key(key))


@pytest.mark.parametrize("mode", ["mean", "expectation"])
@pytest.mark.parametrize("extra", [(), ("vbat",), ("zrange", "vbat")])
def test_matches_predict_loop(mode, extra):
    # zrange: predicted (state_dim 10) and fed back; vbat: carried constant
    dims = {"state_dim": 10, "delta_dims": (3, 4, 5, 9)} if "zrange" in extra else {}
    model, params, norm = build(extra_channels=extra, **dims)
    acts = actions_for()
    got = trajectories(model, params, norm, mode, acts, deterministic=True)
    states, past = history(model.spec)
    want = reference(model, params, norm, states, past, acts, mode)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-4)


def test_constant_candidates_hoisted_equal_broadcast(small):
    model, params, norm = small
    roll = make_rollout(model, COST, T, propagation="mean")
    states, past = history(model.spec)
    problem = ModelProblem(params, norm, states, past)
    a = actions_for()[:, :1]
    key = jax.random.key(0)
    c1 = jax.jit(roll.score)(problem, a, key)
    c2 = jax.jit(roll.score)(problem, jnp.broadcast_to(a, (N, T, 4)), key)
    np.testing.assert_allclose(c1, c2, rtol=1e-5)


def test_shapes():
    model, params, norm = build(num_members=3)
    acts = actions_for()
    assert trajectories(model, params, norm, "mean", acts).shape == (3, N, T, 9)
    assert trajectories(model, params, norm, "ts1", acts, num_particles=2).shape == (2, N, T, 9)
    assert trajectories(model, params, norm, "tsinf", acts, num_particles=6).shape == (6, N, T, 9)
    out = trajectories(model, params, norm, "expectation", acts, num_particles=2)
    assert out.shape == (2, N, T, 9)
    assert jnp.all(jnp.isfinite(out))


def test_invalid_configs():
    spec = build(num_members=3)[0].spec
    with pytest.raises(ValueError, match="known"):
        make_propagator(spec, "ts2")
    with pytest.raises(ValueError, match="multiple"):
        make_propagator(spec, "tsinf", num_particles=4)


def test_single_member_all_modes_agree():
    model, params, norm = build(num_members=1)
    acts = actions_for()
    ref = trajectories(model, params, norm, "mean", acts)
    for mode in ("ts1", "tsinf", "expectation"):
        got = trajectories(model, params, norm, mode, acts, num_particles=1, deterministic=True)
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)


def test_identical_members_all_modes_agree():
    model, params, norm = build(num_members=3)
    params = jax.tree.map(lambda x: jnp.broadcast_to(x[:1], x.shape), params)
    params = {**params, "max_logvar": params["max_logvar"], "min_logvar": params["min_logvar"]}
    acts = actions_for()
    ref = trajectories(model, params, norm, "mean", acts)[0]
    for mode, p in (("ts1", 3), ("tsinf", 3), ("expectation", 1)):
        got = trajectories(model, params, norm, mode, acts, num_particles=p, deterministic=True)
        np.testing.assert_allclose(got, jnp.broadcast_to(ref, got.shape), rtol=1e-5, atol=1e-5)


def test_zero_variance_sampling_equals_mean():
    model, params, norm = build(num_members=3)
    params = {
        **params,
        "max_logvar": params["max_logvar"] - 60,
        "min_logvar": params["min_logvar"] - 60,
    }
    acts = actions_for()
    for mode in ("ts1", "tsinf"):
        sampled = trajectories(model, params, norm, mode, acts, key=3, num_particles=3)
        det = trajectories(
            model, params, norm, mode, acts, key=3, num_particles=3, deterministic=True
        )
        np.testing.assert_allclose(sampled, det, rtol=1e-5, atol=1e-5)
    tsinf = trajectories(model, params, norm, "tsinf", acts, num_particles=3, deterministic=True)
    np.testing.assert_allclose(tsinf, trajectories(model, params, norm, "mean", acts), rtol=1e-6)


def test_ts1_hands_each_particle_to_one_member_balanced():
    model, params, norm = build(num_members=3)
    acts = actions_for(t=1)
    got = trajectories(model, params, norm, "ts1", acts, num_particles=3, deterministic=True)
    per_member = trajectories(model, params, norm, "mean", acts)  # [E, N, 1, S]
    # distance of every particle's prediction to every member's: [P, N, E]
    d = jnp.abs(got[:, :, None, 0] - jnp.moveaxis(per_member[:, :, 0], 0, 1)[None]).max(-1)
    assert float(d.min(-1).max()) < 1e-4
    counts = np.bincount(np.asarray(d.argmin(-1)).ravel(), minlength=3)
    assert counts.tolist() == [N, N, N]  # balanced: P*N/E rows per member


def test_sampling_spreads_particles():
    """TSinf with P = 2E: particles 2m and 2m+1 share member m. Without sampling they are
    identical; with it they part (a test that compares particles of different members would
    pass with sampling off)."""
    model, params, norm = build(num_members=3)
    acts = actions_for()
    det = trajectories(model, params, norm, "tsinf", acts, num_particles=6, deterministic=True)
    np.testing.assert_array_equal(det[0::2], det[1::2])
    out = trajectories(model, params, norm, "tsinf", acts, num_particles=6)
    gap = jnp.abs(out[0::2] - out[1::2]).max(-1)  # [E, N, T]
    assert float(gap.min()) > 0 and float(gap[..., -1].mean()) > float(gap[..., 0].mean())


def member_per_step(model, params, norm, acts, traj):
    """``[P, N, T]``: which member made each step of deterministic particle trajectories.

    Rebuilds every particle's raw history at step t from the start history and its own
    trajectory, predicts its next state with every member, and takes the member that matches
    (asserting one matches to 1e-4: a deterministic step is some member's mean)."""
    spec = model.spec
    states, past = history(spec)
    traj, acts = np.asarray(traj), np.asarray(acts)
    p, n, t_len, _ = traj.shape
    out = np.zeros((p, n, t_len), int)
    for t in range(t_len):
        s_hist = [traj[:, :, t - 1 - j] if j < t else np.broadcast_to(states[j - t], (p, n, 9))
                  for j in range(spec.history)]  # fmt: skip
        a_hist = [np.broadcast_to(acts[:, t - j] if j <= t else past[j - t - 1], (p, n, 4))
                  for j in range(spec.history)]  # fmt: skip
        s_b = jnp.broadcast_to(jnp.stack(s_hist, -2), (spec.num_members, p, n, spec.history, 9))
        a_b = jnp.broadcast_to(jnp.stack(a_hist, -2), (spec.num_members, p, n, spec.history, 4))
        mean, _ = model.predict(params, norm, s_b, a_b, per_member=True)  # [E, P, N, S]
        d = np.abs(np.asarray(mean) - traj[None, :, :, t]).max(-1)  # [E, P, N]
        assert d.min(0).max() < 1e-3 * max(1.0, np.abs(traj[:, :, t]).max()), (t, d.min(0).max())
        out[:, :, t] = d.argmin(0)
    return out


def test_ts1_redraws_each_particles_member_at_every_step():
    e, p, t_len = 3, 3, 6
    model, params, norm = build(num_members=e)
    acts = actions_for(t=t_len)
    traj = trajectories(model, params, norm, "ts1", acts, key=5, num_particles=p,
                        deterministic=True)  # fmt: skip
    m = member_per_step(model, params, norm, acts, traj)
    for t in range(t_len):  # balanced at every step: P·N/E rows per member
        assert np.bincount(m[:, :, t].ravel(), minlength=e).tolist() == [p * N // e] * e
    changed = (m[:, :, 1:] != m[:, :, :-1]).mean()
    assert 0.4 < changed < 0.9, changed  # a fresh draw changes the member 2/3 of the time


def test_tsinf_keeps_each_particles_member_for_the_horizon():
    e, p, t_len = 3, 6, 6
    model, params, norm = build(num_members=e)
    acts = actions_for(t=t_len)
    traj = trajectories(model, params, norm, "tsinf", acts, num_particles=p, deterministic=True)
    m = member_per_step(model, params, norm, acts, traj)
    want = np.broadcast_to((np.arange(p) // (p // e))[:, None, None], m.shape)
    np.testing.assert_array_equal(m, want)  # particle p stays with member p // (P/E)


@pytest.mark.parametrize("mode", ["ts1", "tsinf"])
def test_sampled_noise_has_std_exp_half_logvar(mode):
    """One step of many particles: (sampled - member mean) / sqrt(var) is standard normal per
    dimension, with ``var = exp(logvar)`` in raw units from ``DynamicsModel.predict``."""
    e, p = 3, 600
    model, params, norm = build(num_members=e)
    acts = actions_for(n=4, t=1)
    det = trajectories(model, params, norm, mode, acts, key=9, num_particles=p,
                       deterministic=True)[:, :, 0]  # fmt: skip
    got = trajectories(model, params, norm, mode, acts, key=9, num_particles=p)[:, :, 0]
    members = member_per_step(model, params, norm, acts, det[:, :, None])[:, :, 0]
    states, past = history(model.spec)
    a_hist = jnp.concatenate([acts[:, 0, None], jnp.broadcast_to(past, (4, *past.shape))], 1)
    s_hist = jnp.broadcast_to(states, (4, *states.shape))
    _, var = model.predict(params, norm, s_hist, a_hist)  # [E, N, S]
    std = np.sqrt(np.asarray(var))[members, np.arange(4)[None]]  # [P, N, S]
    z = (np.asarray(got) - np.asarray(det)) / std
    assert np.all(np.abs(z.mean((0, 1))) < 0.1), z.mean((0, 1))
    np.testing.assert_allclose(z.std((0, 1)), 1.0, atol=0.06)


def test_pad_hidden_is_exact():
    """Zero-padding hidden widths (250 -> 256 in the rollout) changes no prediction."""
    from mbrl_jax.models.propagation import fuse, pad_hidden

    model, params, norm = build(hidden=(30, 50))
    fm = fuse(model.spec, params, norm)
    padded = pad_hidden(fm, 64)
    assert padded.w_s.shape[-1] == 64 and padded.hidden[0][0].shape[1:] == (64, 64)
    assert padded.w_mu.shape[1] == 64
    prop = make_propagator(model.spec, "mean")
    states, past = history(model.spec)
    spec, n = model.spec, 4
    s_n = ((states - norm.state_mean) / norm.state_std).reshape(-1)
    s_hist = jnp.broadcast_to(s_n, (spec.num_members, n, spec.history * spec.in_state_dim))
    a_hist = jax.random.uniform(jax.random.key(2), (n, spec.history * spec.action_dim), minval=-1.0)
    want = prop.step(fm, s_hist, a_hist, prop.action_block(fm, a_hist), None)
    got = prop.step(padded, s_hist, a_hist, prop.action_block(padded, a_hist), None)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_tanh_rational_is_tanh_to_1e4_and_saturates():
    """The bf16 rollouts' tanh: odd, within 1e-4 of ``tanh``, exactly ±1 far out."""
    from mbrl_jax.models.propagation import tanh_rational

    y = jnp.linspace(-30.0, 30.0, 120001)
    got, want = np.asarray(tanh_rational(y)), np.tanh(np.asarray(y, np.float64))
    assert np.abs(got - want).max() < 1e-4
    assert np.abs(got[np.abs(np.asarray(y)) < 1.0] - want[np.abs(np.asarray(y)) < 1.0]).max() < 1e-6
    np.testing.assert_array_equal(np.asarray(tanh_rational(-y)), -got)
    assert (
        got.max() == 1.0 and got.min() == -1.0 and np.all(np.diff(got) >= -2e-7)
    )  # monotone up to rounding


def test_bf16_step_with_rational_tanh_stays_close_to_fp32():
    model, params, norm = build(hidden=(64, 64))
    from mbrl_jax.models.propagation import fuse

    fm = fuse(model.spec, params, norm)
    spec, n = model.spec, 16
    states, _ = history(spec)
    s_n = ((states - norm.state_mean) / norm.state_std).reshape(-1)
    s_hist = jnp.broadcast_to(s_n, (spec.num_members, n, spec.history * spec.in_state_dim))
    a_hist = jax.random.uniform(jax.random.key(2), (n, spec.history * spec.action_dim), minval=-1.0)
    out = {}
    for prec in ("float32", "bfloat16"):
        prop = make_propagator(spec, "mean", precision=prec)
        out[prec] = np.asarray(prop.step(fm, s_hist, a_hist, None, None))
    err = np.abs(out["bfloat16"] - out["float32"]).max() / np.abs(out["float32"]).max()
    assert 0 < err < 2e-2, err


def test_rollout_feeds_back_the_predicted_height():
    """A model whose every output is its target mean: the height changes by +2 cm a step, so
    the predicted heights ramp from the observed one, and the height cost follows them."""
    from mbrl_jax.models.dynamics import Normalizer

    model, params, _ = build(extra_channels=("zrange",), state_dim=10, delta_dims=(3, 4, 5, 9))
    params = jax.tree.map(jnp.zeros_like, params)  # network output 0: the target is its mean
    spec = model.spec
    norm = Normalizer(
        state_mean=jnp.zeros(10), state_std=jnp.ones(10),
        action_low=jnp.full(4, 20000.0), action_high=jnp.full(4, 60000.0),
        target_mean=jnp.zeros(10).at[9].set(0.02), target_std=jnp.ones(10),
    )  # fmt: skip
    states = jnp.zeros((spec.history, 10)).at[:, 9].set(0.1)
    past = jnp.full((spec.history - 1, 4), 36000.0)
    problem = ModelProblem(params, norm, states, past)
    acts = jnp.full((2, 1, 4), 36000.0)
    cfg = CostConfig(name="hover_height", target_height=0.5, height_weight=1.0, vz_weight=0.0)
    roll = make_rollout(model, make_cost(cfg, spec), T, propagation="mean")
    traj = jax.jit(roll.trajectories)(problem, acts, jax.random.key(0))  # [E, N, T, S]
    want = 0.1 + 0.02 * np.arange(1, T + 1)
    np.testing.assert_allclose(traj[..., 9], np.broadcast_to(want, traj.shape[:-1]), atol=1e-6)
    score = jax.jit(roll.score)(problem, acts, jax.random.key(0))
    np.testing.assert_allclose(score, np.sum((want - 0.5) ** 2), rtol=1e-5)
