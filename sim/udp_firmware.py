"""The emulated firmware behind the simulated Crazyflie's link (:mod:`sim.udp_crazyflie`).

What a Crazyflie's firmware decides, with no sockets and no clock of its own (times are passed
in): the protocol constants and the TOC type codes it announces, the motor decision
(:class:`Firmware`: ``motorPowerSet``, supervisor, and the project's firmware app, whose packet
handling, STOP latch and watchdog are its own C code, :mod:`sim.fw_core`, or where that cannot be
built the stand-in :class:`PyCore`), the state of one log block (:class:`LogBlock`), and the
injectable faults (:class:`Faults`) with the sim-only parameters that set them at run time
(:data:`FAULT_PARAMS`), and what the decks change: the estimator that runs (:func:`estimator`)
and what the Kalman filter's velocity reads (:func:`kalman_velocity`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim import fw_core, packets

PROTOCOL_VERSION = 12  # >= 12: cflib uses the supervisor port; >= 4: V2 TOC/log/param commands
FIRMWARE_NAME = b"sim-udp"

LOG_TYPES = {
    "uint8_t": 1,
    "uint16_t": 2,
    "uint32_t": 3,
    "int8_t": 4,
    "int16_t": 5,
    "int32_t": 6,
    "float": 7,
    "FP16": 8,
}
LOG_STRUCT = {1: "B", 2: "H", 3: "I", 4: "b", 5: "h", 6: "i", 7: "f", 8: "e"}
PARAM_TYPES = {
    "uint8_t": 0x08,
    "uint16_t": 0x09,
    "uint32_t": 0x0A,
    "int8_t": 0x00,
    "int16_t": 0x01,
    "int32_t": 0x02,
    "FP16": 0x05,
    "float": 0x06,
}
PARAM_RO = 0x40
# the app's log and param variables, as firmware/mbrl_app/src/mbrl_app.c declares them
APP_LOG_TOC = (("mbrl.seq", "uint16_t"), ("mbrl.pwm", "uint32_t"))
APP_PARAM_TOC = (("mbrl.wdMs", "uint16_t", 0), ("mbrl.stopped", "uint8_t", PARAM_RO))


@dataclasses.dataclass
class Faults:
    """Fault injection; times are seconds after takeoff, negative = never."""

    loss: float = 0.0
    latency_ms: float = 0.0
    link_drop_at: float = -1.0
    link_drop_for: float = math.inf
    log_stop_at: float = -1.0
    freeze_sensor_at: float = -1.0
    stuck_motor: int = -1
    stuck_pwm: float = 0.0
    stuck_at: float = 0.0
    vbat_drop_at: float = -1.0
    vbat_low: float = 3.0
    nan_sample_at: float = -1.0  # one log sample then carries a NaN (its first FP16 value)


NEVER = 0xFFFF  # a uint16 fault time of 65535 ms means "never" (for link_drop_for: "forever")
# sim-only params that set the faults at run time: name -> (Faults field, type, value scale)
FAULT_PARAMS = {
    "sim.loss": ("loss", "uint16_t", 1e-3),  # per mille
    "sim.latencyMs": ("latency_ms", "uint16_t", 1.0),
    "sim.linkDropAt": ("link_drop_at", "uint16_t", 1e-3),  # ms after takeoff
    "sim.linkDropFor": ("link_drop_for", "uint16_t", 1e-3),
    "sim.logStopAt": ("log_stop_at", "uint16_t", 1e-3),
    "sim.freezeAt": ("freeze_sensor_at", "uint16_t", 1e-3),
    "sim.stuckMotor": ("stuck_motor", "uint8_t", 1.0),  # 0 none, 1..4 motor
    "sim.stuckPwm": ("stuck_pwm", "uint16_t", 1.0),
    "sim.stuckAt": ("stuck_at", "uint16_t", 1e-3),
    "sim.vbatDropAt": ("vbat_drop_at", "uint16_t", 1e-3),
    "sim.vbatLowMv": ("vbat_low", "uint16_t", 1e-3),
    "sim.nanAt": ("nan_sample_at", "uint16_t", 1e-3),
}
# the height decks the simulated Crazyflie can carry (``--deck`` / param ``sim.deck``): the value
# of sim.deck -> the firmware's deck param that reads non-zero (packets.HEIGHT_DECK_PARAMS)
DECKS = {"none": 0, "zranger2": 1, "flow2": 2}
DECK_PARAMS = {"deck.bcZRanger2": 1, "deck.bcFlow2": 2}
COMPLEMENTARY_ESTIMATOR = 1


def estimator(deck: int) -> int:
    """The estimator the firmware runs with ``deck`` fitted (``stabilizer.estimator`` after
    start-up): auto-selection picks the deck's required one, the Kalman filter for a Flow v2
    deck (``flowdeck_v1v2.c``), else the complementary filter (the sim does not switch)."""
    return packets.KALMAN_ESTIMATOR if deck == DECKS["flow2"] else COMPLEMENTARY_ESTIMATOR


def kalman_velocity(deck: int, vel_est, roll_deg: float, pitch_deg: float):
    """``kalman.statePX/PY/PZ`` ``[3]`` (m/s, body frame) of a body whose onboard velocity
    estimate is ``vel_est [3]`` (m/s, heading frame: :mod:`sim.velocity`).

    With the Kalman filter running (:func:`estimator`), the estimate turned into the body frame
    with the roll and pitch (deg) the same log sample carries (:func:`sim.packets.
    body_to_heading` inverted), so the host's conversion gives it back; with the complementary
    filter the Kalman state is never updated and keeps its zeros, as on a Crazyflie.
    """
    if estimator(deck) != packets.KALMAN_ESTIMATOR:
        return np.zeros(3)
    return packets.body_to_heading(np.asarray(vel_est, np.float64), roll_deg, pitch_deg, True)


def fault_due(t_rel: float | None, at: float) -> bool:
    """Whether a fault set for ``at`` s after takeoff (negative: never) is due at ``t_rel``.

    ``t_rel`` is the time since takeoff, ``None`` before it.
    """
    return t_rel is not None and at >= 0 and t_rel >= at


class PyCore:
    """A pure-Python stand-in for the C core (:class:`sim.fw_core.HostCore`), same interface.

    Used only where the C core cannot be built (no C compiler); the server says so in its log
    and the record file, and the hardware tests warn (fail under ``CI=true``).
    """

    kind = "python"

    def __init__(self, wd_ms: int, path: str | None = None):
        self.path, self.n_rejected = "", 0
        self.init(wd_ms)

    def init(self, wd_ms: int) -> None:
        self.pwm, self.seq, self.last_ms = (0, 0, 0, 0), 0, 0
        self.have_cmd = self.latched = False
        self.wd_ms = wd_ms

    @property
    def last_pwm(self) -> tuple[int, int, int, int]:
        return self.pwm

    def on_packet(self, data: bytes, now: float) -> int:
        try:
            cmd = packets.decode_command(bytes(data))
        except ValueError:
            self.n_rejected += 1
            return -1
        self.latched = (self.latched and not cmd.start) or cmd.stop
        self.pwm, self.seq = cmd.pwm, cmd.seq
        self.last_ms, self.have_cmd = fw_core.tick_ms(now), True
        return 0

    def output(self, now: float) -> tuple[int, int, int, int]:
        stale = not self.have_cmd or (fw_core.tick_ms(now) - self.last_ms) % 2**32 > self.wd_ms
        return (0, 0, 0, 0) if self.latched or stale else self.pwm


def make_core(wd_ms: int) -> tuple[fw_core.HostCore | PyCore, str]:
    """The app's C core built for the host, else the Python stand-in; and a one-line note."""
    try:
        core = fw_core.HostCore(wd_ms)
        return core, f"firmware core: C ({core.path})"
    except fw_core.CoreUnavailable as e:
        return PyCore(wd_ms), f"firmware core: PYTHON FALLBACK ({e})"


class Firmware:
    """The firmware's motor decision, as crazyflie-firmware 2026.08 takes it (see
    ``firmware/README.md`` for the file:line of each rule):

    - ``motorPowerSet.enable = 1``: the four ``motorPowerSet.m*`` values reach the motors
      whatever else happens; ``motorsSetRatio`` substitutes them for every ratio it is given,
      the zeros of ``motorsStop`` included, so neither a disarmed or locked supervisor nor its
      emergency stop stops them (and there is no watchdog);
    - else the supervisor: zero while locked (emergency stop) or, where arming is required,
      disarmed;
    - else the mbrl app (when built in): whatever its C core (``mbrl_core_output``) outputs,
      i.e. the last command while younger than ``mbrl.wdMs`` and not latched by STOP.
    """

    def __init__(self, needs_arming: bool, has_app: bool):
        self.needs_arming = needs_arming
        self.has_app = has_app
        self.core, self.core_note = make_core(packets.APP_WATCHDOG_MS)
        self.reset()

    def reset(self) -> None:
        self.core.init(packets.APP_WATCHDOG_MS)
        self.mp_enable = 0
        self.mp = [0, 0, 0, 0]
        self.armed = False
        self.locked = False
        self.setpoint_t = -math.inf

    # what the app's log and param variables read (mbrl.seq, mbrl.stopped, mbrl.wdMs)
    @property
    def app_seq(self) -> int:
        return self.core.seq

    @property
    def latched(self) -> bool:
        return self.core.latched

    @property
    def wd_ms(self) -> int:
        return self.core.wd_ms

    @wd_ms.setter
    def wd_ms(self, v: int) -> None:
        self.core.wd_ms = v

    def on_app_packet(self, payload: bytes, now: float) -> int:
        """An app-channel payload, handed to the core as ``appMain`` does; 0 or -1 (rejected)."""
        return self.core.on_packet(payload, now)

    def watchdog_due(self, now: float) -> float | None:
        """When the app's watchdog will cut the running motors (the first 1 ms tick at which the
        last command is older than ``wdMs``), so the server wakes for it as the firmware's 1 kHz
        loop would; None when no cut is pending."""
        core = self.core
        if self.mp_enable == 1 or not self.has_app or not core.have_cmd or core.latched:
            return None
        if not any(core.last_pwm):
            return None
        tick = math.floor(now * 1000.0)
        left = (core.last_ms + core.wd_ms + 1 - tick) % 2**32
        return None if left >= 2**31 else (tick + left) / 1000.0

    def applied(self, now: float) -> tuple[tuple[int, ...], str]:
        if self.mp_enable == 1:
            return tuple(int(m) for m in self.mp), "motorPowerSet"
        if self.locked:
            return (0, 0, 0, 0), "emergency-stop"
        if self.needs_arming and not self.armed:
            return (0, 0, 0, 0), "disarmed"
        if not self.has_app:
            return (0, 0, 0, 0), "idle"
        pwm = self.core.output(now)
        if any(pwm):
            return pwm, "app"
        if self.core.latched:
            return pwm, "stop-latch"
        if not self.core.have_cmd:
            return pwm, "idle"
        return pwm, "app" if not any(self.core.last_pwm) else "watchdog"


class LogBlock:
    """One log block a client created: its variables, period and next due time."""

    def __init__(self, block_id: int):
        self.id = block_id
        self.vars: list[tuple[int, int]] = []  # (toc index, fetch type code)
        self.period_s = 0.0
        self.started = False
        self.next_t = 0.0
