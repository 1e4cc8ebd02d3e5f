"""The height sensor model (sim/zranger.py): noise, rate, range limit, dropouts, geometry."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from sim.config import SimConfig
from sim.episode import rest_height
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from sim.zranger import sample_due, slant_range, zrange_at_rest, zrange_step
from tests.sim.conftest import rollout

CFG = SimConfig()


def _readings(cfg, pos_z, r22, n=4000, prev=-1.0, hz=50.0):
    """``n`` independent single-step readings (distinct counters) of a body at ``pos_z``."""
    key = jax.random.key(7)
    steps = jnp.arange(n)
    t0, t1 = steps / hz, (steps + 1) / hz  # as the env forms step times: no drift

    def one(c, a, b):
        return zrange_step(jnp.float32(prev), pos_z, r22, a, b, key, c, 100, cfg)

    return np.asarray(jax.vmap(one)(steps, t0, t1)), np.asarray(sample_due(t0, t1, cfg))


def test_noise_std_quantisation_and_dropouts_match_the_config():
    z = 1.0
    out, due = _readings(CFG, z, 1.0)
    fresh = out[due & (out >= 0)]
    true = float(slant_range(z, 1.0, CFG))
    assert abs(true - (z + CFG.leg_z)) < 1e-6
    std = CFG.zrange_noise_m + CFG.zrange_noise_frac * true
    assert abs(np.mean(fresh) - true) < 3 * std / math.sqrt(len(fresh))
    assert abs(np.std(fresh) / std - 1.0) < 0.08
    np.testing.assert_allclose(fresh * 1000, np.round(fresh * 1000), atol=1e-3)  # whole mm
    dropped = np.mean(out[due] < 0)  # an invalid sample holds the previous reading (-1 here)
    assert abs(dropped - CFG.zrange_drop_prob) < 0.012


def test_rate_is_the_sensors_own_not_the_control_rate():
    _, due = _readings(CFG, 0.5, 1.0, n=500)  # 10 s at 50 Hz control
    assert due.sum() == int(10 * CFG.zrange_hz)  # 40 Hz: 400 new samples, 100 steps hold
    _, due100 = _readings(CFG, 0.5, 1.0, n=1000, hz=100.0)
    assert due100.sum() == 400


def test_range_limit_and_tilt():
    far, due = _readings(CFG, CFG.zrange_max_m + 0.5, 1.0, n=200)
    assert np.all(far == -1.0)  # beyond the range: never a new sample
    tilt = math.radians(30.0)
    out, due = _readings(CFG, 1.0, math.cos(tilt), n=2000)
    fresh = out[due & (out >= 0)]
    expect = (1.0 + CFG.leg_z * math.cos(tilt)) / math.cos(tilt)
    assert abs(np.median(fresh) - expect) < 0.005
    flipped, _ = _readings(CFG, 1.0, math.cos(math.radians(70.0)), n=200)
    assert np.all(flipped == -1.0)


def test_reading_in_the_env_follows_a_climb_with_one_step_of_latency():
    cfg = SimConfig(zrange_drop_prob=0.0)
    env = make_env(cfg, 50)
    s0 = env.reset(jax.random.key(0))
    assert abs(float(s0.zrange) - zrange_at_rest(cfg)) < 1e-6
    seq = jnp.concatenate([jnp.tile(1.25 * jnp.asarray(hover_pwm(cfg)), (25, 1))])
    states = jax.jit(lambda s: rollout(env, s, seq))(s0)
    z = np.asarray(states.zrange)
    true = np.asarray(states.pos[:, 2]) + cfg.leg_z  # sensor height when level (tilt < 5 deg)
    assert np.asarray(states.pos[-1, 2]) - rest_height(cfg) > 0.05  # it climbed
    changed = np.flatnonzero(np.diff(z) != 0) + 1
    # each fresh sample reads the pose at the start of its step: one control step old
    for k in changed[changed > 2]:
        std = cfg.zrange_noise_m + cfg.zrange_noise_frac * true[k - 1]
        assert abs(z[k] - true[k - 1]) < 5 * std + 1e-3, (k, z[k], true[k - 1])
    assert len(changed) >= 8  # the reading did follow the climb
