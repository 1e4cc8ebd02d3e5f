"""MPC controller: one compile, history handling, and the pure batched policy under jit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.planning.config import CEMConfig, MPPIConfig, RandomShooterConfig
from mbrl_jax.planning.controller import MPCController, make_policy, record_step

from .conftest import build


def test_controller_never_retraces(small):
    model, params, norm = small
    ctrl = MPCController(model, params, norm, RandomShooterConfig(num_samples=64, horizon=3))
    rng = np.random.default_rng(0)
    for _ in range(4):
        a = ctrl.act(rng.normal(size=9))  # float64 input: cast, no retrace
        assert a.shape == (4,) and np.all(a % 256 == 0)
    ctrl.record(rng.normal(size=9), np.full(4, 36000.0))
    ctrl.reset()
    ctrl.act(rng.normal(size=9).astype(np.float32))
    ctrl.set_params(jax.tree.map(lambda x: x * 1.01, params), norm)  # retrained model
    ctrl.act(rng.normal(size=9))
    assert ctrl.trace_count == 1


def test_action_written_to_pinned_host_memory_plans_the_same(small):
    model, params, norm = small
    cfg = RandomShooterConfig(num_samples=64, horizon=3)
    plain = MPCController(model, params, norm, cfg, seed=3, host_action=False)
    host = MPCController(model, params, norm, cfg, seed=3, host_action=True)
    assert not MPCController(model, params, norm, cfg).host_action  # default off on a CPU
    rng = np.random.default_rng(1)
    for _ in range(3):
        obs = rng.normal(size=9)
        np.testing.assert_array_equal(plain.act(obs), host.act(obs))
    host.set_params(jax.tree.map(lambda x: x * 1.01, params), norm)
    host.act(rng.normal(size=9))
    assert host.trace_count == 1 and host.host_action


def test_controller_history_newest_first(small):
    model, params, norm = small
    ctrl = MPCController(
        model, params, norm, CEMConfig(num_samples=32, horizon=3, iterations=1, num_elites=4)
    )
    obs = [np.full(9, float(i)) for i in range(5)]
    ctrl.act(obs[0])
    np.testing.assert_array_equal(ctrl.state.states[0], np.stack([obs[0]] * 4))  # padded
    a1 = ctrl.act(obs[1])
    ctrl.record(obs[2], np.full(4, 30000.0))
    np.testing.assert_array_equal(ctrl.state.states[0, :3, 0], [2.0, 1.0, 0.0])
    np.testing.assert_array_equal(ctrl.state.past_actions[0, 0], np.full(4, 30000.0))
    np.testing.assert_array_equal(ctrl.state.past_actions[0, 1], a1)


def test_policy_inside_jitted_scan():
    model, params, norm = build()
    policy = make_policy(model, params, norm, RandomShooterConfig(num_samples=32, horizon=2))
    b = 4
    traces = []

    @jax.jit
    def fly(ps, obs0, key):
        traces.append(1)

        def body(carry, k):
            ps, obs = carry
            ps, pwm = policy.step(ps, obs, k)
            obs = obs + 1e-4 * (pwm[:, :1] - 36000.0)  # a toy "simulator"
            return (ps, obs), pwm

        (ps, _), pwms = jax.lax.scan(body, (ps, obs0), jax.random.split(key, 5))
        return ps, pwms

    ps = policy.init(b)
    ps = record_step(ps, jnp.zeros((b, 9)), jnp.full((b, 4), 30000.0))
    ps, pwms = fly(ps, jnp.zeros((b, 9)), jax.random.key(0))
    assert pwms.shape == (5, b, 4) and bool(jnp.all(pwms % 256 == 0))
    assert ps.count.tolist() == [6] * b
    # a retrained model goes in through the state: no recompilation
    ps2 = policy.init(b, jax.tree.map(lambda x: x * 0.9, params), norm)
    _, pwms2 = fly(ps2, jnp.zeros((b, 9)), jax.random.key(0))
    assert len(traces) == 1
    assert not np.array_equal(pwms, pwms2)


def test_offset_rate_zero_plans_exactly_as_without_offset():
    from mbrl_jax.planning.base import batch_planner
    from mbrl_jax.planning.registry import make_model_planner
    from mbrl_jax.planning.rollout import ModelProblem

    model, params, norm = build()
    cfg = MPPIConfig(num_samples=16, horizon=3, iterations=1)
    policy = make_policy(model, params, norm, cfg)
    bplanner = batch_planner(make_model_planner(model, cfg)[0])
    b, rng = 2, np.random.default_rng(0)
    ps = policy.init(b)
    states = jnp.zeros((b, 4, 9))
    past = jnp.broadcast_to(ps.past_actions, ps.past_actions.shape)
    pstate = ps.planner
    for i in range(3):
        obs = jnp.asarray(rng.normal(size=(b, 9)), jnp.float32)
        key = jax.random.key(i)
        ps, pwm = jax.jit(policy.step)(ps, obs, key)
        # the step as it was before the offset existed: observe, plan the plain problem, act
        states = jnp.broadcast_to(obs[:, None], states.shape) if i == 0 else states
        states = jnp.concatenate([obs[:, None], states[:, :-1]], 1)
        problem = ModelProblem(params, norm, states, past)
        pstate, ref = bplanner.plan(pstate, problem, jax.random.split(key, b))
        past = jnp.concatenate([ref.action[:, None], past[:, :-1]], 1)
        np.testing.assert_array_equal(pwm, ref.action)
    np.testing.assert_array_equal(ps.offset, 0.0)


@pytest.mark.parametrize("dims", [(), (3, 4, 5)])
def test_offset_estimates_a_constant_model_bias(dims):
    model, params, norm = build()
    cfg = RandomShooterConfig(num_samples=16, horizon=3, offset_rate=0.3, offset_dims=dims)
    policy = make_policy(model, params, norm, cfg)
    step = jax.jit(policy.step)
    b = 2
    bias = jnp.asarray([[0.5, -0.3, 0.2, 2.0, -1.5, 0.1, 8.0, -6.0, 4.0]])
    bias = jnp.concatenate([bias, -2.0 * bias])  # each flight its own disturbance
    ps = policy.init(b)
    ps = record_step(ps, jnp.zeros((b, 9)), jnp.full((b, 4), 36000.0))  # open loop: not counted
    assert not bool(ps.has_pred.any())
    obs = jnp.zeros((b, 9))
    for i in range(25):
        prev = ps.past_actions  # [a_{t-1} .. a_{t-3}]
        ps, pwm = step(ps, obs, jax.random.key(i))
        acts = jnp.concatenate([pwm[:, None], prev], 1)  # [a_t .. a_{t-3}], as applied
        # the "robot": the model's mean prediction for the applied PWMs, plus its own bias
        mean, _ = model.predict(params, norm, ps.states, acts)
        obs = mean.mean(0) + bias
    # offset_dims: only those dims are estimated, the others stay 0 (empty: all of them)
    want = bias if not dims else jnp.zeros_like(bias).at[:, dims].set(bias[:, dims])
    np.testing.assert_allclose(ps.offset, want, rtol=1e-2, atol=1e-2)
    assert bool(ps.has_pred.all())
    assert not bool(record_step(ps, obs, pwm).has_pred.any())


def test_offset_rate_out_of_range_is_refused():
    model, params, norm = build()
    with pytest.raises(ValueError, match="offset_rate must be in"):
        make_policy(model, params, norm, RandomShooterConfig(offset_rate=1.5))
    with pytest.raises(ValueError, match="offset_dims must index the model's 9 predicted"):
        make_policy(model, params, norm, RandomShooterConfig(offset_rate=0.2, offset_dims=(9,)))


@pytest.mark.parametrize("stale_predict", [False, True])
def test_a_repeated_observation_is_replaced_by_the_prediction(stale_predict):
    model, params, norm = build()
    cfg = RandomShooterConfig(
        num_samples=16, horizon=3, offset_rate=0.3, stale_predict=stale_predict
    )
    policy = make_policy(model, params, norm, cfg)
    step = jax.jit(policy.step)
    b = 2
    bias = jnp.asarray([[0.5, -0.3, 0.2, 2.0, -1.5, 0.1, 8.0, -6.0, 4.0]] * b)
    ps = policy.init(b)
    ps = record_step(ps, jnp.zeros((b, 9)), jnp.full((b, 4), 36000.0))
    obs = sent = jnp.zeros((b, 9))
    for i in range(12):
        lost = i in (6, 9, 10)  # the packet never came: the last sample again (twice at 9, 10)
        before = ps
        prev = ps.past_actions
        ps, pwm = step(ps, sent if lost else obs, jax.random.key(i))
        if lost and stale_predict:  # the corrected prediction stands in; the offset holds
            want = before.pred + before.offset
            np.testing.assert_allclose(ps.states[:, 0], want, rtol=1e-6, atol=1e-5)
            np.testing.assert_array_equal(ps.offset, before.offset)
        elif lost:  # planned from the repeat as it came, and the offset learns from it
            np.testing.assert_array_equal(ps.states[:, 0], sent)
            assert not np.allclose(ps.offset, before.offset)
        else:
            np.testing.assert_array_equal(ps.states[:, 0], obs)
        sent = sent if lost else obs
        acts = jnp.concatenate([pwm[:, None], prev], 1)
        mean, _ = model.predict(params, norm, ps.states, acts)
        obs = mean.mean(0) + bias
