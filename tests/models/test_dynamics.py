"""Raw-unit dynamics model: targets, the normaliser and one-step prediction."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.data.history import Stacked
from mbrl_jax.models.dynamics import (
    DynamicsSpec,
    denormalize_target,
    fit_normalizer,
    make_dynamics,
    next_from_target,
    normalize_input,
    normalize_target,
    raw_targets,
)

SPEC = DynamicsSpec(num_members=2, hidden=(16,), history=3)


def _stacked(m=40, spec=SPEC, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.normal(loc=2.0, scale=3.0, size=(m, spec.history, spec.in_state_dim))
    a = rng.uniform(20000, 60000, size=(m, spec.history, spec.action_dim))
    ns = rng.normal(size=(m, spec.state_dim))
    return Stacked(s.astype(np.float32), a.astype(np.float32), ns.astype(np.float32), np.arange(m))


def test_spec_layout():
    assert DynamicsSpec().in_dim == 52
    assert DynamicsSpec(extra_channels=("vbat",)).in_dim == 4 * (10 + 4)
    np.testing.assert_array_equal(np.flatnonzero(DynamicsSpec().delta_mask), [3, 4, 5])
    e = DynamicsSpec().ensemble_spec()
    assert (e.in_dim, e.out_dim, e.num_members, e.hidden) == (52, 9, 5, (250, 250))


def test_targets_delta_on_euler_absolute_elsewhere_and_inverse():
    rng = np.random.default_rng(1)
    s, ns = rng.normal(size=(6, 9)), rng.normal(size=(6, 9))
    t = np.asarray(raw_targets(SPEC, s, ns))
    np.testing.assert_allclose(t[:, 3:6], ns[:, 3:6] - s[:, 3:6], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t[:, :3], ns[:, :3])
    np.testing.assert_allclose(t[:, 6:], ns[:, 6:])
    np.testing.assert_allclose(next_from_target(SPEC, s, t), ns, rtol=1e-5, atol=1e-6)
    # an extra input channel does not enter the target
    s10 = np.concatenate([s, np.full((6, 1), 4.0)], 1)
    spec10 = DynamicsSpec(extra_channels=("vbat",))
    np.testing.assert_allclose(raw_targets(spec10, s10, ns), t, rtol=1e-5, atol=1e-6)


def test_normalizer_statistics():
    st = _stacked()
    norm = fit_normalizer(SPEC, st)
    s = st.states.reshape(-1, 9).astype(np.float64)
    np.testing.assert_allclose(norm.state_mean, s.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.state_std, s.std(0), rtol=1e-5)
    a = st.actions.reshape(-1, 4)
    np.testing.assert_allclose(norm.action_low, a.min(0))
    np.testing.assert_allclose(norm.action_high, a.max(0))
    t = np.asarray(raw_targets(SPEC, st.states[:, 0], st.next_states), np.float64)
    np.testing.assert_allclose(norm.target_mean, t.mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(norm.target_std, t.std(0), rtol=1e-4)
    x = np.asarray(normalize_input(norm, st.states, st.actions))
    assert x.shape == (40, SPEC.in_dim)
    act = x[:, 27:]
    assert act.min() >= -1 - 1e-6 and act.max() <= 1 + 1e-6
    np.testing.assert_allclose(act.reshape(-1, 4).min(0), -1, atol=1e-6)
    np.testing.assert_allclose(act.reshape(-1, 4).max(0), 1, atol=1e-6)
    y = np.asarray(normalize_target(norm, t.astype(np.float32)))
    np.testing.assert_allclose(y.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(y.std(0), 1, atol=1e-3)


def test_constant_channels_get_floors():
    st = _stacked()
    st = st._replace(states=st.states.copy(), actions=np.full_like(st.actions, 36000.0))
    st.states[..., 7] = 1.5
    norm = fit_normalizer(SPEC, st, min_std=1e-3)
    assert float(norm.state_std[7]) == np.float32(1e-3)
    np.testing.assert_allclose(norm.action_high - norm.action_low, 1.0)
    assert np.all(np.isfinite(normalize_input(norm, st.states, st.actions)))


def test_predict_in_raw_units_matches_manual_pipeline():
    model = make_dynamics(SPEC)
    params = jax.jit(model.init)(jax.random.key(0))
    st = _stacked(m=8)
    norm = fit_normalizer(SPEC, st)
    predict = jax.jit(model.predict, static_argnames="per_member")
    mean, var = predict(params, norm, st.states, st.actions)
    assert mean.shape == var.shape == (2, 8, 9)
    x = normalize_input(norm, st.states, st.actions)
    m_n, lv_n = jax.jit(model.ensemble.apply)(params, x)
    m_t, v_t = denormalize_target(norm, m_n, lv_n)
    np.testing.assert_allclose(var, v_t, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mean[..., 3:6], st.states[:, 0, 3:6] + m_t[..., 3:6], rtol=1e-5)
    np.testing.assert_allclose(mean[..., :3], m_t[..., :3], rtol=1e-5, atol=1e-6)
    # any batch shape, and one history per member
    m2, _ = predict(params, norm, st.states.reshape(2, 4, 3, 9), st.actions.reshape(2, 4, 3, 4))
    np.testing.assert_allclose(m2.reshape(2, 8, 9), mean, rtol=1e-5, atol=1e-5)
    m1, _ = predict(params, norm, st.states[0], st.actions[0])
    np.testing.assert_allclose(m1, mean[:, 0], rtol=1e-5, atol=1e-5)
    per = np.stack([st.states[:4], st.states[4:]])
    pera = np.stack([st.actions[:4], st.actions[4:]])
    mp, _ = predict(params, norm, per, pera, per_member=True)
    assert mp.shape == (2, 4, 9)
    np.testing.assert_allclose(mp[0], mean[0, :4], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(mp[1], mean[1, 4:], rtol=1e-5, atol=1e-5)
    assert jnp.all(var > 0)


def test_yaw_delta_wraps_at_180_degrees():
    import jax.numpy as jnp

    from mbrl_jax.models.dynamics import DynamicsSpec, next_from_target, raw_targets

    spec = DynamicsSpec()
    s = jnp.zeros(9).at[5].set(179.0).at[4].set(10.0)
    nxt = jnp.zeros(9).at[5].set(-179.0).at[4].set(12.0)
    t = raw_targets(spec, s, nxt)
    assert float(t[5]) == pytest.approx(2.0) and float(t[4]) == pytest.approx(2.0)
    back = next_from_target(spec, s, t)
    assert float(back[5]) == pytest.approx(-179.0) and float(back[4]) == pytest.approx(12.0)
    toy = DynamicsSpec(state_dim=2, action_dim=1, delta_dims=(0,))
    assert not toy.wrap_mask.any()


def test_zrange_channel_is_predicted_vbat_is_not():
    from mbrl_jax.training import dynamics_spec
    from mbrl_jax.training.config import ModelConfig

    spec = dynamics_spec(ModelConfig(num_members=2, hidden=[16], extra_channels=["vbat", "zrange"]))
    assert (spec.state_dim, spec.in_state_dim, spec.base_state_dim) == (10, 11, 9)
    assert spec.predicted_channels == ("zrange",) and spec.input_channels == ("vbat",)
    assert spec.channel_index("zrange") == 9 and spec.channel_index("vbat") == 10
    assert spec.ensemble_spec().out_dim == 10 and spec.in_dim == 4 * (11 + 4)
    np.testing.assert_array_equal(np.flatnonzero(spec.delta_mask), [3, 4, 5, 9])  # a delta
    absolute = dynamics_spec(ModelConfig(extra_channels=["zrange"], extra_target="absolute"))
    np.testing.assert_array_equal(np.flatnonzero(absolute.delta_mask), [3, 4, 5])
    model = make_dynamics(spec)
    params = model.init(jax.random.key(0))
    st = _stacked(spec=spec)
    mean, var = model.predict(params, fit_normalizer(spec, st), st.states, st.actions)
    assert mean.shape == var.shape == (2, 40, 10)
    # the height is predicted as s_t's height plus a change
    s10 = np.asarray(st.states[:, 0, :10])
    t = np.asarray(raw_targets(spec, st.states[:, 0], st.next_states))
    np.testing.assert_allclose(t[:, 9], st.next_states[:, 9] - s10[:, 9], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="no 'zrange' channel"):
        SPEC.channel_index("zrange")
    with pytest.raises(ValueError, match="extra_target"):
        dynamics_spec(ModelConfig(extra_channels=["zrange"], extra_target="ratio"))
