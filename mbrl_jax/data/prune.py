"""Pruning rules for logged flight data (Lambert et al. 2019 sec. IV; the authors' dynamicslearn).

Each rule is a named pure function ``rule(ds, **params) -> keep_mask [n]``; a registry maps names
to rules so a config can list which to apply and with what thresholds. Pruning removes rows; the
history stacker then refuses to build an input across the gap a removed row leaves, so each
removed row also costs the inputs of the ``H-1`` rows after it (:func:`explain` counts both).

Thresholds are in units that do not depend on the control rate: Euler angle change in deg/s
(divided by the rate to get a per-step bound), PWM levels, accelerometer jumps in m/s^2 (the
accelerometer's noise is white, so a one-step jump bound is the same at any rate). A rule that
needs the rate (``euler_jumps``) takes ``control_hz``; :func:`prune` fills it from the dataset's
timestamps (:func:`control_rate`) unless given.

The defaults (:data:`DEFAULT_RULES`) keep every physically possible transition of the real
Crazyflie flights of the authors (``benchmarks/data/``; :data:`PAPER_RULES` are the authors'
per-step thresholds, which drop 29% of those rows at 25 Hz).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from mbrl_jax.data.dataset import ACCEL, EULER, TransitionDataset, previous_rows
from mbrl_jax.data.history import valid_history_mask

Rule = Callable[..., np.ndarray]


def dropped_packets(ds: TransitionDataset, min_repeats: int = 1) -> np.ndarray:
    """Drops rows whose applied PWMs equal the previous step's exactly (a command never arrived).

    The authors' rule: with a random shooter on the 256 grid an identical 4-tuple twice in a row
    almost surely means the robot re-applied the old packet. The previous step is the same
    flight's row with ``step - 1`` (:func:`~mbrl_jax.data.dataset.previous_rows`). With
    ``min_repeats`` = k > 1 a row is dropped only when it is the k-th or later repeat of a run
    (for deterministic policies that hold an action on purpose): ``A A A`` with k=2 drops the
    third row only.
    """
    prev = previous_rows(ds)
    has_prev = prev >= 0
    same = np.zeros(len(ds), bool)
    same[has_prev] = np.all(ds.actions[has_prev] == ds.actions[prev[has_prev]], axis=1)
    if min_repeats > 1:
        run = np.zeros(len(ds), np.int64)
        for i in np.lexsort((ds.steps, ds.flight_ids)):  # predecessors come first
            if same[i]:
                run[i] = run[prev[i]] + 1
        same = run >= min_repeats
    return ~same


def stale_states(ds: TransitionDataset) -> np.ndarray:
    """Drops rows whose next state repeats the state exactly, on all 9 logged dims (a log packet
    that never arrived: the host read the previous sample again).

    The IMU's noise makes an exact repeat of a fresh sample all but impossible, so the row's
    target is not one step of the dynamics but none; the history stacker then drops the ``H-1``
    rows after it, whose inputs hold the repeat. Not a default: on the nominal sim (2% of
    packets lost) it removes about 4 rows a drop (``benchmarks/RESULTS.md``).
    """
    return ~np.all(ds.next_states == ds.states, axis=1)


def control_rate(ds: TransitionDataset) -> float | None:
    """The control rate in Hz from the timestamps of consecutive steps (median), or ``None``
    when the timestamps do not tell (all equal, e.g. a dataset built without them)."""
    prev = previous_rows(ds)
    has = prev >= 0
    dt = ds.timestamps[has] - ds.timestamps[prev[has]]
    dt = dt[dt > 0]
    if dt.size == 0:
        return None
    return float(1.0 / np.median(dt))


def euler_jumps(
    ds: TransitionDataset,
    max_rate_dps: float = 1000.0,
    control_hz: float | None = None,
    max_jump_deg: float | None = None,
) -> np.ndarray:
    """Drops transitions whose Euler angles change faster than ``max_rate_dps`` (deg/s).

    The per-step bound is ``max_rate_dps / control_hz`` (``control_hz`` from the timestamps
    when not given). ``max_jump_deg`` instead gives a fixed per-step bound (the authors' 7.5,
    tuned at one rate; :data:`PAPER_RULES`). A change of exactly the bound is removed (``>=``).
    """
    if max_jump_deg is None:
        hz = control_rate(ds) if control_hz is None else float(control_hz)
        if hz is None:
            raise ValueError(
                "euler_jumps: the dataset's timestamps give no control rate; pass control_hz "
                "(TrainConfig.control_hz) or a fixed max_jump_deg"
            )
        max_jump_deg = max_rate_dps / hz
    jump = np.abs(ds.next_states[:, EULER] - ds.states[:, EULER])
    jump = np.minimum(jump, 360.0 - jump)  # yaw wraps at ±180°
    return np.all(jump < max_jump_deg, axis=1)


def accel_jumps(ds: TransitionDataset, max_jump: float = 8.0) -> np.ndarray:
    """Drops transitions whose accelerometer reading jumps by ``>= max_jump`` m/s^2 in a step."""
    return np.all(np.abs(ds.next_states[:, ACCEL] - ds.states[:, ACCEL]) < max_jump, axis=1)


def pwm_range(ds: TransitionDataset, low: float = 0.0, high: float = 65500.0) -> np.ndarray:
    """Drops rows with any PWM outside ``[low, high]`` (saturation; with a ``low`` bound also
    ramp-ups and stops: the authors' 20000 dropped the takeoff of every real flight)."""
    return np.all((ds.actions >= low) & (ds.actions <= high), axis=1)


# rules that take the control rate (filled in by prune/explain)
RATE_RULES = ("euler_jumps",)

RULES: dict[str, Rule] = {
    "dropped_packets": dropped_packets,
    "euler_jumps": euler_jumps,
    "accel_jumps": accel_jumps,
    "pwm_range": pwm_range,
    "stale_states": stale_states,
}

# rate-independent defaults (module doc); on the authors' real 25 Hz flights they remove
# 58 of 2,992 rows (dropped packets 42, accel jumps 16)
DEFAULT_RULES: dict[str, dict] = {
    "dropped_packets": {},
    "euler_jumps": {"max_rate_dps": 1000.0},
    "accel_jumps": {"max_jump": 8.0},
    "pwm_range": {"low": 0.0, "high": 65500.0},
}

# the authors' rules with their per-step thresholds (paper-faithful, rate dependent)
PAPER_RULES: dict[str, dict] = {
    "dropped_packets": {},
    "euler_jumps": {"max_jump_deg": 7.5},
    "accel_jumps": {"max_jump": 8.0},
    "pwm_range": {"low": 20000.0, "high": 65500.0},
}


def get_rule(name: str) -> Rule:
    if name not in RULES:
        raise KeyError(f"unknown pruning rule '{name}'; known: {sorted(RULES)}")
    return RULES[name]


def _masks(
    ds: TransitionDataset, rules: Mapping[str, Mapping], control_hz: float | None
) -> dict[str, np.ndarray]:
    """``{rule: keep mask [n]}``; rules taking ``control_hz`` get the given or inferred rate."""
    out = {}
    for name, params in rules.items():
        rule, params = get_rule(name), dict(params)
        if control_hz is not None and name in RATE_RULES and "control_hz" not in params:
            params["control_hz"] = control_hz
        out[name] = rule(ds, **params)
    return out


def prune(
    ds: TransitionDataset,
    rules: Mapping[str, Mapping] | None = None,
    control_hz: float | None = None,
) -> tuple[TransitionDataset, dict[str, int]]:
    """Applies each named rule (with its parameters) and keeps rows that every rule keeps.

    Args:
      ds: the transitions.
      rules: ``{rule: kwargs}`` (default :data:`DEFAULT_RULES`).
      control_hz: the rate for rate-dependent rules (default: from the timestamps).

    Returns:
      the pruned dataset and ``{rule: rows it removed}`` (a row can be counted by several rules).
    """
    rules = DEFAULT_RULES if rules is None else rules
    masks = _masks(ds, rules, control_hz)
    keep = np.ones(len(ds), bool)
    for k in masks.values():
        keep &= k
    return ds.select(keep), {name: int(np.sum(~k)) for name, k in masks.items()}


def explain(
    ds: TransitionDataset,
    rules: Mapping[str, Mapping] | None = None,
    history: int = 4,
    control_hz: float | None = None,
) -> dict[str, dict[str, int]]:
    """What each rule costs on ``ds``: rows and model inputs.

    Returns:
      ``{rule: {'rows': rows it removes, 'only': rows no other rule removes, 'inputs': inputs
      (rows with a full ``history``) lost when only this rule is applied}}`` and a ``'total'``
      entry (``rows``, ``inputs`` lost with all rules, ``inputs_before``, ``inputs_after``).
    """
    rules = DEFAULT_RULES if rules is None else rules
    masks = _masks(ds, rules, control_hz)
    n_inputs = lambda keep: int(valid_history_mask(ds.select(keep), history).sum())
    before = n_inputs(np.ones(len(ds), bool))
    all_keep = np.ones(len(ds), bool)
    for k in masks.values():
        all_keep &= k
    out: dict[str, dict[str, int]] = {}
    for name, k in masks.items():
        others = np.ones(len(ds), bool)
        for other, k2 in masks.items():
            if other != name:
                others &= k2
        out[name] = {
            "rows": int(np.sum(~k)),
            "only": int(np.sum(~k & others)),
            "inputs": before - n_inputs(k),
        }
    after = n_inputs(all_keep)
    out["total"] = {
        "rows": int(np.sum(~all_keep)),
        "inputs": before - after,
        "inputs_before": before,
        "inputs_after": after,
    }
    return out


def format_explain(report: dict[str, dict[str, int]], num_rows: int) -> str:
    """A text table of :func:`explain`'s report for a dataset of ``num_rows`` rows."""
    lines = [f"{'rule':<16} {'rows':>6} {'only it':>8} {'inputs lost':>12}"]
    for name, r in report.items():
        if name != "total":
            lines.append(f"{name:<16} {r['rows']:>6} {r['only']:>8} {r['inputs']:>12}")
    t = report["total"]
    lines.append(
        f"{'all rules':<16} {t['rows']:>6} {'':>8} {t['inputs']:>12}   "
        f"({num_rows} rows; inputs {t['inputs_before']} -> {t['inputs_after']})"
    )
    return "\n".join(lines)
