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

import dataclasses

import numpy as np

from mbrl_jax.data.dataset import PITCH_SIGN
from sim.episode import attitude_gains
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


@dataclasses.dataclass(frozen=True)
class ExploreProfile:
    """The random-action flights of the initial data (rollout 0): the root ``explore`` node, flown
    by the simulated flights (:func:`mbrl_jax.experiment.flights.explore_policy`) and on a robot
    (:class:`RandomActions`) by one rule, :func:`explore_centre`.

    Each step, each motor's PWM is uniform on the 256 grid in ``c +- sigma``. With every field
    but ``sigma`` at its default, ``c = p_eq``: the paper's random actions. ``kp`` / ``kd`` /
    ``kd_yaw`` > 0 (PWM per deg and deg/s, torques clipped to ``+-torque_limit``) centre ``c``
    on the attitude PD's command for the observed state (:func:`pd_command`), so the flights
    stay level for seconds instead of tipping over in a fraction of one; ``collective`` > 0
    adds one offset to all four motors, drawn per flight uniform in ``+-collective``, so the
    flights climb and sink at different rates (the data then holds the collective thrust's
    effect on the climb, which per-step noise averages away). ``max_s`` > 0 ends a random-action
    flight after that long airborne (the simulator's ``sim.max_time_s``, the hardware's
    ``hardware.max_flight_s``, whichever is shorter), so the initial points come from more
    flights. In ``conf/config.yaml`` ``sigma`` is ``${planner.sigma}`` (the random shooter's
    box; on a robot, ``conf/fly.yaml``, the vehicle's ``sigma``).
    """

    sigma: float = 5000.0
    kp: float = 0.0
    kd: float = 0.0
    kd_yaw: float = 0.0
    torque_limit: float = 8000.0
    collective: float = 0.0
    max_s: float = 0.0


def validate_explore(p: ExploreProfile) -> None:
    """Raises ``ValueError`` naming the first out-of-range field (``explore.x``)."""
    for name in ("sigma", "kp", "kd", "kd_yaw", "collective", "max_s"):
        v = getattr(p, name)
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"explore.{name}={v} must be finite and >= 0")
    if not (np.isfinite(p.torque_limit) and p.torque_limit > 0):
        raise ValueError(f"explore.torque_limit={p.torque_limit} must be finite and > 0")


def explore_gains(p: ExploreProfile) -> tuple[float, float, float, float] | None:
    """``(kp, kd, kd_yaw, torque_limit)`` of the random-action flights' PD, ``None`` when off
    (:func:`sim.episode.attitude_gains`, the takeoff's rule)."""
    return attitude_gains(p)


def explore_cap(p: ExploreProfile, cap_s: float) -> float:
    """The random-action flights' airborne cap: ``p.max_s`` when set and shorter than the
    flight cap ``cap_s`` (``sim.max_time_s``, ``hardware.max_flight_s``), else ``cap_s``."""
    return float(p.max_s) if 0 < p.max_s < cap_s else float(cap_s)


def explore_centre(obs, p_eq, offset, gains, xp=np):
    """The centre ``c [..., 4]`` of a random-action step's box: ``p_eq + offset`` (``offset``
    ``[..., 1]``, the flight's collective offset, or ``None``: none), plus with ``gains``
    (:func:`explore_gains`) the attitude PD's mixed torques on ``obs [..., 9]``. One rule for
    the simulated flights (``xp=jax.numpy``) and :class:`RandomActions`."""
    centre = p_eq if offset is None else p_eq + offset
    if gains is None:
        return xp.broadcast_to(centre, (*obs.shape[:-1], 4))
    return pd_command(obs, centre, *gains, xp=xp)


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
    """Uniform PWMs on the 256 grid in ``c +- sigma`` each step: the paper's initial data with
    ``c = p_eq``, or (``profile``, :class:`ExploreProfile`) around :func:`explore_centre`: the
    attitude PD's command for the observed state plus a collective offset drawn per flight.

    Args:
      p_eq: ``[4]`` centre PWMs. sigma: half-width (``profile.sigma`` when a profile is given).
      rng: a seeded ``np.random.Generator``. profile: the random-action flights' profile.
    """

    def __init__(self, p_eq, sigma: float, rng: np.random.Generator,
                 profile: ExploreProfile | None = None):  # fmt: skip
        self.p_eq = np.asarray(p_eq, np.float64).reshape(4)
        self.sigma = float(profile.sigma if profile is not None else sigma)
        self.gains = None if profile is None else explore_gains(profile)
        self.collective = 0.0 if profile is None else float(profile.collective)
        self.lo, self.hi = sampling_box(self.p_eq, self.sigma)
        self.rng = rng
        self.offset = 0.0

    def reset(self) -> None:
        """A new flight: draws its collective offset (none when ``collective`` is 0)."""
        if self.collective > 0:
            self.offset = float(self.rng.uniform(-self.collective, self.collective))

    def act(self, obs) -> np.ndarray:
        if self.gains is None and self.offset == 0.0:
            lo, hi = self.lo, self.hi
        else:
            obs = np.asarray(obs, np.float64)[:9]
            c = explore_centre(obs, self.p_eq, np.array([self.offset]), self.gains)
            lo, hi = sampling_box(c, self.sigma)
        return self.rng.integers(lo, hi + 1).astype(np.float64) * 256.0
