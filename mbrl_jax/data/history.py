"""History stacking: the model input ξ_t of Lambert et al. 2019 (sec. IV).

ξ_t = [s_t, s_{t-1}, …, s_{t-H+1}, a_t, a_{t-1}, …, a_{t-H+1}], 52 dims for H=4, S=9, A=4.
A row gets an input only where its H-1 predecessors are the consecutive steps of the *same*
flight; rows at the start of a flight or after a pruned gap are skipped, so no input ever mixes
two flights or jumps over missing data.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mbrl_jax.data.dataset import TransitionDataset, previous_rows


class Stacked(NamedTuple):
    """Inputs and raw targets of the rows that have a full history.

    Attributes:
      states: ``[m, H, S']`` state history, newest first (``S' = 9 + extra channels``).
      actions: ``[m, H, A]`` action history, newest first.
      next_states: ``[m, 9]`` raw ``s_{t+1}``.
      rows: ``[m]`` int64, index of each input's row ``t`` in the source dataset (ascending).
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rows: np.ndarray


def state_channels(ds: TransitionDataset, extra_channels: tuple[str, ...] = ()) -> np.ndarray:
    """``[n, 9 + len(extra_channels)]`` state with extra channels (e.g. ``'vbat'``) appended."""
    cols = [ds.states]
    for name in extra_channels:
        if name != "vbat":
            raise ValueError(f"unknown extra state channel '{name}'; known: ['vbat']")
        v = ds.vbat[:, None]
        if not np.all(np.isfinite(v)):
            raise ValueError("extra channel 'vbat' requested but the dataset has NaN vbat rows")
        cols.append(v)
    return np.concatenate(cols, axis=1).astype(np.float32)


def history_rows(ds: TransitionDataset, history: int) -> np.ndarray:
    """``[n, H]`` int64: row of ``t, t-1, ..., t-H+1`` of each row's flight (newest first), -1
    where that step is missing (before the flight's start, or pruned)."""
    if history < 1:
        raise ValueError(f"history must be >= 1, got {history}")
    prev = previous_rows(ds)
    lag = np.empty((len(ds), history), np.int64)
    lag[:, 0] = np.arange(len(ds))
    for k in range(1, history):
        back = lag[:, k - 1]
        lag[:, k] = np.where(back >= 0, prev[np.maximum(back, 0)], -1)
    return lag


def valid_history_mask(ds: TransitionDataset, history: int) -> np.ndarray:
    """``[n]`` bool: rows whose previous ``history-1`` steps are rows of the same flight.

    Predecessors are found by (flight, step) (see :func:`previous_rows`), so the rows may be in
    any order; a gap left by a pruned row breaks the history of the rows after it.
    """
    return np.all(history_rows(ds, history) >= 0, axis=1)


def stack_history(
    ds: TransitionDataset, history: int = 4, extra_channels: tuple[str, ...] = ()
) -> Stacked:
    """Stacks every row that has a full, same-flight history into model inputs.

    Args:
      ds: transitions (any row order; steps consecutive within a flight).
      history: H, number of past (state, action) pairs in the input, the newest included.
      extra_channels: names of extra per-step input channels appended to the state.

    Returns:
      :class:`Stacked` with ``m <= n`` rows.
    """
    s = state_channels(ds, extra_channels)
    lag = history_rows(ds, history)
    rows = np.flatnonzero(np.all(lag >= 0, axis=1))
    lag = lag[rows]  # [m, H], newest first
    return Stacked(
        states=s[lag],
        actions=ds.actions[lag],
        next_states=ds.next_states[rows],
        rows=rows,
    )


def flatten_input(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``[..., H, S'] , [..., H, A] -> [..., H*S' + H*A]``, the paper's ξ ordering."""
    lead = states.shape[:-2]
    return np.concatenate([states.reshape(*lead, -1), actions.reshape(*lead, -1)], axis=-1)
