"""The C backend's height sensor (``CrazyflieC.zrange``, served by the simulated Crazyflie as
``range.zrange``): the same model as the fast backend's :func:`sim.zranger.zrange_step`."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from sim.c_env import CrazyflieC
from sim.config import SimConfig
from sim.pwm import hover_pwm
from sim.sensors import normals_from_words, random_pairs, uniform_from_words
from sim.zranger import slant_range, zrange_step, zrange_step_np
from tests.sim.conftest import clean_cfg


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
        got = zrange_step_np(-1.0, pos_z, r22, 0.0, 1.0, float(z), float(u), cfg)
        assert got == pytest.approx(float(want), abs=1e-6), (counter, got, float(want))


def test_physics_only_advance_holds_the_height_reading_like_the_imu():
    """``advance(sensors=False)`` skips every sensor: the height reading and the IMU's log block
    both keep their values while the body climbs, no sensor noise is drawn, and the next
    ``advance`` with sensors reads the height the body is at then."""
    cfg = clean_cfg(max_time_s=100.0, zrange_noise_m=0.0, zrange_noise_frac=0.0)
    cf = CrazyflieC(cfg, seed=1)
    cf.advance(0.1)  # on the floor, sensors on
    z_floor, (obs_floor, vbat_floor) = cf.zrange, cf.observe()
    assert z_floor == pytest.approx(cfg.leg_radius, abs=1.01e-3)
    rng_state = cf._zrng.bit_generator.state
    cf.set_pwm(hover_pwm(cfg) * 1.3)
    cf.advance(0.5, sensors=False)
    pose = cf.true_state()
    assert pose["pos"][2] > 0.1 and not cf.done  # the body flew ...
    assert cf.zrange == z_floor  # ... and every reading held
    obs, vbat = cf.observe()
    np.testing.assert_array_equal(obs, obs_floor)
    assert vbat == vbat_floor
    assert cf._zrng.bit_generator.state == rng_state  # no height noise drawn while skipped
    cf.set_pwm(hover_pwm(cfg))
    t0 = cf.time
    cf.advance(0.05)  # sensors on again: at 40 Hz a sample completes in any 50 ms
    assert cf.time > t0
    # the resumed sample reads the pose at the call's start, to the logged millimetre
    _, x, y, _ = pose["quat"]
    want = float(slant_range(pose["pos"][2], 1.0 - 2.0 * (x * x + y * y), cfg))
    assert cf.zrange == pytest.approx(want, abs=0.6e-3)
