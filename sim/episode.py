"""What a flight is: liftoff, airborne time, how it ends, and the open-loop takeoff that starts it.

One rule for every backend (fast, MJX, C, the UDP Crazyflie's ground truth) and the hardware loop:

* **Liftoff** is the first control step whose end finds the body at least ``liftoff_height``
  (5 cm) above its resting height. Time before it (the takeoff ramp, skimming the floor) is not
  flight.
* **Flight time** is airborne time: from liftoff to the end of the flight.
* A flight **ends** at the angle limit (``|roll|`` or ``|pitch|`` above ``max_angle_deg``, also
  on the floor), a **crash** (a leg touches the floor after liftoff: a landing is a crash),
  **leaving the room** (a wall or the ceiling within ``body_radius``, or a non-finite state), the
  **time cap** (``max_time_s`` of airborne time), or **no liftoff** (still not lifted off
  ``liftoff_window_s`` after the start: 0 s of flight).

The takeoff is the paper's "clean" 250 ms open-loop ramp, as a :class:`TakeoffProfile` of the
vehicle's equilibrium PWMs (what a user knows of a robot, not the simulator's true hover), so the
same object drives the simulated flights and the real ones (:func:`takeoff_schedule`). Its
optional attitude feedback (:func:`takeoff_gains`: the attitude PD's torques on the observed
state added to the ramp, ``mbrl_jax.hardware.pd.takeoff_command``) is off by default.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax.numpy as jnp
import numpy as np

from sim import constants
from sim import dynamics as dyn
from sim.config import SimConfig
from sim.pwm import quantize

TAKEOFF_SHAPES = ("trapezoid", "linear")


def rest_height(cfg: SimConfig) -> float:
    """Height of the COM of a level body resting on its legs."""
    return cfg.leg_radius - cfg.leg_z


def check_termination(pos, quat, was_airborne, t_liftoff, time, cfg: SimConfig):
    """``(airborne, t_liftoff, reason)`` after a control step ending at ``time`` (s).

    ``pos [3]``, ``quat [4]`` the true pose; ``was_airborne`` and ``t_liftoff`` the episode
    state before the step. Reason 0 while running; priority: angle, crash, room, cap, no liftoff.
    The one rule of every backend, so they end flights alike (pure ``jnp``, no reductions: they
    fuse badly in the batched step; the C backend jits it for one world).
    """
    any_of = functools.partial(functools.reduce, jnp.logical_or)
    rpy = dyn.euler_from_quat(quat)
    angle = jnp.maximum(jnp.abs(rpy[0]), jnp.abs(rpy[1])) > math.radians(cfg.max_angle_deg)
    lifts = ~was_airborne & (pos[2] >= rest_height(cfg) + cfg.liftoff_height)
    airborne = was_airborne | lifts
    t_liftoff = jnp.where(lifts, time, t_liftoff)
    row = dyn.parts(dyn.quat_to_mat(quat)[2])
    legs_z = [pos[2] + dyn.const_dot(leg, row) for leg in dyn.make_params(cfg).leg_pos]
    crash = was_airborne & any_of([z < cfg.leg_radius + 1e-3 for z in legs_z])
    half = np.asarray(cfg.room_size[:2], np.float32) / 2 - cfg.body_radius
    left = any_of(
        [jnp.abs(pos[0]) > half[0], jnp.abs(pos[1]) > half[1]]
        + [pos[2] > cfg.room_size[2] - cfg.body_radius]
        + [~jnp.isfinite(x) for x in (*dyn.parts(pos), *dyn.parts(quat))]
    )
    timecap = airborne & (time - t_liftoff >= cfg.max_time_s - 1e-4)
    no_liftoff = ~airborne & (time >= cfg.liftoff_window_s - 1e-4)
    reason = jnp.int32(constants.RUNNING)
    for cond, code in ((no_liftoff, constants.NO_LIFTOFF), (timecap, constants.TIME_CAP),
                       (left, constants.LEFT_ROOM), (crash, constants.CRASH),
                       (angle, constants.ANGLE_LIMIT)):  # fmt: skip
        reason = jnp.where(cond, jnp.int32(code), reason)  # last assignment wins: priority order
    return airborne, t_liftoff, reason


def airborne_time(airborne, t_liftoff, time):
    """Flight time (s): time since liftoff, 0 before it (any array module, broadcasting)."""
    return (time - t_liftoff) * airborne


def episode_steps(cfg: SimConfig, control_hz: float) -> int:
    """Control steps that bound a flight: the liftoff window plus the airborne cap."""
    return int(math.ceil((cfg.liftoff_window_s + cfg.max_time_s) * control_hz - 1e-6))


# --- the takeoff ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TakeoffProfile:
    """The open-loop takeoff: PWMs as fractions of the vehicle's equilibrium PWMs ``p_eq``.

    ``trapezoid`` (default): from ``start_frac`` up to ``peak_frac`` over ``rise_s``, held, then
    down to ``end_frac`` over the last ``fall_s`` of ``duration_s``: a short burst that leaves
    the floor decisively (>= 5 cm at the hand-over on the nominal robot) and hands over with the
    vertical speed reduced, before open-loop tilt grows (``benchmarks/robustness.py``).
    ``linear``: the paper's ramp from ``start_frac`` to ``peak_frac`` over ``duration_s``
    (``rise_s``, ``fall_s`` and ``end_frac`` unused). Registered as the ``takeoff`` node of the
    root config and of fly.py.

    Attitude feedback (off while ``kp``, ``kd`` and ``kd_yaw`` are all 0, the default): each
    takeoff step adds the attitude PD's mixed torques on the observed state to the ramp's PWMs
    (``-kp roll - kd wx``, ``+kp pitch - kd wy``, ``-kd_yaw wz`` in PWM per deg and deg/s, each
    clipped to ``±torque_limit``; :func:`mbrl_jax.hardware.pd.pd_command`), in the simulated
    flights and the hardware loop alike. An open-loop ramp tilts a robot with unequal motors by
    the square of the time it flies uncontrolled (a 10% weak motor: 20 deg at the hand-over);
    ``kp=300 kd=20 kd_yaw=10`` cuts that about 3x (``benchmarks/robustness.py``).
    """

    shape: str = "trapezoid"
    # shorter than the paper's 250 ms: asymmetric thrust tilts an open-loop body by the square of
    # the time it flies uncontrolled (hand-over tilt p50 9.8 deg here, 13 deg at 250 ms and 1.35)
    duration_s: float = 0.2
    start_frac: float = 0.8
    peak_frac: float = 1.45
    end_frac: float = 0.95
    rise_s: float = 0.04
    fall_s: float = 0.08
    kp: float = 0.0
    kd: float = 0.0
    kd_yaw: float = 0.0
    torque_limit: float = 8000.0


def validate_takeoff(p: TakeoffProfile) -> None:
    """Raises ``ValueError`` naming the first inconsistent field."""
    if p.shape not in TAKEOFF_SHAPES:
        raise ValueError(f"takeoff.shape={p.shape!r}, expected one of {TAKEOFF_SHAPES}")
    if not p.duration_s >= 0:
        raise ValueError(f"takeoff.duration_s={p.duration_s} must be >= 0")
    for name in ("start_frac", "peak_frac", "end_frac"):
        v = getattr(p, name)
        if not 0.0 <= v <= 1.8:
            raise ValueError(f"takeoff.{name}={v} must be in [0, 1.8] (fraction of p_eq)")
    if p.shape == "trapezoid" and not (0 <= p.rise_s and 0 <= p.fall_s
                                       and p.rise_s + p.fall_s <= p.duration_s + 1e-9):  # fmt: skip
        raise ValueError(
            f"takeoff.rise_s + fall_s = {p.rise_s + p.fall_s} must be within duration_s="
            f"{p.duration_s} (both >= 0)"
        )
    for name in ("kp", "kd", "kd_yaw"):
        v = getattr(p, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"takeoff.{name}={v} must be a finite gain >= 0 (0: no feedback)")
    if not (math.isfinite(p.torque_limit) and p.torque_limit > 0):
        raise ValueError(f"takeoff.torque_limit={p.torque_limit} must be > 0 (PWM)")


def takeoff_gains(p: TakeoffProfile) -> tuple[float, float, float, float] | None:
    """``(kp, kd, kd_yaw, torque_limit)`` of the takeoff's attitude feedback, ``None`` when it
    is off (every gain 0): what :func:`mbrl_jax.hardware.pd.takeoff_command` takes."""
    validate_takeoff(p)
    return attitude_gains(p)


def attitude_gains(p) -> tuple[float, float, float, float] | None:
    """``(kp, kd, kd_yaw, torque_limit)`` of a profile with those fields (the takeoff's, the
    random-action flights' ``ExploreProfile``), ``None`` when every gain is 0 (no feedback)."""
    if p.kp == p.kd == p.kd_yaw == 0:
        return None
    return (float(p.kp), float(p.kd), float(p.kd_yaw), float(p.torque_limit))


def takeoff_fraction(p: TakeoffProfile, t) -> np.ndarray:
    """Fraction of ``p_eq`` commanded at time ``t`` (s, array) after the start of the takeoff."""
    t = np.asarray(t, np.float64)
    if p.shape == "linear":
        knots_t, knots_f = [0.0, p.duration_s], [p.start_frac, p.peak_frac]
    else:
        hold_end = p.duration_s - p.fall_s
        knots_t = [0.0, p.rise_s, hold_end, p.duration_s]
        knots_f = [p.start_frac, p.peak_frac, p.peak_frac, p.end_frac]
    return np.interp(t, knots_t, knots_f)


def takeoff_schedule(p: TakeoffProfile, p_eq, control_hz: float) -> np.ndarray:
    """``[K, 4]`` float32 PWMs of the takeoff, K = ``duration_s * control_hz`` control steps.

    Step ``i`` (0-based) commands the profile at ``(i + 1) / K * duration_s`` (it ends exactly at
    its last value), times ``p_eq [4]`` (or a scalar), as the firmware applies it
    (:func:`sim.pwm.quantize`: floored to the 256 grid, inside ``0..65280``).
    """
    validate_takeoff(p)
    k = int(round(p.duration_s * control_hz))
    if k == 0:
        return np.zeros((0, 4), np.float32)
    p_eq = np.broadcast_to(np.asarray(p_eq, np.float64), (4,))
    frac = takeoff_fraction(p, np.arange(1, k + 1) / k * p.duration_s)
    pwm = frac[:, None] * p_eq[None]
    return quantize(pwm).astype(np.float32)
