"""Model predictions against logged flights: one-step and open-loop multi-step.

Used for the experiment's prediction figure and for a quick look at a model's error over the
planning horizon (the quantity that decides whether the MPC's plans mean anything).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data.dataset import TransitionDataset
from mbrl_jax.data.history import next_state_channels, stack_history, state_channels
from mbrl_jax.models.dynamics import DynamicsModel, Normalizer


@functools.lru_cache(maxsize=8)
def _open_loop_fn(model: DynamicsModel):
    def run(params, norm, state_hist, action_hist, future_actions):
        """state_hist [H, S'], action_hist [H, A] (a_t first), future_actions [k-1, A]."""
        extra = state_hist[0, model.spec.state_dim :]  # input-only channels: carried constant

        def body(carry, a_next):
            sh, ah = carry
            mean, _ = model.predict(params, norm, sh, ah)  # [E, S]
            s_next = mean.mean(0)
            s_in = jnp.concatenate([s_next, extra])
            sh = jnp.concatenate([s_in[None], sh[:-1]], axis=0)
            ah = jnp.concatenate([a_next[None], ah[:-1]], axis=0)
            return (sh, ah), s_next

        dummy = jnp.concatenate([future_actions, future_actions[-1:]], axis=0)
        _, traj = jax.lax.scan(body, (state_hist, action_hist), dummy)
        return traj

    return jax.jit(run)


def open_loop(model, params, norm, state_hist, action_hist, future_actions) -> np.ndarray:
    """``[k, S]`` mean-over-members prediction of ``s_{t+1} .. s_{t+k}`` under logged actions.

    Args:
      state_hist: ``[H, S']`` newest first (``s_t`` first). action_hist: ``[H, A]`` (``a_t`` first).
      future_actions: ``[k-1, A]`` the actions ``a_{t+1} .. a_{t+k-1}`` that were applied.
    """
    fa = jnp.asarray(future_actions, jnp.float32).reshape(-1, model.spec.action_dim)
    if fa.shape[0] == 0:
        fa = jnp.asarray(action_hist[:1], jnp.float32)
        k = 1
    else:
        k = fa.shape[0] + 1
    out = _open_loop_fn(model)(params, norm, jnp.asarray(state_hist), jnp.asarray(action_hist), fa)
    return np.asarray(out)[:k]


def flight_predictions(
    model: DynamicsModel,
    params,
    norm: Normalizer,
    ds: TransitionDataset,
    flight_id: int,
    horizon: int = 12,
    num_starts: int = 4,
):
    """One-step predictions along a flight and ``num_starts`` open-loop ``horizon``-step ones.

    Returns:
      ``(truth [L, S], one_step [L, S], [(start, [k, S]), ...])``: ``truth[i]`` is the state at
      step i of the flight (``S`` = 9 logged dims + the model's predicted channels, e.g. the
      height), ``one_step[i]`` the prediction of it from step i-1 (NaN where there is no full
      history, or no target).
    """
    sel = np.flatnonzero(ds.flight_ids == flight_id)
    if sel.size == 0:
        raise ValueError(f"flight {flight_id} not in the dataset")
    flight = ds.select(sel)
    spec = model.spec
    pred = spec.predicted_channels
    now, nxt = state_channels(flight, pred), next_state_channels(flight, pred)
    truth = np.concatenate([now, nxt[-1:]], axis=0)
    st = stack_history(flight, spec.history, spec.extra_channels)
    one = np.full_like(truth, np.nan)
    if len(st.rows):
        mean, _ = jax.jit(model.predict)(
            params, norm, jnp.asarray(st.states), jnp.asarray(st.actions)
        )
        one[st.rows + 1] = np.asarray(mean).mean(0)
    multi = []
    if len(st.rows):
        starts = np.linspace(0, len(st.rows) - 1, num_starts + 2)[1:-1].astype(int)
        for i in np.unique(starts):
            row = st.rows[i]
            fut = flight.actions[row + 1 : row + horizon]
            traj = open_loop(model, params, norm, st.states[i], st.actions[i], fut)
            multi.append((int(row), traj))
    return truth, one, multi


def multistep_rmse(model, params, norm, ds: TransitionDataset, horizon: int, max_starts=64):
    """``[horizon, S]`` RMS error of open-loop predictions by steps ahead, over the flights (a
    predicted channel's error where its target exists)."""
    spec = model.spec
    st = stack_history(ds, spec.history, spec.extra_channels)
    target = next_state_channels(ds, spec.predicted_channels)
    errs = [[] for _ in range(horizon)]
    idx = np.linspace(0, len(st.rows) - 1, min(max_starts, len(st.rows))).astype(int)
    for i in np.unique(idx):
        row = st.rows[i]
        fid = ds.flight_ids[row]
        same = (ds.flight_ids[row : row + horizon] == fid) & (
            ds.steps[row : row + horizon] == ds.steps[row] + np.arange(min(horizon, len(ds) - row))
        )
        k = int(np.argmin(same)) if not same.all() else same.size
        if k < 1:
            continue
        traj = open_loop(
            model, params, norm, st.states[i], st.actions[i], ds.actions[row + 1 : row + k]
        )
        for j in range(k):
            errs[j].append(traj[j] - target[row + j])
    s = spec.state_dim
    return np.stack(
        [np.sqrt(np.nanmean(np.square(e), 0)) if e else np.full(s, np.nan) for e in errs]
    )
