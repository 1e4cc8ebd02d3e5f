"""The optical-flow sensor model (sim/flow.py): the firmware's measurement, its rate, noise and
focus limits, in both backends (fast JAX env and the C engine)."""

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
from sim.flow import counts_per_rad, flow_counts, flow_step, frame_due
from sim.pwm import hover_pwm
from tests.sim.conftest import clean_cfg, in_air, rollout

CFG = SimConfig()
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _counts(pos_z, vel, quat=LEVEL, omega=(0.0, 0.0, 0.0), cfg=CFG, xp=np):
    return np.asarray(
        flow_counts(
            pos_z,
            np.asarray(vel, float),
            np.asarray(quat, float),
            np.asarray(omega, float),
            np.zeros(2),
            cfg,
            xp=xp,
        )  # fmt: skip
    )


def test_the_gain_is_the_firmwares():
    # mm_flow.c: predictedNX = (dt Npix / thetapix) (v r22 / h - wy), measured = dpixelx * 0.1
    assert counts_per_rad(CFG) == pytest.approx(0.01 * 35.0 / 0.71674 / 0.1)
    assert counts_per_rad(SimConfig(flow_hz=50.0)) == pytest.approx(2 * counts_per_rad(CFG))


@pytest.mark.parametrize("xp", [np, jnp])
def test_level_flight_reads_speed_over_height_in_whole_counts(xp):
    k, h = counts_per_rad(CFG), 0.5 + CFG.leg_z
    assert _counts(0.5, (0.6, 0.0, 0.0), xp=xp).tolist() == [round(k * 0.6 / h), 0.0]
    assert _counts(0.5, (0.0, -0.6, 0.0), xp=xp).tolist() == [0.0, round(-k * 0.6 / h)]
    assert _counts(1.0, (0.6, 0.0, 0.0), xp=xp)[0] < _counts(0.5, (0.6, 0.0, 0.0), xp=xp)[0]
    # climbing or sinking is not flow
    assert _counts(0.5, (0.0, 0.0, 1.0), xp=xp).tolist() == [0.0, 0.0]
    # the body's own rotation is seen too, with the firmware's signs: -wy on x, +wx on y
    assert _counts(0.5, (0, 0, 0), omega=(0.0, 1.0, 0.0), xp=xp).tolist() == [round(-k), 0.0]
    assert _counts(0.5, (0, 0, 0), omega=(1.0, 0.0, 0.0), xp=xp).tolist() == [0.0, round(k)]


def test_velocity_is_read_in_the_body_frame():
    yawed = np.asarray(quat_from_euler(jnp.array([0.0, 0.0, math.pi / 2])))  # body x = world y
    k, h = counts_per_rad(CFG), 0.5 + CFG.leg_z
    assert _counts(0.5, (0.0, 0.6, 0.0), quat=yawed).tolist() == [round(k * 0.6 / h), 0.0]


def test_no_features_below_focus_or_tilted_past_60_deg():
    assert _counts(0.05, (1.0, 1.0, 0.0)).tolist() == [0.0, 0.0]  # below 8 cm
    assert _counts(CFG.flow_min_height_m + 0.02, (1.0, 0.0, 0.0))[0] > 0
    tilted = np.asarray(quat_from_euler(jnp.array([math.radians(65.0), 0.0, 0.0])))
    assert _counts(1.0, (1.0, 0.0, 0.0), quat=tilted).tolist() == [0.0, 0.0]


def test_noise_std_and_frame_rate_match_the_config():
    key, n = jax.random.key(5), 4000
    steps = jnp.arange(n)

    def one(c):  # a new frame in every 20 ms step at 100 Hz
        return flow_step(jnp.zeros(2), 0.5, jnp.zeros(3), jnp.asarray(LEVEL), jnp.zeros(3),
                         c / 50.0, (c + 1) / 50.0, key, c, 9, CFG)  # fmt: skip

    out = np.asarray(jax.vmap(one)(steps))
    np.testing.assert_array_equal(out, np.round(out))
    # whole counts of N(0, 2): the rounding adds 1/12 count^2 of variance
    assert abs(np.std(out) / math.sqrt(CFG.flow_noise_px**2 + 1 / 12) - 1.0) < 0.05
    assert abs(np.mean(out)) < 0.1
    assert np.corrcoef(out[:, 0], out[:, 1])[0, 1] ** 2 < 0.01  # two independent axes
    t = np.arange(101) / 200.0  # control at 200 Hz: a frame completes in every other step
    assert int(np.sum(np.asarray(frame_due(t[:-1], t[1:], CFG)))) == 50


def test_fast_env_at_rest_reads_no_flow_and_in_flight_reads_its_drift():
    cfg = clean_cfg(flow_noise_px=0.0, max_time_s=100.0)
    env = make_env(cfg, 50)
    s0 = env.reset(jax.random.key(0))
    hover = jnp.tile(jnp.asarray(hover_pwm(cfg)), (25, 1))
    fly = jax.jit(lambda s, seq: rollout(env, s, seq))  # one compile for both flights
    rest = fly(s0, hover * 0.3)  # on its legs, motors low
    assert np.all(np.asarray(rest.flow) == 0.0)
    moving = in_air(s0, z=0.5, thrust=cfg.mass * 9.81 / 4, vel=(0.4, 0.0, 0.0))
    states = fly(moving, hover)
    k = counts_per_rad(cfg)
    # each reading is the frame of the pose at its step's start
    h = np.asarray(states.pos[:-1, 2]) + cfg.leg_z
    want = np.round(k * np.asarray(states.vel[:-1, 0]) / h)
    got = np.asarray(states.flow[1:, 0])
    np.testing.assert_allclose(got, want, atol=1.0)  # tilt and rates within a count
    assert got.mean() > 2.5  # 0.4 m/s at ~0.5 m: ~3.9 counts a frame
    assert np.all(np.asarray(states.flow_x) == np.asarray(states.flow[:, 0]))


def test_c_env_reads_the_same_rule():
    cfg = clean_cfg(flow_noise_px=0.0, max_time_s=100.0)
    cf = CrazyflieC(cfg, seed=2)
    assert cf.flow.tolist() == [0.0, 0.0]
    cf.set_body((0.0, 0.0, 0.5), (1, 0, 0, 0), vel=(0.0, -0.4, 0.0), thrust=cfg.mass * 9.81 / 4)
    cf.set_pwm(hover_pwm(cfg))
    cf.advance(0.02)
    k, h = counts_per_rad(cfg), 0.5 + cfg.leg_z
    assert cf.flow.tolist() == [0.0, round(-k * 0.4 / h)]
    held = cf.flow
    cf.advance(0.05, sensors=False)  # physics only: the reading holds, as the height's does
    np.testing.assert_array_equal(cf.flow, held)
