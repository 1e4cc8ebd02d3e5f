"""The real-time host loop of one flight: newest state -> plan -> send, on a monotonic clock.

Step ``k`` of a flight has the deadline ``t0 + k / control_hz``. Before the first (and before
the motor latch is cleared), a controller that observes extra channels waits until the link's
newest sample holds a valid reading of each (:func:`wait_for_readings`: a deck's first height
arrives ~10 ms after the link opens), at most ``hardware.first_reading_s``. At each deadline the
loop

1. waits (at most ``pair_wait_frac`` of a period) for a log sample echoing the previous command's
   id, so that the state it plans from is the answer to the command it sent (``app`` mode);
2. takes the newest sample and checks it (:class:`~.safety.StateMonitor`: link, staleness,
   40 deg angle limit, the height ceiling, battery) and builds the controller's observation
   from it: the 9 logged dims plus the extra channels the controller's model observes
   (:mod:`.channels`; a NaN reading holds the last valid one for at most ``link_timeout_s`` of
   step deadlines);
3. during the first steps flies the takeoff (:func:`sim.episode.takeoff_schedule` of the
   equilibrium PWMs, the same profile as the simulated flights, with its attitude feedback on
   the logged state when its gains are set, :func:`~.pd.takeoff_command`; fed to the
   controller's ``record`` if it has one), afterwards asks ``controller.act(state)``;
4. validates and clamps the PWMs (:func:`~.safety.check_action`), quantises them to the
   firmware's 256-step grid and sends them with the next sequence id;
5. appends the step to the flight journal (:mod:`.flightlog`) and pets the guardian.

Deadline accounting per step: ``latency = t_send - deadline`` (wake-up lateness + pairing wait +
planning + send), ``jitter`` = lateness of the wake-up itself; a step whose command leaves later
than one period after its deadline is *missed*; the periods it overran are skipped (no bursts) and
counted as missed too. ``max_missed_deadlines`` consecutive misses stop the flight.

Flight time is airborne time, as in the simulator; ``max_flight_s`` counts from liftoff, and a
flight that has not lifted off ``liftoff_window_s`` after its start stops as ``NO_LIFTOFF`` with
0 s. Which detector (:class:`~.airborne.LiftoffDetector`) decides it depends on the link's height
channel (``link.height_on``, see :mod:`.link`): with a Z-ranger/Flow deck, the logged
``range.zrange`` gives liftoff (5 cm above the first reading of the flight) and landing (back
within 1 cm of it: the flight stops as ``LANDED``, the simulator's "a landing is a crash"; a
NaN reading, out of range or stale, is skipped); a reading above ``hardware.max_height_m`` is
the ceiling, a fault (``HEIGHT_LIMIT``); without one, the accelerometer estimate gives liftoff
only and there is no ceiling. The journal records the reading of every step (NaN without the
deck), and the velocity estimate of every step (NaN where the link does not log it,
:mod:`.link`).

Whatever ends the flight (time up, a safety stop, an exception, a signal through the guardian),
``finally`` sends the stop: zero PWMs plus the firmware's stop, before anything else happens.
"""

from __future__ import annotations

import math
import signal
import time
import traceback
from typing import NamedTuple, Protocol

import numpy as np

from mbrl_jax.hardware.airborne import LiftoffDetector
from mbrl_jax.hardware.channels import (
    Observer,
    controller_channels,
    missing_channel,
    missing_readings,
)
from mbrl_jax.hardware.config import HardwareConfig
from mbrl_jax.hardware.flightlog import FLAG_MISSED, FLAG_NEW_SAMPLE, FlightLogWriter, StepRecord
from mbrl_jax.hardware.pd import takeoff_command
from mbrl_jax.hardware.safety import Guardian, SafetyStop, StateMonitor, StopReason, check_action
from sim import packets
from sim.episode import TakeoffProfile, takeoff_gains, takeoff_schedule


class Controller(Protocol):
    """What the loop flies: ``reset()`` before a flight, ``act(obs [9 + C]) -> pwm [4]``.

    ``obs`` is the dataset state layout (deg/s, deg, m/s^2), followed by the readings of the
    ``C`` extra channels named by an optional ``channels`` attribute (``('zrange',)``: the
    height in m; see :mod:`.channels`; absent: ``C = 0``). An optional ``record(obs, pwm)`` is
    called for the open-loop ramp steps (the MPC controller keeps them in its history).
    """

    def reset(self) -> None: ...
    def act(self, obs: np.ndarray) -> np.ndarray: ...


class DeadlineStats(NamedTuple):
    """Timing of one flight's steps, in milliseconds (latency = deadline -> command sent)."""

    n_steps: int
    missed: int
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    jitter_ms: float  # std of the wake-up lateness
    paired_frac: float  # steps whose state echoed the previous command's id (nan: no echo)


class FlightResult(NamedTuple):
    flight_id: int
    reason: StopReason
    message: str
    duration_s: float
    stats: DeadlineStats
    t_trigger: float  # monotonic time the stop condition was detected
    t_stop: float  # monotonic time the stop was sent
    journal: str
    airborne_s: float = 0.0  # flight time: since the detected liftoff (0: none)


def quantize(pwm) -> np.ndarray:
    """PWMs as the firmware applies them: the high byte, ``floor(pwm / 256) * 256``."""
    return np.asarray(packets.unpack_pwm_hi(packets.pack_pwm_hi(pwm)), np.float64)


def _sleep_until(t: float) -> None:
    while True:
        left = t - time.monotonic()
        if left <= 0:
            return
        time.sleep(left - 0.0005 if left > 0.001 else 0)


def _stats(lat, late, missed, paired, n_pair) -> DeadlineStats:
    lat_ms = np.asarray(lat) * 1e3 if lat else np.zeros(1)
    return DeadlineStats(
        n_steps=len(lat),
        missed=missed,
        latency_p50_ms=float(np.percentile(lat_ms, 50)),
        latency_p99_ms=float(np.percentile(lat_ms, 99)),
        latency_max_ms=float(lat_ms.max()),
        jitter_ms=float(np.std(np.asarray(late) * 1e3)) if late else 0.0,
        paired_frac=paired / n_pair if n_pair else math.nan,
    )


def _check_guardian(guardian: Guardian) -> None:
    """Raises the stop of a fired guardian or a received signal."""
    if guardian.fired is not None:
        raise guardian.fired
    if guardian.signal_received is not None:
        raise SafetyStop(StopReason.SIGNAL, signal.Signals(guardian.signal_received).name)


def wait_for_readings(
    link, channels, timeout_s: float, guardian: Guardian
) -> tuple[float, tuple[str, ...]]:
    """Waits until the link's newest sample holds a valid reading of every extra channel.

    Returns:
      ``(seconds waited, the log variables that had no valid reading when it began)``; returns
      at once on a lost link (the first step's state check stops the flight).

    Raises:
      SafetyStop: ``STALE_STATE`` naming the variables still without a reading after
        ``timeout_s``; the guardian's stop or ``SIGNAL`` when it fires.
    """
    t_start = time.monotonic()
    sample, count = link.newest()
    first = missing = missing_readings(sample, channels)
    while missing and not link.lost_message:
        _check_guardian(guardian)
        left = t_start + timeout_s - time.monotonic()
        if left <= 0:
            raise SafetyStop(
                StopReason.STALE_STATE,
                f"{', '.join(missing)}: no valid reading {timeout_s:g} s after the flight's "
                f"start, before any command (the model observes {', '.join(channels)}; "
                "hardware.first_reading_s)",
            )
        link.wait_newer(count, min(left, 0.05))
        sample, count = link.newest()
        missing = missing_readings(sample, channels)
    return time.monotonic() - t_start, first


def fly(
    link,
    controller: Controller,
    cfg: HardwareConfig,
    writer: FlightLogWriter,
    guardian: Guardian,
    flight_id: int = 0,
    takeoff: TakeoffProfile | None = None,
) -> FlightResult:
    """Flies one flight and always stops the motors. Never raises for a flight-ending condition.

    The steps are :class:`_Flight`'s: its construction (checks, before anything is sent),
    :meth:`~_Flight.start`, one :meth:`~_Flight.tick` per control step until one returns a stop,
    and :meth:`~_Flight.send_stop` in ``finally``, whatever ended the flight.

    Args:
      link: an open :class:`~.link.CrazyflieLink` (or anything with its methods).
      controller: see :class:`Controller`.
      cfg: validated :class:`~.config.HardwareConfig`.
      writer: the flight's journal, closed by the caller.
      guardian: the running :class:`~.safety.Guardian` (signals, stuck-loop watchdog).
      takeoff: the takeoff profile (default :class:`sim.episode.TakeoffProfile`): its ramp, plus
        its attitude feedback on the logged state when its gains are set
        (:func:`~.pd.takeoff_command`).

    Returns:
      :class:`FlightResult`: why it ended (a clear message), timing, the journal path.

    Raises:
      ValueError: the controller observes a channel the link does not deliver (one line; before
        anything is sent).
    """
    flight = _Flight(link, controller, cfg, writer, guardian, takeoff)
    stop: SafetyStop | None = None
    try:
        flight.start()
        k = 0
        while stop is None:
            stop, k = flight.tick(k)
    except SafetyStop as e:
        stop = e
    except Exception as e:  # noqa: BLE001 - any error must end in the stop below
        tb = traceback.extract_tb(e.__traceback__)[-1]
        stop = SafetyStop(
            StopReason.EXCEPTION, f"{type(e).__name__}: {e} ({tb.filename}:{tb.lineno})"
        )
    finally:
        if stop is None:  # BaseException (KeyboardInterrupt outside the guardian, SystemExit)
            stop = SafetyStop(StopReason.SIGNAL, "interrupted")
        stop, t_stop = flight.send_stop(stop)
    return flight.result(flight_id, stop, t_stop)


class _Flight:
    """One flight's loop state: the setup, one control tick, the stop (driven by :func:`fly`).

    Attributes (besides the arguments of :func:`fly`): ``channels`` the controller's extra
    channels; ``monitor`` the state checks; ``ramp`` ``[K, 4]`` the takeoff's ramp PWMs and
    ``takeoff_gains`` its feedback (``None``: open loop);
    ``liftoff`` the detector; ``lat`` / ``late`` per-step latency / wake-up lateness (s);
    ``missed``, ``consec`` missed deadlines in all / in a row; ``paired`` of ``n_pair`` steps
    whose state echoed the previous command; ``seq`` the last command id; ``last_count`` the
    link's sample count at the last step; ``t0`` the flight's start (monotonic s).
    """

    def __init__(self, link, controller, cfg, writer, guardian, takeoff):
        self.channels = channels = controller_channels(controller)
        self.height_on = height_on = bool(getattr(link, "height_on", False))
        self.velocity_on = bool(getattr(link, "velocity_on", False))
        where = getattr(link, "uri", cfg.uri)
        msg = missing_channel(channels, height_on, cfg.height_sensor, where,
                              velocity_on=self.velocity_on)  # fmt: skip
        if msg:
            raise ValueError(msg)
        self.link, self.controller, self.cfg = link, controller, cfg
        self.writer, self.guardian = writer, guardian
        self.observe = Observer(channels, cfg.link_timeout_s)
        self.period = 1.0 / cfg.control_hz
        self.monitor = StateMonitor(
            cfg.angle_limit_deg,
            cfg.low_battery_v,
            cfg.low_battery_samples,
            cfg.link_timeout_s,
            cfg.max_frozen_samples,
            cfg.max_height_m,
        )
        profile = takeoff or TakeoffProfile()
        self.ramp = takeoff_schedule(profile, cfg.equilibrium_pwm, cfg.control_hz)
        self.takeoff_gains = takeoff_gains(profile)  # None: the ramp flown open loop
        self.liftoff = LiftoffDetector(cfg.liftoff_height)
        self.echo_mode = cfg.command_mode == "app"
        self.record = getattr(controller, "record", None)
        self.lat: list[float] = []
        self.late: list[float] = []
        self.missed = self.consec = self.paired = self.n_pair = 0
        self.seq, self.last_count = 0, -1
        self.t0 = time.monotonic()

    def start(self) -> None:
        """Resets the controller, waits for the extra channels' first readings, clears the
        motor latch (``begin_flight``) and starts the flight's clock."""
        self.controller.reset()
        if self.channels:  # the first step observes them: wait for their first valid readings
            waited, missing = wait_for_readings(self.link, self.channels, self.cfg.first_reading_s,
                                                self.guardian)  # fmt: skip
            self.writer.event(event="first_readings", waited_s=waited, missing=list(missing))
        self.link.begin_flight()
        self.t0 = time.monotonic()

    def tick(self, k: int) -> tuple[SafetyStop | None, int]:
        """Control step ``k``: wait for its deadline, check the state, act, send, journal.

        Returns:
          ``(stop, k_next)``: a normal end of the flight (``NO_LIFTOFF``, ``LANDED``,
          ``COMPLETED``; nothing sent this step) or ``None``, and the next step's index (the
          overrun periods skipped).

        Raises:
          SafetyStop: a fault (guardian or signal, state check, action check, missed deadlines).
        """
        cfg, link, period = self.cfg, self.link, self.period
        deadline = self.t0 + k * period
        _sleep_until(deadline)
        wake = time.monotonic()
        self.late.append(wake - deadline)
        _check_guardian(self.guardian)
        if self.echo_mode and self.seq and cfg.pair_wait_frac > 0:
            link.wait_for_seq(self.seq, deadline + cfg.pair_wait_frac * period - time.monotonic())
        sample, count = link.newest()
        now = time.monotonic()
        fault = self.monitor.check(sample, count, now, link.lost_message)
        if fault is not None:
            raise fault
        obs = np.array(sample.state, np.float32)
        # [9 + C]: + extra channels, their hold timed on the deadline (journaled, so the
        # dataset export applies the same hold)
        ctrl_obs = self.observe(sample, deadline) if self.channels else obs
        zrange = float(sample.zrange) if self.height_on else math.nan
        stop = self._flight_end(obs, zrange, now)
        if stop is not None:
            return stop, k
        if self.echo_mode and self.seq:
            self.n_pair += 1
            self.paired += int(sample.seq == self.seq)
        if k < len(self.ramp):
            phase, raw = 0, takeoff_command(self.ramp[k].astype(np.float64), obs.astype(np.float64),
                                            self.takeoff_gains)  # fmt: skip
        else:
            phase, raw = 1, self.controller.act(ctrl_obs)
        pwm, fault = check_action(raw, cfg.pwm_min, cfg.pwm_max)
        if fault is not None:
            raise fault
        pwm = quantize(pwm)
        if phase == 0 and self.record is not None:
            self.record(ctrl_obs, pwm.astype(np.float32))
        self.seq = (self.seq + 1) & 0xFFFF or 1
        link.send_pwm(pwm, self.seq)
        t_send = time.monotonic()
        self.guardian.pet()
        latency = t_send - deadline
        is_missed = latency > period
        self.lat.append(latency)
        flags = (FLAG_NEW_SAMPLE if count != self.last_count else 0) | (FLAG_MISSED * is_missed)
        self.last_count = count
        raw_arr = np.asarray(raw, np.float64).reshape(4)
        self.writer.step(
            StepRecord(
                k,
                self.seq,
                sample.seq,
                phase,
                flags,
                deadline,
                sample.t_host,
                t_send,
                obs,
                sample.vbat,
                pwm,
                raw_arr,
                sample.pwm,
                zrange,
                sample.vel_x,
                sample.vel_y,
                sample.vel_z,
            )  # fmt: skip
        )
        self.writer.maybe_sync(t_send)
        return None, self._next_step(k, latency, is_missed)

    def _flight_end(self, obs, zrange: float, now: float) -> SafetyStop | None:
        """Updates the liftoff detector; the stop of a flight that ends normally now, or None."""
        cfg, liftoff = self.cfg, self.liftoff
        t_flight = now - self.t0
        if not self.height_on:
            airborne = liftoff.update(obs, now)
        elif math.isfinite(zrange):
            airborne = liftoff.update(obs, now, zrange)
        else:  # no valid reading this step: the height detector keeps its state
            airborne = liftoff.t_liftoff is not None
        if not airborne and t_flight >= cfg.liftoff_window_s:
            return SafetyStop(StopReason.NO_LIFTOFF, f"none {t_flight:.2f} s after the start")
        if liftoff.landed:
            return SafetyStop(
                StopReason.LANDED,
                f"range.zrange {zrange * 1e3:.0f} mm, "
                f"{liftoff.airborne_time(now):.2f} s after liftoff",
            )
        if liftoff.airborne_time(now) >= cfg.max_flight_s:
            return SafetyStop(StopReason.COMPLETED, f"{liftoff.airborne_time(now):.2f} s")
        return None

    def _next_step(self, k: int, latency: float, is_missed: bool) -> int:
        """Counts the missed deadlines of step ``k`` and returns the next step's index.

        Raises:
          SafetyStop: ``MISSED_DEADLINES`` after ``max_missed_deadlines`` in a row.
        """
        cfg = self.cfg
        k_next = max(k + 1, int(math.floor((time.monotonic() - self.t0) / self.period)) + 1)
        overrun = k_next - k - 1 + int(is_missed and k_next == k + 1)
        self.missed += overrun
        self.consec = self.consec + overrun if overrun else 0
        if self.consec >= cfg.max_missed_deadlines:
            raise SafetyStop(
                StopReason.MISSED_DEADLINES,
                f"{self.consec} in a row at {cfg.control_hz:g} Hz, last step "
                f"{latency * 1e3:.1f} ms after its deadline",
            )
        return k_next

    def send_stop(self, stop: SafetyStop) -> tuple[SafetyStop, float]:
        """Stops the motors first, then pauses the guardian and journals the stop.

        Returns:
          ``(the stop that ended the flight, monotonic time the stop was sent)``: the
          guardian's own stop where it fired no later than ``stop``.
        """
        link, cfg, guardian = self.link, self.cfg, self.guardian
        link.stop(fault=stop.reason.is_fault, estop=cfg.estop_on_fault)
        t_stop = time.monotonic()
        guardian.pause()
        if guardian.fired is not None and guardian.fired.t <= stop.t:
            stop = guardian.fired
        self.writer.event(
            event="stop",
            reason=stop.reason.name,
            message=str(stop),
            t_trigger=stop.t,
            t_stop=t_stop,
            steps=len(self.lat),
            missed=self.missed,
            t_liftoff=self.liftoff.t_liftoff,
            airborne_s=self.liftoff.airborne_time(t_stop),
            height_on=self.height_on,
            velocity_on=self.velocity_on,
            bad_samples=getattr(link, "bad_samples", 0),
        )
        return stop, t_stop

    def result(self, flight_id: int, stop: SafetyStop, t_stop: float) -> FlightResult:
        """The flight's :class:`FlightResult`."""
        return FlightResult(
            flight_id,
            stop.reason,
            str(stop),
            t_stop - self.t0,
            _stats(self.lat, self.late, self.missed, self.paired, self.n_pair),
            stop.t,
            t_stop,
            self.writer.path,
            self.liftoff.airborne_time(t_stop),
        )
