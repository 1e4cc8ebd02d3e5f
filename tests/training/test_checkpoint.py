"""Checkpoints: bitwise round trip, optimiser resumption, atomicity, clear errors."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from mbrl_jax.models.dynamics import DynamicsSpec, make_dynamics
from mbrl_jax.training import TrainConfig, fit
from mbrl_jax.training.checkpoint import CheckpointError, CheckpointManager

from .conftest import synthetic_flights

SPEC = DynamicsSpec(num_members=2, hidden=(16, 16), history=2)
CFG = TrainConfig(epochs=2, progress=False)


@pytest.fixture(scope="module")
def trained():
    model = make_dynamics(SPEC)
    ds = synthetic_flights(num_flights=4, steps=40, seed=0)
    return model, ds, fit(model, ds, CFG, jax.random.key(0))


def _save(directory, result, step=0, **kw):
    with CheckpointManager(directory) as cm:
        cm.save_result(step, result, CFG, **kw)


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y)
        for x, y in zip(la, lb, strict=True)
    )


def test_round_trip_predicts_bitwise_identically(tmp_path, trained):
    model, ds, r = trained
    config = {"model": {"num_members": 2}, "train": {"lr": 5e-4}, "seed": 0}
    _save(tmp_path, r, step=3, config=config, rollout=2)
    ck = CheckpointManager(tmp_path, create=False).restore()
    assert ck.step == 3 and ck.rollout == 2 and ck.spec == SPEC
    assert ck.fingerprint == ds.fingerprint() == r.fingerprint
    assert ck.config == config and json.loads(ck.config_text) == config
    assert ck.train_config == CFG
    assert ck.metrics["val_nll"] == pytest.approx(float(r.val_metrics["nll"]))
    assert _leaves_equal(ck.params, r.params) and _leaves_equal(ck.normalizer, r.normalizer)
    restored = ck.model()
    st = np.random.default_rng(0).normal(size=(7, 2, 9)).astype(np.float32)
    act = np.random.default_rng(1).uniform(3e4, 4e4, size=(7, 2, 4)).astype(np.float32)
    want = jax.jit(model.predict)(r.params, r.normalizer, st, act)
    got = jax.jit(restored.predict)(ck.params, ck.normalizer, st, act)
    for a, b in zip(want, got, strict=True):
        np.testing.assert_array_equal(a, b)


def test_optimizer_state_restores_and_training_resumes_identically(tmp_path, trained):
    model, ds, r = trained
    _save(tmp_path, r)
    ck = CheckpointManager(tmp_path).restore(0)
    assert jax.tree.structure(ck.opt_state) == jax.tree.structure(r.opt_state)
    assert _leaves_equal(ck.opt_state, r.opt_state)
    assert int(ck.opt_state[1][0].count) > 0
    # one more epoch from the restored state equals one more epoch from the in-memory state
    go_on = lambda params, opt, norm: fit(
        model,
        ds,
        TrainConfig(epochs=1, progress=False, normalizer="keep"),
        jax.random.key(9),
        params,
        init_normalizer=norm,
        init_opt_state=opt,
    )
    a = go_on(r.params, r.opt_state, r.normalizer)
    b = go_on(ck.params, ck.opt_state, ck.normalizer)
    assert _leaves_equal(a.params, b.params) and _leaves_equal(a.opt_state, b.opt_state)


def test_steps_latest_and_max_to_keep(tmp_path, trained):
    _, _, r = trained
    with CheckpointManager(tmp_path, max_to_keep=2) as cm:
        assert cm.latest_step() is None and cm.all_steps() == []
        for step in (0, 1, 5):
            cm.save_result(step, r, CFG, rollout=step)
        assert cm.all_steps() == [1, 5] and cm.latest_step() == 5
        assert cm.restore().rollout == 5 and cm.restore(1).rollout == 1
        with pytest.raises(CheckpointError, match="step 5 exists already"):
            cm.save_result(5, r, CFG)
        with pytest.raises(CheckpointError, match=r"no such checkpoint step; steps in .*\[1, 5\]"):
            cm.restore(0)


def test_config_saved_as_yaml_text_parses_back(tmp_path, trained):
    _, _, r = trained
    _save(tmp_path, r, config="train:\n  lr: 0.0005\nseed: 3\n")
    ck = CheckpointManager(tmp_path).restore()
    assert ck.config == {"train": {"lr": 0.0005}, "seed": 3}


def test_save_without_optimizer_state(tmp_path, trained):
    _, _, r = trained
    with CheckpointManager(tmp_path) as cm:
        cm.save(0, params=r.params, normalizer=r.normalizer, spec=r.spec)
        ck = cm.restore()
    assert ck.opt_state is None and ck.train_config is None and ck.config is None
    with pytest.raises(ValueError, match="needs the train_config"):
        CheckpointManager(tmp_path).save(
            1, params=r.params, normalizer=r.normalizer, spec=r.spec, opt_state=r.opt_state
        )


CRASH_SCRIPT = textwrap.dedent(
    """
    import os, sys
    import jax
    from mbrl_jax.models.dynamics import DynamicsSpec, make_dynamics, Normalizer
    import jax.numpy as jnp
    from mbrl_jax.training.checkpoint import CheckpointManager
    spec = DynamicsSpec(num_members=2, hidden=(16, 16), history=2)
    params = make_dynamics(spec).init(jax.random.key(0))
    norm = Normalizer(*(jnp.ones(n) for n in (9, 9, 4, 4, 9, 9)))
    real_rename = os.rename
    def crash_on_commit(src, dst, *a, **k):
        if "orbax-checkpoint-tmp" in os.fspath(src):
            os._exit(17)  # the process dies after writing everything, before the commit
        return real_rename(src, dst, *a, **k)
    os.rename = crash_on_commit
    CheckpointManager(sys.argv[1]).save(int(sys.argv[2]), params=params, normalizer=norm,
                                        spec=spec)
    """
)


def test_a_save_killed_before_commit_is_never_the_latest(tmp_path, trained):
    _, _, r = trained
    _save(tmp_path, r, step=1)
    proc = subprocess.run(
        [sys.executable, "-c", CRASH_SCRIPT, str(tmp_path), "2"], capture_output=True, text=True
    )
    assert proc.returncode == 17, proc.stderr[-2000:]
    leftovers = [p for p in os.listdir(tmp_path) if p != "1"]
    assert leftovers and all("tmp" in p for p in leftovers), os.listdir(tmp_path)
    cm = CheckpointManager(tmp_path)
    assert cm.all_steps() == [1] and cm.latest_step() == 1
    assert _leaves_equal(cm.restore().params, r.params)
    assert os.listdir(tmp_path) == ["1"]  # the writer that opens the directory cleans up
    cm.save_result(2, r, CFG)  # and the step number can be used again
    assert cm.latest_step() == 2


def test_a_hand_made_temporary_step_is_ignored(tmp_path, trained):
    _, _, r = trained
    _save(tmp_path, r, step=4)
    fake = tmp_path / "9.orbax-checkpoint-tmp-1234567"
    fake.mkdir()
    (fake / "state").mkdir()
    assert CheckpointManager(tmp_path, create=False).latest_step() == 4


def test_foreign_or_missing_directories_give_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint directory"):
        CheckpointManager(tmp_path / "nope", create=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(CheckpointError, match="is a file"):
        CheckpointManager(tmp_path / "file")
    foreign = tmp_path / "foreign"
    (foreign / "logs").mkdir(parents=True)
    (foreign / "notes.txt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match="no finalised checkpoint"):
        CheckpointManager(foreign).restore()
    (foreign / "7").mkdir()
    (foreign / "7" / "weights.bin").write_bytes(b"\0" * 64)
    with pytest.raises(CheckpointError, match=r"7: not an mbrl_jax checkpoint \(no 'meta' item\)"):
        CheckpointManager(foreign).restore()


def test_damaged_steps_give_clear_errors(tmp_path, trained):
    _, _, r = trained
    _save(tmp_path, r, step=0)
    _save(tmp_path, r, step=1)
    _save(tmp_path, r, step=2)
    # meta of step 0: garbage
    for f in (tmp_path / "0" / "meta").iterdir():
        f.write_text("{not json")
    with pytest.raises(CheckpointError, match="0: unreadable 'meta' item"):
        CheckpointManager(tmp_path).restore(0)
    # meta of step 1: another format version
    meta_file = next((tmp_path / "1" / "meta").iterdir())
    meta = json.loads(meta_file.read_text())
    meta["version"] = 99
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="format version 99, this code reads version 1"):
        CheckpointManager(tmp_path).restore(1)
    # meta of step 1 again: saved before the state convention was recorded (pitch nose down)
    del meta["state_convention"]
    meta["version"] = 1
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="state convention None.*pitch negated") as e:
        CheckpointManager(tmp_path).restore(1)
    assert "\n" not in str(e.value)
    meta["state_convention"] = "pitch_nose_down"
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="'pitch_nose_down', this code's is 'pitch_nose_up'"):
        CheckpointManager(tmp_path).restore(1)
    # state of step 2: every data file truncated
    damaged = 0
    for root, _, files in os.walk(tmp_path / "2" / "state"):
        for name in files:
            path = os.path.join(root, name)
            with open(path, "r+b") as f:
                f.truncate(max(0, os.path.getsize(path) // 3))
            damaged += 1
    assert damaged
    with pytest.raises(CheckpointError, match="2: damaged or incompatible 'state' item"):
        CheckpointManager(tmp_path).restore(2)


def test_spec_mismatch_is_reported(tmp_path, trained):
    _, _, r = trained
    _save(tmp_path, r, step=0)
    meta_file = next((tmp_path / "0" / "meta").iterdir())
    meta = json.loads(meta_file.read_text())
    meta["spec"]["hidden"] = [8]
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"0: 'state' array params\.net\.params\.hidden_0"):
        CheckpointManager(tmp_path).restore(0)
