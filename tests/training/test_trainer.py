"""The jitted epoch: bootstrap, padding, determinism, early stopping, no recompilation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.models.dynamics import DynamicsSpec, fit_normalizer, make_dynamics
from mbrl_jax.training import TrainConfig, fit, fit_stacked, get_trainer, make_trainer
from mbrl_jax.training.trainer import bucket_size, pad_rows

from .conftest import pendulum_data, synthetic_flights

SPEC = DynamicsSpec(
    num_members=3, hidden=(32,), history=1, state_dim=2, action_dim=1, delta_dims=(0,)
)
MODEL = make_dynamics(SPEC)


def _train_data(trainer, data, n, key=1, bucket=1024):
    norm = fit_normalizer(SPEC, data)
    rows = bucket_size(n, bucket)
    arrays = pad_rows((data.states[:n], data.actions[:n], data.next_states[:n]), rows)
    x, y = trainer.encode(norm, *arrays)
    return trainer.make_train_data(x, y, n, jax.random.key(key))


def test_bucket_size():
    assert [bucket_size(n, 1024) for n in (0, 1, 1024, 1025, 3000)] == [1024] * 3 + [2048, 3072]


def test_bootstrap_gives_each_member_its_own_resample(pendulum_train):
    trainer = make_trainer(MODEL, TrainConfig())
    n = 1500
    d = _train_data(trainer, pendulum_train, n)
    boot = np.asarray(d.boot)
    assert boot.shape == (3, 2048) and int(d.n) == n
    assert boot[:, :n].min() >= 0 and boot[:, :n].max() < n
    assert np.all(boot[:, n:] == 0)
    for e in range(3):
        # a bootstrap sample of n from n holds about 1 - 1/e = 63.2% of the distinct rows
        frac = np.unique(boot[e, :n]).size / n
        assert 0.60 < frac < 0.67, frac
        for f in range(e):
            assert not np.array_equal(np.sort(boot[e, :n]), np.sort(boot[f, :n]))
    trainer_all = make_trainer(MODEL, TrainConfig(bootstrap=False))
    boot_all = np.asarray(_train_data(trainer_all, pendulum_train, n).boot)
    for e in range(3):
        np.testing.assert_array_equal(boot_all[e, :n], np.arange(n))


def test_bootstrapped_members_end_up_different(pendulum_train):
    """Same init for every member, so only their data (and order) can separate them."""
    trainer = make_trainer(MODEL, TrainConfig(lr=1e-3))
    d = _train_data(trainer, pendulum_train, 1000)
    p = MODEL.init(jax.random.key(0))
    same = jax.tree.map(lambda v: jnp.broadcast_to(v[:1], v.shape), p["net"])
    state = trainer.init({**p, "net": same})
    state, _ = trainer.epoch(state, d, jax.random.key(2))
    k = np.asarray(state.params["net"]["params"]["out"]["kernel"])
    assert not np.allclose(k[0], k[1]) and not np.allclose(k[1], k[2])


def test_padded_minibatches_skip_the_adam_step(pendulum_train):
    trainer = make_trainer(MODEL, TrainConfig(batch_size=32))
    n = 100  # 4 minibatches of real rows (the last one partial), 28 of padding in a 1024 bucket
    d = _train_data(trainer, pendulum_train, n)
    state = trainer.init(MODEL.init(jax.random.key(0)))
    state, m = trainer.epoch(state, d, jax.random.key(3))
    adam = state.opt_state[1][0]
    assert int(adam.count) == 4 and int(state.epoch) == 1
    assert np.isfinite(float(m["loss"]))


def test_epoch_is_a_pure_function_of_its_inputs(pendulum_train):
    trainer = make_trainer(MODEL, TrainConfig())
    d = _train_data(trainer, pendulum_train, 500)
    s0 = trainer.init(MODEL.init(jax.random.key(0)))
    a, ma = trainer.epoch(s0, d, jax.random.key(4))
    b, mb = trainer.epoch(s0, d, jax.random.key(4))
    c, _ = trainer.epoch(s0, d, jax.random.key(5))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert float(ma["loss"]) == float(mb["loss"])
    assert not np.array_equal(
        a.params["net"]["params"]["out"]["kernel"], c.params["net"]["params"]["out"]["kernel"]
    )


def test_early_stopping_returns_the_best_validation_params():
    """A tiny training set and a large lr overfit; the validation NLL turns up."""
    train = pendulum_data(flights=2, steps=20, seed=5)
    val = pendulum_data(flights=20, steps=20, seed=6)
    cfg = TrainConfig(
        epochs=300,
        lr=1e-3,
        batch_size=8,
        bucket_rows=64,
        early_stopping=True,
        stop_metric="nll",
        patience=10,
        bootstrap=False,
        weight_decay=0.0,
        progress=False,
    )
    model = make_dynamics(
        DynamicsSpec(
            num_members=2, hidden=(64, 64), history=1, state_dim=2, action_dim=1, delta_dims=(0,)
        )
    )
    r = fit_stacked(model, train, cfg, jax.random.key(2), val_data=val)
    hist = r.history["val_nll"]
    assert r.epochs_run < 300, "did not stop early"
    assert r.epochs_run == r.best_epoch + cfg.patience
    assert r.best_epoch == int(np.argmin(hist)) + 1
    np.testing.assert_allclose(r.val_metrics["nll"], hist.min())
    # the returned parameters are the best epoch's, not the last one's
    trainer = get_trainer(model, cfg)
    from mbrl_jax.training.fit import _eval_data

    got = trainer.evaluate(r.params, r.normalizer, _eval_data(trainer, r.normalizer, val, 64))
    np.testing.assert_allclose(float(got["nll"]), hist.min(), rtol=1e-6)
    assert hist[-1] > hist.min()
    assert int(r.opt_state[1][0].count) == r.best_epoch * 5  # 40 rows / batch 8 per epoch


def test_retrain_within_a_bucket_does_not_recompile():
    """Retraining after a rollout (more rows, same bucket) reuses the compiled functions."""
    model = make_dynamics(DynamicsSpec(num_members=2, hidden=(32,), history=2))
    cfg = TrainConfig(epochs=2, progress=False, val_fraction=0.1, bucket_rows=512)
    trainer = get_trainer(model, cfg)
    base = dict(trainer.traces)
    assert fit(model, synthetic_flights(4, 60, seed=0), cfg, jax.random.key(0)).num_train < 512
    after_first = dict(trainer.traces)
    assert after_first["epoch"] - base.get("epoch", 0) == 1
    for seed, flights in ((1, 5), (2, 6), (3, 7)):  # 290, 348, 406 stacked rows: one bucket
        r = fit(model, synthetic_flights(flights, 60, seed=seed), cfg, jax.random.key(seed))
        assert r.num_train < 512
    assert dict(trainer.traces) == after_first, "retraining in the same bucket recompiled"
    # a different hyperparameter that changes no shape is a new trainer; crossing the bucket
    # boundary compiles the epoch once more
    fit(model, synthetic_flights(10, 60, seed=4), cfg, jax.random.key(4))
    assert trainer.traces["epoch"] == after_first["epoch"] + 1


def test_unknown_config_values_fail_early():
    with pytest.raises(ValueError, match="bucket_rows"):
        make_trainer(MODEL, TrainConfig(bucket_rows=100, batch_size=32))
    with pytest.raises(ValueError, match="unknown rule 'nope'"):
        make_trainer(MODEL, TrainConfig(prune=["nope"]))


def test_weight_decay_reaches_network_weights_only():
    tx = make_trainer(MODEL, TrainConfig(weight_decay=0.1, lr=1e-2)).optimizer
    params = MODEL.init(jax.random.key(0))
    zeros = jax.tree.map(jnp.zeros_like, params)
    updates, _ = tx.update(zeros, tx.init(params), params)
    assert float(jnp.abs(updates["net"]["params"]["out"]["kernel"]).max()) > 0
    assert float(jnp.abs(updates["max_logvar"]).max()) == 0.0
    plain = make_trainer(MODEL, TrainConfig(weight_decay=0.0)).optimizer
    u0, _ = plain.update(zeros, plain.init(params), params)
    assert all(float(jnp.abs(u).max()) == 0.0 for u in jax.tree.leaves(u0))
    assert jax.tree.structure(plain.init(params)) == jax.tree.structure(tx.init(params))
