"""``scripts/fly.py``'s learning loop and checkpointed MPC flights, as a user runs them, against
the simulated Crazyflie through the real cflib stack (tiny model and planner: the wiring, not the
model's quality). Its config and the config errors it stops with before any link are in
``tests/test_fly_config.py`` (no flight: they run with the compute tests)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

from mbrl_jax.config import compose, freeze
from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.hardware import flightlog
from mbrl_jax.training.checkpoint import CheckpointManager
from tests.conftest import fly_command
from tests.hardware.conftest import ROOT, fitted_deck, zero_since

TINY = ["model.num_members=2", "model.hidden=[32,32]", "train.epochs=5",
        "planner.num_samples=256", "planner.horizon=5"]  # fmt: skip


def _fly(sim, tmp_path, *overrides, popen=False):
    cmd, env = fly_command(
        sim.uri, tmp_path, "hardware.link_timeout_s=0.3", "hardware.max_missed_deadlines=10",
        "hardware.max_flight_s=1.5", *overrides,
    )  # fmt: skip
    if popen:
        out = subprocess.PIPE
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=out, text=True)
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


# the random-action flights around the attitude PD, ended at 0.5 s airborne (explore.max_s)
EXPLORE = ["explore.kp=150", "explore.kd=15", "explore.kd_yaw=10", "explore.max_s=0.5"]
LOOP = ["fly.learn=true", "fly.initial_flights=2", "experiment.num_rollouts=1",
        "experiment.flights_per_rollout=1", "progress=false"]  # fmt: skip


@pytest.fixture(scope="module")
def learned(sim, tmp_path_factory):
    """``fly.learn=true``: 2 random-action flights and a model (rollout 0), one MPC flight and a
    retrained model (rollout 1): the loop of ``scripts/learn.py`` on the radio."""
    tmp = tmp_path_factory.mktemp("learn")
    p = _fly(sim, tmp, *LOOP, *EXPLORE, *TINY)
    return tmp, p


def _table(log_dir) -> list[dict]:
    with open(os.path.join(log_dir, "rollouts.csv")) as f:
        return list(csv.DictReader(f))


def _flights(log_dir) -> list[dict]:
    with open(os.path.join(log_dir, "flights.csv")) as f:
        return list(csv.DictReader(f))


def _journaled(log_dir) -> ds_lib.TransitionDataset:
    """The rows of every learning flight's journal, read back as ``scripts/learn.py`` would."""
    fls = [flightlog.read_flight(p) for p in flightlog.journals(str(log_dir))]
    fls = [fl for fl in fls if "learn_rollout" in fl.header]
    return ds_lib.concatenate([flightlog.flight_to_dataset(fl) for fl in fls])


def test_learning_loop_logs_flights_checkpoints_and_prints_the_table(learned):
    tmp, p = learned
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    logs = tmp / "logs"
    ckpt = CheckpointManager(str(logs / "checkpoints"), create=False)
    assert ckpt.all_steps() == [0, 1]  # a model after each rollout, as scripts/learn.py
    data = flightlog.load_flights(str(logs))
    assert sorted(set(data.flight_ids.tolist())) == [0, 1, 2]
    # the run's files are learn.py's: the table, the flights, the data the last model saw
    rows = _table(logs)
    assert [int(r["rollout"]) for r in rows] == [0, 1]
    assert [(int(f["flight_id"]), int(f["rollout"])) for f in _flights(logs)] == [
        (0, 0), (1, 0), (2, 1),
    ]  # fmt: skip
    # explore.max_s ends the random-action flights (the PD holds them level until then)
    random_times = [float(f["time_s"]) for f in _flights(logs) if int(f["rollout"]) == 0]
    assert max(random_times) <= 0.5 + 0.05 and max(random_times) >= 0.45, random_times
    run = ds_lib.load(str(logs / "dataset.npz"))
    assert run.fingerprint() == data.fingerprint() == ckpt.restore(1).fingerprint
    assert [int(r["trained_points"]) for r in rows] == [0, int(rows[0]["collected_points"])]
    assert sum(int(r["collected_points"]) for r in rows) == len(run)
    assert "mean time (ms)" in p.stdout and "models in" in p.stdout
    assert "[absl]" not in p.stdout + p.stderr  # orbax's INFO lines are silenced


def test_resume_continues_after_the_last_rollout_reusing_the_flights_already_flown(
    sim, learned, tmp_path
):
    """A copy of the learning run is continued to 2 rollouts (2 flights in rollout 2) and
    interrupted (SIGINT) once a flight of rollout 2 is journaled: the motors stop, nothing of
    rollout 2 is committed. Resumed again, the loop reuses the journaled flights of rollout 2,
    flies only the rest, and the run's table, data and checkpoints are those of one run."""
    src, _ = learned
    logs = tmp_path / "logs"
    shutil.copytree(src / "logs", logs)
    more = [*LOOP[:-3], "experiment.num_rollouts=2", "experiment.flights_per_rollout=2",
            "progress=false", "resume=true"]  # fmt: skip
    proc = _fly(sim, tmp_path, *more, *TINY, popen=True)
    deadline = time.monotonic() + 240
    while proc.poll() is None and time.monotonic() < deadline:
        js = [flightlog.read_flight(p) for p in flightlog.journals(str(logs))]
        if any(fl.header.get("learn_rollout") == 2 for fl in js):
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, "rollout 2 finished before the interrupt: " + out[-2000:]
    assert "resuming" in out and "after rollout 1" in out, out[-3000:] + err[-3000:]
    assert "rollouts 0..1 are saved" in out and "fly.learn=true resume=true" in out
    # a flight's Guardian ends the session ("stopped"), or the loop's handler between flights
    assert "fly.py: stopped: rollout 2: STOP (SIGNAL)" in err or "interrupted:" in out, err[-3000:]
    with open(logs / "progress.json") as f:
        assert json.load(f)["rollout"] == 1
    assert sim.rows()[-1][1] == (0, 0, 0, 0), "motors still commanded after the interrupt"
    flown = [fl for fl in map(flightlog.read_flight, flightlog.journals(str(logs)))
             if fl.header.get("learn_rollout") == 2]  # fmt: skip
    assert 1 <= len(flown) <= 2 and all(fl.stop is not None for fl in flown)

    p = _fly(sim, tmp_path, *more, *TINY)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert f"rollout 2: {len(flown)} logged flight(s) reused" in p.stdout, p.stdout[-3000:]
    rows = _table(logs)
    assert [int(r["rollout"]) for r in rows] == [0, 1, 2]
    assert _table(src / "logs") == rows[:2]  # the committed rows are kept as they were
    r2 = [int(f["flight_id"]) for f in _flights(logs) if f["rollout"] == "2"]
    assert len(r2) == 2 and r2[: len(flown)] == [int(fl.header["flight_id"]) for fl in flown]
    ckpt = CheckpointManager(str(logs / "checkpoints"), create=False)
    assert ckpt.all_steps() == [0, 1, 2]
    run = ds_lib.load(str(logs / "dataset.npz"))
    assert run.fingerprint() == _journaled(logs).fingerprint() == ckpt.restore(2).fingerprint
    assert int(rows[2]["trained_points"]) == len(ds_lib.load(str(src / "logs" / "dataset.npz")))


def test_flies_mpc_from_the_run_directory_of_a_learning_run_with_another_planner(
    sim, learned, tmp_path
):
    """The model the random shooter learnt with is flown by MPPI (one refit: 50 Hz on 2 cores),
    centred on the simulated robot's equilibrium PWMs."""
    tmp, p = learned
    assert "planner: random_shooter N=256 T=5 sigma=5000 p_eq=[37376, 37376, 37376, 37376]" in (
        p.stdout
    )
    # fly.checkpoint= names the run's log_dir: its checkpoints/ is found, the newest step flown
    mppi = ["planner=mppi", "planner.iterations=1", *TINY[3:]]
    p = _fly(sim, tmp_path, f"fly.checkpoint={tmp / 'logs'}", "fly.flights=1", *mppi)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "controller=mpc" in p.stdout
    assert f"model: {tmp / 'logs' / 'checkpoints'} step 1 (rollout 1)" in p.stdout
    assert "planner: mppi N=256 T=5 sigma=5000 p_eq=[37376, 37376, 37376, 37376]" in p.stdout
    (journal,) = [f for f in os.listdir(tmp_path / "logs") if f.endswith(".mbrlog")]
    fl = flightlog.read_flight(str(tmp_path / "logs" / journal))
    assert (fl.steps["phase"] == 1).sum() > 0  # the MPC flew after the takeoff ramp


def test_a_required_height_deck_that_is_missing_stops_before_arming(sim, tmp_path):
    """(Right after a flight: the module's simulated Crazyflie exits after 30 s idle.)"""
    t0 = time.monotonic()
    p = _fly(
        sim, tmp_path, "fly.controller=hover", "fly.flights=1", "hardware.height_sensor=required"
    )
    assert p.returncode == 1, p.stdout[-3000:] + p.stderr[-3000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("fly.py:")]
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]
    for words in ("height_sensor=required", "deck.bcZRanger2 = 0", "deck.bcFlow2 = 0"):
        assert words in lines[0], p.stderr[-3000:]
    # the link was refused before arming and before any flight: no command, no journal
    assert not [r for r in sim.rows() if r[0] >= t0 and any(r[1])], "motors were commanded"
    assert not flightlog.journals(str(tmp_path / "logs"))


DRIFT = ("zrange", "vel_x", "vel_y", "vel_z")


def _drift_checkpoint(sim, tmp_path) -> str:
    """A tiny experiment=hover_drift model trained on two flights flown with a Flow v2 deck (an
    attitude PD on a link logging hover_drift's channels), saved as fly.py reads checkpoints."""
    import jax

    from mbrl_jax.hardware.pd import AttitudePD
    from mbrl_jax.hardware.session import run_flights
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.training.config import TrainConfig, dynamics_spec
    from mbrl_jax.training.fit import fit
    from tests.hardware.conftest import make_cfg, open_link

    cfg = make_cfg(sim, tmp_path / "pd", max_flight_s=1.0)
    with fitted_deck(sim, tmp_path / "deck", "flow2"):
        link = open_link(cfg, channels=DRIFT)
        try:
            run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 2, link=link, verbose=False)
        finally:
            link.close()
    data = flightlog.load_flights(cfg.log_dir)
    for c in DRIFT[1:]:  # the hardware flights' rows carry the velocity channels
        assert np.isfinite(getattr(data, c)).mean() > 0.9, c
    assert np.abs(data.vel_z).max() > 0.1
    over = ["hardware=sim_udp", "experiment=hover_drift", "model.num_members=2",
            "model.hidden=[32,32]"]  # fmt: skip
    model_cfg = freeze(compose(over, config_name="fly")).model
    assert model_cfg.extra_channels == DRIFT
    model = make_dynamics(dynamics_spec(model_cfg))
    train = TrainConfig(epochs=3, progress=False)
    fitted = fit(model, data, train, jax.random.key(0))
    # no row lacked a channel's reading (a gap would show as 'no_vel_x', ...): the PD's repeated
    # commands are what the pruning removes (dropped_packets)
    assert not [k for k in fitted.prune_removed if k.startswith("no_")], fitted.prune_removed
    assert fitted.num_train > 10
    path = str(tmp_path / "ck")
    with CheckpointManager(path) as mngr:
        mngr.save_result(0, fitted, train)
    return path


def test_flies_a_hover_drift_model_with_a_flow_deck_and_stops_the_motors(sim, tmp_path):
    """experiment=hover_drift's model (``[zrange, vel_x, vel_y, vel_z]``) trained on hardware
    flights: fly.py flies it against the simulated Crazyflie carrying a Flow v2 deck, the
    controller observing the link's velocity estimate, and the motors are off at the end.
    (Right after a flight: the module's simulated Crazyflie exits after 30 s idle; the training
    between the flights and fly.py is one such gap, fly.py's start another.)"""
    ck = _drift_checkpoint(sim, tmp_path)
    mppi = ["planner=mppi", "planner.iterations=1", *TINY[3:]]
    with fitted_deck(sim, tmp_path / "deck2", "flow2"):
        p = _fly(sim, tmp_path, "experiment=hover_drift", f"fly.checkpoint={ck}", "fly.flights=1",
                 *mppi)  # fmt: skip
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "height channel ON: deck.bcFlow2 found" in p.stdout
    assert (
        "velocity channels ON: kalman.statePX/PY/PZ logged every 10 ms (deck.bcFlow2, "
        "stabilizer.estimator = 2)" in p.stdout
    ), p.stdout[-3000:]
    (journal,) = flightlog.journals(str(tmp_path / "logs"))
    fl = flightlog.read_flight(journal)
    st = fl.steps
    assert fl.header["velocity_on"] is True and fl.stop["velocity_on"] is True
    assert (st["phase"] == 1).sum() > 0  # the MPC flew after the takeoff ramp
    vel = np.stack([st["vel_x"], st["vel_y"], st["vel_z"]], -1)
    assert np.isfinite(vel).all() and np.isfinite(st["zrange"]).all()
    rows = sim.rows()
    t_stop = fl.stop["t_stop"]
    assert rows[-1][1] == (0, 0, 0, 0), "motors still commanded"
    assert zero_since(rows, fl.stop["t_trigger"]) - t_stop < 0.1
    ds = ds_lib.load(os.path.splitext(journal)[0] + ".npz")  # the export trains a drift model
    assert len(ds) > 0 and np.isfinite(ds.vel_x).mean() > 0.9


def test_auto_without_a_height_deck_flies_imu_only_and_says_so(learned):
    tmp, p = learned
    assert "height_sensor=auto" in p.stdout
    assert "height channel OFF (no height deck found): IMU only" in p.stdout
    for path in flightlog.journals(str(tmp / "logs")):
        fl = flightlog.read_flight(path)
        assert fl.stop["height_on"] is False and np.all(np.isnan(fl.steps["zrange"]))
