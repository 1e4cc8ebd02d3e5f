"""The training options beyond the paper: by-flight validation, early stopping on the validation
MSE, input noise, standard action scaling, the control rate of the pruning rules."""

import dataclasses

import jax
import numpy as np
import pytest

from mbrl_jax.data.history import stack_history
from mbrl_jax.models.dynamics import DynamicsSpec, fit_normalizer, make_dynamics
from mbrl_jax.training import TrainConfig, fit, make_trainer, split_validation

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
