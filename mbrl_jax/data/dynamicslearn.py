"""Importer for the flight logs of Lambert et al. 2019's own code (dynamicslearn ``cf.csv``).

The authors' file holds one row per control step of real Crazyflie 2.0 flights at 25 Hz: the state
with suffix ``_0tx``, three history steps ``_1tx .. _3tx``, the PWMs ``m1pwm .. m4pwm`` with
``_0tu .. _3tu``, the next state ``_1fx``, ``flight times`` (ms, restarting at each flight) and
``vbat`` (mV). Its state order is ``omega x y z, pitch, roll, yaw, lina x y z``; this project's is
``wx wy wz, roll, pitch, yaw, ax ay az`` (:data:`~mbrl_jax.data.dataset.STATE_NAMES`), same units
and signs: the file is the firmware's log, its pitch positive nose up (its step change against
``omegay dt``: correlation -0.95), which is this project's convention
(:data:`~mbrl_jax.data.dataset.PITCH_SIGN`), so nothing is negated.

Flights and gaps:

* a new flight starts where ``flight times`` decreases;
* inside a flight the authors pruned steps at some places: there ``next_state[i-1] != state[i]``.
  Such a row gets a step number at least 2 past its predecessor (the number of control periods
  the clock moved, rounded), so :func:`~mbrl_jax.data.history.stack_history` never builds a
  history across the gap.

The file's own history columns are compared with the histories rebuilt from consecutive rows
(:attr:`ImportReport.history_agreement`); they are not used (``_1tx`` repeats ``_0tx``, and the
others disagree with the rebuilt steps in about a fifth of the rows of the shipped file).
"""

from __future__ import annotations

import csv
import os
from typing import NamedTuple

import numpy as np

from mbrl_jax.data.dataset import DatasetFormatError, TransitionDataset, make_dataset

# this project's state order, as the authors' column stems
STATE_STEMS = ("omegax", "omegay", "omegaz", "roll", "pitch", "yaw", "linax", "linay", "linaz")
ACTION_STEMS = ("m1pwm", "m2pwm", "m3pwm", "m4pwm")
TIME_COLUMN = "flight times"
VBAT_COLUMN = "vbat"
# how close two logged floats must be to count as the same state (deg, deg/s, m/s^2)
SAME_STATE_TOL = 1e-4


class ImportReport(NamedTuple):
    """What :func:`import_csv` found in a file.

    Attributes:
      rows: transitions read.
      flights: flights (the clock restarted).
      gaps: places inside a flight where steps were missing (a new segment starts).
      segments: runs of consecutive steps (``flights + gaps``).
      missing_steps: control periods skipped over all gaps (from the clock).
      history_agreement: ``{column group: share of checked rows}`` where the file's history
        column equals the rebuilt one (``state_1tx`` vs ``s_t``, ``state_2tx`` vs ``s_{t-1}``,
        ``state_3tx`` vs ``s_{t-2}``, the same for ``action_1tu .. action_3tu``), over the rows
        whose rebuilt predecessors exist.
      control_hz: the rate used to turn clock gaps into step counts.
    """

    rows: int
    flights: int
    gaps: int
    segments: int
    missing_steps: int
    history_agreement: dict[str, float]
    control_hz: float

    def format(self) -> str:
        agree = ", ".join(f"{k} {v:.1%}" for k, v in self.history_agreement.items())
        return (
            f"{self.rows} transitions, {self.flights} flights, {self.gaps} gaps "
            f"({self.missing_steps} missing steps at {self.control_hz:g} Hz), "
            f"{self.segments} consecutive segments\n"
            f"file's history columns equal to the rebuilt history: {agree}"
        )


def read_columns(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``{header: float64 [n]}`` of a CSV file; empty cells are NaN, the unnamed index is dropped.

    Raises:
      DatasetFormatError: unreadable file, ragged rows or a non-numeric cell (names the column).
    """
    path = os.fspath(path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetFormatError(f"{path}: not a readable CSV file ({e})") from e
    if not rows:
        raise DatasetFormatError(f"{path}: empty file")
    header, body = rows[0], rows[1:]
    cols: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        if name == "":
            continue
        values = np.empty(len(body))
        for i, r in enumerate(body):
            if len(r) != len(header):
                raise DatasetFormatError(
                    f"{path}: line {i + 2} has {len(r)} cells, the header {len(header)}"
                )
            cell = r[j].strip()
            try:
                values[i] = float(cell) if cell else np.nan
            except ValueError:
                raise DatasetFormatError(
                    f"{path}: column '{name}', line {i + 2}: not a number ({cell!r})"
                ) from None
        cols[name] = values
    return cols


def _column(cols: dict[str, np.ndarray], name: str, path: str) -> np.ndarray:
    if name not in cols:
        raise DatasetFormatError(f"{path}: column '{name}' missing")
    return cols[name]


def _state(cols, suffix: str, path: str) -> np.ndarray:
    """``[n, 9]`` in this project's order; the first step's z accel is named ``linyz_0tx``."""
    out = []
    for stem in STATE_STEMS:
        name = stem + suffix
        if name not in cols and stem == "linaz":
            name = "linyz" + suffix
        out.append(_column(cols, name, path))
    return np.stack(out, axis=1)


def _actions(cols, suffix: str, path: str) -> np.ndarray:
    return np.stack([_column(cols, s + suffix, path) for s in ACTION_STEMS], axis=1)


def _same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.all(np.abs(a - b) <= SAME_STATE_TOL * np.maximum(1.0, np.abs(b)), axis=-1)


def import_columns(
    cols: dict[str, np.ndarray], control_hz: float = 25.0, path: str = "<columns>"
) -> tuple[TransitionDataset, ImportReport]:
    """The columns of an authors' file -> a gap-aware :class:`TransitionDataset` and a report.

    Args:
      cols: ``{header: [n]}`` as :func:`read_columns` returns.
      control_hz: the logging rate (25 Hz for the shipped file), to count missing steps.
      path: named in error messages.

    Returns:
      ``(dataset, report)``; ``vbat`` in volts (NaN where the file has none), ``timestamps`` the
      flight clock in seconds.
    """
    if control_hz <= 0:
        raise ValueError(f"control_hz must be > 0, got {control_hz}")
    s0 = _state(cols, "_0tx", path)
    s1 = _state(cols, "_1fx", path)
    a0 = _actions(cols, "_0tu", path)
    clock_ms = _column(cols, TIME_COLUMN, path)
    n = s0.shape[0]
    for name, arr in (("state _0tx", s0), ("next state _1fx", s1), ("pwm _0tu", a0)):
        bad = ~np.all(np.isfinite(arr), axis=1)
        if bad.any():
            raise DatasetFormatError(
                f"{path}: {name} has an empty or NaN cell at row {bad.argmax()}"
            )
    if n == 0:
        raise DatasetFormatError(f"{path}: no data rows")
    if not np.all(np.isfinite(clock_ms)):
        raise DatasetFormatError(f"{path}: column '{TIME_COLUMN}' has empty cells")

    new_flight = np.r_[True, np.diff(clock_ms) < 0]
    linked = np.r_[False, _same(s1[:-1], s0[1:])]  # next_state[i-1] == state[i]
    gap = ~new_flight & ~linked
    flight_ids = np.cumsum(new_flight) - 1
    period_ms = 1000.0 / control_hz
    skip = np.ones(n, np.int64)
    skip[new_flight] = 0
    dt = np.r_[0.0, np.diff(clock_ms)]
    skip[gap] = np.maximum(2, np.rint(dt[gap] / period_ms).astype(np.int64))
    steps = np.zeros(n, np.int64)
    for f in np.unique(flight_ids):
        idx = np.flatnonzero(flight_ids == f)
        steps[idx] = np.cumsum(skip[idx])
    vbat = cols.get(VBAT_COLUMN, np.full(n, np.nan)) / 1000.0

    ds = make_dataset(
        states=s0,
        actions=a0,
        next_states=s1,
        flight_ids=flight_ids,
        steps=steps,
        timestamps=clock_ms / 1000.0,
        vbat=vbat,
    )
    report = ImportReport(
        rows=n,
        flights=int(new_flight.sum()),
        gaps=int(gap.sum()),
        segments=int(new_flight.sum() + gap.sum()),
        missing_steps=int(np.sum(skip[gap] - 1)),
        history_agreement=_history_agreement(cols, s0, a0, linked, path),
        control_hz=float(control_hz),
    )
    return ds, report


def _history_agreement(cols, s0, a0, linked, path) -> dict[str, float]:
    """Share of rows where each file history column equals the rebuilt one (see ImportReport)."""
    n = s0.shape[0]
    out: dict[str, float] = {}
    # back[k][i]: row of step t-k of row i when the k previous rows are linked, else -1
    back = [np.arange(n)]
    for _ in range(3):
        prev = back[-1] - 1
        ok = (back[-1] >= 1) & linked[np.maximum(back[-1], 0)]
        back.append(np.where(ok, prev, -1))
    for k in (1, 2, 3):
        # the file's k-th history column is step t-k+1 (its _1tx/_1tu repeat s_t/a_t)
        for kind, lag, ref in (("state", k - 1, s0), ("action", k - 1, a0)):
            suffix = f"_{k}tx" if kind == "state" else f"_{k}tu"
            try:
                file_hist = (
                    _state(cols, suffix, path) if kind == "state" else _actions(cols, suffix, path)
                )
            except DatasetFormatError:
                continue
            rows = np.flatnonzero(back[lag] >= 0)
            if rows.size:
                eq = _same(file_hist[rows], ref[back[lag][rows]])
                out[f"{kind}{suffix}"] = float(eq.mean())
    return out


def import_csv(
    path: str | os.PathLike, control_hz: float = 25.0
) -> tuple[TransitionDataset, ImportReport]:
    """Reads an authors' ``cf.csv``-format file (see the module doc); see :func:`import_columns`."""
    path = os.fspath(path)
    return import_columns(read_columns(path), control_hz=control_hz, path=path)
