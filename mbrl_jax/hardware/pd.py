"""Plain controllers for hardware tests and first flights: hover PWMs, attitude PD, random PWMs.

Both follow the loop's ``Controller`` duck type (``reset()``, ``act(obs [9]) -> pwm [4]``). They
are real controllers, not stand-ins for the MPC: the PD holds a simulated Crazyflie level, which
is what the connect / take off / hover / stop tests fly, and gives a baseline on hardware.

Conventions (``sim/config.py``, firmware ``power_distribution_quadrotor.c``): body x forward,
y left, z up; motors M1 front-right, M2 back-right, M3 back-left, M4 front-left; a torque about
+x (``r``), +y (``p``), +z (``y``) in PWM units is mixed as
``m1 = T - r - p - y, m2 = T - r + p + y, m3 = T + r + p - y, m4 = T + r - p + y``. The gyro is
body-frame (positive ``wy``: nose down); the roll is the ZYX Euler angle (positive: left side
up); the logged pitch is the firmware's ``stabilizer.pitch``, positive NOSE UP
(:data:`mbrl_jax.data.dataset.PITCH_SIGN`), so the nose-down angle the ``p`` torque corrects is
``PITCH_SIGN * pitch``.
"""

from __future__ import annotations

import numpy as np

from mbrl_jax.data.dataset import PITCH_SIGN
from sim.pwm import sampling_box

MIX = np.array(
    [[-1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [1.0, 1.0, -1.0], [1.0, -1.0, 1.0]]
)  # [4 motors, (r, p, y)]


def pd_command(obs, equilibrium_pwm, kp: float, kd: float, kd_yaw: float, limit: float, xp=np):
    """The attitude PD's PWMs ``[..., 4]`` for observations ``obs [..., 9]`` (deg/s, deg):
    ``equilibrium_pwm`` plus the mixed torques ``-kp roll - kd wx``, ``-kp θ - kd wy`` (``θ =
    PITCH_SIGN pitch``, the nose-down pitch of ``wy``'s sign: ``+kp pitch``), ``-kd_yaw wz``,
    each clipped to ``±limit``. ``xp``: ``numpy`` (the host loop's
    :class:`AttitudePD`) or ``jax.numpy`` (batched simulated flights), one rule for both."""
    wx, wy, wz, roll, pitch = (obs[..., i] for i in range(5))
    nose_down = PITCH_SIGN * pitch
    torque = xp.stack([-kp * roll - kd * wx, -kp * nose_down - kd * wy, -kd_yaw * wz], axis=-1)
    return equilibrium_pwm + xp.clip(torque, -limit, limit) @ MIX.T


def takeoff_command(ramp, obs, gains, xp=np):
    """The takeoff's PWMs ``[..., 4]`` at one step: the ramp's row ``ramp [4]`` for every
    observation ``obs [..., 9]``, plus (``gains``, :func:`sim.episode.takeoff_gains`'s
    ``(kp, kd, kd_yaw, limit)``) the attitude PD's mixed torques on it (:func:`pd_command` with
    the ramp as its centre); ``gains=None``: the ramp alone. The one rule of the simulated
    flights (``xp=jax.numpy``), the hardware loop and ``benchmarks/robustness.py``."""
    if gains is None:
        return xp.broadcast_to(ramp, (*obs.shape[:-1], 4))
    return pd_command(obs, ramp, *gains, xp=xp)


class HoverController:
    """Always ``pwm`` (``[4]``): open-loop hover, e.g. to measure the equilibrium PWMs."""

    def __init__(self, pwm):
        self.pwm = np.asarray(pwm, np.float64).reshape(4)

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        del obs
        return self.pwm.copy()


class AttitudePD:
    """PD on roll, pitch (angle + rate) and yaw rate around constant equilibrium thrust.

    Args:
      equilibrium_pwm: ``[4]`` hover PWMs (thrust is not controlled: the body drifts vertically).
      kp: PWM per degree of roll/pitch.
      kd: PWM per deg/s of roll/pitch rate.
      kd_yaw: PWM per deg/s of yaw rate.
      limit: the torque terms are clipped to +-limit PWM.
    """

    def __init__(self, equilibrium_pwm, kp: float = 150.0, kd: float = 15.0, kd_yaw: float = 10.0,
                 limit: float = 8000.0):  # fmt: skip
        self.eq = np.asarray(equilibrium_pwm, np.float64).reshape(4)
        self.kp, self.kd, self.kd_yaw, self.limit = kp, kd, kd_yaw, limit

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        """``obs [9]`` (deg/s, deg, m/s^2) -> ``pwm [4]``."""
        obs = np.asarray(obs, np.float64)
        return pd_command(obs, self.eq, self.kp, self.kd, self.kd_yaw, self.limit)


class RandomActions:
    """Uniform PWMs on the 256 grid in ``p_eq +- sigma`` each step (the paper's initial data).

    Args:
      p_eq: ``[4]`` centre PWMs. sigma: half-width. rng: a seeded ``np.random.Generator``.
    """

    def __init__(self, p_eq, sigma: float, rng: np.random.Generator):
        self.lo, self.hi = sampling_box(np.asarray(p_eq, np.float64), sigma)
        self.rng = rng

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        del obs
        return self.rng.integers(self.lo, self.hi + 1).astype(np.float64) * 256.0
