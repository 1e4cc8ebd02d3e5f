"""History stacking: the model input ξ_t of Lambert et al. 2019 (sec. IV).

ξ_t = [s_t, s_{t-1}, …, s_{t-H+1}, a_t, a_{t-1}, …, a_{t-H+1}], 52 dims for H=4, S=9, A=4.
A row gets an input only where its H-1 predecessors are the consecutive steps of the *same*
flight; rows at the start of a flight or after a pruned gap are skipped, so no input ever mixes
two flights or jumps over missing data.

Extra state channels (``model.extra_channels``) are per-row dataset fields appended to the 9-dim
state. A *predicted* channel (``zrange``, the height sensor) is part of the model's predicted
state (so are ``flow_x`` / ``flow_y``, the optical flow, :mod:`sim.flow`, and ``vel_x`` /
``vel_y`` / ``vel_z``, the onboard velocity estimate, :mod:`sim.velocity`): its next value is
the reading of the row one step later in the same flight, so a row
without that successor has no target and is skipped. An *input* channel (``vbat``) is input
only, carried forward constant in rollouts. Whatever order they are named in, the state vector
holds ``[9 logged dims, predicted channels, input channels]`` (:func:`ordered_channels`), so the
first ``S`` dims of every input slot are the predicted state.

A row without a reading of a channel the model observes (NaN: hardware steps before the height
sensor's first valid reading or past the hold of :mod:`mbrl_jax.hardware.channels`) is a gap
for that model, as a pruned row is: it is neither an input's history step nor a target
(:func:`channel_readings`); a model without that channel keeps the row.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mbrl_jax.data.dataset import TransitionDataset, previous_rows

# extra state channel -> whether the model predicts it (else it is an input only)
CHANNELS: dict[str, bool] = {
    "zrange": True,
    "flow_x": True,
    "flow_y": True,
    "vel_x": True,
    "vel_y": True,
    "vel_z": True,
    "vbat": False,
}
# what a channel's missing readings mean, for the errors
SENSORS: dict[str, str] = {
    "zrange": "no height sensor logged",
    "flow_x": "no optical flow logged",
    "flow_y": "no optical flow logged",
    "vel_x": "no velocity estimate logged",
    "vel_y": "no velocity estimate logged",
    "vel_z": "no velocity estimate logged",
}


def check_channels(extra_channels) -> None:
    """Raises ``ValueError`` naming an unknown or repeated channel."""
    for name in extra_channels:
        if name not in CHANNELS:
            raise ValueError(f"unknown extra state channel '{name}'; known: {sorted(CHANNELS)}")
    if len(set(extra_channels)) != len(tuple(extra_channels)):
        raise ValueError(f"extra state channels named twice: {list(extra_channels)}")


def predicted_channels(extra_channels) -> tuple[str, ...]:
    """The predicted ones of ``extra_channels``, in the order given."""
    check_channels(extra_channels)
    return tuple(c for c in extra_channels if CHANNELS[c])


def input_channels(extra_channels) -> tuple[str, ...]:
    """The input-only ones of ``extra_channels``, in the order given."""
    check_channels(extra_channels)
    return tuple(c for c in extra_channels if not CHANNELS[c])


def ordered_channels(extra_channels) -> tuple[str, ...]:
    """``extra_channels`` in state-vector order: predicted channels first, then input ones."""
    return predicted_channels(extra_channels) + input_channels(extra_channels)


class Stacked(NamedTuple):
    """Inputs and raw targets of the rows that have a full history.

    Attributes:
      states: ``[m, H, S']`` state history, newest first (``S' = 9 + extra channels``).
      actions: ``[m, H, A]`` action history, newest first.
      next_states: ``[m, S]`` raw ``s_{t+1}`` (``S = 9 + predicted channels``).
      rows: ``[m]`` int64, index of each input's row ``t`` in the source dataset (ascending).
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rows: np.ndarray


def _channel(ds: TransitionDataset, name: str) -> np.ndarray:
    return np.asarray(getattr(ds, name), np.float32)


def state_channels(ds: TransitionDataset, extra_channels: tuple[str, ...] = ()) -> np.ndarray:
    """``[n, 9 + len(extra_channels)]`` state with the extra channels appended in state-vector
    order (:func:`ordered_channels`).

    Raises ``ValueError`` for an unknown channel or one with NaN rows (not logged)."""
    cols = [ds.states]
    for name in ordered_channels(extra_channels):
        v = _channel(ds, name)[:, None]
        if not np.all(np.isfinite(v)):
            raise ValueError(
                f"extra channel '{name}' requested but the dataset has NaN {name} rows"
                + (f" ({SENSORS[name]})" if name in SENSORS else "")
            )
        cols.append(v)
    return np.concatenate(cols, axis=1).astype(np.float32)


def channel_readings(ds: TransitionDataset, extra_channels: tuple[str, ...] = ()) -> np.ndarray:
    """``[n]`` bool: rows with a finite reading of every channel of ``extra_channels``.

    Raises ``ValueError`` for an unknown channel or one with no reading in any row (not logged).
    """
    keep = np.ones(len(ds), bool)
    for name in ordered_channels(extra_channels):
        finite = np.isfinite(_channel(ds, name))
        if len(ds) and not finite.any():
            raise ValueError(
                f"extra channel '{name}' requested but the dataset has no {name} reading"
                + (f" ({SENSORS[name]})" if name in SENSORS else "")
            )
        keep &= finite
    return keep


def unread_rows(ds: TransitionDataset, extra_channels: tuple[str, ...] = ()) -> dict[str, int]:
    """``{'no_<channel>': rows without a reading of it}`` for each of ``extra_channels`` that
    has such rows (the rows :func:`stack_history` treats as gaps)."""
    out = {}
    for name in ordered_channels(extra_channels):
        missing = int(np.sum(~np.isfinite(_channel(ds, name))))
        if missing:
            out[f"no_{name}"] = missing
    return out


def next_rows(ds: TransitionDataset) -> np.ndarray:
    """``[n]`` int64: the row one control step later in the same flight, or -1."""
    prev = previous_rows(ds)
    nxt = np.full(len(ds), -1, np.int64)
    has = prev >= 0
    nxt[prev[has]] = np.flatnonzero(has)
    return nxt


def next_state_channels(ds: TransitionDataset, extra_channels: tuple[str, ...] = ()):
    """``[n, 9 + predicted channels]`` raw ``s_{t+1}`` of every row: ``next_states`` with each
    predicted channel's reading of the next row appended (NaN where the row has no successor)."""
    pred = predicted_channels(extra_channels)
    if not pred:
        return np.asarray(ds.next_states, np.float32)
    nxt = next_rows(ds)
    cols = [ds.next_states]
    for name in pred:
        v = _channel(ds, name)[np.maximum(nxt, 0)]
        cols.append(np.where(nxt >= 0, v, np.nan)[:, None])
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


def future_rows(ds: TransitionDataset, horizon: int) -> np.ndarray:
    """``[n, horizon]`` int64: row of ``t+1, ..., t+horizon`` of each row's flight, -1 where
    that step is missing (after the flight's end, or pruned; the steps after a missing one too).
    The forward twin of :func:`history_rows`."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    prev = previous_rows(ds)
    nxt = np.full(len(ds), -1, np.int64)
    has = prev >= 0
    nxt[prev[has]] = np.flatnonzero(has)
    out = np.empty((len(ds), horizon), np.int64)
    out[:, 0] = nxt
    for k in range(1, horizon):
        ahead = out[:, k - 1]
        out[:, k] = np.where(ahead >= 0, nxt[np.maximum(ahead, 0)], -1)
    return out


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
      extra_channels: names of extra per-step channels appended to the state (see the module
        docstring); with a predicted channel, rows without a next row are skipped too, and a
        row without a reading of a channel is a gap (:func:`channel_readings`).

    Returns:
      :class:`Stacked` with ``m <= n`` rows (``rows`` index ``ds``).
    """
    read = channel_readings(ds, extra_channels)
    if not read.all():
        st = stack_history(ds.select(read), history, extra_channels)
        return st._replace(rows=np.flatnonzero(read)[st.rows])
    s = state_channels(ds, extra_channels)
    lag = history_rows(ds, history)
    keep = np.all(lag >= 0, axis=1)
    nxt = next_state_channels(ds, extra_channels)
    if predicted_channels(extra_channels):
        keep &= next_rows(ds) >= 0
    rows = np.flatnonzero(keep)
    lag = lag[rows]  # [m, H], newest first
    return Stacked(
        states=s[lag],
        actions=ds.actions[lag],
        next_states=nxt[rows],
        rows=rows,
    )


def flatten_input(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``[..., H, S'] , [..., H, A] -> [..., H*S' + H*A]``, the paper's ξ ordering."""
    lead = states.shape[:-2]
    return np.concatenate([states.reshape(*lead, -1), actions.reshape(*lead, -1)], axis=-1)
