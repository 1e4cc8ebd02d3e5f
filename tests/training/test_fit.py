"""fit / fit_stacked: a known nonlinear system is learnt; the pipeline wires data correctly."""

import jax
import numpy as np
import pytest

from mbrl_jax.data.history import stack_history
from mbrl_jax.models.dynamics import DynamicsSpec, fit_normalizer, make_dynamics
from mbrl_jax.training import (
    TrainConfig,
    fit,
    fit_stacked,
    format_metrics,
    get_trainer,
    split_validation,
    validate_train_config,
)
from mbrl_jax.training.config import lr_scale

from .conftest import synthetic_flights

# one model object and one lr for the 9-dim pipeline tests, so they share compiled epochs
MODEL9 = make_dynamics(DynamicsSpec(num_members=2, hidden=(32,), history=2))
LR9 = 2e-3

PEND_SPEC = DynamicsSpec(
    num_members=3, hidden=(64, 64), history=1, state_dim=2, action_dim=1, delta_dims=(0,)
)


@pytest.fixture(scope="module")
def pendulum_fit(pendulum_train):
    model = make_dynamics(PEND_SPEC)
    cfg = TrainConfig(epochs=30, lr=2e-3, progress=False, prune=[], early_stopping=False,
                      lr_schedule="cosine")  # fmt: skip
    return model, fit_stacked(model, pendulum_train, cfg, jax.random.key(0))


def test_learns_damped_pendulum_to_stated_one_step_error(pendulum_fit, pendulum_test):
    """θ as a change of state, θ' as the absolute next value (the paper's split of targets).

    Stated bound, on fresh trajectories: one-step RMSE of the ensemble mean below 0.002 rad in θ
    and 0.03 rad/s in θ', and below 5% of the error of predicting "no change" (0.093 rad,
    0.29 rad/s). The fit anneals the learning rate (``lr_schedule="cosine"``), so the bound
    tests the model near a minimum: with constant-lr Adam at 2e-3 the last iterate wanders
    (validation θ' RMSE 5-59 mrad/s from one epoch to the next), its θ' error over 40 seeds had
    median 11 and max 27 mrad/s with 10 of 40 above 5% (14.6 mrad/s), and a change of float
    rounding (another CPU, another XLA) drew another value. Cosine, 40 seeds: θ' median 3.8, max
    5.2 mrad/s; θ max 0.24 mrad; spread/error 4.4-8.0; key 0 gives 0.13 mrad and 3.7 mrad/s.
    """
    model, result = pendulum_fit
    te = pendulum_test
    mean, var = model.predict(result.params, result.normalizer, te.states, te.actions)
    rmse = np.sqrt(((np.asarray(mean).mean(0) - te.next_states) ** 2).mean(0))
    persist = np.sqrt(((te.states[:, 0] - te.next_states) ** 2).mean(0))
    assert rmse[0] < 0.002 and rmse[1] < 0.03, rmse
    assert np.all(rmse < 0.05 * persist), (rmse, persist)
    # the predicted spread is calibrated to within an order of magnitude of the error
    sd = np.sqrt(np.asarray(var).mean((0, 1)))
    assert np.all(sd < 10 * rmse) and np.all(sd > 0.1 * rmse), (sd, rmse)
    # validation metrics are in raw units and agree with the test error's scale
    assert result.val_metrics["rmse"].shape == (2,)
    assert np.all(result.val_metrics["rmse"] < 3 * rmse + 1e-3)
    assert result.history["train_loss"][-1] < result.history["train_loss"][0]


def test_history_records_every_epoch(pendulum_fit):
    _, r = pendulum_fit
    assert r.epochs_run == r.best_epoch == 30
    assert r.history["train_loss"].shape == (30,) and r.history["val_nll"].shape == (30,)
    assert r.history["val_rmse"].shape == (30, 2) and r.history["val_nll_dim"].shape == (30, 2)
    assert r.num_train + r.num_val == 2000 and r.num_val == 200
    np.testing.assert_allclose(r.val_metrics["nll"], r.history["val_nll"][-1])
    text = format_metrics(r.val_metrics, ("theta", "omega"))
    assert "theta" in text and "omega" in text


def test_cosine_schedule_scales_each_epochs_step():
    """``lr_scale`` is the cosine factor per epoch, and the trainer's step is linear in it."""
    cos = TrainConfig(epochs=4, lr_schedule="cosine")
    assert [lr_scale(cos, k) for k in range(4)] == pytest.approx([1.0, 0.8535534, 0.5, 0.1464466])
    assert lr_scale(TrainConfig(epochs=4), 3) == 1.0
    with pytest.raises(ValueError, match="lr_schedule = 'linear': must be one of"):
        validate_train_config(TrainConfig(lr_schedule="linear"))
    trainer = get_trainer(MODEL9, TrainConfig(lr=LR9))
    st = stack_history(synthetic_flights(num_flights=2, steps=20, seed=4), MODEL9.spec.history)
    x, y = trainer.encode(fit_normalizer(MODEL9.spec, st), st.states, st.actions, st.next_states)
    rows = TrainConfig().batch_size  # one minibatch: the epoch is one Adam step
    data = trainer.make_train_data(x[:rows], y[:rows], rows, jax.random.key(1))
    s0 = trainer.init(trainer.init_params(jax.random.key(0)))
    moved = {}
    for scale in (1.0, 0.5, 0.0):
        s1, _ = trainer.epoch(s0, data, jax.random.key(2), scale)
        delta = jax.tree.map(lambda a, b: np.ravel(a - b), s1.params, s0.params)
        moved[scale] = np.concatenate(jax.tree.leaves(delta))
    assert np.abs(moved[1.0]).max() > 0.5 * LR9  # Adam's first step is about lr per weight
    np.testing.assert_array_equal(moved[0.0], 0.0)
    # (p + u) - p rounds to float32 spacing at p (min_logvar is near -10): < 1e-6, 0.1% of a step
    np.testing.assert_allclose(moved[0.5], 0.5 * moved[1.0], rtol=0, atol=1e-6)


def test_split_is_a_random_partition(pendulum_train):
    tr, va = split_validation(pendulum_train, 0.25, jax.random.key(3))
    rows = np.concatenate([tr.rows, va.rows])
    assert len(va.rows) == 500 and np.array_equal(np.sort(rows), np.arange(2000))
    assert va.rows.max() > 1500 and va.rows.min() < 500  # not a tail slice
    tr0, va0 = split_validation(pendulum_train, 0.0, jax.random.key(3))
    assert len(va0.rows) == 0 and len(tr0.rows) == 2000


def test_fit_pipeline_prunes_stacks_and_reports():
    ds = synthetic_flights(num_flights=6, steps=60, seed=0)
    a = ds.actions.copy()
    a[10] = a[9]  # one dropped packet in flight 0
    a[100, 2] = 65535.0  # one PWM out of range in flight 1
    ds = ds._replace(actions=a)
    model = MODEL9
    cfg = TrainConfig(epochs=3, lr=LR9, progress=False, val_fraction=0.2)
    r = fit(model, ds, cfg, jax.random.key(0))
    assert r.prune_removed == {
        "dropped_packets": 1,
        "euler_jumps": 0,
        "accel_jumps": 0,
        "pwm_range": 1,
    }
    # 6 flights x (60 - 1) inputs, minus the 2 inputs each pruned row removes (itself, the next)
    assert r.num_train + r.num_val == 6 * 59 - 2 * 2
    assert r.fingerprint == ds.fingerprint()
    assert r.normalizer.state_mean.shape == (9,) and r.val_metrics["rmse"].shape == (9,)
    assert r.val_metrics["rmse_member"].shape == (2, 9)
    no_prune = TrainConfig(epochs=1, lr=LR9, progress=False, prune=[])
    r_all = fit(model, ds, no_prune, jax.random.key(0))
    assert r_all.prune_removed == {} and r_all.num_train + r_all.num_val == 6 * 59


def test_normalizer_recompute_by_default_keep_on_request():
    ds = synthetic_flights(num_flights=4, steps=40, seed=1)
    model = MODEL9
    cfg = TrainConfig(epochs=2, lr=LR9, progress=False)
    first = fit(model, ds, cfg, jax.random.key(0))
    bigger = synthetic_flights(num_flights=8, steps=40, seed=2)
    warm = fit(
        model, bigger, cfg, jax.random.key(1), first.params, init_normalizer=first.normalizer
    )
    assert not np.allclose(warm.normalizer.state_mean, first.normalizer.state_mean)
    kept = fit(
        model,
        bigger,
        TrainConfig(epochs=2, lr=LR9, progress=False, normalizer="keep"),
        jax.random.key(1),
        first.params,
        init_normalizer=first.normalizer,
    )
    for a, b in zip(kept.normalizer, first.normalizer, strict=True):
        np.testing.assert_array_equal(a, b)


def test_warm_start_starts_from_given_params():
    ds = synthetic_flights(num_flights=6, steps=50, seed=3)
    model = MODEL9
    cfg = TrainConfig(epochs=15, lr=LR9, progress=False, normalizer="keep")
    first = fit(model, ds, cfg, jax.random.key(0))
    one = TrainConfig(epochs=1, lr=LR9, progress=False, normalizer="keep")
    warm = fit(model, ds, one, jax.random.key(5), first.params, init_normalizer=first.normalizer)
    cold = fit(model, ds, one, jax.random.key(5))
    assert warm.history["val_nll"][0] < cold.history["val_nll"][0] - 1.0


def test_no_rows_left_is_a_clear_error():
    ds = synthetic_flights(num_flights=2, steps=3, seed=0)
    model = make_dynamics(DynamicsSpec(num_members=2, hidden=(8,), history=4))
    with pytest.raises(ValueError, match="full history of 4 steps"):
        fit(model, ds, TrainConfig(epochs=1, progress=False), jax.random.key(0))  # before compiling
    assert len(stack_history(ds, 3).rows) == 2


def test_blind_inputs_stay_unseen_through_training_and_every_predict():
    """``model.blind_inputs=[yaw]``: the first-layer weights of yaw are 0 at init and after
    training (the multi-step loss, whose rolled inputs carry yaw, included), so the prediction
    does not move when the logged yaw does; the yaw is still predicted."""
    from mbrl_jax.models.dynamics import blind
    from mbrl_jax.training.config import ModelConfig, dynamics_spec

    spec = dynamics_spec(ModelConfig(num_members=2, hidden=(32,), history=2, blind_inputs=("yaw",)))
    assert spec.blind_dims == (5,) and np.flatnonzero(spec.blind_input_mask).tolist() == [5, 14]
    model = make_dynamics(spec)
    ds = synthetic_flights(num_flights=6, steps=50, seed=4)
    cfg = TrainConfig(epochs=3, lr=LR9, progress=False, rollout_steps=3)
    r = fit(model, ds, cfg, jax.random.key(0))
    w1 = np.asarray(r.params["net"]["params"]["hidden_0"]["kernel"])  # [E, in, out]
    assert np.all(w1[:, spec.blind_input_mask] == 0.0) and np.all(
        w1[:, ~spec.blind_input_mask] != 0
    )
    hist = stack_history(ds, 2)
    s, a = hist.states[:4], hist.actions[:4]
    turned = s.copy()
    turned[..., 5] += 90.0  # the same flight, a quarter turn further round
    m0, _ = model.predict(r.params, r.normalizer, s, a)
    m1, _ = model.predict(r.params, r.normalizer, turned, a)
    d = np.asarray(m1 - m0)
    np.testing.assert_allclose(np.delete(d, 5, axis=-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(d[..., 5], 90.0, atol=1e-3)  # yaw: a change of state
    assert blind(DynamicsSpec(), r.params) is r.params  # nothing blind: untouched
    with pytest.raises(ValueError, match="blind_inputs: unknown input 'heading'"):
        dynamics_spec(ModelConfig(blind_inputs=("heading",)))
    chans = dynamics_spec(ModelConfig(extra_channels=("vbat", "zrange"), blind_inputs=("vbat",)))
    assert chans.blind_dims == (10,)  # [9 logged, zrange, vbat]


def test_relative_inputs_see_changes_over_the_history_not_the_level():
    """``model.relative_inputs=[ax]``: the first-layer weights of ax's history columns keep a
    zero sum through training, so a constant added to its whole history moves nothing, while a
    change within the history still does."""
    from mbrl_jax.training.config import ModelConfig, dynamics_spec

    cfg_m = ModelConfig(num_members=2, hidden=(32,), history=2, relative_inputs=("ax",))
    spec = dynamics_spec(cfg_m)
    assert spec.relative_dims == (6,)
    model = make_dynamics(spec)
    ds = synthetic_flights(num_flights=6, steps=50, seed=5)
    r = fit(model, ds, TrainConfig(epochs=3, lr=LR9, progress=False), jax.random.key(1))
    w1 = np.asarray(r.params["net"]["params"]["hidden_0"]["kernel"])
    np.testing.assert_allclose(w1[:, [6, 15]].sum(axis=1), 0.0, atol=1e-6)
    assert np.abs(w1[:, 6]).mean() > 1e-3  # not blind: the change is seen
    hist = stack_history(ds, 2)
    s, a = hist.states[:4], hist.actions[:4]
    m0, _ = model.predict(r.params, r.normalizer, s, a)
    shifted = s.copy()
    shifted[..., 6] += 3.0
    m1, _ = model.predict(r.params, r.normalizer, shifted, a)
    np.testing.assert_allclose(np.asarray(m1), np.asarray(m0), atol=1e-4)
    stepped = s.copy()
    stepped[:, 0, 6] += 3.0  # the newest ax alone: a change within the history
    m2, _ = model.predict(r.params, r.normalizer, stepped, a)
    assert np.abs(np.asarray(m2 - m0)).max() > 1e-2
    with pytest.raises(ValueError, match="history >= 2"):
        dynamics_spec(ModelConfig(history=1, relative_inputs=("ax",)))
