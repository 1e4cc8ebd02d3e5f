"""Physics, sensors and episode logic of the fast backend, checked against hand-worked numbers."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import constants
from sim import dynamics as dyn
from sim.config import SimConfig, hover_thrust
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from tests.sim.conftest import clean_cfg, in_air, rollout

HZ = 50


def _analytic_hover(mass=0.027, g=9.81):
    # REFERENCE.md: F = 2.130295e-11 u^2 + 1.032633e-6 u + 5.484560e-4, hover at 27 g ~ 36,344
    a, b, c = 2.130295e-11, 1.032633e-6, 5.484560e-4 - mass * g / 4
    return (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)


def test_yaml_matches_defaults():
    """``conf/sim/crazyflie.yaml`` composes to the schema's defaults (its angle limit is the
    simulated vehicle's, ``${vehicle.angle_limit_deg}``)."""
    from mbrl_jax.config import compose, freeze

    assert freeze(compose([])).sim == SimConfig()


def test_hover_pwm_from_model_matches_analytic(clean):
    env = make_env(clean, HZ)
    s0 = in_air(env.reset(jax.random.key(0)), thrust=hover_thrust(clean))
    pwms = jnp.array([34000.0, 36000.0, 38000.0, 40000.0])

    @jax.jit
    def climb_rate_change(u):
        states = rollout(env, s0, jnp.full((25, 4), u))
        return (states.vel[-1, 2] - states.vel[4, 2]) / (20 / HZ)

    acc = np.array([climb_rate_change(u) for u in pwms])
    u_model = np.interp(0.0, acc, np.asarray(pwms))
    assert abs(u_model / _analytic_hover() - 1) < 0.01
    assert abs(hover_pwm(clean)[0] / _analytic_hover() - 1) < 1e-4


def test_free_fall_matches_g(clean):
    env = make_env(clean, HZ)
    s0 = in_air(env.reset(jax.random.key(0)), z=2.5, thrust=0.0)
    states = jax.jit(lambda s: rollout(env, s, jnp.zeros((25, 4))))(s0)
    t = float(states.time[-1])
    assert abs(float(states.vel[-1, 2]) / (-9.81 * t) - 1) < 1e-3
    assert abs(float(states.pos[-1, 2]) - (2.5 - 0.5 * 9.81 * t * t)) < 0.01
    # accelerometer reads ~0 specific force in free fall
    assert np.all(np.abs(np.asarray(states.obs[-1, 6:9])) < 0.05)


def test_one_motor_step_turns_body_as_the_firmware_mixer():
    # firmware: m1 = T - r - p - y, m2 = T - r + p + y, m3 = T + r + p - y, m4 = T + r - p + y,
    # so more thrust on motor i turns the body along -sign(r, p, y) of that row... i.e. the signs
    mixer = np.array([[-1, -1, -1], [-1, 1, 1], [1, 1, -1], [1, -1, 1]])
    cfg = clean_cfg()
    env = make_env(cfg, HZ)
    u0 = float(hover_pwm(cfg)[0])
    s0 = in_air(env.reset(jax.random.key(0)), thrust=hover_thrust(cfg))
    seqs = jnp.full((4, 5, 4), u0) + 3000.0 * jnp.eye(4)[:, None, :]
    states = jax.jit(jax.vmap(lambda q: rollout(env, s0, q)))(seqs)
    omega = np.asarray(states.omega[:, -1])  # [motor, 3] body rates after 100 ms
    np.testing.assert_array_equal(np.sign(omega), mixer)
    gyro = np.asarray(states.obs[:, -1, 0:3])
    np.testing.assert_array_equal(np.sign(gyro), mixer)
    # roll/pitch angles follow (yaw slower): M1 front-right up -> roll < 0 and nose up (ZYX
    # pitch < 0); the log's pitch is the firmware's, positive nose up (sim.constants)
    rpy = np.asarray(dyn.euler_from_quat(states.quat[:, -1]))
    np.testing.assert_array_equal(np.sign(rpy[:, :2]), mixer[:, :2])
    logged = np.asarray(states.obs[:, -1, 3:5])
    np.testing.assert_array_equal(np.sign(logged), mixer[:, :2] * [1, -1])


def test_motor_lag_time_constant_from_step():
    cfg = clean_cfg(motor_tau=0.03)
    env = make_env(cfg, 100)
    f0 = hover_thrust(cfg)
    s0 = in_air(env.reset(jax.random.key(0)), thrust=f0)
    u1 = 41000.0
    f1 = float(dyn.thrust_command(jnp.array(u1), 3.85, 1.0, dyn.make_params(cfg)))
    states = jax.jit(lambda s: rollout(env, s, jnp.full((10, 4), u1)))(s0)
    thrust = np.asarray(states.thrust[:, 0])
    t = np.arange(1, 11) / 100
    tau = -t / np.log((f1 - thrust) / (f1 - f0))
    np.testing.assert_allclose(tau, 0.03, rtol=0.02)


def test_rest_on_floor_reads_plus_g_and_filter_converges():
    cfg = SimConfig(estimator_init_error_deg=8.0, obs_drop_prob=0.0, liftoff_window_s=20.0)
    env = make_env(cfg, HZ)
    s0 = env.reset(jax.random.key(3))
    err0 = np.abs(np.asarray(dyn.euler_from_quat(s0.sensor.q_est) - dyn.euler_from_quat(s0.quat)))
    assert np.max(err0[:2]) > math.radians(2.0)
    # firmware Mahony: error decays as exp(-2 Kp |g/2| t), a 2.5 s time constant
    states = jax.jit(lambda s: rollout(env, s, jnp.zeros((500, 4))))(s0)
    acc = np.asarray(states.obs[:, 6:9])
    assert abs(acc[:, 2].mean() - 9.81) < 0.05 and np.all(np.abs(acc[:, :2].mean(0)) < 0.05)
    true_rp = np.degrees(np.asarray(dyn.euler_from_quat(states.quat[-1]))[:2])
    est_rp = np.asarray(states.obs[-1, 3:5])
    np.testing.assert_allclose(est_rp, true_rp, atol=0.5)
    assert int(states.reason[-1]) == constants.RUNNING


@pytest.mark.parametrize("mode", ["fp16", "packed10"])
def test_quantisation_and_drop_rate(mode):
    cfg = SimConfig(quantisation=mode, obs_drop_prob=0.2, obs_latency_s=0.0)
    env = make_env(cfg, HZ)
    s0 = jax.vmap(env.reset)(jax.random.split(jax.random.key(1), 4))
    s0 = jax.vmap(lambda s: in_air(s, thrust=hover_thrust(cfg)))(s0)
    u = jnp.asarray(hover_pwm(cfg))
    states = jax.jit(jax.vmap(lambda s: rollout(env, s, jnp.tile(u, (100, 1)))))(s0)
    obs = np.asarray(states.obs)  # [4, 100, 9]
    if mode == "fp16":
        np.testing.assert_array_equal(obs, obs.astype(np.float16).astype(np.float32))
    else:
        lsb = np.array([cfg.packed10_gyro_range_dps] * 3 + [cfg.packed10_accel_range] * 3) / 511
        codes = obs[..., [0, 1, 2, 6, 7, 8]] / lsb
        np.testing.assert_allclose(codes, np.round(codes), atol=1e-3)
    alive = ~np.asarray(states.done)
    repeated = np.all(obs[:, 1:] == obs[:, :-1], axis=-1) & alive[:, 1:]
    rate = repeated.sum() / alive[:, 1:].sum()
    assert 0.13 < rate < 0.27, rate


def test_latency_and_command_delay_shift_by_whole_steps():
    base = clean_cfg()
    lagged = clean_cfg(obs_latency_s=2 / HZ, cmd_delay_s=1 / HZ)
    u0 = float(hover_pwm(base)[0])  # a stationary hover, so only the step's response shifts
    seq = jnp.concatenate([jnp.full((5, 4), u0), jnp.full((20, 4), 40000.0)])
    outs = []
    for cfg in (base, lagged):
        env = make_env(cfg, HZ)
        s0 = in_air(env.reset(jax.random.key(0)), thrust=hover_thrust(cfg))
        s0 = s0.replace(cmd_queue=jnp.full_like(s0.cmd_queue, u0))
        outs.append(jax.jit(lambda s, env=env: rollout(env, s, seq))(s0))
    a, b = (np.asarray(o.obs) for o in outs)
    # obs arrive 2 steps later and reflect commands 1 step older: 3 steps in all
    np.testing.assert_allclose(b[3:], a[:-3], atol=1e-4)
    np.testing.assert_array_equal(np.asarray(outs[1].applied_pwm)[5], np.floor(u0))


def test_termination_reasons_fire_and_freeze():
    cfg = clean_cfg(max_time_s=1.0, room_size=[4.0, 4.0, 3.0], liftoff_window_s=0.5)
    env = make_env(cfg, HZ)
    base = env.reset(jax.random.key(0))
    f = hover_thrust(cfg)
    u = float(hover_pwm(cfg)[0])
    starts = [
        in_air(base, thrust=f),  # tilt by uneven motors -> angle limit
        in_air(base, z=0.3, thrust=0.0),  # motors off after liftoff -> crash
        in_air(base, thrust=f, vel=(4.0, 0.0, 0.0)),  # drift into a wall -> left room
        in_air(base, thrust=f),  # hovers at the equilibrium PWMs -> time cap
        base,  # stays on the floor -> no liftoff (at the liftoff window, 0 s of flight)
    ]
    seqs = [
        jnp.tile(jnp.array([u + 6000, u, u, u]), (60, 1)),
        jnp.zeros((60, 4)),
        jnp.full((60, 4), u),
        jnp.full((60, 4), u),
        jnp.zeros((60, 4)),
    ]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *starts)
    states = jax.jit(jax.vmap(lambda s, q: rollout(env, s, q)))(stacked, jnp.stack(seqs))
    reasons = np.asarray(states.reason[:, -1])
    expected = [constants.ANGLE_LIMIT, constants.CRASH, constants.LEFT_ROOM, constants.TIME_CAP,
                constants.NO_LIFTOFF]  # fmt: skip
    np.testing.assert_array_equal(reasons, expected)
    assert constants.REASONS[constants.TIME_CAP] == "time_cap"
    # time cap exactly at max_time_s of airborne time, and frozen afterwards
    t_done = np.asarray(states.time[3])
    assert abs(t_done[-1] - 1.0) < 1e-4 and np.all(t_done[50:] == t_done[49])
    assert abs(float(states.flight_time[3, -1]) - 1.0) < 1e-4
    t_floor = np.asarray(states.time[4])
    assert abs(t_floor[-1] - 0.5) < 1e-4 and float(states.flight_time[4, -1]) == 0.0
    pos = np.asarray(states.pos[0])
    first = int(np.argmax(np.asarray(states.done[0])))
    assert np.all(pos[first:] == pos[first])


def test_step_does_not_retrace():
    env = make_env(SimConfig(), HZ)
    traces = []

    def counted(s, a):
        traces.append(1)
        return env.step(s, a)

    step = jax.jit(counted)
    s = env.reset(jax.random.key(0))
    for i in range(6):
        s = step(s, jnp.full(4, 30000.0 + 1000 * i, jnp.float32))
    assert len(traces) == 1


def test_unrolled_substep_loop_flies_the_same():
    """``make_env(unroll=...)`` (a GPU fusion knob) changes the loop shape, not the physics.

    At 100 Hz a control step is 5 substeps, so ``unroll=5`` is the fully unrolled loop (the same
    program as ``unroll=True``) at half the compile of 50 Hz's 10.
    """
    hz, unroll = 100, 5
    cfg = SimConfig(cmd_drop_prob=0.02, obs_drop_prob=0.02)  # every sensor and radio term on
    pwm = jnp.asarray(hover_pwm(cfg)) + jnp.array([300.0, -300.0, 300.0, -300.0])
    seq = jnp.broadcast_to(pwm, (50, 4))  # 0.5 s
    runs = []
    for u in (1, unroll):
        env = make_env(cfg, hz, unroll=u)
        s0 = in_air(env.reset(jax.random.key(5)), thrust=cfg.mass * cfg.gravity / 4)
        runs.append(jax.jit(lambda s, q, env=env: rollout(env, s, q))(s0, seq))
    a, b = runs
    assert float(jnp.abs(a.obs[-1, 3:6]).max()) > 1.0  # it turned: the comparison is not trivial
    np.testing.assert_allclose(np.asarray(b.pos), np.asarray(a.pos), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(b.obs), np.asarray(a.obs), rtol=1e-3, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(b.reason), np.asarray(a.reason))


def test_hover_is_flyable_not_instantly_unstable():
    cfg = SimConfig()
    env = make_env(cfg, HZ)
    s0 = jax.vmap(env.reset)(jax.random.split(jax.random.key(2), 8))
    s0 = jax.vmap(lambda s: in_air(s, thrust=hover_thrust(cfg)))(s0)
    states = jax.jit(jax.vmap(lambda s: rollout(env, s, jnp.tile(hover_pwm(cfg), (5, 1)))))(s0)
    rpy = np.degrees(np.asarray(dyn.euler_from_quat(states.quat[:, -1])))
    assert np.all(np.abs(rpy[:, :2]) < 5.0)  # after 100 ms open loop at p_eq
    assert not np.any(np.asarray(states.done))


def test_config_validation():
    with pytest.raises(ValueError, match="control_hz"):
        make_env(SimConfig(), 75)
    with pytest.raises(ValueError, match="quantisation"):
        make_env(dataclasses.replace(SimConfig(), quantisation="fp8"), 50)
