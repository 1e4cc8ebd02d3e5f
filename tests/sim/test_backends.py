"""The three backends (fast JAX, MJX reference, MuJoCo C) agree from the same state and PWMs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import constants
from sim.c_env import CrazyflieC
from sim.config import hover_thrust
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from tests.sim.conftest import clean_cfg, in_air, rollout

HZ = 50
# full actuation path on, noise off so trajectories are comparable
CFG = clean_cfg(
    rotor_drag=True,
    battery_enabled=True,
    quantisation="fp16",
    pwm_bits=8,
    obs_latency_s=0.008,
    cmd_delay_s=0.004,
    zrange_noise_m=0.0,
    zrange_noise_frac=0.0,
    zrange_drop_prob=0.0,
)


def _pwm_sequence(n):
    wiggle = np.array([800.0, 0.0, -300.0, 500.0]) * np.sin(np.arange(n) / 5.0)[:, None]
    return (np.tile(hover_pwm(CFG), (n, 1)) + wiggle).astype(np.float32)


@pytest.fixture(scope="module")
def fast_run():
    env = make_env(CFG, HZ)
    s0 = in_air(env.reset(jax.random.key(0)), thrust=hover_thrust(CFG))
    return s0, jax.jit(lambda s: rollout(env, s, jnp.asarray(_pwm_sequence(40))))(s0)


def test_fast_matches_mjx_reference(fast_run):
    from sim.mjx_env import make_mjx_env

    s0, fast = fast_run
    env = make_mjx_env(CFG, HZ)
    ref = jax.jit(lambda s: rollout(env, s, jnp.asarray(_pwm_sequence(15))))(s0)
    np.testing.assert_allclose(np.asarray(fast.pos[:15]), np.asarray(ref.pos), atol=1e-5)
    np.testing.assert_allclose(np.asarray(fast.quat[:15]), np.asarray(ref.quat), atol=1e-5)
    # observations agree to the fp16 quantum of the log block
    np.testing.assert_allclose(np.asarray(fast.obs[:15]), np.asarray(ref.obs), atol=0.02)


def test_fast_matches_c_backend(fast_run):
    s0, fast = fast_run
    cf = CrazyflieC(CFG, seed=0)
    cf.set_body(np.asarray(s0.pos), np.asarray(s0.quat), thrust=hover_thrust(CFG))
    cf._v_oc, cf._sens = float(s0.v_oc), s0.sensor  # same battery and filter state
    obs, pos, zr = [], [], []
    for u in _pwm_sequence(40):
        cf.set_pwm(u)
        cf.advance(1.0 / HZ)
        obs.append(cf.observe()[0])
        pos.append(cf.true_state()["pos"])
        zr.append(cf.zrange)
        if cf.done:
            break
    n = len(obs)
    np.testing.assert_allclose(np.array(pos), np.asarray(fast.pos[:n]), atol=1e-4)
    np.testing.assert_allclose(np.array(obs), np.asarray(fast.obs[:n]), atol=0.02)
    # the height sensor (noise off): the same samples at 40 Hz, to the logged millimetre
    np.testing.assert_allclose(np.array(zr), np.asarray(fast.zrange[:n]), atol=1.01e-3)
    assert abs(zr[-1] - (float(pos[0][2]) + CFG.leg_z)) < 0.05  # ~1.485 m, a live reading
    assert cf.reason == int(fast.reason[n - 1])


def test_c_backend_floor_kill_and_physics_only():
    cf = CrazyflieC(clean_cfg(max_time_s=100.0), seed=1)
    cf.advance(0.5)
    obs, vbat = cf.observe()
    assert abs(obs[8] - 9.81) < 0.02 and abs(vbat - 3.85) < 1e-3 and not cf.done
    u = hover_pwm(cf.cfg) * 1.3
    cf.set_pwm(u)
    cf.advance(0.5, sensors=False)
    assert cf.true_state()["pos"][2] > 0.1 and cf._airborne
    np.testing.assert_array_equal(cf.applied_pwm, np.floor(u))
    cf.kill_motors()
    cf.advance(2.0, sensors=False)
    assert cf.done and cf.reason == constants.CRASH
    t = cf.time
    cf.advance(1.0)
    assert cf.time == t  # frozen once done
    cf.reset()
    assert not cf.done and cf.time == 0.0


def test_plot_and_render_a_flight(tmp_path):
    from sim import render

    n = 6
    flight = {
        "time": np.arange(n) / HZ,
        "obs": np.zeros((n, 9)),
        "actions": np.full((n, 4), 36000.0),
        "applied_pwm": np.full((n, 4), 36000.0),
        "pos": np.tile([0.0, 0.0, 0.5], (n, 1)),
        "quat": np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        "vbat": np.full(n, 3.9),
        "reason": constants.TIME_CAP,
    }
    png = render.plot_flight(flight, str(tmp_path / "f.png"))
    assert (tmp_path / "f.png").stat().st_size > 1000 and png.endswith(".png")
    try:
        out = render.render_flight(
            flight["pos"], flight["quat"], str(tmp_path / "f.gif"), size=(64, 48)
        )
    except render.RenderUnavailable as e:
        pytest.skip(str(e))
    assert (tmp_path / "f.gif").stat().st_size > 100 and out.endswith(".gif")


def test_c_backend_time_slicing_and_compiles():
    """How a host slices time does not change the flight (noise off), and the sensor chunks are
    compiled once per length, shared by instances of one config: no compile mid-flight."""
    from sim.c_env import CHUNK_SIZES

    a, b = CrazyflieC(CFG, seed=0), CrazyflieC(CFG, seed=0)
    assert a._process is b._process
    a.warmup()
    compiled = a._process._cache_size()
    assert compiled == len(CHUNK_SIZES)
    for cf in (a, b):
        cf.set_body([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], thrust=hover_thrust(CFG))
    for u in _pwm_sequence(15):
        a.set_pwm(u)
        b.set_pwm(u)
        a.advance(1.0 / HZ)  # one flush of 10 substeps
        for _ in range(5):
            b.advance(0.2 / HZ)  # five of 2
        np.testing.assert_allclose(a.observe()[0], b.observe()[0], atol=1e-6)
        np.testing.assert_allclose(a.true_state()["pos"], b.true_state()["pos"], atol=1e-9)
    a.advance(0.3)  # 150 substeps: chunks of 32 and a shorter one
    assert a._process._cache_size() == compiled


def test_c_backend_height_sensor_noise_and_rate_at_rest():
    """The C backend's height sensor (sim.zranger's model, its own noise stream): a level body
    on its legs reads leg_radius with the near-floor noise, a new sample every 25 ms."""
    from sim.zranger import zrange_at_rest

    cfg = clean_cfg(zrange_drop_prob=0.0, liftoff_window_s=100.0)  # no no_liftoff end
    cf = CrazyflieC(cfg, seed=3)
    cf.advance(0.5 / cfg.zrange_hz)  # no sample completes within half a period: held
    assert cf.zrange == zrange_at_rest(cfg)
    readings = []
    for _ in range(200):
        cf.advance(1.0 / cfg.zrange_hz)
        readings.append(cf.zrange)
    r = np.array(readings)
    std = cfg.zrange_noise_m + cfg.zrange_noise_frac * zrange_at_rest(cfg)
    assert not cf.done
    # the noise is cut at 0 m (as the sensor reads no negative range): mean and std near, not at
    assert abs(r.mean() - zrange_at_rest(cfg)) < 0.0015 and 0.6 * std < r.std() < 1.2 * std
    np.testing.assert_allclose(r * 1000.0, np.round(r * 1000.0), atol=1e-3)  # whole mm
