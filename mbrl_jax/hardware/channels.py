"""The controller's observation on hardware: the 9 logged dims plus the model's extra channels.

A model trained with ``model.extra_channels`` (:data:`mbrl_jax.data.history.CHANNELS`) observes
``[9 logged dims, predicted channels, input channels]`` (:func:`~mbrl_jax.data.history.
ordered_channels`), as the simulated flights hand it (:func:`mbrl_jax.experiment.flights.
observation`): ``zrange`` the height sensor's range (m), ``vbat`` the battery (V). A controller
says which it observes with a ``channels`` attribute (:class:`~mbrl_jax.planning.controller.
MPCController` has its model's); one without it observes the 9 dims, unchanged.

Where each comes from on the link (:data:`SOURCES`): ``zrange`` is ``range.zrange`` of the height
log block, only with a Z-ranger v2 / Flow v2 deck (:attr:`~.link.CrazyflieLink.height_on`), so
:func:`missing_channel` names a model that asks for it on a link without one (the link refuses
before arming, :class:`~.link.CrazyflieLink`'s ``channels``); ``vbat`` is ``pm.vbat``, logged in
both command modes; ``vel_x`` / ``vel_y`` / ``vel_z`` are the Kalman filter's velocity
``kalman.statePX`` / ``statePY`` / ``statePZ`` of the velocity log block
(:data:`sim.packets.VELOCITY_BLOCK`, :attr:`~.link.CrazyflieLink.velocity_on`), turned from the
body frame into the heading frame the simulated estimate is in (:func:`sim.packets.
body_to_heading`). The link logs them only where the firmware keeps them true
(:func:`velocity_support`): the Kalman filter running (``stabilizer.estimator = 2``; a Flow v2
deck selects it), a Flow v2 deck for ``vel_x`` / ``vel_y`` (without the optical flow the
horizontal velocity only integrates the accelerometer and drifts) and a height deck for
``vel_z``; else :func:`missing_channel` names the deck or the setting that is missing.

:class:`Observer` builds each step's observation. A channel's reading that is invalid this step
(NaN: a stale or out-of-range height, no battery sample yet) holds the last valid one of the
flight, as the simulated height sensor holds through a dropout, for at most ``max_hold_s``
(:class:`Hold`); past that, or before the flight's first valid one, the flight stops
(``STALE_STATE``): the controller is never handed a NaN, nor a reading older than the state's
own staleness bound. So that the first step has one, the loop waits before a flight's first
deadline until the link's newest sample holds a valid reading of every channel
(:func:`missing_readings`, ``hardware.first_reading_s``). The hold is timed on the steps'
deadlines, which the journal records (``t_deadline``), so the dataset export applies the same
rule to a journal's readings (:func:`held_readings`,
:func:`mbrl_jax.hardware.flightlog.flight_to_dataset`): a row's channel value is what a
controller observing it would have been handed at that step, NaN where it would have stopped
the flight.
"""

from __future__ import annotations

import math

import numpy as np

from mbrl_jax.data.dataset import STATE_DIM
from mbrl_jax.data.history import ordered_channels
from mbrl_jax.hardware.safety import SafetyStop, StopReason
from sim import packets
from sim.packets import StateSample

# extra channel -> (the StateSample field that carries it, the firmware's log variable)
SOURCES: dict[str, tuple[str, str]] = {
    "zrange": ("zrange", "range.zrange"),
    "vel_x": ("vel_x", "kalman.statePX"),
    "vel_y": ("vel_y", "kalman.statePY"),
    "vel_z": ("vel_z", "kalman.statePZ"),
    "vbat": ("vbat", "pm.vbat"),
}
VELOCITY = ("vel_x", "vel_y", "vel_z")
# a resting reading of each channel, for compiling a controller before the flights (any finite
# value would do: only the shapes are traced)
RESTING: dict[str, float] = {
    "zrange": 0.003,
    "flow_x": 0.0,
    "flow_y": 0.0,
    "vel_x": 0.0,
    "vel_y": 0.0,
    "vel_z": 0.0,
    "vbat": 3.9,
}


def controller_channels(controller) -> tuple[str, ...]:
    """The extra channels ``controller`` observes after the 9 logged dims, in state-vector order
    (its ``channels`` attribute; none: ``()``). ``ValueError`` names an unknown one."""
    return ordered_channels(tuple(getattr(controller, "channels", ()) or ()))


def observation_dim(channels) -> int:
    return STATE_DIM + len(tuple(channels))


def resting_observation(channels=()) -> np.ndarray:
    """``[9 + C]`` float32: a level body at rest (1 g on z) with resting channel readings."""
    obs = np.zeros(observation_dim(channels), np.float32)
    obs[8] = 9.81
    obs[STATE_DIM:] = [RESTING[c] for c in channels]
    return obs


def velocity_support(channels, decks, estimator: int | None, logged: bool, found: str = "") -> str:
    """Why the firmware cannot give the velocity channels among ``channels`` true values (the
    clause of :func:`missing_channel`'s message, naming the fix); ``""`` when it can.

    Args:
      channels: the controller's extra channels.
      decks: the deck params that read non-zero (:data:`sim.packets.HEIGHT_DECK_PARAMS`).
      estimator: ``stabilizer.estimator`` as read (None: not in the firmware, not checked).
      logged: whether the log TOC holds ``kalman.statePX`` / ``statePY`` / ``statePZ``.
      found: the deck params as read (``deck.bcZRanger2 = 1, deck.bcFlow2 = 0``), if known.
    """
    vel = [c for c in VELOCITY if c in tuple(channels)]
    xy = [c for c in vel if c != "vel_z"]
    got = found or ", ".join(f"{d} = 0" for d in packets.HEIGHT_DECK_PARAMS if d not in decks)
    if xy and packets.FLOW_DECK_PARAM not in tuple(decks):
        return (
            f"{' and '.join(xy)} need{'s' if len(xy) == 1 else ''} a Flow v2 deck ({got}): "
            "without the optical flow the Kalman filter's kalman.statePX / statePY only "
            "integrate the accelerometer and drift; attach one, or fly a model without vel_x "
            "and vel_y"
        )
    if "vel_z" in vel and not set(decks) & set(packets.HEIGHT_DECK_PARAMS):
        return (
            f"vel_z needs a Z-ranger v2 or Flow v2 deck ({got}): without a height sensor the "
            "Kalman filter's kalman.statePZ drifts; attach one, or fly a model without vel_z"
        )
    if vel and estimator is not None and estimator != packets.KALMAN_ESTIMATOR:
        return (
            f"the Kalman filter does not run ({packets.ESTIMATOR_PARAM} = {estimator}; the "
            "complementary filter is 1), so kalman.statePX / statePY / statePZ stay at zero: "
            f"set {packets.ESTIMATOR_PARAM}=2 (a Flow v2 deck selects it), or fly a model "
            "without vel_x, vel_y and vel_z"
        )
    if vel and not logged:
        return (
            "the firmware's log TOC has no kalman.statePX / statePY / statePZ (the Kalman "
            "estimator is not built in): fly a model without vel_x, vel_y and vel_z"
        )
    return ""


def missing_channel(
    channels,
    height_on: bool,
    height_sensor: str,
    where: str,
    found: str = "",
    velocity_on: bool | None = None,
    velocity_why: str = "",
) -> str | None:
    """A one-line error when the model observes a channel the link does not deliver, else None.

    Args:
      channels: the controller's extra channels (:func:`controller_channels`).
      height_on: whether the link logs ``range.zrange`` (a height deck, ``height_sensor`` not off).
      height_sensor: ``hardware.height_sensor`` (names the fix).
      where: the URI (starts the message).
      found: what the link found instead (``deck.bcZRanger2 = 0, ...``), if known.
      velocity_on: whether the link logs the velocity block (``vel_*``); None: not known yet
        (before connecting), not checked.
      velocity_why: why it does not (:func:`velocity_support`), if known.
    """
    flow = [c for c in ("flow_x", "flow_y") if c in tuple(channels)]
    if flow:  # sim/flow.py models the deck; the link does not log it yet
        return (
            f"{where}: the model observes the optical flow ({', '.join(flow)} in its "
            "extra_channels), which the hardware link does not log yet (the Flow v2 deck's "
            "motion.deltaX / motion.deltaY): fly a model without flow_x and flow_y"
        )
    vel = [c for c in VELOCITY if c in tuple(channels)]
    if vel and velocity_on is False:
        why = velocity_why or (
            "this link does not log it (opened without the velocity block: open the link with "
            "the controller's channels)"
        )
        return (
            f"{where}: the model observes the velocity estimate ({', '.join(vel)} in its "
            f"extra_channels), but {why}"
        )
    if "zrange" not in tuple(channels) or height_on:
        return None
    head = f"{where}: the model observes the height (zrange in its extra_channels)"
    if height_sensor == "off":
        return f"{head}, but hardware.height_sensor=off: set it to auto or required"
    return (
        f"{head}, but no Z-ranger v2 or Flow v2 deck logs range.zrange"
        + (f" ({found})" if found else "")
        + ": attach one, or fly a model without zrange"
    )


def missing_readings(sample: StateSample | None, channels) -> tuple[str, ...]:
    """The log variables (``range.zrange``, ``pm.vbat``) of ``channels`` that ``sample`` holds
    no valid (finite) reading of, in the order of ``channels``; all of them without a sample."""
    return tuple(
        SOURCES[c][1]
        for c in channels
        if sample is None or not math.isfinite(float(getattr(sample, SOURCES[c][0])))
    )


class Hold:
    """The hold rule of one channel over one flight.

    Called with each step's reading ``v`` and time ``now`` (s, monotonic, non-decreasing): a
    finite reading is returned and becomes the held one; a NaN gives the held one while it is at
    most ``max_hold_s`` old, else NaN (no valid reading yet in this flight, or held too long).
    ``t`` is the time of the held reading (``-inf``: none yet).
    """

    def __init__(self, max_hold_s: float):
        self.max_hold_s = float(max_hold_s)
        self.value, self.t = math.nan, -math.inf

    def __call__(self, v: float, now: float) -> float:
        if math.isfinite(v):
            self.value, self.t = v, now
            return v
        return self.value if now - self.t <= self.max_hold_s else math.nan


def held_readings(values, times, max_hold_s: float) -> np.ndarray:
    """``[n]`` float32: :class:`Hold` applied to one flight's readings ``values [n]`` at
    ``times [n]`` (step order), NaN where the loop's :class:`Observer` would stop the flight."""
    hold = Hold(max_hold_s)
    return np.array(
        [hold(float(v), float(t)) for v, t in zip(values, times, strict=True)], np.float32
    )


class Observer:
    """Builds the controller's observation ``[9 + C]`` of each step of one flight.

    Args:
      channels: the extra channels, in state-vector order (:func:`controller_channels`).
      max_hold_s: how long an invalid reading may hold the last valid one (the loop passes
        ``hardware.link_timeout_s``, the state's own staleness bound).
    """

    def __init__(self, channels=(), max_hold_s: float = 0.1):
        self.channels = tuple(channels)
        self.max_hold_s = float(max_hold_s)
        self._holds = [Hold(max_hold_s) for _ in self.channels]

    def __call__(self, sample: StateSample, now: float) -> np.ndarray:
        """The observation of ``sample`` at step time ``now`` (s, monotonic; the loop passes the
        step's deadline).

        Raises:
          SafetyStop: ``STALE_STATE`` when a channel has had no valid reading for longer than
            ``max_hold_s`` (or none yet in this flight).
        """
        state = np.asarray(sample.state, np.float32).reshape(STATE_DIM)
        if not self.channels:
            return state.copy()
        out = np.empty(observation_dim(self.channels), np.float32)
        out[:STATE_DIM] = state
        for i, (name, hold) in enumerate(zip(self.channels, self._holds, strict=True)):
            field, var = SOURCES[name]
            v = hold(float(getattr(sample, field)), now)
            if math.isnan(v):
                since = (
                    "none yet in this flight"
                    if hold.t == -math.inf
                    else f"none for {now - hold.t:.2f} s"
                )
                raise SafetyStop(
                    StopReason.STALE_STATE,
                    f"{var}: {since} (the model observes {name}; holds at most "
                    f"{self.max_hold_s:g} s)",
                )
            out[STATE_DIM + i] = v
        return out
