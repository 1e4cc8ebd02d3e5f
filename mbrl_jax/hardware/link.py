"""A cflib connection to one Crazyflie (any URI): state log block in, PWM commands out.

:class:`CrazyflieLink` opens the link and downloads the TOCs (``cf.open_link``), checks the
firmware offers what the command mode needs, arms where the supervisor asks for it, starts the
log block of :mod:`.packets` at 10 ms (the fastest ``LogConfig`` period), keeps the newest
decoded :class:`~.packets.StateSample` (stamped with the host's ``time.monotonic()``), and sends
commands with ``cf.send_packet``:

- ``app``: the 7-byte packet on the app channel (CRTP 13/2) to ``firmware/mbrl_app``;
- ``motor_power_param``: raw param writes of ``motorPowerSet.m1..m4`` (CRTP 2/2), four packets a
  step, sent without waiting for each echo (cflib's ``param.set_value`` would serialise them on
  round trips); ``motorPowerSet.enable`` is set at flight start and cleared on stop.

The height channel (``height_sensor``): at open, the firmware params ``deck.bcZRanger2`` and
``deck.bcFlow2`` say whether a deck with the VL53L1x is attached; if one is (and the mode is not
``off``), a second log block carries ``range.zrange`` (:data:`~.packets.HEIGHT_BLOCK`) and every
state sample carries the newest reading in metres (NaN when it is older than
:data:`HEIGHT_STALE_S` or out of range). ``required`` without a deck raises :class:`LinkError`
before arming, and so does a link opened for a controller whose model observes the height
(``channels`` holding ``zrange``, :mod:`.channels`; with ``off`` it raises before connecting).
:attr:`height_deck` names the deck found, :attr:`height_on` says whether the channel is logged.

The velocity channels: a link opened for a controller that observes ``vel_x`` / ``vel_y`` /
``vel_z`` also reads ``stabilizer.estimator`` and checks the log TOC; where the firmware keeps
the Kalman filter's velocity true (:func:`~.channels.velocity_support`: the Kalman filter
running, a Flow v2 deck for x/y, a height deck for z) a third log block carries
``kalman.statePX/PY/PZ`` with the roll and pitch of the same sample
(:data:`~.packets.VELOCITY_BLOCK`, 10 ms), and every state sample carries the newest reading
turned into the heading frame (:func:`~.packets.decode_velocity`; NaN when it is older than
:data:`VELOCITY_STALE_S`). Elsewhere :meth:`open` raises :class:`LinkError` naming the missing
deck or setting, before arming. :attr:`decks` lists the deck params found set,
:attr:`velocity_on` says whether the block is logged.

A log sample that does not decode (:class:`~.packets.PacketError`: a NaN, a missing variable)
is dropped in cflib's receive thread, never raised there: :attr:`bad_samples` counts them and
:attr:`last_bad_sample` holds the newest message (the loop's staleness check stops a flight
whose samples all fail).

:meth:`stop` is safe to call from any thread, any number of times: once called, :meth:`send_pwm`
does nothing until the next :meth:`begin_flight`, so a stop cannot be overtaken by a command.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time

import numpy as np

from mbrl_jax.hardware.channels import VELOCITY, missing_channel, velocity_support
from sim import packets

logger = logging.getLogger(__name__)


# opening a link fails this soon when nothing answers (the TOC download has connect_timeout_s)
ANSWER_TIMEOUT_S = 5.0
# a height reading older than this is not attached to a state sample (the deck samples at 40 Hz)
HEIGHT_STALE_S = 0.1
# a velocity reading older than this is not attached to a state sample (its block is 10 ms)
VELOCITY_STALE_S = 0.1


class LinkError(RuntimeError):
    """The link could not be opened or set up; the message says why and what to do."""


def _first_lines(msg: str) -> str:
    """cflib's failure message without its traceback, on one line."""
    head = msg.split("Traceback (most recent call last)")[0]
    return " ".join(head.split()) or "connection failed"


def _cflib():
    try:
        import cflib.crtp
        from cflib.crazyflie import Crazyflie
        from cflib.crazyflie.log import LogConfig
        from cflib.crtp.crtpstack import CRTPPacket
    except ImportError as e:  # pragma: no cover - cflib is in the dev extra
        raise LinkError("cflib is not installed: pip install -e '.[hardware]'") from e
    return cflib.crtp, Crazyflie, LogConfig, CRTPPacket


def _stop_ping_thread(cf) -> None:
    """Stops cflib's link statistics on ``cf`` (its latency thread pings the robot at 10 Hz).

    That thread sends through ``Crazyflie.send_packet``, which holds cflib's send lock while
    the driver sends; when the driver finds the link gone inside a send of ours, cflib's error
    callback stops the statistics by joining that thread, which waits for the lock the sending
    thread holds: the host loop hung for good, with the guardian's stop queued behind it (seen
    in ``tests/hardware/test_flight.py::test_link_loss_when_the_crazyflie_vanishes``, cflib
    0.1.34, under load). The loop does not use the statistics; without the thread the error
    path returns and the loop ends with ``LINK_LOST``."""
    stats = getattr(cf, "link_statistics", None)
    if stats is not None:
        stats.stop()


class CrazyflieLink:
    """One open cflib link. Use as a context manager, or call :meth:`open` / :meth:`close`.

    Args:
      uri: cflib URI (``radio://0/80/2M/E7E7E7E7E7``, ``udp://127.0.0.1:19850``, ...).
      command_mode: ``app`` or ``motor_power_param``.
      arm: ``auto`` | ``always`` | ``never`` (see :class:`~.config.HardwareConfig`).
      connect_timeout_s: :meth:`open` raises :class:`LinkError` after this long.
      toc_cache_dir: cflib's TOC cache (empty: none).
      height_sensor: ``auto`` | ``required`` | ``off`` (see :class:`~.config.HardwareConfig`).
      channels: the extra channels the controller will observe (:mod:`.channels`); one the
        link cannot deliver raises :class:`LinkError` in :meth:`open`, before arming.
    """

    def __init__(
        self,
        uri: str,
        command_mode: str = "app",
        arm: str = "auto",
        connect_timeout_s: float = 20.0,
        toc_cache_dir: str = "",
        height_sensor: str = "auto",
        channels: tuple[str, ...] = (),
    ):
        self.uri, self.mode, self.arm_mode = uri, command_mode, arm
        self.height_sensor = height_sensor
        self.channels = tuple(channels)
        self.height_deck = ""
        self.height_on = False
        self._zrange, self._t_zrange = math.nan, -math.inf
        self.decks: tuple[str, ...] = ()
        self.estimator: int | None = None
        self.velocity_on = False
        self._vel, self._t_vel = (math.nan,) * 3, -math.inf
        self.bad_samples = 0
        self.last_bad_sample = ""
        self.connect_timeout_s = connect_timeout_s
        self.toc_cache_dir = toc_cache_dir
        self.cf = None
        self._cond = threading.Condition()
        self._sample: packets.StateSample | None = None
        self._count = 0
        self._vbat = float("nan")
        self._send_lock = threading.Lock()
        self._stopped = True
        self._armed_by_us = False
        self.lost_message = ""
        self.n_sent = 0
        self._param_ids: dict[str, int] = {}

    # ---- connection ------------------------------------------------------------------------
    def open(self) -> CrazyflieLink:
        """Connects, checks the firmware and the decks, arms and starts logging (see the module
        docstring); cflib's link-statistics ping thread is stopped once connected
        (:func:`_stop_ping_thread`). Raises :class:`LinkError` with one line."""
        if self.height_sensor == "off":  # no height block will be logged: say so before connecting
            msg = missing_channel(self.channels, False, "off", self.uri)
            if msg:
                raise LinkError(msg)
        crtp, Crazyflie, LogConfig, _ = _cflib()
        crtp.init_drivers()
        self.cf = cf = Crazyflie(rw_cache=self.toc_cache_dir or None)
        done, answered = threading.Event(), threading.Event()
        failure: list[str] = []
        cf.link_established.add_callback(lambda uri: answered.set())
        cf.fully_connected.add_callback(lambda uri: (answered.set(), done.set()))
        cf.connection_failed.add_callback(
            lambda uri, msg: (failure.append(msg), answered.set(), done.set())
        )
        cf.connection_lost.add_callback(self._on_lost)
        t0 = time.monotonic()
        cf.open_link(self.uri)
        # a robot that is off (or a sim server that is not running) never sends a first packet:
        # say so after ANSWER_TIMEOUT_S, not after the whole connect timeout (TOC download)
        first = min(self.connect_timeout_s, ANSWER_TIMEOUT_S)
        if not answered.wait(first):
            why = f"no answer within {first:g} s (robot off, out of range, or wrong address?)"
        elif not done.wait(max(0.0, self.connect_timeout_s - (time.monotonic() - t0))):
            why = f"connected, but TOCs not downloaded within {self.connect_timeout_s:g} s"
        else:
            why = _first_lines(failure[0]) if failure else ""
        if why:
            self._close_cf()
            raise LinkError(f"could not connect to {self.uri}: {why}")
        _stop_ping_thread(cf)
        self._check_firmware()
        found = self._read_decks()
        self._check_height_deck(found)
        self._check_channels(found)
        self._maybe_arm()
        self._start_logging(LogConfig)
        return self

    def _on_lost(self, uri: str, msg: str) -> None:
        self.lost_message = msg.splitlines()[0] if msg else "connection lost"
        with self._cond:
            self._cond.notify_all()

    def _check_firmware(self) -> None:
        toc = self.cf.log.toc
        if self.mode == "app":
            missing = [
                n for n in packets.APP_LOG_VARS if toc.get_element_by_complete_name(n) is None
            ]
            if missing:
                self._close_cf()
                raise LinkError(
                    f"{self.uri}: firmware has no mbrl app (log variable {missing[0]} missing): "
                    "flash firmware/mbrl_app, or use hardware.command_mode=motor_power_param"
                )
        else:
            ptoc = self.cf.param.toc
            for name in (packets.MOTOR_POWER_ENABLE, *packets.MOTOR_POWER_PARAMS):
                el = ptoc.get_element_by_complete_name(name)
                if el is None:
                    self._close_cf()
                    raise LinkError(f"{self.uri}: parameter {name} missing from the firmware")
                self._param_ids[name] = el.ident

    def _param_int(self, name: str) -> int | None:
        """A firmware param's value (they arrive with the connection); None if it has none."""
        if self.cf.param.toc.get_element_by_complete_name(name) is None:
            return None
        try:
            return int(self.cf.param.get_value(name))
        except (KeyError, ValueError, TypeError):
            return 0

    def _read_decks(self) -> list[str]:
        """Reads the deck params (:attr:`decks`: those set) and ``stabilizer.estimator``
        (:attr:`estimator`); returns what was read, ``['deck.bcZRanger2 = 1', ...]``."""
        found, decks = [], []
        for name in packets.HEIGHT_DECK_PARAMS:
            value = self._param_int(name)
            found.append(f"{name} not in the firmware" if value is None else f"{name} = {value}")
            if value:
                decks.append(name)
        self.decks = tuple(decks)
        self.estimator = self._param_int(packets.ESTIMATOR_PARAM)
        return found

    def _check_height_deck(self, found: list[str]) -> None:
        """Picks the height deck (the first deck param set, :data:`~.packets.HEIGHT_DECK_PARAMS`
        order); ``required`` without one closes the link and raises, before arming."""
        if self.height_sensor == "off":
            return
        self.height_deck = self.decks[0] if self.decks else ""
        ltoc = self.cf.log.toc
        if self.height_deck and ltoc.get_element_by_complete_name("range.zrange") is None:
            found.append(f"{self.height_deck} set but no range.zrange log variable")
            self.height_deck = ""
        self.height_on = bool(self.height_deck)
        if self.height_sensor == "required" and not self.height_on:
            self._close_cf()
            raise LinkError(
                f"{self.uri}: hardware.height_sensor=required, but no Z-ranger v2 or Flow v2 "
                f"deck ({', '.join(found)}): attach one, or set hardware.height_sensor=auto|off"
            )

    def _check_channels(self, found: list[str]) -> None:
        """Decides the velocity block (:attr:`velocity_on`) and refuses, closing the link before
        arming, a controller that observes a channel the link cannot deliver."""
        got, why = ", ".join(found), ""
        if any(c in VELOCITY for c in self.channels):
            ltoc = self.cf.log.toc
            names = [v.name for v in packets.VELOCITY_BLOCK]
            logged = all(ltoc.get_element_by_complete_name(n) is not None for n in names)
            why = velocity_support(self.channels, self.decks, self.estimator, logged, got)
            self.velocity_on = not why
        msg = missing_channel(self.channels, self.height_on, self.height_sensor, self.uri, got,
                              self.velocity_on, why)  # fmt: skip
        if msg:
            self._close_cf()
            raise LinkError(msg)

    def _maybe_arm(self) -> None:
        if self.arm_mode == "never" or self.cf.platform.get_protocol_version() < 12:
            return
        sup = self.cf.supervisor
        if self.arm_mode == "always" or (sup.can_be_armed and not sup.is_armed):
            sup.send_arming_request(True)
            self._armed_by_us = True
            t_end = time.monotonic() + 2.0
            while time.monotonic() < t_end:
                sup._last_fetch_time = 0  # bypass cflib's 100 ms bitfield cache
                if sup.is_armed:
                    return
                time.sleep(0.05)
            raise LinkError(f"{self.uri}: arming request sent, supervisor still not armed")

    def _start_logging(self, LogConfig) -> None:
        if self.mode == "app":
            blocks = [(packets.APP_BLOCK, packets.LOG_PERIOD_MS, self._on_app_data)]
        else:
            blocks = [
                (packets.PARAM_STATE_BLOCK, packets.LOG_PERIOD_MS, self._on_param_data),
                (packets.PARAM_BATTERY_BLOCK, packets.BATTERY_PERIOD_MS, self._on_battery),
            ]
        if self.height_on:
            blocks.append((packets.HEIGHT_BLOCK, packets.HEIGHT_PERIOD_MS, self._on_height))
        if self.velocity_on:
            blocks.append((packets.VELOCITY_BLOCK, packets.VELOCITY_PERIOD_MS, self._on_velocity))
        self._logconfs = []
        for block, period, cb in blocks:
            lc = LogConfig(name=f"mbrl_{len(self._logconfs)}", period_in_ms=period)
            for var in block:
                lc.add_variable(var.name, var.fetch)
            self.cf.log.add_config(lc)
            lc.data_received_cb.add_callback(cb)
            lc.start()
            self._logconfs.append(lc)
        if self.wait_newer(0, timeout=2.0) is None:
            self._close_cf()
            raise LinkError(f"{self.uri}: log block started but no data within 2 s")

    # ---- state in --------------------------------------------------------------------------
    def _publish(self, sample: packets.StateSample) -> None:
        if self.height_on and sample.t_host - self._t_zrange <= HEIGHT_STALE_S:
            sample = sample._replace(zrange=self._zrange)
        if self.velocity_on and sample.t_host - self._t_vel <= VELOCITY_STALE_S:
            vx, vy, vz = self._vel
            sample = sample._replace(vel_x=vx, vel_y=vy, vel_z=vz)
        with self._cond:
            self._sample = sample
            self._count += 1
            self._cond.notify_all()

    def _bad_sample(self, e: packets.PacketError) -> None:
        """A sample that failed to decode: dropped, counted, logged once and every 100th."""
        self.bad_samples += 1
        self.last_bad_sample = str(e)
        if self.bad_samples == 1 or self.bad_samples % 100 == 0:
            logger.warning("%s: log sample dropped (%d so far): %s", self.uri, self.bad_samples, e)

    # cflib calls these from its receive thread: nothing may raise there
    def _on_app_data(self, ts, data, logconf) -> None:
        try:
            sample = packets.decode_app_block(data, ts, time.monotonic())
        except packets.PacketError as e:
            return self._bad_sample(e)
        self._publish(sample)

    def _on_param_data(self, ts, data, logconf) -> None:
        try:
            sample = packets.decode_param_block(data, self._vbat, ts, time.monotonic())
        except packets.PacketError as e:
            return self._bad_sample(e)
        self._publish(sample)

    def _on_battery(self, ts, data, logconf) -> None:
        try:
            self._vbat = packets.decode_battery(data)
        except packets.PacketError as e:
            self._bad_sample(e)

    def _on_height(self, ts, data, logconf) -> None:
        try:
            self._zrange = packets.decode_zrange(data)
        except packets.PacketError as e:
            return self._bad_sample(e)
        self._t_zrange = time.monotonic()

    def _on_velocity(self, ts, data, logconf) -> None:
        try:
            self._vel = packets.decode_velocity(data)
        except packets.PacketError as e:
            return self._bad_sample(e)
        self._t_vel = time.monotonic()

    def newest(self) -> tuple[packets.StateSample | None, int]:
        """The newest sample and the running count of samples received."""
        with self._cond:
            return self._sample, self._count

    def wait_newer(self, count: int, timeout: float) -> packets.StateSample | None:
        """Waits until more than ``count`` samples have arrived; None on timeout or link loss."""
        t_end = time.monotonic() + timeout
        with self._cond:
            while self._count <= count and not self.lost_message:
                left = t_end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._sample if self._count > count else None

    def wait_for_seq(self, seq: int, timeout: float) -> packets.StateSample | None:
        """Waits for a sample echoing command ``seq`` (16-bit, wrap-aware); None on timeout."""
        t_end = time.monotonic() + timeout
        with self._cond:
            while True:
                s = self._sample
                if s is not None and ((s.seq - seq) & 0xFFFF) < 0x8000:
                    return s
                left = t_end - time.monotonic()
                if left <= 0 or self.lost_message:
                    return None
                self._cond.wait(left)

    @property
    def lost(self) -> bool:
        return bool(self.lost_message)

    # ---- commands out ----------------------------------------------------------------------
    def _packet(self, port: int, channel: int, payload: bytes):
        _, _, _, CRTPPacket = _cflib()
        pk = CRTPPacket()
        pk.set_header(port, channel)
        pk.data = payload
        return pk

    def _raw_param_write(self, name: str, value: int) -> None:
        payload = struct.pack("<H", self._param_ids[name])
        payload += struct.pack("<B" if name == packets.MOTOR_POWER_ENABLE else "<H", int(value))
        self.cf.send_packet(self._packet(2, 2, payload))

    def begin_flight(self) -> None:
        """Clears the stop latch here and on the firmware (START flag / motorPowerSet.enable)."""
        with self._send_lock:
            self._stopped = False
            if self.mode == "app":
                pk = packets.encode_command(np.zeros(4), 0, packets.FLAG_START)
                self.cf.send_packet(self._packet(packets.PORT_PLATFORM, packets.CHANNEL_APP, pk))
            else:
                for name in packets.MOTOR_POWER_PARAMS:
                    self._raw_param_write(name, 0)
                self._raw_param_write(packets.MOTOR_POWER_ENABLE, 1)

    def send_pwm(self, pwm, seq: int) -> bool:
        """Sends ``[4]`` PWMs (already clamped by the safety layer). False if stopped or lost."""
        pwm = np.asarray(pwm, np.float64).reshape(4)
        with self._send_lock:
            if self._stopped or self.cf is None or self.cf.link is None:
                return False
            if self.mode == "app":
                payload = packets.encode_command(pwm, seq)
                self.cf.send_packet(
                    self._packet(packets.PORT_PLATFORM, packets.CHANNEL_APP, payload)
                )
            else:
                for name, v in zip(packets.MOTOR_POWER_PARAMS, pwm, strict=True):
                    self._raw_param_write(name, int(round(v)) & 0xFFFF)
            self.n_sent += 1
            return True

    def stop(self, fault: bool = False, estop: bool = False) -> None:
        """Zero PWMs now (three times, against a lost packet) and the firmware's stop.

        ``app``: STOP packets (the firmware latches the motors off); ``motor_power_param``: zero
        writes and ``enable = 0``. Then cflib's stop setpoint; with ``fault and estop`` also the
        supervisor's emergency stop. Thread-safe and idempotent.
        """
        with self._send_lock:
            self._stopped = True
            cf = self.cf
            if cf is None or cf.link is None:
                return
            try:
                for _ in range(3):
                    if self.mode == "app":
                        payload = packets.encode_stop(0)
                        cf.send_packet(
                            self._packet(packets.PORT_PLATFORM, packets.CHANNEL_APP, payload)
                        )
                    else:
                        for name in packets.MOTOR_POWER_PARAMS:
                            self._raw_param_write(name, 0)
                        self._raw_param_write(packets.MOTOR_POWER_ENABLE, 0)
                cf.commander.send_stop_setpoint()
                if fault and estop:
                    cf.supervisor.send_emergency_stop()
            except Exception:  # noqa: BLE001 - stopping must not raise
                logger.exception("error while sending the stop")

    def set_param(self, name: str, value) -> None:
        """cflib's ``param.set_value`` (waits for the TOC; the write is echoed)."""
        self.cf.param.set_value(name, value)

    # ---- teardown --------------------------------------------------------------------------
    def _close_cf(self) -> None:
        if self.cf is not None:
            try:
                self.cf.close_link()
            except Exception:  # noqa: BLE001
                logger.exception("error while closing the link")
        self.cf = None

    def close(self) -> None:
        """Stops the motors, disarms if we armed, stops logging and closes the link."""
        if self.cf is None:
            return
        self.stop()
        try:
            if self.cf.link is not None:
                if self._armed_by_us:
                    self.cf.supervisor.send_arming_request(False)
                for lc in getattr(self, "_logconfs", []):
                    lc.stop()
        except Exception:  # noqa: BLE001
            logger.exception("error while stopping logging")
        self._close_cf()

    def __enter__(self) -> CrazyflieLink:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()
