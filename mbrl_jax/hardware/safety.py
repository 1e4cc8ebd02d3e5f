"""Safety checks of a flight and the guardian thread that stops the motors whatever the loop does.

Every reason a flight ends is a :class:`StopReason`. The real-time loop asks
:func:`check_action` about each planner output and :class:`StateMonitor` about each log sample;
either returns a :class:`SafetyStop` (an exception type, raised by the loop) instead of flying on.

:class:`Guardian` is the second line: a thread that sends the stop itself

- when SIGINT or SIGTERM arrives: Python runs signal handlers only between bytecodes of the main
  thread, which may be inside the planner's C code for a while, so the C-level handler's write to
  ``signal.set_wakeup_fd`` wakes the guardian at once, and
- when the loop has not called :meth:`Guardian.pet` for ``max_missed_deadlines`` control periods
  (a planner that hangs),

so the zero PWMs leave within one control period of either event. The main thread's handler only
sets a flag (raising there could leave cflib's send lock held), and the loop exits at its next step.
"""

from __future__ import annotations

import enum
import math
import select
import signal
import socket
import threading
import time
from collections.abc import Callable

import numpy as np


class StopReason(enum.Enum):
    """Why a flight ended. ``COMPLETED``, ``CONTROLLER_DONE``, ``NO_LIFTOFF`` and ``LANDED``
    are clean (no emergency stop)."""

    COMPLETED = "flight time reached"
    CONTROLLER_DONE = "controller finished"
    NO_LIFTOFF = "no liftoff within the liftoff window"
    LANDED = "landed after liftoff (height sensor)"
    ANGLE_LIMIT = "angle limit"
    HEIGHT_LIMIT = "height limit (range.zrange above hardware.max_height_m)"
    NAN_ACTION = "planner output NaN/inf"
    ACTION_RANGE = "planner output out of range"
    LINK_LOST = "link lost"
    STALE_STATE = "no log data within the link timeout"
    FROZEN_STATE = "log data frozen (identical samples)"
    MISSED_DEADLINES = "missed control deadlines"
    LOW_BATTERY = "low battery"
    SIGNAL = "signal received"
    EXCEPTION = "exception"

    @property
    def is_fault(self) -> bool:
        return self not in (
            StopReason.COMPLETED,
            StopReason.CONTROLLER_DONE,
            StopReason.NO_LIFTOFF,
            StopReason.LANDED,
        )


class SafetyStop(Exception):
    """A flight must stop now. ``str()`` is the clear message printed at exit."""

    def __init__(self, reason: StopReason, detail: str = ""):
        self.reason = reason
        self.detail = detail
        self.t = time.monotonic()  # when the condition was detected
        super().__init__(
            f"STOP ({reason.name}): {reason.value}" + (f": {detail}" if detail else "")
        )


PWM_DOMAIN = (0.0, 65535.0)


def check_action(pwm, pwm_min: float, pwm_max: float) -> tuple[np.ndarray, SafetyStop | None]:
    """Validates and clamps one planner output.

    Args:
      pwm: ``[4]`` planner output (PWM units).
      pwm_min, pwm_max: the configured safe range.

    Returns:
      ``(clamped [4] float64, None)``, or ``(zeros [4], SafetyStop)`` if the output is not 4
      finite numbers inside the PWM domain 0..65535 (a planner that leaves the domain is broken;
      one that leaves only the safe range is clamped to it).
    """
    try:
        a = np.asarray(pwm, np.float64).reshape(4)
    except (TypeError, ValueError):
        return np.zeros(4), SafetyStop(StopReason.ACTION_RANGE, f"not 4 numbers: {pwm!r}")
    if not np.all(np.isfinite(a)):
        return np.zeros(4), SafetyStop(StopReason.NAN_ACTION, f"{a}")
    if np.any(a < PWM_DOMAIN[0]) or np.any(a > PWM_DOMAIN[1]):
        return np.zeros(4), SafetyStop(StopReason.ACTION_RANGE, f"{a} outside 0..65535")
    return np.clip(a, pwm_min, pwm_max), None


class StateMonitor:
    """Checks each log sample: link, staleness, frozen sensors, angle limit, ceiling, battery.

    Args:
      angle_limit_deg: stop when ``|roll|`` or ``|pitch|`` exceeds it.
      low_battery_v, low_battery_samples: stop after that many consecutive samples below.
      link_timeout_s: stop when the newest sample is older than this.
      max_frozen_samples: stop when this many consecutive new samples carry a bit-identical
        state (a live IMU is never that quiet; 0 disables).
      max_height_m: stop when the sample's height reading ``zrange`` is above it (0 disables;
        NaN, the link's reading without a height deck or a stale one, never stops).
    """

    def __init__(
        self,
        angle_limit_deg: float,
        low_battery_v: float,
        low_battery_samples: int,
        link_timeout_s: float,
        max_frozen_samples: int = 0,
        max_height_m: float = 0.0,
    ):
        self.angle_limit = angle_limit_deg
        self.max_height = max_height_m
        self.low_v, self.low_n = low_battery_v, low_battery_samples
        self.timeout = link_timeout_s
        self.max_frozen = max_frozen_samples
        self._low_count = self._frozen_count = 0
        self._last_count = -1
        self._last_state: np.ndarray | None = None

    def check(self, sample, count: int, now: float, lost: str = "") -> SafetyStop | None:
        """``sample``: newest :class:`~.packets.StateSample` or None; ``count``: samples so far."""
        if lost:
            return SafetyStop(StopReason.LINK_LOST, lost)
        if sample is None or now - sample.t_host > self.timeout:
            age = math.inf if sample is None else now - sample.t_host
            return SafetyStop(StopReason.STALE_STATE, f"newest sample {age * 1e3:.0f} ms old")
        roll, pitch = float(sample.state[3]), float(sample.state[4])
        if not (abs(roll) <= self.angle_limit and abs(pitch) <= self.angle_limit):  # NaN too
            return SafetyStop(
                StopReason.ANGLE_LIMIT,
                f"roll {roll:.1f} deg, pitch {pitch:.1f} deg, limit {self.angle_limit:.0f} deg",
            )
        zrange = float(sample.zrange)
        if 0 < self.max_height < zrange:  # the ceiling (a NaN reading compares False)
            return SafetyStop(
                StopReason.HEIGHT_LIMIT,
                f"range.zrange {zrange * 1e3:.0f} mm > {self.max_height:.2f} m",
            )
        if count != self._last_count:  # count each sample once
            self._last_count = count
            low = math.isfinite(sample.vbat) and sample.vbat < self.low_v
            self._low_count = self._low_count + 1 if low else 0
            same = self._last_state is not None and np.array_equal(sample.state, self._last_state)
            self._frozen_count = self._frozen_count + 1 if same else 0
            self._last_state = np.array(sample.state)
        if self.max_frozen and self._frozen_count >= self.max_frozen:
            return SafetyStop(
                StopReason.FROZEN_STATE, f"{self._frozen_count} identical samples in a row"
            )
        if self._low_count >= self.low_n:
            return SafetyStop(
                StopReason.LOW_BATTERY,
                f"{sample.vbat:.2f} V < {self.low_v:.2f} V for {self._low_count} samples",
            )
        return None


class Guardian:
    """Thread that calls ``stop_fn(reason)`` on SIGINT/SIGTERM or when not petted in time.

    Use as a context manager around a flight (from the main thread, which owns signals). After it
    fired, :attr:`fired` holds the :class:`SafetyStop` and :attr:`signal_received` the signal.

    Args:
      stop_fn: sends the zero PWMs; must be thread-safe and must not raise.
      watchdog_s: fire if :meth:`pet` was not called for this long (None: no watchdog).
    """

    def __init__(self, stop_fn: Callable[[SafetyStop], None], watchdog_s: float | None):
        self.stop_fn = stop_fn
        self.watchdog_s = watchdog_s
        self.fired: SafetyStop | None = None
        self.fired_at = 0.0
        self.signal_received: int | None = None
        self._last_pet = time.monotonic()
        self._armed = False
        self._lock = threading.Lock()
        self._quit = False

    def pet(self) -> None:
        self._last_pet = time.monotonic()
        self._armed = True

    def pause(self) -> None:
        """Stops the watchdog (between flights); signals still fire."""
        self._armed = False

    def _fire(self, stop: SafetyStop) -> None:
        with self._lock:
            if self.fired is None:
                self.fired, self.fired_at = stop, time.monotonic()
        self.stop_fn(stop)

    def _handler(self, signum, frame) -> None:
        del frame
        self.signal_received = signum

    def _run(self) -> None:
        while not self._quit:
            timeout = 0.005 if self.watchdog_s else 0.1
            r, _, _ = select.select([self._rsock], [], [], timeout)
            if r:
                try:
                    data = self._rsock.recv(64)
                except BlockingIOError:
                    data = b""
                for signum in data:
                    if signum in (signal.SIGINT, signal.SIGTERM):
                        self.signal_received = signum
                        name = signal.Signals(signum).name
                        self._fire(SafetyStop(StopReason.SIGNAL, name))
            if self.watchdog_s and self._armed and self.fired is None:
                late = time.monotonic() - self._last_pet
                if late > self.watchdog_s:
                    self._fire(
                        SafetyStop(
                            StopReason.MISSED_DEADLINES, f"loop silent for {late * 1e3:.0f} ms"
                        )
                    )

    def __enter__(self) -> Guardian:
        self._rsock, self._wsock = socket.socketpair()
        self._rsock.setblocking(False)
        self._wsock.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._wsock.fileno(), warn_on_full_buffer=False)
        self._old = {s: signal.signal(s, self._handler) for s in (signal.SIGINT, signal.SIGTERM)}
        self._thread = threading.Thread(target=self._run, name="mbrl-guardian", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._quit = True
        self._thread.join(timeout=1.0)
        for s, h in self._old.items():
            signal.signal(s, h)
        signal.set_wakeup_fd(self._old_fd)
        self._rsock.close()
        self._wsock.close()
