"""Pruning rules for logged flight data (Lambert et al. 2019 sec. IV; the authors' dynamicslearn).

Each rule is a named pure function ``rule(ds, **params) -> keep_mask [n]``; a registry maps names
to rules so a config can list which to apply and with what thresholds. Pruning removes rows; the
history stacker then refuses to build an input across the gap a removed row leaves.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from mbrl_jax.data.dataset import ACCEL, EULER, TransitionDataset, previous_rows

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


def euler_jumps(ds: TransitionDataset, max_jump_deg: float = 7.5) -> np.ndarray:
    """Drops transitions whose Euler angles change by ``>= max_jump_deg`` in one step."""
    jump = np.abs(ds.next_states[:, EULER] - ds.states[:, EULER])
    jump = np.minimum(jump, 360.0 - jump)  # yaw wraps at ±180°
    return np.all(jump < max_jump_deg, axis=1)


def accel_jumps(ds: TransitionDataset, max_jump: float = 8.0) -> np.ndarray:
    """Drops transitions whose accelerometer reading jumps by ``>= max_jump`` m/s^2 in a step."""
    return np.all(np.abs(ds.next_states[:, ACCEL] - ds.states[:, ACCEL]) < max_jump, axis=1)


def pwm_range(ds: TransitionDataset, low: float = 20000.0, high: float = 65500.0) -> np.ndarray:
    """Drops rows with any PWM outside ``[low, high]`` (ramp-up, stops, saturation)."""
    return np.all((ds.actions >= low) & (ds.actions <= high), axis=1)


RULES: dict[str, Rule] = {
    "dropped_packets": dropped_packets,
    "euler_jumps": euler_jumps,
    "accel_jumps": accel_jumps,
    "pwm_range": pwm_range,
}

# the paper's / authors' rules with their thresholds
DEFAULT_RULES: dict[str, dict] = {
    "dropped_packets": {},
    "euler_jumps": {"max_jump_deg": 7.5},
    "accel_jumps": {"max_jump": 8.0},
    "pwm_range": {"low": 20000.0, "high": 65500.0},
}


def get_rule(name: str) -> Rule:
    if name not in RULES:
        raise KeyError(f"unknown pruning rule '{name}'; known: {sorted(RULES)}")
    return RULES[name]


def prune(
    ds: TransitionDataset, rules: Mapping[str, Mapping] | None = None
) -> tuple[TransitionDataset, dict[str, int]]:
    """Applies each named rule (with its parameters) and keeps rows that every rule keeps.

    Returns:
      the pruned dataset and ``{rule: rows it removed}`` (a row can be counted by several rules).
    """
    rules = DEFAULT_RULES if rules is None else rules
    keep = np.ones(len(ds), bool)
    removed: dict[str, int] = {}
    for name, params in rules.items():
        k = get_rule(name)(ds, **dict(params))
        removed[name] = int(np.sum(~k))
        keep &= k
    return ds.select(keep), removed
