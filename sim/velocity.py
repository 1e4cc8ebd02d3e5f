"""The onboard estimate of the horizontal velocity: what a Crazyflie with a Flow v2 deck knows
of its own drift, and what the MPC's drift term reads.

The raw optical flow (:mod:`sim.flow`) carries the velocity, but one frame of it is noisy (2
counts, ~0.2 m/s at 0.5 m) and mixed with the body's rotation, and a model predicting it 12 steps
ahead has no skill (``benchmarks/RESULTS.md``, "The optical flow as a drift signal"). The
firmware fuses it instead: its Kalman filter (``kalman.statePX`` / ``statePY``, the body-frame
velocity) integrates the thrust vector and corrects the result with each flow frame. This module
is a small filter of that kind, run at the control rate on the sensor readings only (never the
true state):

* **predict**: the estimated attitude's thrust axis ``R_est e_z`` times the filtered
  accelerometer's ``z`` (the specific force of the thrust) is the horizontal acceleration in the
  estimator's world frame: ``v <- Rot(-Δψ) v + dt · a_h``, kept in the *heading frame* (the
  estimated yaw taken out, so a model learns it from the tilt alone; ``Δψ`` the change of the
  estimated yaw over the step);
* **correct**: a step with a fresh flow frame that the sensor can see (its height at least
  ``flow_min_height_m``, tilt under 60 deg) moves the estimate a fraction ``vel_est_gain``
  towards the frame's velocity ``h (flow / K + rotation)`` (:func:`mbrl_jax.planning.costs
  .flow_speed`'s rule; ``h`` the height reading);
* **vertical**: the climb rate ``vz`` (m/s, up) and the height ``z`` (m) of the same filter's
  vertical half: predicted with the thrust's vertical specific force less gravity, corrected
  by each fresh height sample ``zrange cos(tilt)`` with the steady gains of an alpha-beta
  filter (``vel_est_z_gain`` = alpha on the height, ``alpha² / (2 - alpha) / dt`` on the
  rate). The height sensor's steps are noisy at height (1% of the range: ~1 cm at 1 m
  against the 1.2 cm a 0.6 m/s climb moves in a 50 Hz step), the fused rate is smooth;
* **standing**: a height reading within 1 cm of the resting reading (on the legs, before the
  takeoff or after a landing) holds the velocities at 0 and the height at the reading.

One function for both backends (``xp``: ``jnp`` for the batched env, ``numpy`` for the C backend).
The estimate lives in :class:`sim.fast_env.EnvState` as ``vel_est`` (``[3]``, m/s, heading-frame
``x`` forward, ``y`` left, ``z`` up; the filter's height in ``z_est``) and in
:class:`sim.c_env.CrazyflieC` as ``.vel_est``; it is the observation channels ``vel_x``,
``vel_y``, ``vel_z`` of ``model.extra_channels``.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from sim.config import SimConfig
from sim.flow import COS_MAX_TILT, counts_per_rad
from sim.zranger import zrange_at_rest

STANDING_MARGIN_M = 0.01  # a height reading this close to the resting one: on the legs


def heading(q, xp=jnp):
    """The yaw (rad) of a quaternion ``[w, x, y, z, ...]`` on its first axis (the heading frame's
    angle: body x projected on the floor)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def velocity_step(prev, z_prev, q0, q1, acc, gyro_dps, zrange, flow, fresh, fresh_z, dt,
                  cfg: SimConfig, xp=jnp):  # fmt: skip
    """``(estimate [3], height)`` after a control step of ``dt`` seconds: the velocity (m/s,
    heading frame, ``z`` up) and the filter's height (m).

    Args:
      prev: ``[3]`` the velocity estimate before the step. z_prev: the filter's height before.
      q0, q1: ``[4]`` the estimator's attitude ``[w, x, y, z]`` before and after the step.
      acc: ``[3]`` the filtered accelerometer (m/s², body frame) after the step.
      gyro_dps: ``[3]`` the filtered gyro (deg/s) after the step.
      zrange: the height reading after the step (m). flow: ``[2]`` the flow reading (counts).
      fresh: whether a new flow frame completed in the step. fresh_z: a new height sample.
      xp: ``jnp`` (traced) or ``np`` (the C backend).
    """
    psi0, psi1 = heading(q0, xp), heading(q1, xp)
    d = psi1 - psi0
    c, s = xp.cos(d), xp.sin(d)
    v0 = c * prev[0] + s * prev[1]  # the old heading frame seen from the new one
    v1 = -s * prev[0] + c * prev[1]
    w, x, y, z = q1[0], q1[1], q1[2], q1[3]
    r02, r12, r22 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    ax, ay = acc[2] * r02, acc[2] * r12  # thrust's horizontal pull, estimator's world frame
    cp, sp = xp.cos(psi1), xp.sin(psi1)
    v0 = v0 + dt * (cp * ax + sp * ay)
    v1 = v1 + dt * (-sp * ax + cp * ay)
    rad = math.pi / 180.0
    k = counts_per_rad(cfg)
    m0 = zrange * (flow[0] / k + rad * gyro_dps[1])
    m1 = zrange * (flow[1] / k - rad * gyro_dps[0])
    seen = fresh & (zrange * r22 >= cfg.flow_min_height_m) & (r22 > COS_MAX_TILT)
    g = xp.where(seen, cfg.vel_est_gain, 0.0)
    v0, v1 = v0 + g * (m0 - v0), v1 + g * (m1 - v1)
    # vertical: predict with the thrust's lift less gravity, correct with the height sample
    az = acc[2] * r22 - cfg.gravity
    zp = z_prev + dt * prev[2] + 0.5 * dt * dt * az
    vz = prev[2] + dt * az
    alpha = cfg.vel_est_z_gain
    beta = alpha * alpha / (2.0 - alpha)
    innov = xp.where(fresh_z, zrange * r22 - zp, 0.0)
    zp, vz = zp + alpha * innov, vz + beta / dt * innov
    standing = zrange < zrange_at_rest(cfg) + STANDING_MARGIN_M
    out = xp.where(standing, 0.0, xp.stack([v0, v1, vz])).astype(xp.float32)
    return out, xp.where(standing, zrange * r22, zp).astype(xp.float32)
