"""The multi-step (K-step) training loss: the successor table that links each training row to the
next rows of its flight, the open-loop error it trains on (checked against a rollout of the model's
own raw-unit ``predict``), and ``fit`` with ``TrainConfig.rollout_steps``."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.data.history import stack_history
from mbrl_jax.models.dynamics import (
    DynamicsSpec,
    fit_normalizer,
    make_dynamics,
    normalize_input,
    normalize_target,
    raw_targets,
)
from mbrl_jax.training import TrainConfig, as_train_config, fit, fit_stacked
from mbrl_jax.training.fit import next_rows, select_rows, successor_table
from mbrl_jax.training.trainer import make_trainer, rollout_mse

from .conftest import synthetic_flights

MODEL = make_dynamics(DynamicsSpec(num_members=2, hidden=(16,), history=2))


def test_successor_table_follows_flights_and_splits():
    ds = synthetic_flights(num_flights=3, steps=10, seed=0)  # 9 stacked rows a flight (H=2)
    st = stack_history(ds, 2)
    succ = next_rows(ds, st.rows)
    last = np.flatnonzero(np.diff(ds.flight_ids[st.rows]) != 0)
    assert (succ[last] == -1).all() and succ[-1] == -1
    inner = np.setdiff1d(np.arange(len(st.rows) - 1), last)
    np.testing.assert_array_equal(succ[inner], st.rows[inner + 1])
    # a subset without rows 3 and 4 of the first flight: the chain stops before the hole
    keep = np.setdiff1d(np.arange(len(st.rows)), [3, 4])
    part = select_rows(st, keep)
    table = successor_table(st, part, succ, 3, 32)
    assert table.shape == (32, 3) and table.dtype == np.int32
    np.testing.assert_array_equal(table[0], [1, 2, -1])
    np.testing.assert_array_equal(table[2], [-1, -1, -1])  # row 2's next (3) is not in part
    np.testing.assert_array_equal(table[3], [4, 5, 6])  # part's row 3 is the data's row 5
    np.testing.assert_array_equal(table[6], [-1, -1, -1])  # the first flight's last row
    assert (table[len(keep) :] == -1).all()  # padding


def test_rollout_mse_matches_a_raw_unit_rollout_of_predict():
    """Each member rolls its own mean forward with the logged PWMs; the error at steps 2..K, in
    normalised state units, against a loop over ``DynamicsModel.predict`` in raw units."""
    ds = synthetic_flights(num_flights=1, steps=12, seed=1)
    spec = MODEL.spec
    st = stack_history(ds, spec.history)
    norm = fit_normalizer(spec, st)
    params = MODEL.init(jax.random.key(0))
    k, starts = 4, np.array([0, 2, 5])  # rows 0..10, so each start has 3 successors
    x = normalize_input(norm, st.states, st.actions)
    y = normalize_target(norm, raw_targets(spec, st.states[:, 0], st.next_states))
    idx = starts[:, None] + np.arange(1, k)  # [B, K-1]
    e = spec.num_members
    tile = lambda a: jnp.broadcast_to(a, (e, *a.shape))
    w = np.ones((len(starts), k - 1), np.float32)
    w[2, 2] = 0.0  # the last step of the last start does not count
    got = rollout_mse(MODEL.ensemble, spec, params, tile(x[starts]), norm, tile(x[idx]),
                      tile(y[idx]), tile(jnp.asarray(w)))  # fmt: skip

    err, count = 0.0, 0.0
    for m in range(e):
        member = jax.tree.map(lambda p, m=m: p[m : m + 1], params["net"])
        p1 = {**params, "net": member}
        one = make_dynamics(dataclasses.replace(spec, num_members=1))
        for b, t in enumerate(starts):
            s_hist, a_hist = st.states[t].copy(), st.actions[t].copy()
            for j in range(k):
                mean, _ = one.predict(p1, norm, s_hist[None], a_hist[None])
                pred = np.asarray(mean[0, 0])
                if j >= 1 and w[b, j - 1] > 0:
                    true = st.next_states[t + j]
                    err += np.mean(((pred - true) / np.asarray(norm.state_std)) ** 2)
                    count += 1
                if j + 1 < k:
                    s_hist = np.concatenate([pred[None], s_hist[:-1]])
                    a_hist = np.concatenate([st.actions[t + j + 1][:1], a_hist[:-1]])
    np.testing.assert_allclose(float(got), err / count, rtol=2e-4)


def test_fit_with_rollout_steps_trains_on_the_open_loop_error():
    ds = synthetic_flights(num_flights=6, steps=40, seed=2)
    base = TrainConfig(epochs=3, lr=2e-3, progress=False, early_stopping=False)
    one = fit(MODEL, ds, base, jax.random.key(0))
    again = fit(MODEL, ds, dataclasses.replace(base, rollout_steps=1, rollout_weight=5.0),
                jax.random.key(0))  # fmt: skip
    multi = fit(MODEL, ds, dataclasses.replace(base, rollout_steps=4), jax.random.key(0))
    leaf = lambda r: np.asarray(jax.tree.leaves(r.params)[0])
    np.testing.assert_array_equal(leaf(one), leaf(again))  # K=1: the weight is unused
    assert not np.allclose(leaf(one), leaf(multi))
    assert np.isfinite(multi.history["train_loss"]).all()
    # the reported losses are the one-step terms: the same scale as without the rollout term
    assert multi.history["train_nll"][-1] < one.history["train_nll"][0] + 1.0


def test_rollout_steps_need_successors_and_valid_values():
    ds = synthetic_flights(num_flights=2, steps=20, seed=3)
    st = stack_history(ds, MODEL.spec.history)
    cfg = TrainConfig(epochs=1, progress=False, rollout_steps=3)
    with pytest.raises(ValueError, match="successors"):
        fit_stacked(MODEL, st, cfg, jax.random.key(0))
    with pytest.raises(ValueError, match="rollout_steps"):
        as_train_config({"rollout_steps": 0})
    with pytest.raises(ValueError, match="rollout_weight"):
        as_train_config({"rollout_weight": -1.0})
    tr = make_trainer(MODEL, cfg)
    norm = fit_normalizer(MODEL.spec, st)
    x, y = tr.encode(norm, st.states[:32], st.actions[:32], st.next_states[:32])
    with pytest.raises(ValueError, match="succ"):
        tr.make_train_data(x, y, 32, jax.random.key(0))
