"""Transition dataset: the one format every data source writes and the trainer reads.

A row is one logged control step of one flight: the state ``s_t`` the planner saw, the PWMs
``a_t`` that were applied in response, and the state ``s_{t+1}`` observed one control period later.
The simulated Crazyflie (``sim/``) and the hardware host loop (``mbrl_jax.hardware``) both write it.

State layout (9, as the Crazyflie logs it; Lambert et al. 2019, eq. 3), see ``STATE_NAMES``:
  ``[wx, wy, wz]`` gyro rates (deg/s), ``[roll, pitch, yaw]`` filtered Euler angles (deg),
  ``[ax, ay, az]`` accelerometer specific force (m/s^2; +9.81 on z at rest).

Signs (:data:`PITCH_SIGN`): the gyro and accelerometer are body-frame, right-handed (x forward,
y left, z up), so ``wy > 0`` turns the nose DOWN; roll and yaw are the ZYX Euler angles of the
body-to-world rotation (positive roll lifts the left side); the pitch is the firmware's
``stabilizer.pitch``, positive NOSE UP: the ZYX pitch negated ("pitch is inverted for legacy CF2
body coordinate system", crazyflie-firmware ``kalman_core.c``). The authors' real flights show
it (the pitch's step change against ``wy dt``: correlation -0.95, roll against ``wx dt``: +0.94),
and the simulator logs the same (:func:`sim.sensors.log_euler`).
Actions are the four motor PWMs ``[m1, m2, m3, m4]`` in 0..65535 (only the high byte is effective).
Optional per-row channels: ``vbat`` (battery volts) and ``zrange`` (the height sensor, metres), NaN
where not logged.

Files are plain ``.npz`` written with ``allow_pickle=False`` and a ``schema``/``version`` field; a
file of the wrong shape, dtype or version raises :class:`DatasetFormatError` naming the field.
Version 1 files come from before the simulator logged the firmware's pitch: those it wrote (and
those of the UDP simulated Crazyflie's journals) hold the pitch negated, positive nose down,
while a real robot's hold the firmware's sign; the file cannot tell which, so :func:`load`
refuses them unless told (``v1_source``: ``"sim"`` negates the pitch, ``"robot"`` keeps it).
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import tempfile
import zipfile
import zlib
from typing import NamedTuple

import numpy as np

from sim.constants import LOG_PITCH_SIGN

STATE_NAMES = ("wx", "wy", "wz", "roll", "pitch", "yaw", "ax", "ay", "az")
ACTION_NAMES = ("m1", "m2", "m3", "m4")
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)
# index slices into the state vector
RATES = slice(0, 3)
EULER = slice(3, 6)
ACCEL = slice(6, 9)
ROLL, PITCH, YAW = 3, 4, 5

PITCH_SIGN = LOG_PITCH_SIGN
"""``-1.0``: ``state[PITCH]`` (deg, positive nose up, as the firmware logs ``stabilizer.pitch``)
is this times the ZYX Euler pitch (positive nose down, the sign of ``wy``); roll and yaw are the
ZYX angles themselves. Code that uses the pitch geometrically (a rotation, a PD on ``wy``)
converts with it. Defined once for the simulated log, :data:`sim.constants.LOG_PITCH_SIGN`."""
STATE_CONVENTION = "pitch_nose_up"  # what checkpoints record of the state they were trained on

SCHEMA = "mbrl_jax.transitions"
VERSION = 2  # 2: pitch positive nose up (PITCH_SIGN); 1: a simulator's pitch was nose down
V1_SOURCES = ("sim", "robot")

log = logging.getLogger(__name__)

# field -> (dtype, trailing shape); the leading axis is the row count n
FIELDS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "states": (np.dtype(np.float32), (STATE_DIM,)),
    "actions": (np.dtype(np.float32), (ACTION_DIM,)),
    "next_states": (np.dtype(np.float32), (STATE_DIM,)),
    "flight_ids": (np.dtype(np.int32), ()),
    "steps": (np.dtype(np.int32), ()),
    "seq_ids": (np.dtype(np.int32), ()),
    "timestamps": (np.dtype(np.float64), ()),
    "vbat": (np.dtype(np.float32), ()),
    "zrange": (np.dtype(np.float32), ()),
    "flow_x": (np.dtype(np.float32), ()),
    "flow_y": (np.dtype(np.float32), ()),
    "vel_x": (np.dtype(np.float32), ()),
    "vel_y": (np.dtype(np.float32), ()),
    "vel_z": (np.dtype(np.float32), ()),
}
# fields a file may lack (written before the field existed): they load as NaN, "not logged"
OPTIONAL_FIELDS = ("zrange", "flow_x", "flow_y", "vel_x", "vel_y", "vel_z")

# what numpy and zipfile raise on a damaged archive or member: a flipped bit can turn the zip
# headers into a claim of another compression method (NotImplementedError, zlib.error), an
# encrypted member (RuntimeError), or a bad .npy header (ValueError, struct.error)
_READ_ERRORS = (
    OSError,
    ValueError,
    EOFError,
    KeyError,
    zipfile.BadZipFile,
    NotImplementedError,
    RuntimeError,
    OverflowError,
    MemoryError,
    struct.error,
    zlib.error,
)


class DatasetFormatError(ValueError):
    """A dataset file or array set that does not follow the schema; the message names the field."""


class TransitionDataset(NamedTuple):
    """Logged transitions of one or more flights, all arrays with leading axis ``n``.

    Attributes:
      states: ``[n, 9]`` float32, ``s_t``.
      actions: ``[n, 4]`` float32, PWMs applied after ``s_t`` was observed.
      next_states: ``[n, 9]`` float32, ``s_{t+1}``.
      flight_ids: ``[n]`` int32, the flight (episode) each row belongs to.
      steps: ``[n]`` int32, control-step index inside its flight (consecutive rows differ by 1).
      seq_ids: ``[n]`` int32, the 16-bit command sequence id of ``actions`` (echoed by the robot).
      timestamps: ``[n]`` float64, seconds (host monotonic clock or sim time) when ``s_t`` arrived.
      vbat: ``[n]`` float32, battery voltage in volts at ``s_t`` (an optional extra input channel).
      zrange: ``[n]`` float32, the height sensor's reading at ``s_t`` in metres (Z-ranger/Flow
        deck ``range.zrange``, logged in mm); NaN where no deck was fitted.
      flow_x, flow_y: ``[n]`` float32, the optical flow at ``s_t`` (Flow v2 deck, counts a
        frame: the firmware's ``dpixelx`` / ``dpixely``, :mod:`sim.flow`); NaN where not logged.
      vel_x, vel_y, vel_z: ``[n]`` float32, the onboard velocity estimate at ``s_t`` (m/s,
        heading frame: forward, left, up; :mod:`sim.velocity`, on a robot the Kalman filter's
        ``kalman.statePX/PY/PZ`` turned into that frame, :mod:`mbrl_jax.hardware.channels`);
        NaN where not logged.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    flight_ids: np.ndarray
    steps: np.ndarray
    seq_ids: np.ndarray
    timestamps: np.ndarray
    vbat: np.ndarray
    zrange: np.ndarray
    flow_x: np.ndarray
    flow_y: np.ndarray
    vel_x: np.ndarray
    vel_y: np.ndarray
    vel_z: np.ndarray

    def __len__(self) -> int:  # type: ignore[override]
        return int(self.states.shape[0])

    @property
    def num_flights(self) -> int:
        return int(np.unique(self.flight_ids).size)

    def select(self, mask_or_index: np.ndarray) -> TransitionDataset:
        """Rows picked by a boolean mask or an index array, all fields alike."""
        return TransitionDataset(*(np.asarray(f)[mask_or_index] for f in self))

    def fingerprint(self) -> str:
        """SHA-256 over every field's bytes: identifies the exact data a model was trained on.

        An optional field that is NaN throughout (not logged) is left out, so the data of a
        file written before that field existed keeps its fingerprint."""
        h = hashlib.sha256()
        for name, arr in zip(self._fields, self, strict=True):
            if name in OPTIONAL_FIELDS and np.all(np.isnan(arr)):
                continue
            h.update(name.encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()


def _make_rows(cls, iterable) -> TransitionDataset:
    # NamedTuple's own _make checks len(result) against the field count, which __len__ (rows)
    # breaks: with it, _replace raises for every dataset whose row count is not the field count.
    result = tuple.__new__(cls, iterable)
    if tuple.__len__(result) != len(cls._fields):
        raise TypeError(f"Expected {len(cls._fields)} fields, got {tuple.__len__(result)}")
    return result


TransitionDataset._make = classmethod(_make_rows)  # type: ignore[method-assign]


def previous_rows(ds: TransitionDataset) -> np.ndarray:
    """``[n]`` int64: index of the row one control step earlier in the same flight, or -1.

    Found by (flight, step), so rows need not be ordered or grouped by flight (a batched
    simulator may write its flights interleaved step by step). A row whose predecessor step was
    pruned away gets -1.
    """
    n = len(ds)
    prev = np.full(n, -1, np.int64)
    if n < 2:
        return prev
    order = np.lexsort((ds.steps, ds.flight_ids))
    f, st = ds.flight_ids[order], ds.steps[order]
    linked = (f[1:] == f[:-1]) & (st[1:].astype(np.int64) == st[:-1].astype(np.int64) + 1)
    prev[order[1:][linked]] = order[:-1][linked]
    return prev


def make_dataset(
    states,
    actions,
    next_states,
    flight_ids,
    steps=None,
    seq_ids=None,
    timestamps=None,
    vbat=None,
    zrange=None,
    flow_x=None,
    flow_y=None,
    vel_x=None,
    vel_y=None,
    vel_z=None,
) -> TransitionDataset:
    """Builds a validated dataset, casting to the schema dtypes and filling optional fields.

    ``steps`` defaults to the row's index within its flight, ``seq_ids`` to ``steps % 65536``,
    ``timestamps`` to zeros and ``vbat``, ``zrange``, the flow and the velocity estimate to NaN
    (not logged).
    """
    states = np.asarray(states, np.float32)
    n = states.shape[0] if states.ndim else 0
    flight_ids = (
        np.asarray(flight_ids, np.int32).reshape(-1)
        if np.ndim(flight_ids)
        else np.full(n, int(flight_ids), np.int32)
    )
    if steps is None:
        steps = np.zeros(n, np.int32)
        for f in np.unique(flight_ids):
            idx = np.flatnonzero(flight_ids == f)
            steps[idx] = np.arange(idx.size)
    if seq_ids is None:
        seq_ids = np.asarray(steps) % 65536
    ds = TransitionDataset(
        states=states,
        actions=np.asarray(actions, np.float32),
        next_states=np.asarray(next_states, np.float32),
        flight_ids=flight_ids,
        steps=np.asarray(steps, np.int32),
        seq_ids=np.asarray(seq_ids, np.int32),
        timestamps=np.zeros(n) if timestamps is None else np.asarray(timestamps, np.float64),
        vbat=_optional(vbat, n),
        zrange=_optional(zrange, n),
        flow_x=_optional(flow_x, n),
        flow_y=_optional(flow_y, n),
        vel_x=_optional(vel_x, n),
        vel_y=_optional(vel_y, n),
        vel_z=_optional(vel_z, n),
    )
    validate(ds)
    return ds


def _optional(x, n: int) -> np.ndarray:
    """``[n]`` float32 of a channel that may not be logged: NaN for None."""
    return np.full(n, np.nan, np.float32) if x is None else np.asarray(x, np.float32)


def empty_dataset() -> TransitionDataset:
    """A dataset with zero rows (the neutral element of :func:`concatenate`)."""
    return TransitionDataset(*(np.zeros((0, *shape), dtype) for dtype, shape in FIELDS.values()))


def validate(ds: TransitionDataset) -> None:
    """Raises :class:`DatasetFormatError` naming the first field of wrong dtype or shape."""
    n = None
    for name, (dtype, shape) in FIELDS.items():
        arr = getattr(ds, name)
        if not isinstance(arr, np.ndarray):
            raise DatasetFormatError(f"field '{name}': expected a numpy array, got {type(arr)}")
        if arr.dtype != dtype:
            raise DatasetFormatError(f"field '{name}': dtype {arr.dtype}, expected {dtype}")
        if arr.ndim != 1 + len(shape) or tuple(arr.shape[1:]) != shape:
            raise DatasetFormatError(
                f"field '{name}': shape {arr.shape}, expected (n, {', '.join(map(str, shape))})"
                if shape
                else f"field '{name}': shape {arr.shape}, expected (n,)"
            )
        if n is None:
            n = arr.shape[0]
        elif arr.shape[0] != n:
            raise DatasetFormatError(f"field '{name}': {arr.shape[0]} rows, 'states' has {n}")
    for name in ("states", "actions", "next_states"):
        if not np.all(np.isfinite(getattr(ds, name))):
            raise DatasetFormatError(f"field '{name}': contains NaN or inf")


def concatenate(parts: list[TransitionDataset]) -> TransitionDataset:
    """Rows of all parts in order. Flight ids are kept: callers keep them unique across parts."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return empty_dataset()
    return TransitionDataset(*(np.concatenate(col) for col in zip(*parts, strict=True)))


def save(path: str | os.PathLike, ds: TransitionDataset) -> None:
    """Writes ``ds`` atomically (temp file + rename) as ``.npz`` with schema and version fields."""
    validate(ds)
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, schema=np.array(SCHEMA), version=np.array(VERSION), **ds._asdict())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text[:200]}" if text else type(e).__name__


def load(path: str | os.PathLike, v1_source: str | None = None) -> TransitionDataset:
    """Reads a file written by :func:`save` (or by the hardware logger's export).

    Args:
      path: the ``.npz``.
      v1_source: for a version 1 file only, where its data came from: ``"sim"`` (the simulator,
        or a journal of the UDP simulated Crazyflie: the pitch is negated to the firmware's sign,
        and a log line says so) or ``"robot"`` (a real Crazyflie: kept). ``None`` refuses one.

    Raises:
      DatasetFormatError: the file is not a transition dataset, has another version (or is
        version 1 without ``v1_source``), or a field has the wrong dtype or shape; the message
        names the field and the file.
    """
    if v1_source not in (None, *V1_SOURCES):
        raise ValueError(f"v1_source {v1_source!r}: expected one of {V1_SOURCES} or None")
    path = os.fspath(path)
    try:
        npz = np.load(path, allow_pickle=False)
    except _READ_ERRORS as e:  # not a zip, truncated, a pickle, a damaged directory
        raise DatasetFormatError(
            f"{path}: not a readable .npz transition dataset ({_one_line(e)})"
        ) from e
    with npz:
        keys = set(npz.files)

        def read(name: str) -> np.ndarray:
            # members are read lazily: a damaged or pickled member only fails here
            try:
                return npz[name]
            except _READ_ERRORS as e:
                raise DatasetFormatError(
                    f"{path}: field '{name}' unreadable ({_one_line(e)})"
                ) from e

        if "schema" not in keys:
            raise DatasetFormatError(f"{path}: field 'schema' missing: not a {SCHEMA} file")
        schema = read("schema")
        if schema.shape != () or schema.dtype.kind != "U" or str(schema) != SCHEMA:
            raise DatasetFormatError(f"{path}: field 'schema' is '{schema}', expected '{SCHEMA}'")
        if "version" not in keys:
            raise DatasetFormatError(f"{path}: field 'version' missing")
        version = read("version")
        if version.shape != () or version.dtype.kind not in "iu":
            raise DatasetFormatError(
                f"{path}: field 'version' is {version!r}, expected an integer scalar"
            )
        if int(version) == 1 and v1_source is None:
            raise DatasetFormatError(
                f"{path}: field 'version' is 1, written before the logged pitch took the "
                f"firmware's sign (positive nose up): a simulator's file holds it negated; load "
                f"it with v1_source='sim' to convert it, or v1_source='robot' for a real robot's"
            )
        if int(version) not in (1, VERSION):
            raise DatasetFormatError(
                f"{path}: field 'version' is {int(version)}, this code reads version {VERSION}"
            )
        missing = [k for k in FIELDS if k not in keys and k not in OPTIONAL_FIELDS]
        if missing:
            raise DatasetFormatError(f"{path}: field '{missing[0]}' missing")
        got = {k: read(k) for k in FIELDS if k in keys}
        n = got["states"].shape[0] if got["states"].ndim else 0
        for k in OPTIONAL_FIELDS:
            if k not in got:
                got[k] = np.full(n, np.nan, FIELDS[k][0])
        ds = TransitionDataset(**got)
    try:
        validate(ds)
    except DatasetFormatError as e:
        raise DatasetFormatError(f"{path}: {e}") from None
    if int(version) == 1 and v1_source == "sim":
        log.warning("%s: version 1 simulator data, pitch negated to the firmware's sign", path)
        ds = ds._replace(states=_negate_pitch(ds.states), next_states=_negate_pitch(ds.next_states))
    return ds


def _negate_pitch(states: np.ndarray) -> np.ndarray:
    out = states.copy()
    out[:, PITCH] = -out[:, PITCH]
    return out
