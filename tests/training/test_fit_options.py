"""The training options beyond the paper: by-flight validation, early stopping on the validation
MSE, input noise, standard action scaling, the control rate of the pruning rules, and the
multi-step (K-step) loss: the successor table that links each training row to the next rows of
its flight, the open-loop error it trains on (checked against a rollout of the model's own
raw-unit ``predict``), and ``fit`` with ``TrainConfig.rollout_steps``."""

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
from mbrl_jax.training import (
    TrainConfig,
    fit,
    fit_stacked,
    make_trainer,
    split_validation,
    validate_train_config,
)
from mbrl_jax.training.fit import next_rows, select_rows, successor_table
from mbrl_jax.training.trainer import rollout_mse

from .conftest import synthetic_flights

MODEL9 = make_dynamics(DynamicsSpec(num_members=2, hidden=(32,), history=2))
LR9 = 2e-3


def test_split_by_flight_holds_out_whole_flights():
    ds = synthetic_flights(num_flights=10, steps=30, seed=0)
    st = stack_history(ds, 2)
    groups = ds.flight_ids[st.rows]
    tr, va = split_validation(st, 0.25, jax.random.key(0), groups)
    g_tr, g_va = set(ds.flight_ids[tr.rows]), set(ds.flight_ids[va.rows])
    assert g_tr.isdisjoint(g_va) and len(g_tr | g_va) == 10
    assert len(va.rows) >= 0.25 * len(st.rows) and len(g_va) == 3  # 29 inputs a flight
    assert len(tr.rows) + len(va.rows) == len(st.rows)
    # another key, other flights; one group only: falls back to a row split
    _, va2 = split_validation(st, 0.25, jax.random.key(1), groups)
    assert set(ds.flight_ids[va2.rows]) != g_va
    _, va1 = split_validation(st, 0.25, jax.random.key(0), np.zeros(len(st.rows)))
    assert len(va1.rows) == round(0.25 * len(st.rows))


def test_fit_validates_on_whole_flights_by_default_and_by_rows_on_request():
    ds = synthetic_flights(num_flights=6, steps=60, seed=0)
    cfg = TrainConfig(epochs=1, lr=LR9, progress=False, val_fraction=0.2)
    by_flight = fit(MODEL9, ds, cfg, jax.random.key(0))
    assert by_flight.num_val % 59 == 0 and by_flight.num_val >= 0.2 * 6 * 59  # whole flights
    by_rows = fit(MODEL9, ds, dataclasses.replace(cfg, val_split="rows"), jax.random.key(0))
    assert by_rows.num_val == round(0.2 * 6 * 59)


def test_early_stopping_on_validation_mse_returns_its_best_epoch():
    ds = synthetic_flights(num_flights=6, steps=60, seed=1)
    cfg = TrainConfig(
        epochs=40, lr=LR9, progress=False, early_stopping=True, stop_metric="mse", patience=3
    )
    r = fit(MODEL9, ds, cfg, jax.random.key(0))
    mse = r.history["val_mse"]
    assert mse.shape == (r.epochs_run,)
    assert r.best_epoch == int(np.argmin(mse)) + 1
    np.testing.assert_allclose(r.val_metrics["mse"], mse.min(), rtol=1e-6)
    # the normalised MSE is the raw RMSE over the target std, squared, averaged over dims
    ratio = r.val_metrics["rmse"] / np.asarray(r.normalizer.target_std)
    np.testing.assert_allclose(r.val_metrics["mse"], np.mean(ratio**2), rtol=1e-4)


def test_input_noise_changes_training_and_stays_seeded():
    ds = synthetic_flights(num_flights=4, steps=40, seed=2)
    st = stack_history(ds, 2)
    norm = fit_normalizer(MODEL9.spec, st)
    params = {}
    for noise in (0.0, 0.3, 0.3):
        tr = make_trainer(MODEL9, TrainConfig(lr=LR9, input_noise=noise, bucket_rows=64))
        x, y = tr.encode(norm, st.states, st.actions, st.next_states)
        n = x.shape[0] // 32 * 32
        data = tr.make_train_data(x[:n], y[:n], n, jax.random.key(0))
        state, _ = tr.epoch(tr.init(MODEL9.init(jax.random.key(1))), data, jax.random.key(2))
        params.setdefault(noise, []).append(jax.tree.leaves(state.params)[0])
    assert not np.allclose(params[0.0][0], params[0.3][0])
    np.testing.assert_array_equal(params[0.3][0], params[0.3][1])


def test_standard_action_scaling():
    ds = synthetic_flights(num_flights=2, steps=40, seed=3)
    st = stack_history(ds, 2)
    a = st.actions.reshape(-1, 4).astype(np.float64)
    norm = fit_normalizer(MODEL9.spec, st, action_scaling="standard")
    np.testing.assert_allclose(norm.action_low, a.mean(0) - a.std(0), rtol=1e-5)
    np.testing.assert_allclose(norm.action_high, a.mean(0) + a.std(0), rtol=1e-5)
    with pytest.raises(ValueError, match="action_scaling"):
        fit_normalizer(MODEL9.spec, st, action_scaling="log")


def test_control_hz_reaches_the_rate_rule():
    """A 15-degree pitch step: 750 deg/s at the data's 50 Hz (kept under 1000 deg/s), but
    1500 deg/s when the config says the data are at 100 Hz (removed)."""
    ds = synthetic_flights(num_flights=2, steps=30, seed=4)
    ns = ds.next_states.copy()
    ns[:, 3:6] = ds.states[:, 3:6]
    ns[10, 4] += 15.0
    ds = ds._replace(next_states=ns)
    cfg = TrainConfig(epochs=1, lr=LR9, progress=False)
    assert fit(MODEL9, ds, cfg, jax.random.key(0)).prune_removed["euler_jumps"] == 0
    fast = dataclasses.replace(cfg, control_hz=100.0)
    assert fit(MODEL9, ds, fast, jax.random.key(0)).prune_removed["euler_jumps"] == 1
    with pytest.raises(ValueError, match="TrainConfig.stop_metric"):
        fit(MODEL9, ds, dataclasses.replace(cfg, stop_metric="loss"), jax.random.key(0))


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
        validate_train_config(TrainConfig(rollout_steps=0))
    with pytest.raises(ValueError, match="rollout_weight"):
        validate_train_config(TrainConfig(rollout_weight=-1.0))
    tr = make_trainer(MODEL, cfg)
    norm = fit_normalizer(MODEL.spec, st)
    x, y = tr.encode(norm, st.states[:32], st.actions[:32], st.next_states[:32])
    with pytest.raises(ValueError, match="succ"):
        tr.make_train_data(x, y, 32, jax.random.key(0))
