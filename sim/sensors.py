"""IMU, onboard estimator and log-block quantisation of the Crazyflie 2.x, as pure JAX functions.

The pipeline each physics substep (rate ``physics_hz``):

1. gyro = body rates + white noise (datasheet density) + throttle-scaled vibration noise, clipped
   to the ±2000 °/s range; accelerometer = specific force ``R^T (a - g)`` (computed here, never
   MuJoCo's accelerometer sensor, which can read 0 in MJX) + noise, clipped to ±16 g;
2. the firmware's 2-pole Butterworth low-pass (``lpf2p`` in ``filter.c``), 80 Hz gyro / 30 Hz accel;
3. every ``physics_hz / estimator_hz`` substeps, the firmware's Mahony complementary filter
   (``sensfusion6.c``, twoKp = 0.8, twoKi = 0.002) on the filtered signals.

:func:`read_obs` turns a :class:`SensorState` into the paper's 9-dim state (deg/s, deg, m/s^2) as
the firmware logs it (pitch positive nose up: :func:`log_euler`, :data:`sim.constants.
LOG_PITCH_SIGN`) and :func:`quantise_obs` applies the log block's encoding. The noise comes
from a counter-based Threefry stream (:func:`random_pairs`) turned into normals by
:func:`normals_from_words`. All functions act on one world; ``vmap`` for batches. References as
in :mod:`sim.config`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sim.config import SimConfig, estimator_ratio
from sim.constants import LOG_EULER_SIGNS
from sim.dynamics import euler_from_quat, sincos

DEG = 180.0 / math.pi


def log_euler(q):
    """``[..., 3]`` (roll, pitch, yaw) in deg of ``[..., 4]`` quaternions, as the firmware logs
    ``stabilizer.roll/pitch/yaw``: the ZYX Euler angles of :func:`sim.dynamics.euler_from_quat`
    with the pitch negated (positive nose up, :data:`sim.constants.LOG_PITCH_SIGN`)."""
    return euler_from_quat(q) * (DEG * LOG_EULER_SIGNS).astype(np.float32)


@struct.dataclass
class SensorState:
    """Filter states of one world.

    Attributes:
      gyro_lpf: lpf2p delay elements ``(d1, d2)``, each ``[3]``, of the gyro (deg/s).
      acc_lpf: lpf2p delay elements ``(d1, d2)``, each ``[3]``, of the accelerometer (m/s^2).
      gyro: ``[3]`` filtered gyro (deg/s), what the log block reads.
      acc: ``[3]`` filtered specific force (m/s^2).
      q_est: ``[4]`` estimator quaternion ``[w, x, y, z]``.
      integral: ``[3]`` estimator integral feedback (rad/s).
    """

    gyro_lpf: tuple[jnp.ndarray, jnp.ndarray]
    acc_lpf: tuple[jnp.ndarray, jnp.ndarray]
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
    """One ``lpf2pApply``: delay elements ``(d1, d2)``, each ``[...]``, input ``x [...]``.

    Returns ``((d1, d2), y)``. The two elements stay separate arrays (stacking them costs a
    transpose per substep under ``vmap``).
    """
    b0, b1, b2, a1, a2 = coeffs
    d1, d2 = delay
    d0 = x - d1 * a1 - d2 * a2
    y = d0 * b0 + d1 * b1 + d2 * b2
    return (d0, d1), y


def lpf2p_rest(x, coeffs):
    """Delay elements ``(d1, d2)`` of a filter that has seen the constant ``x`` forever."""
    _, _, _, a1, a2 = coeffs
    d = x / (1.0 + a1 + a2)
    return (d, d)


def mahony_step(q, integral, gyro_rad, acc, dt, kp, ki):
    """The firmware's ``sensfusion6UpdateQ`` (Mahony) for one estimator period.

    Args:
      q: ``[4]`` estimate ``[w, x, y, z]``; integral: ``[3]``; gyro_rad: ``[3]`` rad/s;
      acc: ``[3]`` specific force (any unit; normalised); dt: seconds; kp, ki: firmware Kp, Ki.

    Returns:
      ``(q, integral)``.
    """
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    norm = jnp.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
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
    return q / jnp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), integral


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
        s = self.imu_filter(s, omega_body, specific_force, total_thrust, t, noise[:3], noise[3:])
        est = self.estimate(s)
        return s.replace(
            q_est=jnp.where(do_est, est.q_est, s.q_est),
            integral=jnp.where(do_est, est.integral, s.integral),
        )

    def imu_filter(
        self, s: SensorState, omega_body, specific_force, total_thrust, t, n_gyro, n_acc
    ):
        """One physics substep of the IMU: noisy, clipped samples through the lpf2p filters.

        Args as :meth:`imu_step`, with the noise split: ``n_gyro [3]``, ``n_acc [3]`` standard
        normals (either may be the float 0.0 when that noise is off). The estimator is untouched.
        """
        cfg = self.cfg
        thr = total_thrust / self.hover_total
        growth = 1.0 + cfg.gyro_noise_growth * t
        g_std = jnp.sqrt((self.gyro_white * growth) ** 2 + (cfg.gyro_vibration_dps * thr) ** 2)
        a_std = jnp.sqrt(self.acc_white**2 + (cfg.accel_vibration * thr) ** 2)
        gyro_raw = jnp.clip(omega_body * DEG + g_std * n_gyro, -cfg.gyro_range_dps,
                            cfg.gyro_range_dps)  # fmt: skip
        a_max = cfg.accel_range_g * cfg.gravity
        acc_raw = jnp.clip(specific_force + a_std * n_acc, -a_max, a_max)
        gyro_lpf, gyro = lpf2p_step(s.gyro_lpf, gyro_raw, self.gyro_coeffs)
        acc_lpf, acc = lpf2p_step(s.acc_lpf, acc_raw, self.acc_coeffs)
        return s.replace(gyro_lpf=gyro_lpf, acc_lpf=acc_lpf, gyro=gyro, acc=acc)

    def estimate(self, s: SensorState) -> SensorState:
        """One estimator period: Mahony on the filtered gyro and accelerometer of ``s``."""
        cfg = self.cfg
        q, integral = mahony_step(
            s.q_est, s.integral, s.gyro / DEG, s.acc, self.est_dt, cfg.estimator_kp,
            cfg.estimator_ki,
        )  # fmt: skip
        return s.replace(q_est=q, integral=integral)

    @property
    def noisy(self) -> bool:
        """Whether any IMU noise term is on (else the noise draws can be skipped)."""
        cfg = self.cfg
        return bool(self.gyro_white or self.acc_white or cfg.gyro_vibration_dps
                    or cfg.accel_vibration)  # fmt: skip

    def read_obs(self, s: SensorState):
        """The 9-dim log state ``[wx, wy, wz, roll, pitch, yaw, ax, ay, az]`` (deg/s, deg, m/s²):
        the body-frame gyro and accelerometer, and the estimate's :func:`log_euler` (pitch
        positive nose up, as the firmware logs it, while ``wy`` is positive nose down)."""
        return jnp.concatenate([s.gyro, log_euler(s.q_est), s.acc])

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


# --- noise ---------------------------------------------------------------------------------------

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def threefry2x32(k0, k1, x0, x1):
    """Threefry-2x32 (20 rounds, Salmon et al. 2011) of counters ``x0, x1`` under key ``k0, k1``.

    The hash behind ``jax.random``'s default PRNG, bit for bit with
    ``jax.extend.random.threefry_2x32``, but unrolled in plain ``uint32`` ops so XLA fuses it into
    one loop (jax's CPU lowering is a rolled ``while`` of five iterations, which dominated a
    control step). Arguments broadcast.
    """

    def rotl(v, d):
        return (v << np.uint32(d)) | (v >> np.uint32(32 - d))

    ks = (k0, k1, k0 ^ k1 ^ np.uint32(0x1BD11BDA))
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ rotl(x1, r)
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def random_pairs(key, counter, index):
    """Two blocks of uint32 words of a counter-based stream: Threefry of ``(counter, index)``.

    Args:
      key: a typed PRNG key (one world's); its first and last data words key the hash.
      counter: int scalar, e.g. the control step. index: int array ``[...]``, e.g. the draw within
        the control step. Distinct ``(counter, index)`` give independent words.

    Returns:
      ``(words0, words1)``, each uint32 ``[...]`` shaped like ``index``.
    """
    data = jax.random.key_data(key).reshape(-1).astype(jnp.uint32)
    c = jnp.asarray(counter).astype(jnp.uint32)
    return threefry2x32(data[0], data[-1], c, jnp.asarray(index).astype(jnp.uint32))


def uniform_from_words(words):
    """Floats in ``[0, 1)`` from uint32 ``words`` (23 mantissa bits, as ``jax.random.uniform``)."""
    mant = (words >> np.uint32(9)) | np.uint32(0x3F800000)
    return jax.lax.bitcast_convert_type(mant, jnp.float32) - 1.0


def normals_from_words(words0, words1):
    """Two independent standard normals per pair of uint32 words (Box-Muller).

    Cheaper on CPU than ``jax.random.normal``'s inverse erf (~2.5 against ~4.5 ns a normal),
    with its own vectorisable ``sincos``. Tails reach 5.6 sigma (23-bit uniforms).
    """
    r = jnp.sqrt(-2.0 * jnp.log(1.0 - uniform_from_words(words0)))  # 1 - u in (0, 1]
    sin, cos = sincos((2.0 * np.pi) * uniform_from_words(words1))
    return r * cos, r * sin


def quantise_vbat(vbat):
    """Battery voltage as the log block carries it (whole millivolts), in volts."""
    return jnp.round(vbat * 1000.0) / 1000.0
