"""MPC controller: one compile, history handling, and the pure batched policy under jit."""

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.planning.config import CEMConfig, RandomShooterConfig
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
