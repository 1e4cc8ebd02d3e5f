"""The simulated Crazyflie's UDP server: CRTP on loopback, answered as firmware would.

:class:`SimCrazyflie` binds a loopback UDP port and serves one cflib client (``udp://`` driver)
from one simulated body; ``python -m sim.udp_crazyflie`` runs it from the command line, and the
host starts that as a subprocess (``mbrl_jax/hardware/sim_server.py``). One CRTP packet per
datagram, ``[header][payload <= 30 B]``, header ``(port << 4) | (3 << 2) | channel`` (cflib
``udpdriver.py``). What it answers, and how:

=========  =====================================================================================
port/ch    behaviour
=========  =====================================================================================
15/0       link echo: the payload is sent back (cflib's 10 Hz latency ping, benchmark pings)
15/1       link source: ``Bitcraze Crazyflie`` (cflib then asks the protocol version)
15/3       null packet (0xFF, cflib's UDP scan probe): answered with a null packet
13/1       platform version: protocol :data:`~sim.udp_firmware.PROTOCOL_VERSION`, firmware
           ``sim-udp``
13/2       app channel: the project's PWM packet (:mod:`sim.packets`), handed
           to the firmware app's own C core (``mbrl_core.c`` via :mod:`sim.fw_core`: decoder,
           STOP latch, watchdog ``mbrl.wdMs``, sequence echo)
13/0       legacy platform commands (arming request)
9/0, 9/1   supervisor: state bitfield, arm/disarm, emergency stop (latches motors off)
5/0, 5/1   log TOC (V2, CRC so cflib can cache), reset/create/append/start/stop/delete blocks
5/2        log data at each block's period: ``[id][24-bit ms tick][values]``
2/0..2/2   param TOC (V2), read (``[id][status][value]``), write (echoed)
4/0        memories: none
3/0, 7/x   commander setpoints (feed the commander watchdog; no stock attitude controller)
=========  =====================================================================================

Motors follow the emulated firmware (:class:`~sim.udp_firmware.Firmware`), as
crazyflie-firmware 2026.08 decides them: ``motorPowerSet.enable`` -> the four ``motorPowerSet.m*``
params, whatever the supervisor says; else zero while the supervisor forbids it (locked by an
emergency stop, or disarmed where arming is required); else what the app's C core outputs.

The physics is a pluggable object (:class:`Physics`), by default ``sim.c_env.CrazyflieC`` driven
in real time on the monotonic clock: before each packet is handled and each log sample is taken
the physics is advanced to "now". Every change of the applied PWMs is appended to the record file
as ``t_monotonic,m1,m2,m3,m4,cause`` (flushed at once; :func:`read_record` parses it), so tests
can check when motors stopped against host events on the same system-wide ``CLOCK_MONOTONIC``.
Each time-based fault also gets one row, cause ``fault:<name>`` (``link_drop``, ``log_stop``,
``freeze_sensor``, ``vbat_drop``, ``stuck_motor``, ``nan_sample``), stamped with the instant it
took effect.

A height deck (``deck``: 0 none, 1 Z-ranger v2, 2 Flow v2; the sim-only param ``sim.deck``
changes it at run time, seen by the next connection) sets the firmware's read-only deck params
``deck.bcZRanger2`` / ``deck.bcFlow2``; ``range.zrange`` (uint16 mm) is always in the log TOC,
as in the firmware, and reads the physics' height sensor (``physics.zrange``, m: the C
backend's model of :mod:`sim.zranger`) with a deck and 0 without one.

The state variables are the physics' 9-dim log state (:meth:`sim.sensors.SensorModel.read_obs`):
``stabilizer.pitch`` has the firmware's sign, positive nose up, as on a Crazyflie (before the
dataset format's version 2 this server served the ZYX pitch, positive nose down: journals and
datasets flown against it then hold that sign, :mod:`mbrl_jax.data.dataset`).

The Kalman filter's body-frame velocity ``kalman.statePX/PY/PZ`` (float, m/s) is always in the
log TOC, and the estimator param ``stabilizer.estimator`` (read-only here) in the param TOC:
with a Flow v2 deck the Kalman filter runs and they carry the physics' onboard estimate
(``physics.vel_est``, :mod:`sim.velocity`) in the body frame, else they stay zero
(:func:`~sim.udp_firmware.kalman_velocity`). The sim-only ``sim.velX/Y/Z`` (float) are that
estimate in its heading frame, for tests.

Faults (:class:`~sim.udp_firmware.Faults`) count from *takeoff*, the first non-zero applied PWM
since the last ``sim.reset`` or connection; they are set at start or at run time through the
sim-only parameters (:data:`~sim.udp_firmware.FAULT_PARAMS`), and ``sim.reset = 1`` puts the body
back on the floor (faults are kept). The server stops by itself after ``max_seconds``, or
``idle_exit`` seconds without traffic.
"""

from __future__ import annotations

import heapq
import math
import random
import select
import signal
import socket
import struct
import time
import zlib
from typing import Any, Protocol

import numpy as np

from sim import packets
from sim.udp_firmware import (
    APP_LOG_TOC,
    APP_PARAM_TOC,
    DECK_PARAMS,
    FAULT_PARAMS,
    FIRMWARE_NAME,
    LOG_STRUCT,
    LOG_TYPES,
    NEVER,
    PARAM_RO,
    PARAM_TYPES,
    PROTOCOL_VERSION,
    Faults,
    Firmware,
    LogBlock,
    estimator,
    fault_due,
    kalman_velocity,
)


class Physics(Protocol):
    """What the server needs from a simulated body (``sim.c_env.CrazyflieC`` provides it)."""

    time: float
    done: bool
    reason: str

    def reset(self) -> Any: ...
    def set_pwm(self, pwm) -> None: ...  # [4] PWMs 0..65535
    def advance(self, seconds: float) -> None: ...
    def observe(self) -> tuple[np.ndarray, float]: ...  # ([9] dataset state layout, vbat V)
    def kill_motors(self) -> None: ...

    # optional, read with getattr: ``zrange`` (m, the height sensor) and ``vel_est`` ([3] m/s,
    # the onboard velocity estimate, heading frame); absent: 0


class SimCrazyflie:
    """The UDP server: one client (the last address heard from), one simulated body."""

    def __init__(
        self,
        physics: Physics,
        port: int = 0,
        record: str | None = None,
        faults: Faults | None = None,
        needs_arming: bool = False,
        has_app: bool = True,
        seed: int = 0,
        idle_exit: float = 30.0,
        max_seconds: float = 600.0,
        deck: int = 0,
    ):
        self.physics = physics
        self.deck = int(deck)
        self.physics_hz = float(getattr(getattr(physics, "cfg", None), "physics_hz", 500))
        self.faults = faults or Faults()
        self.fw = Firmware(needs_arming, has_app)
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.record = open(record, "a", buffering=1) if record else None
        self.idle_exit, self.max_seconds = idle_exit, max_seconds
        self._build_tocs()
        self.blocks: dict[int, LogBlock] = {}
        self.delayed: list[tuple[float, int, bytes, bool]] = []  # (due, n, datagram, inbound)
        self._n = 0
        self.t_start = time.monotonic()
        self.t_last_rx = self.t_start
        self.running = True
        self._reset_body()

    # ---- TOCs ----------------------------------------------------------------------------
    def _build_tocs(self) -> None:
        s = self._sample_values
        log = [(f"gyro.{a}", "float", lambda i=i: s()[0][i]) for i, a in enumerate("xyz")]
        log += [
            (f"stabilizer.{a}", "float", lambda i=i: s()[0][3 + i])
            for i, a in enumerate(("roll", "pitch", "yaw"))
        ]
        log += [
            (f"acc.{a}", "float", lambda i=i: s()[0][6 + i] / packets.G)
            for i, a in enumerate("xyz")
        ]
        log += [("pm.vbat", "float", lambda: s()[1])]
        log += [("stateEstimate.z", "float", self._true_z)]  # sim: true height, for tests
        log += [("range.zrange", "uint16_t", lambda: self._zrange_mm)]
        log += [
            (f"kalman.state{a}", "float", lambda i=i: s()[2][i])
            for i, a in enumerate(("PX", "PY", "PZ"))
        ]
        log += [(f"sim.vel{a}", "float", lambda i=i: s()[3][i]) for i, a in enumerate("XYZ")]
        log += [(f"motor.m{i + 1}", "uint32_t", lambda i=i: self.pwm[i]) for i in range(4)]
        if self.fw.has_app:
            get = {
                "mbrl.seq": lambda: self.fw.app_seq,
                "mbrl.pwm": lambda: packets.pack_pwm_hi(self.pwm),
            }
            log += [(n, t, get[n]) for n, t in APP_LOG_TOC]
        self.log_toc = log
        params = [("motorPowerSet.enable", "uint8_t", 0)]
        params += [(n, "uint16_t", 0) for n in packets.MOTOR_POWER_PARAMS]
        if self.fw.has_app:
            params += list(APP_PARAM_TOC)
        params += [(n, "uint8_t", PARAM_RO) for n in DECK_PARAMS]
        params += [(packets.ESTIMATOR_PARAM, "uint8_t", PARAM_RO)]
        params += [("sim.reset", "uint8_t", 0), ("sim.deck", "uint8_t", 0)]
        params += [(n, t, 0) for n, (_, t, _) in FAULT_PARAMS.items()]
        self.param_toc = params
        self.log_entries = [self._toc_entry(n, LOG_TYPES[t]) for n, t, _ in log]
        self.param_entries = [self._toc_entry(n, PARAM_TYPES[t] | f) for n, t, f in params]
        self.log_crc = zlib.crc32(b"".join(self.log_entries))
        self.param_crc = zlib.crc32(b"".join(self.param_entries))

    @staticmethod
    def _toc_entry(name: str, type_byte: int) -> bytes:
        group, var = name.split(".")
        return bytes([type_byte]) + group.encode() + b"\0" + var.encode() + b"\0"

    def _param_get(self, name: str) -> int:
        fw = self.fw
        if name == "motorPowerSet.enable":
            return fw.mp_enable
        if name.startswith("motorPowerSet.m"):
            return fw.mp[int(name[-1]) - 1]
        if name in FAULT_PARAMS:
            field, _, scale = FAULT_PARAMS[name]
            v = getattr(self.faults, field)
            if field == "stuck_motor":
                return v + 1
            return NEVER if v < 0 or math.isinf(v) else int(round(v / scale + 1e-9))
        if name in DECK_PARAMS:
            return int(self.deck == DECK_PARAMS[name])
        if name == packets.ESTIMATOR_PARAM:
            return estimator(self.deck)
        return {
            "mbrl.wdMs": fw.wd_ms,
            "mbrl.stopped": int(fw.latched),
            "sim.reset": 0,
            "sim.deck": self.deck,
        }[name]

    def _param_set(self, name: str, value: int, now: float) -> None:
        fw = self.fw
        if name == "motorPowerSet.enable":
            fw.mp_enable = value
        elif name.startswith("motorPowerSet.m"):
            fw.mp[int(name[-1]) - 1] = value
        elif name == "mbrl.wdMs":
            fw.wd_ms = value
        elif name in FAULT_PARAMS:
            field, ctype, scale = FAULT_PARAMS[name]
            never = ctype == "uint16_t" and value == NEVER and field != "stuck_pwm"
            v = (-1.0 if field != "link_drop_for" else math.inf) if never else value * scale
            setattr(self.faults, field, int(v) - 1 if field == "stuck_motor" else v)
        elif name == "sim.reset" and value:
            self._reset_body()
        elif name == "sim.deck" and value in (0, *DECK_PARAMS.values()):
            self.deck = value
        self._event("param " + name, now)

    # ---- body ------------------------------------------------------------------------------
    def _reset_body(self) -> None:
        """Back on the floor, app state and emergency-stop lock cleared; arming is kept."""
        self.physics.reset()
        armed = self.fw.armed
        self.fw.reset()
        self.fw.armed = armed
        self.pwm = (0, 0, 0, 0)
        self.t_reset = self.t_phys = time.monotonic()
        self.t_takeoff: float | None = None
        self.injected: set[str] = set()
        self.frozen: tuple | None = None
        self.physics_done_reported = False
        self._nan_sent = False
        self._zrange_mm = 0
        self._take_sample(self.t_phys)
        self._event("reset", self.t_phys, cause="reset")

    def _t_rel(self, now: float) -> float | None:
        return None if self.t_takeoff is None else now - self.t_takeoff

    def _advance(self, now: float) -> None:
        """Advances physics to ``now`` in whole substeps, re-deciding the motors at its end."""
        h = 1.0 / self.physics_hz
        n = int((now - self.t_reset - self.physics.time) / h)
        while n > 0 and not self.physics.done:
            k = min(n, 10)
            self.physics.advance(k * h)
            n -= k
        if self.physics.done and not self.physics_done_reported:
            self.physics_done_reported = True
            self._event(f"physics done: {self.physics.reason}", now)
        self._update_motors(now)

    def _note_faults(self, now: float) -> None:
        """Records each time-based fault once, at the instant it took effect (takeoff + its
        time: every packet, sample and motor decision from then on sees it), as a record row
        with cause ``fault:<name>``."""
        t_rel = self._t_rel(now)
        if t_rel is None:
            return
        for name, at in self._fault_times():
            if name not in self.injected and fault_due(t_rel, at):
                self.injected.add(name)
                self._event(f"fault {name}", now, cause="fault:" + name, t=self.t_takeoff + at)

    def _fault_times(self) -> list[tuple[str, float]]:
        f = self.faults
        out = [
            ("link_drop", f.link_drop_at),
            ("log_stop", f.log_stop_at),
            ("freeze_sensor", f.freeze_sensor_at),
            ("vbat_drop", f.vbat_drop_at),
            ("nan_sample", f.nan_sample_at),
        ]
        if f.stuck_motor >= 0:
            out.append(("stuck_motor", f.stuck_at))
        return out

    def _update_motors(self, now: float) -> None:
        self._note_faults(now)
        pwm, cause = self.fw.applied(now)
        f, t_rel = self.faults, self._t_rel(now)
        if f.stuck_motor >= 0 and fault_due(t_rel, f.stuck_at):
            pwm = tuple(int(f.stuck_pwm) if i == f.stuck_motor else p for i, p in enumerate(pwm))
        if pwm != self.pwm:
            self.pwm = pwm
            self.physics.set_pwm(np.asarray(pwm, np.float64))
            if self.t_takeoff is None and any(pwm):
                self.t_takeoff = now
            if self.record:
                self.record.write(f"{now:.6f},{pwm[0]},{pwm[1]},{pwm[2]},{pwm[3]},{cause}\n")

    def _true_z(self) -> float:
        true_state = getattr(self.physics, "true_state", None)
        return float(true_state()["pos"][2]) if true_state is not None else 0.0

    def _sample_values(self) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        return self._sample

    def _take_sample(self, now: float) -> None:
        f, t_rel = self.faults, self._t_rel(now)
        if fault_due(t_rel, f.freeze_sensor_at) and self.frozen is not None:
            self._sample = self.frozen
            return
        obs, vbat = self.physics.observe()
        obs = np.asarray(obs, np.float64)
        z = getattr(self.physics, "zrange", None)
        self._zrange_mm = int(min(round(z * 1000.0), 0xFFFF)) if self.deck and z is not None else 0
        if fault_due(t_rel, f.vbat_drop_at):
            vbat = f.vbat_low
        est = np.asarray(getattr(self.physics, "vel_est", np.zeros(3)), np.float64)
        # (state, vbat, kalman.statePX/PY/PZ with the sample's roll and pitch, sim.velX/Y/Z)
        self._sample = (obs, float(vbat), kalman_velocity(self.deck, est, obs[3], obs[4]), est)
        self.frozen = self._sample

    # ---- I/O -------------------------------------------------------------------------------
    def _event(self, text: str, now: float, cause: str = "event", t: float | None = None) -> None:
        if self.record and cause != "event":
            p = self.pwm
            self.record.write(
                f"{now if t is None else t:.6f},{p[0]},{p[1]},{p[2]},{p[3]},{cause}\n"
            )

    def _link_dropped(self, now: float) -> bool:
        f, t_rel = self.faults, self._t_rel(now)
        return fault_due(t_rel, f.link_drop_at) and t_rel < f.link_drop_at + f.link_drop_for

    def _send(self, port: int, channel: int, payload: bytes, stream: bool = False) -> None:
        if self.client is None:
            return
        now = time.monotonic()
        if self._link_dropped(now):
            return
        data = bytes([(port << 4) | (3 << 2) | channel]) + bytes(payload)
        if stream and self.faults.loss and self.rng.random() < self.faults.loss:
            return
        if stream and self.faults.latency_ms > 0:
            self._n += 1
            heapq.heappush(self.delayed, (now + self.faults.latency_ms / 1e3, self._n, data, False))
            return
        self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.client)
        except OSError:
            pass  # client gone (ECONNREFUSED from an earlier datagram); keep serving

    def _receive(self, data: bytes, addr, now: float) -> None:
        if self._link_dropped(now):
            return
        self.t_last_rx = now
        if addr != self.client:
            self.client = addr
        header, payload = data[0], data[1:]
        port, channel = header >> 4, header & 0x03
        stream = (port, channel) in ((13, 2), (3, 0), (15, 0)) or port == 7
        if stream and self.faults.loss and self.rng.random() < self.faults.loss:
            return
        if stream and self.faults.latency_ms > 0:
            self._n += 1
            heapq.heappush(self.delayed, (now + self.faults.latency_ms / 1e3, self._n, data, True))
            return
        self._handle(port, channel, payload, now)

    def _handle(self, port: int, ch: int, p: bytes, now: float) -> None:
        self._advance(now)
        if port == 15:
            if ch == 0:
                self._send(15, 0, p, stream=True)
            elif ch == 1:
                self._send(15, 1, b"Bitcraze Crazyflie")
            elif ch == 3 and self.client is not None:
                self._sendto(b"\xff")
        elif port == 13:
            self._platform(ch, p, now)
        elif port == 9:
            self._supervisor(ch, p, now)
        elif port == 5:
            self._log(ch, p, now)
        elif port == 2:
            self._param(ch, p, now)
        elif port == 4 and ch == 0 and p[:1] == b"\x01":
            self._send(4, 0, b"\x01\x00")
        elif port in (3, 7):
            self.fw.setpoint_t = now
        self._update_motors(now)

    def _platform(self, ch: int, p: bytes, now: float) -> None:
        if ch == 1 and p[:1] == b"\x00":
            self._send(13, 1, bytes([0, PROTOCOL_VERSION]))
        elif ch == 1 and p[:1] == b"\x01":
            self._send(13, 1, b"\x01" + FIRMWARE_NAME)
        elif ch == 0 and len(p) >= 2 and p[0] == 1:
            self.fw.armed = bool(p[1])
        elif ch == packets.CHANNEL_APP and self.fw.has_app:
            self.fw.on_app_packet(p, now)

    def _supervisor(self, ch: int, p: bytes, now: float) -> None:
        fw = self.fw
        if ch == 0 and p[:1] == b"\x0c":
            flying = any(self.pwm)
            bits = (
                fw.needs_arming << 0
                | (fw.armed or not fw.needs_arming) << 1
                | (not fw.needs_arming) << 2
                | (not fw.locked) << 3
                | flying << 4
                | fw.locked << 6
            )
            self._send(9, 0, bytes([0x8C]) + struct.pack("<H", bits))
        elif ch == 1 and p[:1] == b"\x01" and len(p) >= 2:
            fw.armed = bool(p[1]) and not fw.locked
            self._send(9, 1, bytes([0x81, 1, int(fw.armed)]))
        elif ch == 1 and p[:1] in (b"\x03", b"\x04"):
            fw.locked = True
            self._event("emergency stop", now)
        elif ch == 1 and p[:1] == b"\x02":
            self._send(9, 1, bytes([0x82, 0, 0]))  # a locked Crazyflie needs a reboot

    def _toc(self, port: int, p: bytes, entries: list[bytes], crc: int) -> None:
        if p[:1] == b"\x03":  # CMD_TOC_INFO_V2
            self._send(port, 0, b"\x03" + struct.pack("<HI", len(entries), crc) + b"\x7b\x00")
        elif p[:1] == b"\x02" and len(p) >= 3:  # CMD_TOC_ITEM_V2
            i = p[1] | (p[2] << 8)
            if i < len(entries):
                self._send(port, 0, bytes(p[:3]) + entries[i])

    def _log(self, ch: int, p: bytes, now: float) -> None:
        if ch == 0:
            self._toc(5, p, self.log_entries, self.log_crc)
            return
        if ch != 1 or not p:
            return
        cmd = p[0]
        if cmd == 5:  # reset: cflib sends it on every connect; fault times restart at takeoff
            self.blocks.clear()
            self.t_takeoff = None
            self.injected = set()
            self._nan_sent = False
            self._send(5, 1, b"\x05\x00\x00")
            return
        bid = p[1] if len(p) > 1 else 0
        status = 0
        if cmd in (6, 7):  # create / append, V2: (type byte, id lo, id hi)*
            if cmd == 6 and bid in self.blocks:
                status = 17  # EEXIST
            else:
                block = self.blocks.setdefault(bid, LogBlock(bid))
                for j in range(2, len(p) - 2, 3):
                    idx = p[j + 1] | (p[j + 2] << 8)
                    if idx >= len(self.log_toc):
                        status = 2  # ENOENT
                        break
                    block.vars.append((idx, p[j] & 0x0F))
        elif cmd == 3 and bid in self.blocks and len(p) >= 3:  # start, period in 10 ms units
            block = self.blocks[bid]
            block.period_s = max(1, p[2]) * 0.01
            block.started, block.next_t = True, now + block.period_s
        elif cmd in (4, 2) and bid in self.blocks:  # stop / delete
            self.blocks[bid].started = False
            if cmd == 2:
                del self.blocks[bid]
        elif cmd in (2, 3, 4):
            status = 2
        self._send(5, 1, bytes([cmd, bid, status]))

    def _send_log(self, block: LogBlock, now: float) -> None:
        if fault_due(self._t_rel(now), self.faults.log_stop_at):
            return
        out = bytearray()
        poison = not self._nan_sent and fault_due(self._t_rel(now), self.faults.nan_sample_at)
        for idx, fetch in block.vars:
            v = self.log_toc[idx][2]()
            if poison and fetch in (7, 8):
                v, poison, self._nan_sent = math.nan, False, True
            if fetch == 8:
                out += struct.pack("<e", float(np.clip(v, -65504.0, 65504.0)))
            elif fetch == 7:
                out += struct.pack("<f", float(v))
            else:
                fmt = LOG_STRUCT[fetch]
                bits = 8 * struct.calcsize(fmt)
                iv = int(v) & ((1 << bits) - 1)
                if fmt.islower() and iv >= 1 << (bits - 1):
                    iv -= 1 << bits
                out += struct.pack("<" + fmt, iv)
        tick = int((now - self.t_start) * 1000) & 0xFFFFFF
        self._send(5, 2, bytes([block.id]) + tick.to_bytes(3, "little") + bytes(out), stream=True)

    def _param(self, ch: int, p: bytes, now: float) -> None:
        if ch == 0:
            self._toc(2, p, self.param_entries, self.param_crc)
            return
        if len(p) < 2:
            return
        i = p[0] | (p[1] << 8)
        if i >= len(self.param_toc):
            return
        name, ctype, _ = self.param_toc[i]
        fmt = "<" + {"uint8_t": "B", "uint16_t": "H", "uint32_t": "I"}[ctype]
        if ch == 1:
            self._send(2, 1, bytes(p[:2]) + b"\x00" + struct.pack(fmt, self._param_get(name)))
        elif ch == 2 and len(p) >= 2 + struct.calcsize(fmt):
            (value,) = struct.unpack(fmt, p[2 : 2 + struct.calcsize(fmt)])
            self._param_set(name, value, now)
            self._send(2, 2, bytes(p[:2]) + struct.pack(fmt, self._param_get(name)))

    # ---- main loop -----------------------------------------------------------------------
    def serve(self) -> None:
        """Serves until ``max_seconds``, ``idle_exit`` without traffic, or SIGTERM/SIGINT."""
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: setattr(self, "running", False))
        try:
            while self.running:
                now = time.monotonic()
                if now - self.t_start > self.max_seconds or now - self.t_last_rx > self.idle_exit:
                    break
                due = [b.next_t for b in self.blocks.values() if b.started]
                if self.delayed:
                    due.append(self.delayed[0][0])
                wd_due = self.fw.watchdog_due(now)
                if wd_due is not None:
                    due.append(wd_due)
                wait = min([now + 0.002, *due]) - now
                readable, _, _ = select.select([self.sock], [], [], max(0.0, wait))
                if readable:
                    for _ in range(256):
                        try:
                            data, addr = self.sock.recvfrom(64)
                        except (BlockingIOError, ConnectionRefusedError):
                            break
                        if data:
                            self._receive(data, addr, time.monotonic())
                now = time.monotonic()
                while self.delayed and self.delayed[0][0] <= now:
                    _, _, data, inbound = heapq.heappop(self.delayed)
                    if inbound:
                        self._handle(data[0] >> 4, data[0] & 3, data[1:], now)
                    elif not self._link_dropped(now):
                        self._sendto(data)
                self._advance(now)
                sampled = False
                for block in list(self.blocks.values()):
                    if block.started and now >= block.next_t:
                        if not sampled:
                            self._take_sample(now)
                            sampled = True
                        self._send_log(block, now)
                        block.next_t += block.period_s
                        if block.next_t < now:
                            block.next_t = now + block.period_s
        finally:
            self.sock.close()
            if self.record:
                self.record.close()


def read_record(path: str) -> list[tuple[float, tuple[int, int, int, int], str]]:
    """Parses a ``--record`` file: ``[(t_monotonic, (m1..m4), cause)]`` sorted by time (a fault
    row carries the instant the fault took effect, noticed up to one server cycle later)."""
    rows = []
    with open(path) as f:
        for line in f:
            parts = line.strip().split(",")
            if len(parts) == 6:
                rows.append((float(parts[0]), tuple(int(x) for x in parts[1:5]), parts[5]))
    rows.sort(key=lambda r: r[0])
    return rows
