"""IMU, onboard estimator and log-block quantisation of the Crazyflie 2.x, as pure JAX functions.

The pipeline each physics substep (rate ``physics_hz``):

1. gyro = body rates + white noise (datasheet density) + throttle-scaled vibration noise, clipped
   to the ±2000 °/s range; accelerometer = specific force ``R^T (a - g)`` (computed here, never
   MuJoCo's accelerometer sensor, which can read 0 in MJX) + noise, clipped to ±16 g;
2. the firmware's 2-pole Butterworth low-pass (``lpf2p`` in ``filter.c``), 80 Hz gyro / 30 Hz accel;
3. every ``physics_hz / estimator_hz`` substeps, the firmware's Mahony complementary filter
   (``sensfusion6.c``, twoKp = 0.8, twoKi = 0.002) on the filtered signals.

:func:`read_obs` turns a :class:`SensorState` into the paper's 9-dim state (deg/s, deg, m/s^2) and
:func:`quantise_obs` applies the log block's encoding. All functions act on one world; ``vmap``
for batches. References as in :mod:`sim.config`.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from flax import struct

from sim.config import SimConfig, estimator_ratio
from sim.dynamics import euler_from_quat

DEG = 180.0 / math.pi


@struct.dataclass
class SensorState:
    """Filter states of one world.

    Attributes:
      gyro_lpf: ``[2, 3]`` lpf2p delay elements of the gyro (deg/s).
      acc_lpf: ``[2, 3]`` lpf2p delay elements of the accelerometer (m/s^2).
      gyro: ``[3]`` filtered gyro (deg/s), what the log block reads.
      acc: ``[3]`` filtered specific force (m/s^2).
      q_est: ``[4]`` estimator quaternion ``[w, x, y, z]``.
      integral: ``[3]`` estimator integral feedback (rad/s).
    """

    gyro_lpf: jnp.ndarray
    acc_lpf: jnp.ndarray
    gyro: jnp.ndarray
    acc: jnp.ndarray
    q_est: jnp.ndarray
    integral: jnp.ndarray


def lpf2p_coeffs(sample_hz: float, cutoff_hz: float) -> tuple[float, float, float, float, float]:
    """``(b0, b1, b2, a1, a2)`` of the firmware's ``lpf2pInit`` (2-pole Butterworth)."""
    fr = sample_hz / cutoff_hz
    ohm = math.tan(math.pi / fr)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    a1 = 2.0 * (ohm * ohm - 1.0) / c
    a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
    return b0, 2.0 * b0, b0, a1, a2


def lpf2p_step(delay, x, coeffs):
    """One ``lpf2pApply``: ``delay [2, ...]``, input ``x [...]`` -> ``(delay, y)``."""
    b0, b1, b2, a1, a2 = coeffs
    d0 = x - delay[0] * a1 - delay[1] * a2
    y = d0 * b0 + delay[0] * b1 + delay[1] * b2
    return jnp.stack([d0, delay[0]]), y


def lpf2p_rest(x, coeffs):
    """Delay elements ``[2, ...]`` of a filter that has seen the constant ``x`` forever."""
    _, _, _, a1, a2 = coeffs
    d = x / (1.0 + a1 + a2)
    return jnp.stack([d, d])


def mahony_step(q, integral, gyro_rad, acc, dt, kp, ki):
    """The firmware's ``sensfusion6UpdateQ`` (Mahony) for one estimator period.

    Args:
      q: ``[4]`` estimate ``[w, x, y, z]``; integral: ``[3]``; gyro_rad: ``[3]`` rad/s;
      acc: ``[3]`` specific force (any unit; normalised); dt: seconds; kp, ki: firmware Kp, Ki.

    Returns:
      ``(q, integral)``.
    """
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    norm = jnp.sqrt(jnp.sum(acc * acc))
    valid = norm > 1e-6
    a = acc / jnp.where(valid, norm, 1.0)
    half_v = jnp.stack([qx * qz - qw * qy, qw * qx + qy * qz, qw * qw - 0.5 + qz * qz])
    half_e = jnp.cross(a, half_v)
    half_e = jnp.where(valid, half_e, 0.0)
    integral = integral + 2.0 * ki * half_e * dt
    g = gyro_rad + integral + 2.0 * kp * half_e
    g = g * (0.5 * dt)
    dq = jnp.stack(
        [
            -qx * g[0] - qy * g[1] - qz * g[2],
            qw * g[0] + qy * g[2] - qz * g[1],
            qw * g[1] - qx * g[2] + qz * g[0],
            qw * g[2] + qx * g[1] - qy * g[0],
        ]
    )
    q = q + dq
    return q / jnp.sqrt(jnp.sum(q * q)), integral


class SensorModel:
    """Closes over a config; methods are pure functions of one world's arrays.

    ``noise`` arguments are standard normals ``[6]`` (gyro xyz, accel xyz) drawn by the caller, so
    the caller decides how keys are split.
    """

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        h = 1.0 / cfg.physics_hz
        self.gyro_coeffs = lpf2p_coeffs(cfg.physics_hz, cfg.gyro_lpf_hz)
        self.acc_coeffs = lpf2p_coeffs(cfg.physics_hz, cfg.accel_lpf_hz)
        nyq = math.sqrt(cfg.physics_hz / 2.0)
        self.gyro_white = cfg.gyro_noise_density_dps * nyq
        self.acc_white = cfg.accel_noise_density_g * cfg.gravity * nyq
        self.est_ratio = estimator_ratio(cfg)
        self.est_dt = self.est_ratio * h
        self.hover_total = cfg.mass * cfg.gravity

    def init(self, q_true, q_est):
        """State of a body resting level-ish with attitude ``q_true`` for a long time."""
        g = self.cfg.gravity
        w, x, y, z = q_true[0], q_true[1], q_true[2], q_true[3]
        # R^T [0, 0, g]: the third row of R
        acc = g * jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
        zero = jnp.zeros(3)
        return SensorState(
            gyro_lpf=lpf2p_rest(zero, self.gyro_coeffs),
            acc_lpf=lpf2p_rest(acc, self.acc_coeffs),
            gyro=zero,
            acc=acc,
            q_est=q_est,
            integral=zero,
        )

    def imu_step(self, s: SensorState, omega_body, specific_force, total_thrust, t, noise, do_est):
        """One physics substep of the IMU and (when ``do_est``) the estimator.

        Args:
          s: state; omega_body: ``[3]`` rad/s; specific_force: ``[3]`` m/s^2 (body frame);
          total_thrust: N (scales vibration noise); t: flight time (s, for noise growth);
          noise: ``[6]`` standard normals; do_est: bool, run the Mahony update this substep.
        """
        cfg = self.cfg
        thr = total_thrust / self.hover_total
        growth = 1.0 + cfg.gyro_noise_growth * t
        g_std = jnp.sqrt((self.gyro_white * growth) ** 2 + (cfg.gyro_vibration_dps * thr) ** 2)
        a_std = jnp.sqrt(self.acc_white**2 + (cfg.accel_vibration * thr) ** 2)
        gyro_raw = jnp.clip(omega_body * DEG + g_std * noise[:3], -cfg.gyro_range_dps,
                            cfg.gyro_range_dps)  # fmt: skip
        a_max = cfg.accel_range_g * cfg.gravity
        acc_raw = jnp.clip(specific_force + a_std * noise[3:], -a_max, a_max)
        gyro_lpf, gyro = lpf2p_step(s.gyro_lpf, gyro_raw, self.gyro_coeffs)
        acc_lpf, acc = lpf2p_step(s.acc_lpf, acc_raw, self.acc_coeffs)
        q_new, int_new = mahony_step(
            s.q_est, s.integral, gyro / DEG, acc, self.est_dt, cfg.estimator_kp, cfg.estimator_ki
        )
        return SensorState(
            gyro_lpf=gyro_lpf,
            acc_lpf=acc_lpf,
            gyro=gyro,
            acc=acc,
            q_est=jnp.where(do_est, q_new, s.q_est),
            integral=jnp.where(do_est, int_new, s.integral),
        )

    def read_obs(self, s: SensorState):
        """The 9-dim log state ``[wx, wy, wz, roll, pitch, yaw, ax, ay, az]`` (deg/s, deg, m/s²)."""
        return jnp.concatenate([s.gyro, euler_from_quat(s.q_est) * DEG, s.acc])

    def quantise_obs(self, obs):
        """Log-block encoding of ``obs [..., 9]``: all fp16, or 10-bit gyro/accel + float Euler."""
        mode = self.cfg.quantisation
        if mode == "none":
            return obs
        if mode == "fp16":
            return obs.astype(jnp.float16).astype(jnp.float32)
        scale = np.array(
            [self.cfg.packed10_gyro_range_dps] * 3
            + [1.0] * 3
            + [self.cfg.packed10_accel_range] * 3,
            np.float32,
        )
        packed = jnp.clip(jnp.round(obs / scale * 511.0), -511.0, 511.0) * scale / 511.0
        is_euler = np.array([False] * 3 + [True] * 3 + [False] * 3)
        return jnp.where(is_euler, obs, packed)


def quantise_vbat(vbat):
    """Battery voltage as the log block carries it (whole millivolts), in volts."""
    return jnp.round(vbat * 1000.0) / 1000.0
