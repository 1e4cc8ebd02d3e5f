"""The paper's appendix table: one row per rollout, printed, saved as CSV, and plotted.

Columns (Lambert et al. 2019, appendix table): rollout R, mean flight time (ms), its std, points
collected in the rollout, total points the flying model was trained on, RMS pitch & roll (deg);
plus the share of flights that lifted off, the mean and minimum true height above rest while
airborne, the mean true distance from the target height of a height-holding cost
(``cost=hover_height``; ``-`` for the others), the share that reached the time cap and the count
of each termination reason.

Flight time is airborne time (:mod:`sim.episode`): a flight that never left the floor counts 0 s,
and RMS pitch & roll and the heights are taken over the steps flown after liftoff only.
"""

from __future__ import annotations

import csv
import dataclasses
import os

import numpy as np

COLUMNS = (
    "rollout",
    "mean_time_ms",
    "std_time_ms",
    "collected_points",
    "trained_points",
    "rms_pitch_roll_deg",
    "frac_liftoff",
    "mean_height_m",
    "min_height_m",
    "height_err_m",
    "frac_at_cap",
    "reasons",
    "wall_s",
)

OPTIONAL_COLUMNS = ("height_err_m",)  # a file written before the column existed reads NaN


@dataclasses.dataclass(frozen=True)
class RolloutRow:
    """Summary of the F flights of one rollout (rollout 0 is the random-action controller)."""

    rollout: int
    mean_time_ms: float
    std_time_ms: float
    collected_points: int
    trained_points: int
    rms_pitch_roll_deg: float
    frac_liftoff: float
    mean_height_m: float
    min_height_m: float
    frac_at_cap: float
    reasons: str
    wall_s: float
    height_err_m: float = float("nan")  # mean |true height - target| while airborne

    def as_csv(self) -> dict:
        return {k: getattr(self, k) for k in COLUMNS}


def summarize_flights(
    rollout: int,
    flight_times_s: np.ndarray,
    reasons: np.ndarray,
    reason_names: tuple[str, ...],
    pitch_roll_deg: np.ndarray,
    collected_points: int,
    trained_points: int,
    time_cap_s: float,
    wall_s: float = float("nan"),
    lifted_off: np.ndarray | None = None,
    heights_m: list[np.ndarray] | None = None,
    height_errors_m: list[np.ndarray] | None = None,
) -> RolloutRow:
    """Builds a row from per-flight results.

    Args:
      flight_times_s: ``[F]`` airborne seconds of each flight.
      reasons: ``[F]`` int termination reason per flight (index into ``reason_names``).
      pitch_roll_deg: ``[m, 2]`` logged pitch and roll of every airborne step of the rollout.
      time_cap_s: the flight time cap (a flight within 1 ms of it, or ended with the reason
        ``time_cap``, counts as at the cap).
      lifted_off: ``[F]`` bool, the flight left the floor (default: airborne time > 0).
      heights_m: per flight, true heights above rest of its airborne steps (NaN when none).
      height_errors_m: per flight, ``|true height - target|`` of its airborne steps (a
        height-holding cost's target; ``None``: no target).
    """
    t = np.asarray(flight_times_s, np.float64) * 1000.0
    counts = {reason_names[int(r)]: int(np.sum(reasons == r)) for r in np.unique(reasons)}
    # float32 airborne times of a capped flight read 9.999999 s: 1 ms of slack (under any
    # control step), and a flight the simulator ended at the cap counts whatever its time says
    at_cap = t >= 1000.0 * time_cap_s - 1.0
    if "time_cap" in reason_names:
        at_cap |= np.asarray(reasons) == reason_names.index("time_cap")
    rms = (
        float(np.sqrt(np.mean(np.square(pitch_roll_deg)))) if len(pitch_roll_deg) else float("nan")
    )
    lifted = (t > 0) if lifted_off is None else np.asarray(lifted_off, bool)
    h = np.concatenate([np.asarray(x, np.float64) for x in heights_m]) if heights_m else []
    he = (
        np.concatenate([np.asarray(x, np.float64) for x in height_errors_m])
        if height_errors_m
        else []
    )
    return RolloutRow(
        rollout=int(rollout),
        mean_time_ms=float(t.mean()),
        std_time_ms=float(t.std()),
        collected_points=int(collected_points),
        trained_points=int(trained_points),
        rms_pitch_roll_deg=rms,
        frac_liftoff=float(np.mean(lifted)) if len(lifted) else float("nan"),
        mean_height_m=float(np.mean(h)) if len(h) else float("nan"),
        min_height_m=float(np.min(h)) if len(h) else float("nan"),
        frac_at_cap=float(np.mean(at_cap)) if len(t) else float("nan"),
        reasons=";".join(f"{k}:{v}" for k, v in sorted(counts.items())),
        wall_s=float(wall_s),
        height_err_m=float(np.mean(he)) if len(he) else float("nan"),
    )


def _cm(metres: float) -> str:
    return "-" if not np.isfinite(metres) else f"{100 * metres:.1f}cm"


def format_header() -> str:
    return (
        f"{'R':>3} | {'mean time (ms)':>14} | {'std (ms)':>9} | {'collected':>9} | "
        f"{'trained':>8} | {'RMS p&r (deg)':>13} | {'lifted':>7} | {'h mean':>8} | "
        f"{'h min':>7} | {'|h-h*|':>7} | {'at cap':>6} | {'wall (s)':>8} | reasons"
    )


def format_row(row: RolloutRow) -> str:
    return (
        f"{row.rollout:>3} | {row.mean_time_ms:>14.0f} | {row.std_time_ms:>9.0f} | "
        f"{row.collected_points:>9d} | {row.trained_points:>8d} | "
        f"{row.rms_pitch_roll_deg:>13.2f} | {row.frac_liftoff:>7.0%} | "
        f"{_cm(row.mean_height_m):>8} | {_cm(row.min_height_m):>7} | "
        f"{_cm(row.height_err_m):>7} | "
        f"{row.frac_at_cap:>6.0%} | {row.wall_s:>8.1f} | "
        f"{row.reasons}"
    )


def write_csv(path: str, rows: list[RolloutRow]) -> None:
    """Rewrites ``path`` atomically with all rows so far (a crash never leaves half a file)."""
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow(r.as_csv())
    os.replace(tmp, path)


def read_csv(path: str) -> list[RolloutRow]:
    """Rows of a ``rollouts.csv`` written by :func:`write_csv`."""
    out = []
    with open(path, newline="") as f:
        for rec in csv.DictReader(f):
            missing = [c for c in COLUMNS if c not in rec and c not in OPTIONAL_COLUMNS]
            if missing:
                raise ValueError(f"{path}: not a rollouts.csv (column '{missing[0]}' missing)")
            out.append(
                RolloutRow(
                    rollout=int(rec["rollout"]),
                    mean_time_ms=float(rec["mean_time_ms"]),
                    std_time_ms=float(rec["std_time_ms"]),
                    collected_points=int(rec["collected_points"]),
                    trained_points=int(rec["trained_points"]),
                    rms_pitch_roll_deg=float(rec["rms_pitch_roll_deg"]),
                    frac_liftoff=float(rec["frac_liftoff"]),
                    mean_height_m=float(rec["mean_height_m"]),
                    min_height_m=float(rec["min_height_m"]),
                    frac_at_cap=float(rec["frac_at_cap"]),
                    reasons=rec["reasons"],
                    wall_s=float(rec["wall_s"]),
                    height_err_m=float(rec.get("height_err_m") or "nan"),
                )
            )
    return out
