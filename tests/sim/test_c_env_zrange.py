"""The C backend's height sensor (``CrazyflieC.zrange``, served by the simulated Crazyflie as
``range.zrange``): the same model as the fast backend's :func:`sim.zranger.zrange_step`."""

from __future__ import annotations

import math

import jax
import pytest

from sim.config import SimConfig
from sim.sensors import normals_from_words, random_pairs, uniform_from_words
from sim.zranger import zrange_step, zrange_step_np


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
