"""``scripts/fly.py``'s learning loop and checkpointed MPC flights, as a user runs them, against
the simulated Crazyflie through the real cflib stack (tiny model and planner: the wiring, not the
model's quality)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from mbrl_jax.hardware import flightlog
from tests.hardware.conftest import ROOT

TINY = ["model.num_members=2", "model.hidden=[32,32]", "train.epochs=5",
        "planner.num_samples=256", "planner.horizon=5"]  # fmt: skip


def _fly(sim, tmp_path, *overrides):
    cmd = [
        sys.executable, os.path.join(ROOT, "scripts", "fly.py"), "hardware=sim_udp",
        f"hardware.uri={sim.uri}", f"hardware.log_dir={tmp_path / 'logs'}",
        f"hardware.toc_cache_dir={tmp_path / 'toc'}", "hardware.link_timeout_s=0.3",
        "hardware.max_missed_deadlines=10", "hardware.max_flight_s=1.5",
        f"hydra.run.dir={tmp_path / 'hydra'}", "hydra.output_subdir=null", *overrides,
    ]  # fmt: skip
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def learned(sim, tmp_path_factory):
    """``learn=true``: 2 random-action flights, one retrain, one MPC flight."""
    tmp = tmp_path_factory.mktemp("learn")
    p = _fly(sim, tmp, "learn=true", "rollouts=1", "initial_flights=2", "flights=1", *TINY)
    return tmp, p


def test_learning_loop_logs_flights_checkpoints_and_prints_the_table(learned):
    tmp, p = learned
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    logs = tmp / "logs"
    assert os.path.isdir(logs / "checkpoints" / "1")
    data = flightlog.load_flights(str(logs))
    assert sorted(set(data.flight_ids.tolist())) == [0, 1, 2]
    assert "mean time (ms)" in p.stdout and "models in" in p.stdout
    assert "[absl]" not in p.stdout + p.stderr  # orbax's INFO lines are silenced


def test_flies_mpc_from_the_run_directory_of_a_learning_run(sim, learned, tmp_path):
    tmp, _ = learned
    # checkpoint= names the run's log_dir: its checkpoints/ is found, the newest step flown
    p = _fly(sim, tmp_path, f"checkpoint={tmp / 'logs'}", "flights=1", *TINY[3:])
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "controller=mpc" in p.stdout
    assert f"model: {tmp / 'logs' / 'checkpoints'} step 1 (rollout 1)" in p.stdout
    (journal,) = [f for f in os.listdir(tmp_path / "logs") if f.endswith(".mbrlog")]
    fl = flightlog.read_flight(str(tmp_path / "logs" / journal))
    assert (fl.steps["phase"] == 1).sum() > 0  # the MPC flew after the takeoff ramp


def test_a_required_height_deck_that_is_missing_stops_before_arming(sim, tmp_path):
    """(Right after a flight: the module's simulated Crazyflie exits after 30 s idle.)"""
    t0 = time.monotonic()
    p = _fly(sim, tmp_path, "controller=hover", "flights=1", "hardware.height_sensor=required")
    assert p.returncode == 1, p.stdout[-3000:] + p.stderr[-3000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("fly.py:")]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]
    for words in ("height_sensor=required", "deck.bcZRanger2 = 0", "deck.bcFlow2 = 0"):
        assert words in lines[0], p.stderr[-3000:]
    # the link was refused before arming and before any flight: no command, no journal
    assert not [r for r in sim.rows() if r[0] >= t0 and any(r[1])], "motors were commanded"
    assert not flightlog.journals(str(tmp_path / "logs"))


@pytest.mark.parametrize("what", ["missing", "foreign"])
def test_a_missing_or_foreign_checkpoint_is_a_config_error_before_takeoff(sim, tmp_path, what):
    path = tmp_path / "ck"
    if what == "foreign":
        (path / "0").mkdir(parents=True)
        (path / "0" / "weights.txt").write_text("not an orbax checkpoint")
    p = _fly(sim, tmp_path, f"checkpoint={path}", "flights=1")
    assert p.returncode == 2, p.stdout[-3000:] + p.stderr[-3000:]
    assert "fly.py: config error:" in p.stderr and "Traceback" not in p.stderr
    assert ("no such checkpoint directory" if what == "missing" else str(path)) in p.stderr
    assert not os.path.isdir(tmp_path / "logs") or not os.listdir(tmp_path / "logs")


def test_auto_without_a_height_deck_flies_imu_only_and_says_so(learned):
    tmp, p = learned
    assert "height_sensor=auto" in p.stdout
    assert "height channel OFF (no height deck found): IMU only" in p.stdout
    for path in flightlog.journals(str(tmp / "logs")):
        fl = flightlog.read_flight(path)
        assert fl.stop["height_on"] is False and np.all(np.isnan(fl.steps["zrange"]))


@pytest.mark.parametrize(
    "override,words",
    [
        ("planner.horizon=0", "planner.horizon=0: must be >= 1"),
        ("flights=0", "flights=0: must be >= 1"),
        ("hardware.height_sensor=maybe", "hardware.height_sensor: 'maybe'"),
    ],
)
def test_an_out_of_range_value_is_a_config_error_before_any_work(tmp_path, override, words):
    """Range errors of every group stop fly.py with one line before the link is opened (the
    URI here answers nothing: an attempt to connect would take 5 s and say so)."""
    t0 = time.monotonic()
    p = _fly(_Silent(), tmp_path, override)
    assert p.returncode == 2, p.stdout[-3000:] + p.stderr[-3000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("fly.py:")]
    assert len(lines) == 1 and lines[0].startswith("fly.py: config error: "), p.stderr[-3000:]
    assert words in lines[0] and "Traceback" not in p.stderr
    assert "udp://" not in p.stdout and not os.path.isdir(tmp_path / "logs")
    assert time.monotonic() - t0 < 60


class _Silent:
    """Stands for a server in :func:`_fly`: a loopback URI nobody listens on."""

    uri = "udp://127.0.0.1:9"
