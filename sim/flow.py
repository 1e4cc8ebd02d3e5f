"""The optical-flow sensor of the Crazyflie's Flow v2 deck: a PMW3901 camera looking down,
logged by the firmware as ``motion.deltaX`` / ``motion.deltaY`` (int16 counts a frame).

It sees what no IMU or height channel can: the body's horizontal velocity over the floor, the
drift that ends most height-holding flights (``benchmarks/RESULTS.md``, "Height hold").

Model (per control step, one world; the same function in ``jnp`` for the batched env and in
``numpy`` for the C backend, ``xp``):

* **measurement**: the firmware's own (``kalmanCoreUpdateWithFlow``, ``mm_flow.c``): a frame of
  ``dt = 1 / flow_hz`` s reads, in raw counts (``FLOW_RESOLUTION`` = 0.1 pixel a count),

      flow_x = K (v_bx cos(tilt) / h - omega_y),   flow_y = K (v_by cos(tilt) / h + omega_x),
      K = dt * Npix / thetapix / FLOW_RESOLUTION   (Npix = 35, thetapix = 0.71674 rad),

  with ``v_b`` the body-frame velocity (m/s), ``omega`` the body rates (rad/s) and ``h`` the
  sensor's height over the floor (m; its slant range times cos(tilt), :mod:`sim.zranger`'s
  geometry). ``flow_x`` / ``flow_y`` are the firmware's ``dpixelx`` / ``dpixely``: the deck's
  ``-deltaY`` / ``-deltaX`` (its mounting flip, ``flowdeck_v1v2.c``);
* **rate and latency**: a new frame every ``1 / flow_hz`` (the flowdeck task: 10 ms); a step
  in which one completes reads the pose at the step's start, as the height sensor does, the
  others hold the last frame;
* **noise**: Gaussian, std ``flow_noise_px`` counts (the firmware's fixed ``flowStdFixed``, 2);
  whole counts, as logged;
* **focus**: below ``flow_min_height_m`` (the PMW3901 focuses from ~80 mm) and tilted past
  60 deg the sensor finds no features and reads 0 counts.

The reading lives in :class:`sim.fast_env.EnvState` as ``flow`` (``[2]``, counts) and in
:class:`sim.c_env.CrazyflieC` as ``.flow``; :func:`flow_counts` is the one rule for both. It is
an observation channel (``flow_x``, ``flow_y`` in ``model.extra_channels``); the paper's state
does not have it.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from sim.config import SimConfig
from sim.sensors import normals_from_words, random_pairs

NPIX = 35.0  # [pixels] across the aperture (mm_flow.c)
THETAPIX = 0.71674  # [rad] 2 sin(42 deg / 2), the aperture (mm_flow.c)
FLOW_RESOLUTION = 0.1  # pixels a raw count (mm_flow.c)
COS_MAX_TILT = math.cos(math.radians(60.0))


def counts_per_rad(cfg: SimConfig) -> float:
    """``K``: counts a frame per rad/s of apparent ground rotation (4.88 at 100 Hz)."""
    return NPIX / THETAPIX / FLOW_RESOLUTION / cfg.flow_hz


def flow_counts(pos_z, vel, quat, omega, noise, cfg: SimConfig, xp=jnp):
    """``[2]`` one frame's ``(flow_x, flow_y)`` in whole counts (module docstring).

    Args:
      pos_z: COM height (m). vel: ``[3]`` world velocity (m/s). quat: ``[4]`` ``[w, x, y, z]``
        body to world. omega: ``[3]`` body rates (rad/s). noise: ``[2]`` standard normals.
      xp: ``jnp`` (traced, the batched env) or ``np`` (the C backend, Python floats).
    """
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    # columns 0 and 1 of R (body x and y axes in the world) and R[2, 2] = cos(tilt)
    bx = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    by = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x))
    r22 = 1 - 2 * (x * x + y * y)
    vbx = bx[0] * vel[0] + bx[1] * vel[1] + bx[2] * vel[2]
    vby = by[0] * vel[0] + by[1] * vel[1] + by[2] * vel[2]
    cos_t = xp.maximum(r22, 1e-3)
    h = pos_z + cfg.leg_z * cos_t  # the sensor's height: zranger's slant range times cos(tilt)
    k = counts_per_rad(cfg)
    fx = k * (vbx * cos_t / xp.maximum(h, 1e-3) - omega[1]) + cfg.flow_noise_px * noise[0]
    fy = k * (vby * cos_t / xp.maximum(h, 1e-3) + omega[0]) + cfg.flow_noise_px * noise[1]
    seen = (h >= cfg.flow_min_height_m) & (r22 > COS_MAX_TILT)
    return xp.where(seen, xp.round(xp.stack([fx, fy])), 0.0).astype(xp.float32)


def frame_due(t0, t1, cfg: SimConfig, xp=jnp):
    """Whether a new frame completes in ``(t0, t1]`` (s)."""
    return xp.floor(t1 * cfg.flow_hz + 1e-6) > xp.floor(t0 * cfg.flow_hz + 1e-6)


def flow_step(prev, pos_z, vel, quat, omega, t0, t1, key, counter, index: int, cfg: SimConfig):
    """The reading ``[2]`` after a control step from ``t0`` to ``t1`` (the pose at ``t0``).

    Args:
      prev: ``[2]`` reading before the step. key, counter, index: the world's noise key, the
        control step and a free index of its Threefry stream (:func:`sim.sensors.random_pairs`).
    """
    noise = jnp.stack(normals_from_words(*random_pairs(key, counter, index)))
    new = flow_counts(pos_z, vel, quat, omega, noise, cfg)
    return jnp.where(frame_due(t0, t1, cfg), new, prev)
