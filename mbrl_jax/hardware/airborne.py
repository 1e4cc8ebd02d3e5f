"""Liftoff on a real robot: the episode rule of :mod:`sim.episode` without a position sensor.

The simulator knows the body's height; a Crazyflie without a height deck does not. Its liftoff
is estimated from the IMU the log block already carries:

* the accelerometer's specific force ``f`` (body frame, m/s^2) is turned to the world vertical
  with the logged roll and pitch: ``f_z = -sin(θ) fx + sin(roll) cos(θ) fy + cos(roll) cos(θ)
  fz``, ``θ = PITCH_SIGN pitch`` the ZYX (nose-down) pitch of the firmware's nose-up logged one
  (:data:`mbrl_jax.data.dataset.PITCH_SIGN`), so ``f_z = sin(pitch) fx + ...``;
* the first sample of a flight (motors spinning up, the body on its legs) calibrates gravity as
  the accelerometer reads it, ``g0 = f_z(0)``, which also removes a constant bias;
* ``a = f_z - g0`` is integrated twice from rest; the floor holds the body, so the estimated
  height and speed never go below zero;
* liftoff is the first step whose estimated height reaches ``liftoff_height`` (5 cm, as in the
  simulator).

Over the first second of a flight the double integral drifts by about ``0.5 b t^2`` for an
accelerometer bias ``b`` left after the calibration (1 cm at 0.08 m/s^2 after 0.5 s), so it is
used only to find liftoff. A landing is not detected from the IMU alone: without a height deck a
flight ends by the angle limit (a crash tips the body), the airborne-time cap or a fault. With a
height reading (``range.zrange`` of a Z-ranger/Flow deck, metres) both liftoff and landing use
it directly, as the simulator's rule does: liftoff at ``rest + liftoff_height``, landing when the
reading falls back within ``landing_margin`` of the resting reading (the first reading of the
flight).

Which one flies: the hardware loop (:mod:`.loop`) passes the logged ``range.zrange`` when the
link's height channel is on (a Z-ranger v2 or Flow v2 deck found and ``hardware.height_sensor``
not ``off``; ``scripts/fly.py`` prints ``height channel ON`` or ``OFF`` after connecting), and the
accelerometer estimate flies otherwise. A height reading that is NaN (out of range, stale) is
not passed: the height detector keeps its state rather than fall back to the IMU mid-flight.
"""

from __future__ import annotations

import math

from mbrl_jax.data.dataset import PITCH_SIGN

G = 9.81


class LiftoffDetector:
    """Per-flight liftoff (and, with a height reading, landing) detection; host-side state.

    ``update(obs, t, height=None)`` takes the logged state ``obs [9]`` (dataset layout: deg/s,
    deg, m/s^2), the host time ``t`` (s) and optionally a height reading (m); returns whether
    the body is airborne now. ``t_liftoff`` is the time of liftoff (``None`` before it),
    ``landed`` is set once a height reading shows the body back on the floor.
    """

    def __init__(self, liftoff_height: float = 0.05, landing_margin: float = 0.01):
        self.liftoff_height = float(liftoff_height)
        self.landing_margin = float(landing_margin)
        self.reset()

    def reset(self) -> None:
        self.t_liftoff: float | None = None
        self.landed = False
        self.height_est = 0.0
        self._v = 0.0
        self._g0: float | None = None
        self._t: float | None = None
        self._rest: float | None = None

    @staticmethod
    def vertical_specific_force(obs) -> float:
        """World-vertical component (m/s^2) of the accelerometer reading of ``obs [9]``."""
        roll = math.radians(float(obs[3]))
        pitch = PITCH_SIGN * math.radians(float(obs[4]))  # ZYX, positive nose down
        fx, fy, fz = float(obs[6]), float(obs[7]), float(obs[8])
        cp = math.cos(pitch)
        return -math.sin(pitch) * fx + math.sin(roll) * cp * fy + math.cos(roll) * cp * fz

    def update(self, obs, t: float, height: float | None = None) -> bool:
        if height is not None and math.isfinite(height):
            return self._update_height(float(height), t)
        f_z = self.vertical_specific_force(obs)
        if self._g0 is None:
            self._g0, self._t = f_z, t
            return False
        dt = max(t - self._t, 0.0)
        self._t = t
        self._v += (f_z - self._g0) * dt
        self.height_est += self._v * dt
        if self.height_est <= 0.0:  # on the floor: it holds the body
            self.height_est, self._v = 0.0, max(self._v, 0.0)
        if self.t_liftoff is None and self.height_est >= self.liftoff_height:
            self.t_liftoff = t
        return self.t_liftoff is not None

    def _update_height(self, h: float, t: float) -> bool:
        if self._rest is None:
            self._rest = h
        self.height_est = h - self._rest
        if self.t_liftoff is None and self.height_est >= self.liftoff_height:
            self.t_liftoff = t
        elif self.t_liftoff is not None and self.height_est < self.landing_margin:
            self.landed = True
        return self.t_liftoff is not None

    def airborne_time(self, t: float) -> float:
        """Seconds since liftoff at host time ``t`` (0 before liftoff)."""
        return 0.0 if self.t_liftoff is None else max(t - self.t_liftoff, 0.0)
