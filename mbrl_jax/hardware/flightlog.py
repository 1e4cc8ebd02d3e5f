"""Crash-safe flight journals, and their conversion into the dataset ``.npz`` the trainer reads.

A flight is appended to ``flight_XXXX.mbrlog`` while it flies: every control step is one frame
written with a single ``os.write`` (so it is in the kernel, and survives a ``kill -9`` of this
process, as soon as the step's command has left), and the file is ``fsync``-ed at least every
``fsync_interval_s`` (<= 0.1 s) against a machine crash. A reader keeps every whole frame: a
journal cut anywhere is readable up to its last whole step, and a damaged stretch inside it is
skipped up to the next whole frame.

File layout (little endian)::

    magic   8 bytes  b"MBRLLOG1"
    n       uint32   length of the JSON header
    header  n bytes  JSON: flight_id, uri, command_mode, control_hz, t_wall, step_format, ...
    frames  ...      [uint8 kind][uint16 len][len bytes payload][uint32 crc32(kind, len, payload)]

    kind 1 STEP, payload STEP_FORMAT (140 bytes):
      uint32 step, uint16 seq (sent), int32 echo (seq echoed by the state, -1 unknown),
      uint8 phase (0 ramp, 1 controller), uint8 flags (bit0 new sample, bit1 missed deadline),
      float64 t_deadline, t_state, t_send (host monotonic s),
      float32 state[9], vbat, pwm_sent[4] (as applied: steps of 256), pwm_raw[4] (planner),
      pwm_logged[4] (what the firmware was applying when the state was sampled),
      zrange (height sensor range in m with the state, NaN without a height deck),
      vel_x, vel_y, vel_z (the velocity estimate in m/s with the state, heading frame; NaN
      where the link does not log it)
    kind 2 EVENT, payload JSON (``stop`` with reason and message, ``summary``)

:func:`flight_to_dataset` turns a journal into a :class:`~mbrl_jax.data.dataset.TransitionDataset`
row per pair of consecutive steps ``(s_k, a_k, s_{k+1})`` whose state at ``k+1`` is a new sample
that answers command ``k``: it echoes ``seq_k`` (``app`` mode), or its logged PWMs equal
``a_k`` (``motor_power_param`` mode, no echo). A row's ``zrange`` and ``vbat`` are the readings
a controller observing them is handed at step ``k`` (:class:`~.channels.Observer`), and so are
its ``vel_x`` / ``vel_y`` / ``vel_z``: a NaN
reading holds the flight's last valid one for at most the header's ``link_timeout_s``
(:func:`~.channels.held_readings`, timed on ``t_deadline`` as the loop does), and stays NaN
before the first valid reading and past the hold. The row is kept either way: a model that
observes the channel skips it (:func:`mbrl_jax.data.history.stack_history`), an IMU-only model
trains on it.

The state is journaled as the link receives it, so a real Crazyflie's pitch always has the
firmware's sign (``stabilizer.pitch``, positive nose up: :data:`~mbrl_jax.data.dataset.
PITCH_SIGN`). A journal flown against the simulated UDP Crazyflie (``udp://`` in the header's
``uri``) before the dataset format's version 2 holds the simulator's old sign, positive nose
down; nothing in the journal says so, and :func:`flight_to_dataset` does not convert it.

The header names its ``step_format``; journals written before the velocity channels (format
:data:`STEP_FORMAT_V2`, 128-byte steps without ``vel_*``) read with the velocities NaN, those
written before the height channel (:data:`STEP_FORMAT_V1`, 124-byte steps without ``zrange``)
with ``zrange`` NaN too, and a format this code does not know is a one-line
:class:`~mbrl_jax.data.dataset.DatasetFormatError`.
"""

from __future__ import annotations

import glob
import json
import os
import struct
import time
import zlib
from typing import NamedTuple

import numpy as np

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.hardware.channels import SOURCES, held_readings
from mbrl_jax.hardware.config import HardwareConfig

MAGIC = b"MBRLLOG1"
KIND_STEP, KIND_EVENT = 1, 2
STEP_FORMAT = "<IHiBBddd9ff4f4f4ff3f"
STEP_FORMAT_V2 = "<IHiBBddd9ff4f4f4ff"  # before the velocity channels: no vel_x/vel_y/vel_z
STEP_FORMAT_V1 = "<IHiBBddd9ff4f4f4f"  # before the height channel: no zrange either
STEP_SIZE = struct.calcsize(STEP_FORMAT)
_STEP_SIZES = {f: struct.calcsize(f) for f in (STEP_FORMAT, STEP_FORMAT_V2, STEP_FORMAT_V1)}
_FRAME_HEAD = struct.Struct("<BH")
_CRC = struct.Struct("<I")
FLAG_NEW_SAMPLE, FLAG_MISSED = 1, 2


class StepRecord(NamedTuple):
    """One control step as logged. Arrays: state ``[9]``, PWMs ``[4]``."""

    step: int
    seq: int
    echo: int
    phase: int
    flags: int
    t_deadline: float
    t_state: float
    t_send: float
    state: np.ndarray
    vbat: float
    pwm_sent: np.ndarray
    pwm_raw: np.ndarray
    pwm_logged: np.ndarray
    zrange: float = float("nan")
    vel_x: float = float("nan")
    vel_y: float = float("nan")
    vel_z: float = float("nan")


def _encode_step(r: StepRecord) -> bytes:
    return struct.pack(
        STEP_FORMAT,
        r.step,
        r.seq & 0xFFFF,
        r.echo,
        r.phase,
        r.flags,
        r.t_deadline,
        r.t_state,
        r.t_send,
        *np.asarray(r.state, np.float32),
        r.vbat,
        *np.asarray(r.pwm_sent, np.float32),
        *np.asarray(r.pwm_raw, np.float32),
        *np.asarray(r.pwm_logged, np.float32),
        r.zrange,
        r.vel_x,
        r.vel_y,
        r.vel_z,
    )


def _decode_step(b: bytes, fmt: str = STEP_FORMAT) -> StepRecord:
    """A step payload of format ``fmt``; the fields an older format lacks read NaN."""
    v = struct.unpack(fmt, b)
    nan = float("nan")
    return StepRecord(
        *v[:8],
        np.array(v[8:17], np.float32),
        v[17],
        np.array(v[18:22], np.float32),
        np.array(v[22:26], np.float32),
        np.array(v[26:30], np.float32),
        *v[30:34],
        *(nan,) * (34 - max(len(v), 30)),
    )


def _frame(kind: int, payload: bytes) -> bytes:
    head = _FRAME_HEAD.pack(kind, len(payload))
    return head + payload + _CRC.pack(zlib.crc32(head + payload))


class FlightLogWriter:
    """Appends one flight's journal. Not thread-safe: the control loop is its only writer.

    Args:
      path: the ``.mbrlog`` file (created; must not exist).
      header: JSON-able metadata; must hold ``flight_id``.
      fsync_interval_s: fsync at least this often (<= 0.1 s), from :meth:`maybe_sync`.
    """

    def __init__(self, path: str, header: dict, fsync_interval_s: float = 0.1):
        if "flight_id" not in header:
            raise ValueError("flight log header needs 'flight_id'")
        self.path = path
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        meta = json.dumps({**header, "step_format": STEP_FORMAT}).encode()
        os.write(self.fd, MAGIC + struct.pack("<I", len(meta)) + meta)
        os.fsync(self.fd)
        self.fsync_interval_s = fsync_interval_s
        self._last_sync = time.monotonic()
        self.n_steps = 0

    def step(self, record: StepRecord) -> None:
        os.write(self.fd, _frame(KIND_STEP, _encode_step(record)))
        self.n_steps += 1

    def event(self, **fields) -> None:
        os.write(self.fd, _frame(KIND_EVENT, json.dumps(fields, default=str).encode()))

    def maybe_sync(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if now - self._last_sync >= self.fsync_interval_s:
            os.fsync(self.fd)
            self._last_sync = now

    def close(self) -> None:
        if self.fd >= 0:
            os.fsync(self.fd)
            os.close(self.fd)
            self.fd = -1


class Flight(NamedTuple):
    """A read journal: header dict, steps as arrays (fields of :class:`StepRecord`, leading axis
    = steps), events (dicts), whether the file ended in a partial or corrupt frame, and how many
    damaged stretches inside the file were skipped to reach the whole frames after them."""

    header: dict
    steps: dict[str, np.ndarray]
    events: list[dict]
    truncated: bool
    damaged: int = 0

    @property
    def stop(self) -> dict | None:
        return next((e for e in self.events if e.get("event") == "stop"), None)


def _frame_at(data: bytes, pos: int, fmt: str = STEP_FORMAT) -> tuple[int, object, int] | None:
    """``(kind, decoded payload, end)`` of a whole, valid frame at ``pos``, else ``None``.

    Valid: a known kind, the length that kind has (a STEP is exactly the size of the journal's
    step format ``fmt``), inside the file, a matching CRC, and (an EVENT) a JSON object."""
    if pos + _FRAME_HEAD.size > len(data):
        return None
    kind, length = _FRAME_HEAD.unpack_from(data, pos)
    if kind == KIND_STEP and length != _STEP_SIZES[fmt] or kind not in (KIND_STEP, KIND_EVENT):
        return None
    body_end = pos + _FRAME_HEAD.size + length
    end = body_end + _CRC.size
    if end > len(data) or _CRC.unpack_from(data, body_end)[0] != zlib.crc32(data[pos:body_end]):
        return None
    payload = data[pos + _FRAME_HEAD.size : body_end]
    if kind == KIND_STEP:
        return kind, _decode_step(payload, fmt), end
    try:
        event = json.loads(payload)
    except ValueError:  # JSONDecodeError and UnicodeDecodeError
        return None
    return (kind, event, end) if isinstance(event, dict) else None


def _read_header(path: str, data: bytes) -> tuple[dict, int]:
    if len(data) < len(MAGIC) + 4 or data[: len(MAGIC)] != MAGIC:
        what = "bad magic" if data[: len(MAGIC)] != MAGIC[: len(data)] else "cut in its header"
        raise ds_lib.DatasetFormatError(f"{path}: not a flight journal ({what}, {len(data)} B)")
    (n,) = struct.unpack_from("<I", data, len(MAGIC))
    start = len(MAGIC) + 4
    if start + n > len(data):
        raise ds_lib.DatasetFormatError(
            f"{path}: flight journal cut in its header ({len(data)} B, header needs {start + n})"
        )
    try:
        header = json.loads(data[start : start + n])
    except ValueError as e:
        raise ds_lib.DatasetFormatError(f"{path}: flight journal header is not JSON ({e})") from e
    if not isinstance(header, dict) or "flight_id" not in header:
        raise ds_lib.DatasetFormatError(f"{path}: flight journal header has no 'flight_id'")
    fmt = header.get("step_format", STEP_FORMAT_V1)
    if fmt not in _STEP_SIZES:
        raise ds_lib.DatasetFormatError(
            f"{path}: flight journal step format {fmt!r} unknown (this code reads "
            f"{', '.join(map(repr, _STEP_SIZES))}; written by a newer version?)"
        )
    return header, start + n


def read_flight(path: str) -> Flight:
    """Reads every whole frame of a journal.

    A writer killed mid-frame loses only that frame (``truncated``). A damaged stretch inside the
    file (a flipped bit, a torn write) is skipped up to the next whole frame and counted in
    ``damaged``: frames resynchronise on their fixed layout and CRC, so no whole record after
    the damage is lost.

    Raises:
      DatasetFormatError: not a journal, or its header is cut or unreadable (one line, with path).
    """
    with open(path, "rb") as f:
        data = f.read()
    header, pos = _read_header(path, data)
    fmt = header.get("step_format", STEP_FORMAT_V1)
    steps, events, damaged, truncated = [], [], 0, False
    while pos < len(data):
        frame = _frame_at(data, pos, fmt)
        if frame is None:
            nxt = next((p for p in range(pos + 1, len(data)) if _frame_at(data, p, fmt)), None)
            if nxt is None:  # nothing whole after this point: a cut or corrupt tail
                truncated = True
                break
            damaged, pos = damaged + 1, nxt
            continue
        kind, value, pos = frame
        (steps if kind == KIND_STEP else events).append(value)
    cols = {
        name: np.array([getattr(r, name) for r in steps]) if steps else np.zeros((0,))
        for name in StepRecord._fields
    }
    return Flight(header, cols, events, truncated, damaged)


def flight_to_dataset(flight: Flight, require_pairing: bool = True) -> ds_lib.TransitionDataset:
    """Dataset rows ``(s_k, a_k, s_{k+1})`` of one journal (see the module docstring).

    ``require_pairing=False`` keeps every consecutive pair with finite states. The channels'
    hold lasts the header's ``link_timeout_s`` (a journal without one: the default of
    :class:`~.config.HardwareConfig`).
    """
    st = flight.steps
    n = len(st["step"])
    if n < 2:
        return ds_lib.empty_dataset()
    k, k1 = np.arange(n - 1), np.arange(1, n)
    ok = st["step"][k1] == st["step"][k] + 1
    ok &= np.all(np.isfinite(st["state"][k]), axis=1) & np.all(np.isfinite(st["state"][k1]), axis=1)
    if require_pairing:
        ok &= (st["flags"][k1] & FLAG_NEW_SAMPLE) > 0
        has_echo = st["echo"][k1] >= 0
        echo_ok = st["echo"][k1] == st["seq"][k]
        pwm_ok = np.all(st["pwm_logged"][k1] == st["pwm_sent"][k], axis=1)
        ok &= np.where(has_echo, echo_ok, pwm_ok)
    i, j = k[ok], k1[ok]
    max_hold_s = float(flight.header.get("link_timeout_s", HardwareConfig.link_timeout_s))
    held = {
        name: held_readings(st[field], st["t_deadline"], max_hold_s)
        for name, (field, _) in SOURCES.items()
    }
    return ds_lib.make_dataset(
        states=st["state"][i],
        actions=st["pwm_sent"][i],
        next_states=st["state"][j],
        flight_ids=np.full(i.size, int(flight.header["flight_id"]), np.int32),
        steps=st["step"][i],
        seq_ids=st["seq"][i],
        timestamps=st["t_state"][i],
        vbat=held["vbat"][i],
        zrange=held["zrange"][i],
        vel_x=held["vel_x"][i],
        vel_y=held["vel_y"][i],
        vel_z=held["vel_z"][i],
    )


def export_npz(journal: str, npz_path: str | None = None, require_pairing: bool = True) -> str:
    """Writes the dataset of one journal next to it (``.npz``); returns the path."""
    npz_path = npz_path or os.path.splitext(journal)[0] + ".npz"
    ds_lib.save(npz_path, flight_to_dataset(read_flight(journal), require_pairing))
    return npz_path


def journals(log_dir: str) -> list[str]:
    return sorted(glob.glob(os.path.join(log_dir, "flight_*.mbrlog")))


def next_flight_id(log_dir: str) -> int:
    """One more than the highest flight id already in ``log_dir`` (0 for an empty directory)."""
    ids = [int(os.path.basename(p)[7:11]) for p in journals(log_dir)]
    return max(ids, default=-1) + 1


def journal_path(log_dir: str, flight_id: int) -> str:
    return os.path.join(log_dir, f"flight_{flight_id:04d}.mbrlog")


def load_flights(log_dir: str, require_pairing: bool = True) -> ds_lib.TransitionDataset:
    """All journals of ``log_dir`` as one dataset (hardware data, read like sim data)."""
    parts = [flight_to_dataset(read_flight(p), require_pairing) for p in journals(log_dir)]
    return ds_lib.concatenate(parts)
