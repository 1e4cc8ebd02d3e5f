"""A simulated Crazyflie that answers cflib's ``udp://`` driver on loopback, as firmware would.

Run ``python -m sim.udp_crazyflie --port 19850`` and connect any cflib program to
``udp://127.0.0.1:19850``. One CRTP packet per datagram, ``[header][payload <= 30 B]``, header
``(port << 4) | (3 << 2) | channel`` (cflib ``udpdriver.py``). What it answers, and how:

=========  =====================================================================================
port/ch    behaviour
=========  =====================================================================================
15/0       link echo: the payload is sent back (cflib's 10 Hz latency ping, benchmark pings)
15/1       link source: ``Bitcraze Crazyflie`` (cflib then asks the protocol version)
15/3       null packet (0xFF, cflib's UDP scan probe): answered with a null packet
13/1       platform version: protocol :data:`PROTOCOL_VERSION`, firmware ``sim-udp``
13/2       app channel: the project's PWM packet (:mod:`mbrl_jax.hardware.packets`), applied
           by the emulated firmware app with its STOP latch and watchdog (``mbrl.wdMs``)
13/0       legacy platform commands (arming request)
9/0, 9/1   supervisor: state bitfield, arm/disarm, emergency stop (latches motors off)
5/0, 5/1   log TOC (V2, CRC so cflib can cache), reset/create/append/start/stop/delete blocks
5/2        log data at each block's period: ``[id][24-bit ms tick][values]``
2/0..2/2   param TOC (V2), read (``[id][status][value]``), write (echoed)
4/0        memories: none
3/0, 7/x   commander setpoints (feed the commander watchdog; no stock attitude controller)
=========  =====================================================================================

Motors follow the emulated firmware: ``motorPowerSet.enable`` -> the four ``motorPowerSet.m*``
params; else the app's last command while it is fresher than the watchdog and not latched by
STOP; else zero. Nothing runs unless the supervisor allows it (armed where arming is required, not
locked by an emergency stop).

The physics is a pluggable object (:class:`Physics`), by default ``sim.c_env.CrazyflieC`` driven
in real time on the monotonic clock: before each packet is handled and each log sample is taken
the physics is advanced to "now". Every change of the applied PWMs is appended to ``--record`` as
``t_monotonic,m1,m2,m3,m4,cause`` (flushed at once), so tests can check when motors stopped against
host events on the same system-wide ``CLOCK_MONOTONIC``.

Fault injection (times in seconds after *takeoff*: the first non-zero applied PWM since the
last ``sim.reset`` or connection):
``--loss`` (drop streaming packets both ways: app, commander and echo in; log data and echo out),
``--latency-ms`` (one-way delay on the same), ``--link-drop-at/--link-drop-for`` (answer
nothing), ``--log-stop-at`` (log data stops, commands still apply), ``--freeze-sensor-at``
(log values stop changing), ``--stuck-motor I --stuck-pwm P --stuck-at T``, ``--vbat-drop-at T
--vbat-low V``. The same faults can be set at run time through sim-only parameters
(:data:`FAULT_PARAMS`: ``sim.loss`` per mille, ``sim.latencyMs``, ``sim.linkDropAt`` ms, ...;
65535 = never), and ``sim.reset = 1`` puts the body back on the floor (faults are kept). The
process exits by itself after ``--max-seconds``, or ``--idle-exit`` seconds without traffic.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import importlib
import math
import os
import random
import select
import signal
import socket
import struct
import sys
import time
import zlib
from typing import Any, Protocol

import numpy as np

from mbrl_jax.hardware import packets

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


def make_physics(spec: str, seed: int) -> Physics:
    """``module:Class`` (default the C backend) built as ``Class(sim_cfg, seed)``.

    Radio effects of the sim config are switched off (this server adds its own), as are its
    episode ends (angle, crash, room, time): like a real robot, the body is simulated until the
    process ends, and the host's safety layer decides when a flight stops.
    """
    module, _, cls = spec.partition(":")
    physics_cls = getattr(importlib.import_module(module), cls)
    from sim.config import SimConfig

    fields = {f.name for f in dataclasses.fields(SimConfig)}
    overrides = dict(
        obs_latency_s=0.0,
        cmd_delay_s=0.0,
        obs_drop_prob=0.0,
        cmd_drop_prob=0.0,
        max_angle_deg=180.0,
        max_time_s=1e9,
        liftoff_height=1e9,  # never "crashed": a fallen body keeps lying on the floor, simulated
        room_size=[1000.0, 1000.0, 1000.0],
    )
    cfg = SimConfig(**{k: v for k, v in overrides.items() if k in fields})
    return physics_cls(cfg, seed)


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
}


def _after(t_rel: float | None, at: float) -> bool:
    return t_rel is not None and at >= 0 and t_rel >= at


class Firmware:
    """The firmware's motor decision: app packet + latch + watchdog, motorPowerSet, supervisor."""

    def __init__(self, needs_arming: bool, has_app: bool):
        self.needs_arming = needs_arming
        self.has_app = has_app
        self.reset()

    def reset(self) -> None:
        self.app_pwm = (0, 0, 0, 0)
        self.app_seq = 0
        self.app_t = -math.inf
        self.latched = False
        self.wd_ms = packets.APP_WATCHDOG_MS
        self.mp_enable = 0
        self.mp = [0, 0, 0, 0]
        self.armed = False
        self.locked = False
        self.setpoint_t = -math.inf

    def on_command(self, cmd: packets.Command, now: float) -> None:
        if cmd.start:
            self.latched = False
        if cmd.stop:
            self.latched = True
        self.app_pwm, self.app_seq, self.app_t = cmd.pwm, cmd.seq, now

    def applied(self, now: float) -> tuple[tuple[int, ...], str]:
        if self.locked:
            return (0, 0, 0, 0), "emergency-stop"
        if self.needs_arming and not self.armed:
            return (0, 0, 0, 0), "disarmed"
        if self.mp_enable:
            return tuple(int(m) for m in self.mp), "motorPowerSet"
        if not self.has_app:
            return (0, 0, 0, 0), "idle"
        if self.latched:
            return (0, 0, 0, 0), "stop-latch"
        if now - self.app_t > self.wd_ms / 1000.0:
            return (0, 0, 0, 0), "watchdog" if self.app_t > -math.inf else "idle"
        return self.app_pwm, "app"


class LogBlock:
    def __init__(self, block_id: int):
        self.id = block_id
        self.vars: list[tuple[int, int]] = []  # (toc index, fetch type code)
        self.period_s = 0.0
        self.started = False
        self.next_t = 0.0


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
    ):
        self.physics = physics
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
        log += [(f"motor.m{i + 1}", "uint32_t", lambda i=i: self.pwm[i]) for i in range(4)]
        if self.fw.has_app:
            log += [
                ("mbrl.seq", "uint16_t", lambda: self.fw.app_seq),
                ("mbrl.pwm", "uint32_t", lambda: packets.pack_pwm_hi(self.pwm)),
            ]
        self.log_toc = log
        params = [("motorPowerSet.enable", "uint8_t", 0)]
        params += [(n, "uint16_t", 0) for n in packets.MOTOR_POWER_PARAMS]
        if self.fw.has_app:
            params += [("mbrl.wdMs", "uint16_t", 0), ("mbrl.stopped", "uint8_t", PARAM_RO)]
        params += [("sim.reset", "uint8_t", 0)]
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
        return {"mbrl.wdMs": fw.wd_ms, "mbrl.stopped": int(fw.latched), "sim.reset": 0}[name]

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
        self.frozen: tuple[np.ndarray, float] | None = None
        self.physics_done_reported = False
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

    def _update_motors(self, now: float) -> None:
        pwm, cause = self.fw.applied(now)
        f, t_rel = self.faults, self._t_rel(now)
        if f.stuck_motor >= 0 and _after(t_rel, f.stuck_at):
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

    def _sample_values(self) -> tuple[np.ndarray, float]:
        return self._sample

    def _take_sample(self, now: float) -> None:
        f, t_rel = self.faults, self._t_rel(now)
        if _after(t_rel, f.freeze_sensor_at) and self.frozen is not None:
            self._sample = self.frozen
            return
        obs, vbat = self.physics.observe()
        obs = np.asarray(obs, np.float64)
        if _after(t_rel, f.vbat_drop_at):
            vbat = f.vbat_low
        self._sample = (obs, float(vbat))
        self.frozen = self._sample

    # ---- I/O -------------------------------------------------------------------------------
    def _event(self, text: str, now: float, cause: str = "event") -> None:
        if self.record and cause != "event":
            p = self.pwm
            self.record.write(f"{now:.6f},{p[0]},{p[1]},{p[2]},{p[3]},{cause}\n")

    def _link_dropped(self, now: float) -> bool:
        f, t_rel = self.faults, self._t_rel(now)
        return _after(t_rel, f.link_drop_at) and t_rel < f.link_drop_at + f.link_drop_for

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
            try:
                cmd = packets.decode_command(p)
            except ValueError:
                return
            self.fw.on_command(cmd, now)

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
        elif cmd == 3 and bid in self.blocks:  # start, period in 10 ms units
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
        if _after(self._t_rel(now), self.faults.log_stop_at):
            return
        out = bytearray()
        for idx, fetch in block.vars:
            v = self.log_toc[idx][2]()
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
    """Parses a ``--record`` file: ``[(t_monotonic, (m1..m4), cause)]`` in time order."""
    rows = []
    with open(path) as f:
        for line in f:
            parts = line.strip().split(",")
            if len(parts) == 6:
                rows.append((float(parts[0]), tuple(int(x) for x in parts[1:5]), parts[5]))
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=19850, help="UDP port on 127.0.0.1 (0: any free)")
    ap.add_argument("--port-file", default="", help="write the bound port here once listening")
    ap.add_argument("--record", default="", help="append applied-PWM changes to this CSV file")
    ap.add_argument("--physics", default="sim.c_env:CrazyflieC", help="module:Class of the body")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--needs-arming", action="store_true", help="platform must be armed (CF 2.1 BL)"
    )
    ap.add_argument("--no-app", action="store_true", help="stock firmware: no mbrl app")
    ap.add_argument("--idle-exit", type=float, default=30.0)
    ap.add_argument("--max-seconds", type=float, default=600.0)
    for f in dataclasses.fields(Faults):
        ap.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default)
    args = ap.parse_args(argv)
    faults = Faults(**{f.name: getattr(args, f.name) for f in dataclasses.fields(Faults)})
    server = SimCrazyflie(
        make_physics(args.physics, args.seed),
        args.port,
        args.record or None,
        faults,
        args.needs_arming,
        not args.no_app,
        args.seed,
        args.idle_exit,
        args.max_seconds,
    )
    if args.port_file:
        tmp = args.port_file + ".tmp"
        with open(tmp, "w") as fh:
            fh.write(str(server.port))
        os.replace(tmp, args.port_file)
    print(f"sim.udp_crazyflie listening on udp://127.0.0.1:{server.port}", flush=True)
    server.serve()
    sys.exit(0)


if __name__ == "__main__":
    main()
