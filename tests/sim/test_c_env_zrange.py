"""The C backend's height sensor (``CrazyflieC.zrange``, served by the simulated Crazyflie as
``range.zrange``): the same model as the fast backend's :func:`sim.zranger.zrange_step`."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from sim.c_env import CrazyflieC
from sim.config import SimConfig
from sim.fast_env import hover_pwm
from sim.sensors import normals_from_words, random_pairs, uniform_from_words
from sim.zranger import zrange_reading_np, zrange_step


@pytest.mark.parametrize(
    "pos_z,tilt_deg", [(0.018, 0.0), (0.5, 0.0), (1.0, 30.0), (1.0, 70.0), (4.5, 0.0)]
)
def test_the_numpy_reading_is_the_jax_models_for_the_same_draws(pos_z, tilt_deg):
    cfg = SimConfig(zrange_drop_prob=0.3)
    key, r22 = jax.random.key(3), math.cos(math.radians(tilt_deg))
    for counter in range(40):
        z, _ = normals_from_words(*random_pairs(key, counter, 10))
        u = uniform_from_words(random_pairs(key, counter, 11)[0])
        want = zrange_step(-1.0, pos_z, r22, 0.0, 1.0, key, counter, 10, cfg)  # a sample due
        got = zrange_reading_np(-1.0, pos_z, r22, float(z), float(u), cfg)
        assert got == pytest.approx(float(want), abs=1e-6), (counter, got, float(want))


def test_the_c_backend_samples_at_its_rate_one_window_late():
    """50 Hz sensor at 500 Hz physics: one sample per 20 ms advance, reading the pose at the
    start of its window (the end of the previous advance), with the configured noise."""
    cfg = SimConfig(zrange_hz=50.0, zrange_drop_prob=0.0, max_time_s=1e9, liftoff_height=1e9,
                    liftoff_window_s=1e9, max_angle_deg=180.0)  # fmt: skip
    cf = CrazyflieC(cfg, seed=1)
    hp = hover_pwm(cfg)
    readings, true, cos_tilt = [], [], []
    for _ in range(30):
        st = cf.true_state()
        _, x, y, _ = st["quat"]
        r22 = 1.0 - 2.0 * (x * x + y * y)
        true.append((st["pos"][2] + cfg.leg_z * r22) / r22)  # the window that starts now
        cos_tilt.append(r22)
        cf.set_pwm(1.25 * hp)
        cf.advance(0.02)
        readings.append(cf.zrange)
    assert cf._z_k == 30  # one sample per 20 ms
    readings, true, cos_tilt = np.asarray(readings), np.asarray(true), np.asarray(cos_tilt)
    level = cos_tilt > math.cos(math.radians(55.0))  # the uncontrolled body tips over at last
    assert level.sum() >= 20 and readings[level].max() > 0.1  # it climbed, the sensor followed
    std = cfg.zrange_noise_m + cfg.zrange_noise_frac * true
    err = np.abs(readings - np.maximum(true, 0.0))[level]
    assert np.all(err < 5 * std[level] + 1e-3), (readings, true)
    tipped = np.flatnonzero(cos_tilt < 0.5)  # past 60 deg: the reading holds
    assert np.all(readings[tipped] == readings[tipped - 1])
    np.testing.assert_allclose(readings * 1000, np.round(readings * 1000), atol=1e-6)
