"""The height sensor of the Crazyflie's Z-ranger v2 and Flow v2 decks: a VL53L1x time-of-flight
ranger looking down, logged by the firmware as ``range.zrange`` (uint16, mm).

Model (per control step, pure ``jnp``, one world; ``vmap`` for batches):

* **geometry**: the sensor sits ``leg_z`` below the COM (at the motor mounts) and measures along
  the body's -z axis, so a tilted body reads the slant range ``(z + leg_z cos(tilt)) / cos(tilt)``
  to the floor plane;
* **rate and latency**: a new sample every ``1 / zrange_hz`` (the firmware's zranger2 task runs
  every 25 ms: 40 Hz); a step that brings a sample reads the pose at the step's start (the
  ranging takes a 20-33 ms timing budget), the others hold the last reading;
* **noise**: Gaussian, std ``zrange_noise_m + zrange_noise_frac * range`` (VL53L1x: a few mm
  near the floor, ~1% of range);
* **range limit and dropouts**: beyond ``zrange_max_m`` (4 m in long mode), tilted past 60 deg,
  or with probability ``zrange_drop_prob`` a sample is invalid and the reading holds its last
  value, as the firmware's outlier rejection does;
* **quantisation**: whole millimetres, as logged.

The reading lives in :class:`sim.fast_env.EnvState` as ``zrange`` (m); the C backend
(:class:`sim.c_env.CrazyflieC`, ``.zrange``) runs the same model in Python floats
(:func:`zrange_step_np`, its own noise stream). It is an observation channel for height-aware
control; the paper's state does not have it.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from sim.config import SimConfig
from sim.sensors import normals_from_words, random_pairs, uniform_from_words

COS_MAX_TILT = math.cos(math.radians(60.0))  # tilted further, the beam misses: no sample


def slant_range(pos_z, r22, cfg: SimConfig):
    """True range (m) along body -z from the sensor to the floor; ``r22`` = cos(tilt)."""
    cos_t = jnp.maximum(r22, 1e-3)
    return (pos_z + cfg.leg_z * cos_t) / cos_t


def sample_due(t0, t1, cfg: SimConfig, xp=jnp):
    """Whether a new ranging sample completes in ``(t0, t1]`` (s); ``xp``: ``jnp`` or ``np``."""
    return xp.floor(t1 * cfg.zrange_hz + 1e-6) > xp.floor(t0 * cfg.zrange_hz + 1e-6)


def zrange_step(prev, pos_z, r22, t0, t1, key, counter, index: int, cfg: SimConfig):
    """The reading (m) after a control step from ``t0`` to ``t1``.

    Args:
      prev: reading before the step (m). pos_z, r22: COM height and cos(tilt) at ``t0``.
      key, counter, index: the world's noise key, the control step and a free index of its
        Threefry stream (:func:`sim.sensors.random_pairs`); two consecutive indices are used.
    """
    w_noise = random_pairs(key, counter, index)
    w_drop = random_pairs(key, counter, index + 1)
    z, _ = normals_from_words(*w_noise)
    u = uniform_from_words(w_drop[0])
    true = slant_range(pos_z, r22, cfg)
    std = cfg.zrange_noise_m + cfg.zrange_noise_frac * jnp.abs(true)
    reading = jnp.round((true + std * z) * 1000.0) / 1000.0
    valid = (true <= cfg.zrange_max_m) & (r22 > COS_MAX_TILT) & (u >= cfg.zrange_drop_prob)
    return jnp.where(sample_due(t0, t1, cfg) & valid, jnp.maximum(reading, 0.0), prev)


def zrange_step_np(prev, pos_z, r22, t0, t1, z, u, cfg: SimConfig) -> float:
    """:func:`zrange_step` in Python floats, with the standard normal ``z`` and the uniform ``u``
    drawn by the caller (the C backend's noise stream)."""
    if not sample_due(t0, t1, cfg, xp=np):
        return prev
    cos_t = max(float(r22), 1e-3)
    true = (float(pos_z) + cfg.leg_z * cos_t) / cos_t
    std = cfg.zrange_noise_m + cfg.zrange_noise_frac * abs(true)
    valid = true <= cfg.zrange_max_m and r22 > COS_MAX_TILT
    if not (valid and u >= cfg.zrange_drop_prob):
        return prev
    return max(float(np.round(np.float32((true + std * z) * 1000.0)) / np.float32(1000.0)), 0.0)


def zrange_at_rest(cfg: SimConfig) -> float:
    """The noise-free reading of a level body on its legs (m)."""
    return cfg.leg_radius
