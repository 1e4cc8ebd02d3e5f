"""The onboard velocity estimate (sim/velocity.py): its predict and correct steps, the heading
frame, the standing rule, and both backends against the true velocity."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim.c_env import CrazyflieC
from sim.config import SimConfig
from sim.dynamics import quat_from_euler
from sim.fast_env import make_env
from sim.flow import counts_per_rad
from sim.pwm import hover_pwm
from sim.velocity import velocity_step
from sim.zranger import zrange_at_rest
from tests.sim.conftest import clean_cfg, in_air, rollout

CFG = SimConfig()
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
G = 9.81


def _step(prev, q0=LEVEL, q1=LEVEL, acc=(0.0, 0.0, G), gyro=(0.0, 0.0, 0.0), zrange=0.5,
          flow=(0.0, 0.0), fresh=False, dt=0.02, cfg=CFG, xp=np, z=None, fresh_z=False,
          full=False):  # fmt: skip
    """The horizontal estimate after one step (``full``: ``(velocity [3], height)``)."""
    prev = np.asarray(list(prev) + [0.0] * (3 - len(prev)), float)
    z = zrange if z is None else z
    arr = lambda x: np.asarray(x, float)  # noqa: E731
    args = (arr(q0), arr(q1), arr(acc), arr(gyro), zrange, arr(flow), fresh, fresh_z, dt, cfg)
    v, h = velocity_step(prev, z, *args, xp=xp)
    return (np.asarray(v), float(h)) if full else np.asarray(v)[:2]


def _quat(roll=0.0, pitch=0.0, yaw=0.0):
    return np.asarray(quat_from_euler(jnp.array([roll, pitch, yaw])), float)


@pytest.mark.parametrize("xp", [np, jnp])
def test_predict_integrates_the_thrust_vector_in_the_heading_frame(xp):
    th = math.radians(10.0)
    a = G / math.cos(th)  # the thrust that holds the height at 10 deg of tilt
    for yaw in (0.0, 1.2):  # the yaw does not change the heading-frame answer
        q = _quat(pitch=th, yaw=yaw)
        # the body's z axis leans towards its own +x: it accelerates forward, g tan(10 deg)
        v = _step([0.0, 0.0], q, q, acc=(0.0, 0.0, a), xp=xp)
        np.testing.assert_allclose(v, [0.02 * G * math.tan(th), 0.0], atol=1e-6)
        q = _quat(roll=th, yaw=yaw)
        v = _step([0.0, 0.0], q, q, acc=(0.0, 0.0, a), xp=xp)
        np.testing.assert_allclose(v, [0.0, -0.02 * G * math.tan(th)], atol=1e-6)
    # level: no horizontal pull, the estimate holds
    np.testing.assert_allclose(_step([0.3, -0.2], xp=xp), [0.3, -0.2], atol=1e-6)


def test_a_turn_keeps_the_world_velocity():
    # moving along the world x axis, the body turns 90 deg left: that velocity is now to its right
    v = _step([0.5, 0.0], LEVEL, _quat(yaw=math.pi / 2))
    np.testing.assert_allclose(v, [0.0, -0.5], atol=1e-6)


def test_a_fresh_frame_pulls_the_estimate_by_the_gain_and_rotation_is_taken_out():
    k, g = counts_per_rad(CFG), CFG.vel_est_gain
    # 4 counts at 0.5 m: 0.5 * 4 / k m/s forward
    v = _step([0.0, 0.0], flow=(4.0, 0.0), fresh=True)
    np.testing.assert_allclose(v, [g * 0.5 * 4.0 / k, 0.0], rtol=1e-5)
    # the same counts while pitching at -4/k rad/s: all rotation, the measurement is 0
    v = _step([0.2, 0.0], gyro=(0.0, -4.0 / k * 180 / math.pi, 0.0), flow=(4.0, 0.0), fresh=True)
    np.testing.assert_allclose(v, [0.2 * (1 - g), 0.0], atol=1e-6)
    # no frame this step, or a sensor below its focus height: prediction only
    np.testing.assert_allclose(_step([0.2, 0.0], flow=(4.0, 0.0)), [0.2, 0.0], atol=1e-6)
    low = _step([0.2, 0.0], zrange=0.06, flow=(4.0, 0.0), fresh=True)
    np.testing.assert_allclose(low, [0.2, 0.0], atol=1e-6)


@pytest.mark.parametrize("xp", [np, jnp])
def test_vertical_half_predicts_with_the_lift_and_corrects_with_the_height(xp):
    g = CFG.gravity
    # level, 1 m/s^2 of lift over gravity, no height sample: both states integrate it
    v, h = _step([0.0, 0.0, 0.5], acc=(0.0, 0.0, g + 1.0), zrange=0.5, full=True, xp=xp)
    assert v[2] == pytest.approx(0.5 + 0.02, abs=1e-6)
    assert h == pytest.approx(0.5 + 0.02 * 0.5 + 0.5 * 0.02**2, abs=1e-6)
    # a sample 1 cm above the prediction: alpha of it on the height, beta / dt on the rate
    a = CFG.vel_est_z_gain
    b = a * a / (2 - a)
    v, h = _step([0.0, 0.0, 0.0], acc=(0.0, 0.0, g), zrange=0.51, z=0.5, fresh_z=True,
                 full=True, xp=xp)  # fmt: skip
    assert h == pytest.approx(0.5 + a * 0.01, abs=1e-6)
    assert v[2] == pytest.approx(b / 0.02 * 0.01, abs=1e-5)


def test_standing_on_the_legs_reads_zero():
    rest = zrange_at_rest(CFG)
    q = _quat(pitch=0.1)
    v, h = _step([0.4, 0.3, 0.2], q, q, zrange=rest + 0.005, full=True)
    assert v.tolist() == [0.0, 0.0, 0.0] and h == pytest.approx((rest + 0.005) * math.cos(0.1))
    assert np.all(_step([0.4, 0.3], q, q, zrange=rest + 0.05) != 0.0)


def _true_heading_velocity(vel, quat):
    w, x, y, z = (quat[..., i] for i in range(4))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    c, s = np.cos(psi), np.sin(psi)
    h = [c * vel[..., 0] + s * vel[..., 1], -s * vel[..., 0] + c * vel[..., 1], vel[..., 2]]
    return np.stack(h, -1)


def test_fast_env_estimate_tracks_the_true_velocity_and_rests_at_zero():
    cfg = clean_cfg(max_time_s=100.0)  # the flow's 2 counts of noise stay on
    env = make_env(cfg, 50)
    s0 = env.reset(jax.random.key(0))
    hover = jnp.tile(jnp.asarray(hover_pwm(cfg)), (75, 1))
    fly = jax.jit(lambda s, seq: rollout(env, s, seq))
    rest = fly(s0, hover * 0.3)
    assert np.all(np.asarray(rest.vel_est) == 0.0)
    yawed = _quat(yaw=0.7)
    moving = in_air(s0, z=0.5, thrust=cfg.mass * 9.81 / 4, vel=(0.3, -0.4, 0.0))
    moving = moving.replace(
        quat=jnp.asarray(yawed, jnp.float32),
        sensor=moving.sensor.replace(q_est=jnp.asarray(yawed, jnp.float32)),
        zrange=jnp.float32(0.5 + cfg.leg_z),  # the readings of where the body was put
        z_est=jnp.float32(0.5 + cfg.leg_z),
    )
    states = fly(moving, hover)
    truth = _true_heading_velocity(np.asarray(states.vel), np.asarray(states.quat))
    est = np.asarray(states.vel_est)
    # from 0, a fresh frame a step at gain 0.1: after half a second the error is the flow's noise
    # (2 counts, ~0.2 m/s a frame at 0.5 m, averaged by the filter to ~0.05 m/s), no bias
    err = est[25:] - truth[25:]
    assert np.all(np.abs(err.mean(0)) < 0.03) and np.sqrt(np.mean(err**2)) < 0.07
    assert np.abs(err).max() < 0.2 and np.abs(est[0]).max() < 0.1  # it started from 0
    np.testing.assert_array_equal(np.asarray(states.vel_x), est[:, 0])


def test_c_env_estimate_tracks_the_true_velocity():
    cfg = clean_cfg(max_time_s=100.0)
    cf = CrazyflieC(cfg, seed=1)
    assert cf.vel_est.tolist() == [0.0, 0.0, 0.0]
    cf.set_body((0.0, 0.0, 0.5), (1, 0, 0, 0), vel=(-0.3, 0.2, 0.0), thrust=cfg.mass * 9.81 / 4)
    cf.set_pwm(hover_pwm(cfg))
    for _ in range(60):
        cf.advance(0.02)
    np.testing.assert_allclose(cf.vel_est, [-0.3, 0.2, 0.0], atol=0.05)
    held = cf.vel_est
    cf.advance(0.05, sensors=False)  # physics only: the estimate holds, like the readings
    np.testing.assert_array_equal(cf.vel_est, held)


def test_the_benchmark_reports_the_estimate_against_the_truth(capsys):
    from benchmarks.velocity_estimate import main

    out = main(["--flights", "4", "--steps", "75"])
    assert [r["axis"] for r in out] == ["forward", "left", "up"]
    for r in out:  # tracks it: far under the truth's own spread
        assert r["rows"] > 50 and r["corr"] > 0.8 and r["rmse"] < 0.5 * r["true_std"]
    assert out[2]["height_steps_rmse"] > out[2]["rmse"]  # the fused climb rate is the better one
    assert "climb rate from the height's steps" in capsys.readouterr().out
