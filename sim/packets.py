"""The PWM command packet and the state log block: the one definition of both wire layouts.

This module is the single source of truth for the bytes exchanged with the Crazyflie. The
simulated Crazyflie (``sim/udp_crazyflie.py``) decodes with it, the host encodes with it, and
the firmware app's header ``firmware/mbrl_app/src/mbrl_packet.h`` is *generated* from it
(``python -m sim.packets --write-header``; a test fails if the header drifts). It is the
vehicle's interface, so it lives in ``sim/`` beside the vehicle's PWM grid (:mod:`sim.pwm`):
``sim/`` needs nothing of ``mbrl_jax``, and the host (``mbrl_jax.hardware``) imports it from here.

Command packet (host -> Crazyflie), CRTP port 13 (platform), channel 2 (app channel), 7 bytes,
little endian. The PWM layout follows the authors' firmware fork (Lambert et al. 2019): only the
high byte of each 16-bit motor PWM is sent, packed into one uint32 as ``m4|m3|m2|m1``::

    offset size type    field
    0      4    uint32  pwm_hi   byte i = high byte of motor i+1's PWM (m1 in byte 0)
    4      2    uint16  seq      command sequence id, echoed in the log block (wraps at 65536)
    6      1    uint8   flags    bit 0 STOP: motors off, latched; bit 1 START: clear latch

The firmware applies ``pwm = hi << 8`` (steps of 256, the paper's action grid). A STOP packet
zeroes the motors whatever its PWM bytes say and keeps them at zero until a START packet.

Log block (Crazyflie -> host), ``app`` mode, period 10 ms (the fastest ``LogConfig`` allows),
exactly the 26-byte CRTP log payload limit. Firmware variables are stored as floats and
fetched as FP16 (the firmware converts), the ``mbrl.*`` variables belong to the firmware app::

    offset size fetch    variable          unit (firmware)   state index
    0      6    3xFP16   gyro.x/y/z        deg/s             0..2  (wx, wy, wz)
    6      6    3xFP16   stabilizer.roll/pitch/yaw  deg      3..5  (roll, pitch, yaw)
    12     6    3xFP16   acc.x/y/z         g                 6..8  (x 9.81 -> m/s^2)
    18     2    uint16   mbrl.seq          seq id of the command applied when sampled
    20     4    uint32   mbrl.pwm          applied PWMs, packed like the command's pwm_hi
    24     2    FP16     pm.vbat           V

``motor_power_param`` mode (stock firmware, no app, so no echoed id) logs the state with the
applied PWMs in one block and the battery in a second, slower one::

    state block, 10 ms: 9 x FP16 state (18 bytes) + motor.m1..m4 fetched as uint16 (8 bytes) = 26
    battery block, 100 ms: pm.vbat as float (4 bytes)

Height block (both modes), 10 ms, only when a height deck is found (Z-ranger v2 or Flow v2:
the firmware params ``deck.bcZRanger2`` / ``deck.bcFlow2`` are non-zero)::

    offset size fetch    variable          unit (firmware)
    0      2    uint16   range.zrange      mm, the VL53L1x's downward range (40 Hz, held between)

A reading at or above :data:`ZRANGE_OUTLIER_MM` (the firmware's ``RANGE_OUTLIER_LIMIT`` of
``zranger2.c``: out of range or an outlier) decodes to NaN, as does a missing deck.

Velocity block (both modes), 10 ms, only for a controller that observes ``vel_x`` / ``vel_y`` /
``vel_z`` (:mod:`mbrl_jax.hardware.channels` says when the link can: the Kalman filter running,
a Flow v2 deck for x/y, a height deck for z), 20 bytes::

    offset size fetch    variable          unit (firmware)
    0      12   3xfloat  kalman.statePX/PY/PZ  m/s, the Kalman filter's BODY-frame velocity
    12     8    2xfloat  stabilizer.roll/pitch deg, the attitude of the same sample

The roll and pitch ride in this block, not only in the state block, so that the body -> heading
conversion (:func:`body_to_heading`) uses the attitude of the instant the velocity was sampled
(two blocks are sampled at independent 10 ms phases), at full float precision (the state block's
FP16 holds 0.03 deg near 30 deg). Floats, not FP16: the block fits the 26-byte payload anyway.
:func:`decode_velocity` hands back the *heading-frame* velocity ``[vel_x, vel_y, vel_z]`` (m/s;
x forward, y left in the horizontal plane, z up), the frame of the simulated estimate
(:mod:`sim.velocity`) a model is trained on.

FP16 carries ~3 significant digits: 0.125 deg at 180 deg, 1 deg/s at 1000 deg/s, 0.004 g at 1 g.

Decoding never trusts the bytes: a command of the wrong length, a log payload of the wrong
length, a sample missing a variable or carrying a NaN/inf raises :class:`PacketError` (a
``ValueError``) with a one-line message, and the sample is dropped rather than flown on.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import struct
from typing import NamedTuple

import numpy as np

from sim.constants import LOG_PITCH_SIGN
from sim.pwm import quantize

G = 9.81  # firmware GRAVITY_MAGNITUDE: acc.* is logged in g

# CRTP addressing (cflib 0.1.34, crazyflie-firmware 2026.08): port 13 platform, channel 2 the app
# channel; payloads of at most 30 bytes, log blocks of at most 26
PORT_PLATFORM = 13
CHANNEL_APP = 2
CRTP_MAX_PAYLOAD = 30
LOG_MAX_PAYLOAD = 26  # cflib LogConfig.MAX_LEN
LOG_PERIOD_MS = 10  # LogConfig minimum: period is sent in units of 10 ms and must be > 0

COMMAND_FORMAT = "<IHB"
COMMAND_SIZE = struct.calcsize(COMMAND_FORMAT)
FLAG_STOP = 0x01
FLAG_START = 0x02

# default firmware-app watchdog: no command for this long -> motors zero (firmware param mbrl.wdMs)
APP_WATCHDOG_MS = 100


class LogVar(NamedTuple):
    """One log-block variable: complete TOC name, the type it is fetched as, and its meaning."""

    name: str
    fetch: str  # cflib type name: 'FP16', 'float', 'uint16_t', 'uint32_t'
    doc: str


STATE_VARS = (
    LogVar("gyro.x", "FP16", "wx deg/s"),
    LogVar("gyro.y", "FP16", "wy deg/s"),
    LogVar("gyro.z", "FP16", "wz deg/s"),
    LogVar("stabilizer.roll", "FP16", "roll deg"),
    LogVar("stabilizer.pitch", "FP16", "pitch deg"),
    LogVar("stabilizer.yaw", "FP16", "yaw deg"),
    LogVar("acc.x", "FP16", "ax g"),
    LogVar("acc.y", "FP16", "ay g"),
    LogVar("acc.z", "FP16", "az g"),
)
APP_BLOCK = (
    *STATE_VARS,
    LogVar("mbrl.seq", "uint16_t", "seq id of the applied command"),
    LogVar("mbrl.pwm", "uint32_t", "applied PWM high bytes m4|m3|m2|m1"),
    LogVar("pm.vbat", "FP16", "battery V"),
)
PARAM_STATE_BLOCK = (
    *STATE_VARS,
    LogVar("motor.m1", "uint16_t", "applied PWM m1"),
    LogVar("motor.m2", "uint16_t", "applied PWM m2"),
    LogVar("motor.m3", "uint16_t", "applied PWM m3"),
    LogVar("motor.m4", "uint16_t", "applied PWM m4"),
)
PARAM_BATTERY_BLOCK = (LogVar("pm.vbat", "float", "battery V"),)
BATTERY_PERIOD_MS = 100
HEIGHT_BLOCK = (LogVar("range.zrange", "uint16_t", "height sensor range mm"),)
HEIGHT_PERIOD_MS = 10
# firmware params (uint8, read-only) that are non-zero when the deck is attached, in the order
# they are tried; either deck carries the VL53L1x that range.zrange reads
HEIGHT_DECK_PARAMS = ("deck.bcZRanger2", "deck.bcFlow2")
ZRANGE_OUTLIER_MM = 5000
VELOCITY_BLOCK = (
    LogVar("kalman.statePX", "float", "body-frame velocity x m/s"),
    LogVar("kalman.statePY", "float", "body-frame velocity y m/s"),
    LogVar("kalman.statePZ", "float", "body-frame velocity z m/s"),
    LogVar("stabilizer.roll", "float", "roll deg of the same sample"),
    LogVar("stabilizer.pitch", "float", "pitch deg of the same sample"),
)
VELOCITY_PERIOD_MS = 10
# the deck whose optical flow corrects the horizontal velocity (without it kalman.statePX/PY
# only integrate the accelerometer and drift)
FLOW_DECK_PARAM = "deck.bcFlow2"
# the firmware's estimator param (uint8): 0 auto, 1 complementary, 2 extended Kalman; after
# start-up it reads the estimator running (auto picks Kalman when a deck needs it, Flow v2 does)
ESTIMATOR_PARAM = "stabilizer.estimator"
KALMAN_ESTIMATOR = 2

# the firmware app's own TOC entries (the header declares them; the sim serves them)
APP_LOG_VARS = {"mbrl.seq": "uint16_t", "mbrl.pwm": "uint32_t"}
APP_PARAMS = {"mbrl.wdMs": "uint16_t", "mbrl.stopped": "uint8_t"}
MOTOR_POWER_PARAMS = (
    "motorPowerSet.m1",
    "motorPowerSet.m2",
    "motorPowerSet.m3",
    "motorPowerSet.m4",
)
MOTOR_POWER_ENABLE = "motorPowerSet.enable"

_FMT = {"FP16": "e", "float": "f", "uint8_t": "B", "uint16_t": "H", "uint32_t": "I"}


def block_format(block: tuple[LogVar, ...]) -> str:
    """``struct`` format of a log block's value bytes (after cflib's 4-byte id + timestamp)."""
    return "<" + "".join(_FMT[v.fetch] for v in block)


for _b in (APP_BLOCK, PARAM_STATE_BLOCK, PARAM_BATTERY_BLOCK, HEIGHT_BLOCK, VELOCITY_BLOCK):
    assert struct.calcsize(block_format(_b)) <= LOG_MAX_PAYLOAD, _b
assert struct.calcsize(block_format(APP_BLOCK)) == LOG_MAX_PAYLOAD


class PacketError(ValueError):
    """A packet or log sample that cannot be trusted; the message says what is wrong."""


# --------------------------------------------------------------------------------------------
# command packet


@dataclasses.dataclass(frozen=True)
class Command:
    """A decoded command packet. ``pwm``: ``[4]`` int, the PWMs the firmware will apply."""

    pwm: tuple[int, int, int, int]
    seq: int
    flags: int

    @property
    def stop(self) -> bool:
        return bool(self.flags & FLAG_STOP)

    @property
    def start(self) -> bool:
        return bool(self.flags & FLAG_START)


def pack_pwm_hi(pwm) -> int:
    """``[4]`` PWMs in 0..65535 -> uint32 of their high bytes, m1 in the lowest byte.

    Values are snapped as the firmware applies them (:func:`sim.pwm.quantize`: floored to 256).
    """
    hi = quantize(np.asarray(pwm, np.float64).reshape(4)) // 256
    hi = np.clip(hi, 0, 255).astype(np.uint32)
    return int(hi[0] | (hi[1] << 8) | (hi[2] << 16) | (hi[3] << 24))


def unpack_pwm_hi(word: int) -> tuple[int, int, int, int]:
    """uint32 of high bytes -> ``[4]`` PWMs (each ``hi << 8``)."""
    return tuple(((int(word) >> (8 * i)) & 0xFF) << 8 for i in range(4))  # type: ignore[return-value]


def encode_command(pwm, seq: int, flags: int = 0) -> bytes:
    """``[4]`` PWMs (float or int, 0..65535), sequence id, flags -> 7 payload bytes.

    Raises:
      ValueError: a PWM is NaN/inf (the host's safety layer must catch that before here).
    """
    pwm = np.asarray(pwm, np.float64).reshape(4)
    if not np.all(np.isfinite(pwm)):
        raise ValueError(f"non-finite PWM {pwm}")
    if flags & FLAG_STOP:
        pwm = np.zeros(4)
    return struct.pack(COMMAND_FORMAT, pack_pwm_hi(pwm), seq & 0xFFFF, flags & 0xFF)


def encode_stop(seq: int) -> bytes:
    """The STOP packet: zero PWMs, STOP flag."""
    return encode_command(np.zeros(4), seq, FLAG_STOP)


def decode_command(payload: bytes) -> Command:
    """7 payload bytes -> :class:`Command`. Raises :class:`PacketError` on a wrong length."""
    if len(payload) != COMMAND_SIZE:
        raise PacketError(f"command packet has {len(payload)} bytes, expected {COMMAND_SIZE}")
    word, seq, flags = struct.unpack(COMMAND_FORMAT, bytes(payload))
    pwm = (0, 0, 0, 0) if flags & FLAG_STOP else unpack_pwm_hi(word)
    return Command(pwm=pwm, seq=seq, flags=flags)


# --------------------------------------------------------------------------------------------
# log block


class StateSample(NamedTuple):
    """One decoded log sample.

    Attributes:
      state: ``[9]`` float32, dataset state layout (deg/s, deg, m/s^2).
      vbat: battery volts (NaN if this block does not carry it).
      seq: echoed command id (-1 where the firmware has no app, ``motor_power_param`` mode).
      pwm: ``[4]`` float32, PWMs the firmware was applying when the sample was taken.
      t_fw_ms: firmware tick of the sample (24 bits, wraps every 4.6 h).
      t_host: host ``time.monotonic()`` when the sample was received (0 if not set).
      zrange: height sensor range (m) newest when the sample was received; NaN without a
        height deck, before its first reading, or when that reading is stale or out of range.
      vel_x, vel_y, vel_z: the onboard velocity estimate (m/s, heading frame: x forward, y
        left, z up; :func:`decode_velocity`) newest when the sample was received; NaN where the
        link does not log it, before its first reading, or when that reading is stale.
    """

    state: np.ndarray
    vbat: float
    seq: int
    pwm: np.ndarray
    t_fw_ms: int
    t_host: float
    zrange: float = math.nan
    vel_x: float = math.nan
    vel_y: float = math.nan
    vel_z: float = math.nan


def _number(values: dict, name: str, finite: bool = True) -> float:
    try:
        v = values[name]
    except (KeyError, TypeError):
        raise PacketError(f"log sample lacks '{name}'") from None
    if isinstance(v, bool) or not isinstance(v, int | float | np.number):
        raise PacketError(f"log sample: '{name}' is {type(v).__name__} {v!r}, not a number")
    if finite and not np.isfinite(v):
        raise PacketError(f"log sample: '{name}' is {float(v)} (damaged sample, dropped)")
    return v


def _unsigned(values: dict, name: str, bits: int) -> int:
    v = _number(values, name)
    if v != int(v) or not 0 <= v < 1 << bits:
        raise PacketError(f"log sample: '{name}' is {v!r}, not a {bits}-bit unsigned integer")
    return int(v)


def _state_from_values(values: dict) -> np.ndarray:
    s = np.asarray([_number(values, v.name) for v in STATE_VARS], np.float32)
    s[6:9] *= G
    return s


def decode_app_block(values: dict, t_fw_ms: int = 0, t_host: float = 0.0) -> StateSample:
    """cflib's ``data`` dict of an :data:`APP_BLOCK` sample -> :class:`StateSample`.

    Raises:
      PacketError: a variable missing, not a number, NaN/inf, or an id/PWM word out of range.
    """
    return StateSample(
        state=_state_from_values(values),
        vbat=float(_number(values, "pm.vbat")),
        seq=_unsigned(values, "mbrl.seq", 16),
        pwm=np.asarray(unpack_pwm_hi(_unsigned(values, "mbrl.pwm", 32)), np.float32),
        t_fw_ms=int(t_fw_ms),
        t_host=float(t_host),
    )


def decode_app_payload(data: bytes, t_fw_ms: int = 0, t_host: float = 0.0) -> StateSample:
    """The value bytes of one :data:`APP_BLOCK` sample -> :class:`StateSample`.

    What cflib's ``LogConfig.unpack_log_data`` and :func:`decode_app_block` do together, for
    raw bytes. Raises :class:`PacketError` on a wrong length or a damaged sample."""
    size = struct.calcsize(block_format(APP_BLOCK))
    if len(data) != size:
        raise PacketError(f"app log payload has {len(data)} bytes, expected {size}")
    return decode_app_block(decode_log_values(APP_BLOCK, bytes(data)), t_fw_ms, t_host)


def decode_param_block(values: dict, vbat: float, t_fw_ms: int = 0, t_host=0.0) -> StateSample:
    """cflib's ``data`` dict of a :data:`PARAM_STATE_BLOCK` sample (+ last battery) -> sample.

    Raises:
      PacketError: as :func:`decode_app_block` (``vbat`` may be NaN: not yet received).
    """
    pwm = np.asarray([_unsigned(values, f"motor.m{i}", 16) for i in range(1, 5)], np.float32)
    return StateSample(
        _state_from_values(values), float(vbat), -1, pwm, int(t_fw_ms), float(t_host)
    )


def decode_battery(values: dict) -> float:
    """cflib's ``data`` dict of a :data:`PARAM_BATTERY_BLOCK` sample -> volts (PacketError if
    missing, not a number or NaN/inf)."""
    return float(_number(values, "pm.vbat"))


def decode_zrange(values: dict) -> float:
    """cflib's ``data`` dict of a :data:`HEIGHT_BLOCK` sample -> range in metres (NaN at or
    above :data:`ZRANGE_OUTLIER_MM`). Raises :class:`PacketError` if it is not a uint16."""
    mm = _unsigned(values, "range.zrange", 16)
    return mm / 1000.0 if mm < ZRANGE_OUTLIER_MM else math.nan


def body_to_heading(v, roll_deg, pitch_deg, inverse: bool = False, xp=np):
    """A velocity ``v [..., 3]`` from the body frame to the heading frame (``inverse``: back).

    The heading frame is the body frame with the roll and pitch taken out: the world frame
    turned by the yaw, x forward and y left in the horizontal plane, z up (:mod:`sim.velocity`).
    The angles are the logged ones (``stabilizer.roll/pitch``, the 9-dim state's ``state[3]``,
    ``state[4]``, deg), as the firmware logs them: the roll is the ZYX Euler angle ``φ`` of the
    body-to-world rotation ``R = Rz(yaw) Ry(θ) Rx(φ)`` (:func:`sim.dynamics.euler_from_quat`;
    positive lifts the left side), the pitch is positive NOSE UP, the ZYX ``θ`` negated
    (``θ = LOG_PITCH_SIGN · pitch``, :data:`sim.constants.LOG_PITCH_SIGN`; ``θ > 0`` lowers the
    nose). So::

        v_heading = Rz(-yaw) R v_body = Ry(θ) Rx(φ) v_body

    and ``inverse`` applies the transpose, ``v_body = Rx(φ)^T Ry(θ)^T v_heading``; the yaw is
    not needed. Rx(a) turns y towards z, Ry(a) turns z towards x (right-handed).

    Args:
      v: ``[..., 3]`` m/s. roll_deg, pitch_deg: ``[...]`` logged (broadcast against
        ``v[..., 0]``).
      inverse: heading -> body instead.
      xp: ``numpy`` or ``jax.numpy``.

    Returns:
      ``[..., 3]`` m/s, in ``v``'s float type.
    """
    v = xp.asarray(v)
    r, p = xp.deg2rad(roll_deg), LOG_PITCH_SIGN * xp.deg2rad(pitch_deg)  # p: ZYX θ
    cr, sr, cp, sp = xp.cos(r), xp.sin(r), xp.cos(p), xp.sin(p)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    if inverse:  # Ry(θ)^T, then Rx(φ)^T
        x, z = cp * x - sp * z, sp * x + cp * z
        y, z = cr * y + sr * z, -sr * y + cr * z
    else:  # Rx(φ), then Ry(θ)
        y, z = cr * y - sr * z, sr * y + cr * z
        x, z = cp * x + sp * z, -sp * x + cp * z
    return xp.stack([x, y, z], axis=-1).astype(v.dtype)


def decode_velocity(values: dict) -> tuple[float, float, float]:
    """cflib's ``data`` dict of a :data:`VELOCITY_BLOCK` sample -> ``(vel_x, vel_y, vel_z)``, the
    heading-frame velocity (m/s; :func:`body_to_heading` of the body-frame ``kalman.stateP*``
    with the block's own roll and pitch).

    Raises:
      PacketError: a variable missing, not a number, or NaN/inf.
    """
    body = np.array([_number(values, v.name) for v in VELOCITY_BLOCK[:3]], np.float64)
    roll = float(_number(values, "stabilizer.roll"))
    pitch = float(_number(values, "stabilizer.pitch"))
    vx, vy, vz = body_to_heading(body, roll, pitch)
    return float(vx), float(vy), float(vz)


def encode_log_values(block: tuple[LogVar, ...], values: dict) -> bytes:
    """Value bytes of one block sample, as the firmware sends them (used by the sim)."""
    return struct.pack(block_format(block), *(values[v.name] for v in block))


def decode_log_values(block: tuple[LogVar, ...], data: bytes) -> dict:
    """Inverse of :func:`encode_log_values` (cflib does the same in ``unpack_log_data``)."""
    return dict(zip((v.name for v in block), struct.unpack(block_format(block), data), strict=True))


# --------------------------------------------------------------------------------------------
# generated C header

HEADER_PATH = os.path.join(
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    "firmware",
    "mbrl_app",
    "src",
    "mbrl_packet.h",
)


def c_header() -> str:
    """The firmware header text, generated from the constants above (deterministic)."""
    app_vars = "\n".join(
        f" *   {i:2d}  {v.name:<18} {v.fetch:<9} {v.doc}" for i, v in enumerate(APP_BLOCK)
    )
    return f"""\
/* GENERATED by `python -m sim.packets --write-header`. Do not edit:
 * change sim/packets.py and regenerate (tests/hardware/test_packets.py checks).
 *
 * Command packet, CRTP port {PORT_PLATFORM} channel {CHANNEL_APP} (app channel),
 * {COMMAND_SIZE} bytes, little endian:
 *   0  uint32 pwm_hi  byte i = high byte of motor i+1 PWM (m4|m3|m2|m1)
 *   4  uint16 seq     command sequence id, echoed in log variable mbrl.seq
 *   6  uint8  flags   bit0 STOP (zero + latch), bit1 START (clear latch)
 *
 * Log block the host requests in app mode ({struct.calcsize(block_format(APP_BLOCK))} bytes):
{app_vars}
 */
#ifndef MBRL_PACKET_H
#define MBRL_PACKET_H

#include <stdint.h>
#include <stddef.h>

#define MBRL_PORT_PLATFORM {PORT_PLATFORM}
#define MBRL_CHANNEL_APP {CHANNEL_APP}
#define MBRL_COMMAND_SIZE {COMMAND_SIZE}
#define MBRL_FLAG_STOP 0x{FLAG_STOP:02X}
#define MBRL_FLAG_START 0x{FLAG_START:02X}
#define MBRL_WATCHDOG_MS_DEFAULT {APP_WATCHDOG_MS}
#define MBRL_LOG_PERIOD_MS {LOG_PERIOD_MS}

typedef struct {{
  uint16_t pwm[4]; /* PWMs to apply, 0..65535 in steps of 256 */
  uint16_t seq;
  uint8_t flags;
}} mbrl_command_t;

/* Decode a command payload. Returns 0 on success, -1 on a wrong length. A STOP packet decodes
 * to zero PWMs whatever its PWM bytes hold. Byte-wise, so independent of host endianness. */
static inline int mbrl_decode_command(const uint8_t *data, size_t len, mbrl_command_t *out)
{{
  if (len != MBRL_COMMAND_SIZE) {{
    return -1;
  }}
  out->flags = data[6];
  out->seq = (uint16_t)(data[4] | ((uint16_t)data[5] << 8));
  for (int i = 0; i < 4; i++) {{
    out->pwm[i] = (out->flags & MBRL_FLAG_STOP) ? 0 : (uint16_t)((uint16_t)data[i] << 8);
  }}
  return 0;
}}

/* Pack applied PWMs the way the log variable mbrl.pwm carries them (high bytes, m1 lowest). */
static inline uint32_t mbrl_pack_pwm_hi(const uint16_t pwm[4])
{{
  uint32_t word = 0;
  for (int i = 0; i < 4; i++) {{
    word |= (uint32_t)(pwm[i] >> 8) << (8 * i);
  }}
  return word;
}}

#endif /* MBRL_PACKET_H */
"""


def write_header(path: str = HEADER_PATH) -> str:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(c_header())
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write-header", action="store_true", help=f"write {HEADER_PATH}")
    args = parser.parse_args()
    if args.write_header:
        print(write_header())
    else:
        print(c_header())


if __name__ == "__main__":
    main()
