"""End-to-end tests of scripts/learn.py through hydra (the project's main job), on the CPU.

They run the real script in subprocesses with the ``tiny`` experiment (2 rollouts of 4 flights,
2 s cap): once uninterrupted, once interrupted by SIGINT and resumed, and as a multirun over two
control frequencies with the local_parallel (joblib) launcher and as a one-job sweep with the
submitit_local launcher.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.training.checkpoint import CheckpointManager

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LEARN = os.path.join(ROOT, "scripts", "learn.py")
ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
# the subprocesses compile the same functions: share them through JAX's persistent cache
ENV.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".pytest_cache", "jax_cache"))
ENV.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")


def _learn(args, **kw):
    flags = [a for a in args if a == "-m"]  # hydra's flags go before the overrides
    overrides = [a for a in args if a != "-m"]
    return subprocess.run(
        [sys.executable, LEARN, *flags, "experiment=tiny", *overrides],
        cwd=kw.pop("cwd", ROOT), env=ENV, capture_output=True, text=True, timeout=600, **kw,
    )  # fmt: skip


def _rows(run_dir):
    with open(os.path.join(run_dir, "rollouts.csv")) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    run_dir = str(tmp_path_factory.mktemp("full"))
    p = _learn([f"hydra.run.dir={run_dir}"])
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return run_dir, p.stdout


def test_end_to_end_writes_table_plots_and_checkpoints(full_run):
    run_dir, out = full_run
    rows = _rows(run_dir)
    assert [int(r["rollout"]) for r in rows] == [0, 1, 2]
    assert "mean time (ms)" in out and "tiny smoke config" in out
    for name in ("learning_curve.png", "pitch_rollouts.png", "time_vs_points.png",
                 "predictions.png", "dataset.npz", "flights.csv", "config.yaml"):  # fmt: skip
        assert os.path.getsize(os.path.join(run_dir, name)) > 0, name
    ckpt = CheckpointManager(os.path.join(run_dir, "checkpoints"), create=False)
    assert ckpt.all_steps() == [0, 1, 2]
    ds = ds_lib.load(os.path.join(run_dir, "dataset.npz"))
    collected = sum(int(r["collected_points"]) for r in rows)
    assert len(ds) == collected
    # each rollout's model was trained on everything before it
    c0, c1 = int(rows[0]["collected_points"]), int(rows[1]["collected_points"])
    assert [int(r["trained_points"]) for r in rows] == [0, c0, c0 + c1]
    assert ckpt.restore(2).fingerprint == ds.fingerprint()


def test_flight_time_improves_over_random_policy(full_run):
    run_dir, _ = full_run
    rows = _rows(run_dir)
    random_ms = float(rows[0]["mean_time_ms"])
    mpc_ms = max(float(r["mean_time_ms"]) for r in rows[1:])
    # seed 0: random actions fall over in under a second; the learned MPC flies far longer
    assert mpc_ms > 1.5 * random_ms, (random_ms, mpc_ms)


def test_resume_after_interrupt_is_bit_identical(full_run, tmp_path):
    run_dir, _ = full_run
    part = str(tmp_path / "part")
    proc = subprocess.Popen(
        [sys.executable, LEARN, "experiment=tiny", f"hydra.run.dir={part}"],
        cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    # no preexec_fn (it forks a multithreaded process): a shell without job control starts this
    # with SIGINT ignored, but learn.py installs its own SIGINT handler, whatever it inherits
    progress = os.path.join(part, "progress.json")
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if os.path.exists(progress):
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode != 0, "the run finished before it could be interrupted"
    with open(progress) as f:
        assert json.load(f)["rollout"] < 2
    assert "resume=true" in out

    # a different config is refused, naming the key, before any work
    p = _learn([f"resume_dir={part}", "planner.num_samples=7"])
    assert p.returncode != 0 and "planner.num_samples" in p.stderr, p.stderr[-2000:]
    # the command the interrupt printed, as printed (no experiment=tiny): the run's own config
    printed = out.split("continue with: ")[1].split()
    assert printed[:2] == ["python", "scripts/learn.py"], printed
    p = subprocess.run(
        [sys.executable, LEARN, *printed[2:], f"hydra.run.dir={tmp_path / 'resumed_hydra'}"],
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "tiny smoke config" in p.stdout
    assert os.path.exists(os.path.join(part, "overrides.yaml"))
    assert "resuming" in p.stdout
    drop_wall = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    assert drop_wall(_rows(part)) == drop_wall(_rows(run_dir))
    a = ds_lib.load(os.path.join(part, "dataset.npz"))
    b = ds_lib.load(os.path.join(run_dir, "dataset.npz"))
    assert a.fingerprint() == b.fingerprint()
    ca = CheckpointManager(os.path.join(part, "checkpoints"), create=False).restore(2)
    cb = CheckpointManager(os.path.join(run_dir, "checkpoints"), create=False).restore(2)
    import jax

    for x, y in zip(jax.tree.leaves(ca.params), jax.tree.leaves(cb.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # a finished run extended by one rollout: the only change a resume may make to it
    p = subprocess.run(
        [sys.executable, LEARN, f"resume_dir={part}", "experiment.num_rollouts=3",
         "experiment.plots=false", f"hydra.run.dir={tmp_path / 'extended_hydra'}"],
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert [int(r["rollout"]) for r in _rows(part)] == [0, 1, 2, 3]


def test_refuses_to_overwrite_a_finished_run(full_run):
    run_dir, _ = full_run
    p = _learn([f"hydra.run.dir={run_dir}"])
    assert p.returncode != 0 and "resume=true" in (p.stdout + p.stderr)


def test_unknown_key_and_wrong_type_fail_before_work(tmp_path):
    p = _learn(["planner.num_samples=lots", f"hydra.run.dir={tmp_path}"])
    assert p.returncode != 0 and "num_samples" in p.stderr
    p = _learn(["planner.no_such_key=1", f"hydra.run.dir={tmp_path}"])
    assert p.returncode != 0 and "no_such_key" in p.stderr
    assert not os.path.exists(tmp_path / "progress.json")


def _sweep(sweep, *extra):
    args = [
        "-m", "experiment.num_rollouts=1", "experiment.flights_per_rollout=2",
        "experiment.plots=false", f"hydra.sweep.dir={sweep}", *extra,
    ]  # fmt: skip
    p = _learn(args)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return sorted(d for d in os.listdir(sweep) if os.path.isdir(sweep / d) and d[0].isdigit())


def test_submitit_local_launcher_runs_a_job(tmp_path):
    runs = _sweep(tmp_path / "sweep", "hydra/launcher=local_submitit", "seed=1")
    assert len(runs) == 1
    assert len(_rows(tmp_path / "sweep" / runs[0])) == 2


def test_multirun_over_two_frequencies_in_parallel_and_summary(tmp_path):
    """A two-job sweep over the control rate with the ``local_parallel`` (joblib) launcher: each
    job whole, at its own rate, and the sweep summary over both."""
    sweep = tmp_path / "sweep"
    runs = _sweep(sweep, "hydra/launcher=local_parallel", "control=25hz,50hz")
    assert len(runs) == 2, os.listdir(sweep)
    for d in runs:
        assert len(_rows(sweep / d)) == 2  # random rollout + one MPC rollout, each job whole
        hydra_cfg = yaml.safe_load((sweep / d / ".hydra" / "hydra.yaml").read_text())["hydra"]
        assert hydra_cfg["launcher"]["_target_"].endswith("JoblibLauncher"), hydra_cfg["launcher"]
        assert hydra_cfg["launcher"]["n_jobs"] == 2
    hz = {yaml.safe_load((sweep / d / ".hydra" / "config.yaml").read_text())["control"]["hz"]
          for d in runs}  # fmt: skip
    assert hz == {25.0, 50.0}
    s = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "summarize_sweep.py"), str(sweep)],
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert s.returncode == 0, s.stderr
    with open(sweep / "summary.csv") as f:
        labels = {r["run"] for r in csv.DictReader(f)}
    assert any("control=25hz" in x for x in labels) and any("control=50hz" in x for x in labels)
    assert os.path.getsize(sweep / "time_vs_points.png") > 0
