"""``scripts/fly.py``'s config: the root config through ``conf/fly.yaml``, composed in-process,
and the one-line config errors fly.py stops with before it opens a link (no flight: these run
with the compute tests; the flights are in ``tests/hardware/test_fly_script.py``)."""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from mbrl_jax.config import compose, freeze
from mbrl_jax.hardware.config import AUTHORS_EQUILIBRIUM_PWM
from mbrl_jax.hardware.sim_server import SIM_EQUILIBRIUM_PWM
from tests.conftest import ROOT, fly_command

# a loopback URI nobody listens on: an attempt to connect would take 5 s and say so
SILENT_URI = "udp://127.0.0.1:9"


def _fly(tmp_path, *overrides):
    cmd, env = fly_command(SILENT_URI, tmp_path, *overrides)
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


RANGE_ERRORS = [
    ("planner.horizon=0", "planner.horizon=0: must be >= 1"),
    ("fly.flights=0", "fly.flights=0: must be >= 1"),
    ("fly.controller=lqr", "fly.controller='lqr': must be in"),
    ("hardware.control_hz=25", "hardware.control_hz=25.0: must be control.hz (50)"),
    ("hardware.height_sensor=maybe", "hardware.height_sensor: 'maybe'"),
]


@pytest.mark.parametrize("override,words", RANGE_ERRORS)
def test_an_out_of_range_value_of_every_group_is_a_config_error(override, words):
    """What fly.py checks first (``freeze`` of the composed config): a range error of
    each group is one ValueError naming the key and the rule."""
    with pytest.raises(ValueError) as e:
        freeze(compose(["hardware=sim_udp", override], config_name="fly"))
    assert words in str(e.value) and "\n" not in str(e.value).strip()


def test_fly_py_stops_on_a_config_error_with_one_line_before_any_work(tmp_path):
    """fly.py prints a range error as one line and exits 2 before the link is opened (the URI
    here answers nothing: an attempt to connect would take 5 s and say so)."""
    override, words = RANGE_ERRORS[3]
    t0 = time.monotonic()
    p = _fly(tmp_path, override)
    assert p.returncode == 2, p.stdout[-3000:] + p.stderr[-3000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("fly.py:")]
    assert len(lines) == 1 and lines[0].startswith("fly.py: config error: "), p.stderr[-3000:]
    assert words in lines[0] and "Traceback" not in p.stderr
    assert "udp://" not in p.stdout and not os.path.isdir(tmp_path / "logs")
    assert time.monotonic() - t0 < 60


# ---- the config, composed in-process ----------------------------------------------------------
@pytest.mark.parametrize("planner", ["random_shooter", "cem", "mppi"])
def test_every_planner_is_centred_on_the_robots_equilibrium(planner):
    """``conf/fly.yaml`` flies the vehicle named like the hardware link: the planner's, the
    cost's and the hardware's p_eq are ``vehicle.equilibrium_pwm`` and the planner's sigma is
    ``vehicle.sigma``, interpolated (nothing is replaced at run time); ``vehicle=`` picks
    another."""
    over = ["hardware=sim_udp", f"planner={planner}", "vehicle.sigma=3000"]
    cfg = freeze(compose(over, config_name="fly"))
    assert cfg.vehicle.name == "sim_udp" and cfg.vehicle.equilibrium_pwm == SIM_EQUILIBRIUM_PWM
    assert cfg.planner.name == planner and cfg.planner.sigma == cfg.hardware.sigma == 3000.0
    assert cfg.planner.p_eq == cfg.cost.p_eq == cfg.hardware.equilibrium_pwm == (37376.0,) * 4
    real = freeze(compose([f"planner={planner}"], config_name="fly"))
    assert real.vehicle.name == "crazyflie"
    assert real.planner.p_eq == real.cost.p_eq == AUTHORS_EQUILIBRIUM_PWM
    assert real.planner.sigma == real.hardware.sigma == 5000.0
    assert (real.hardware.pwm_min, real.hardware.pwm_max) == (0.0, 60000.0)
    mine = freeze(compose(["hardware=sim_udp", "vehicle=crazyflie"], config_name="fly"))
    assert mine.hardware.uri.startswith("udp://")
    assert mine.hardware.equilibrium_pwm == mine.planner.p_eq == AUTHORS_EQUILIBRIUM_PWM


def test_fly_config_is_the_root_config_at_the_papers_sizes():
    """The groups of ``scripts/learn.py``; the paper's model and planner sizes; the hardware's
    rate follows ``control``; learn.py's simulated robot keeps its own action box."""
    cfg = freeze(compose([], config_name="fly"))
    assert (cfg.model.num_members, cfg.model.hidden, cfg.planner.num_samples) == (
        5, (250, 250), 5000,
    )  # fmt: skip
    assert (cfg.experiment.num_rollouts, cfg.experiment.flights_per_rollout) == (12, 10)
    assert cfg.fly.controller == "auto" and cfg.hardware.control_hz == cfg.control.hz == 50.0
    slow = freeze(compose(["control=25hz"], config_name="fly"))
    assert slow.hardware.control_hz == 25.0 and slow.planner.horizon == 12
    sim = freeze(compose([]))
    assert sim.planner.p_eq == sim.cost.p_eq == (36344.1,) * 4 and sim.planner.sigma == 5000.0


@pytest.mark.parametrize("what", ["missing", "foreign"])
def test_a_missing_or_foreign_checkpoint_is_a_config_error_before_takeoff(tmp_path, what):
    path = tmp_path / "ck"
    if what == "foreign":
        (path / "0").mkdir(parents=True)
        (path / "0" / "weights.txt").write_text("not an orbax checkpoint")
    p = _fly(tmp_path, f"fly.checkpoint={path}", "fly.flights=1")
    assert p.returncode == 2, p.stdout[-3000:] + p.stderr[-3000:]
    assert "fly.py: config error:" in p.stderr and "Traceback" not in p.stderr
    assert ("no such checkpoint directory" if what == "missing" else str(path)) in p.stderr
    assert not os.path.isdir(tmp_path / "logs") or not os.listdir(tmp_path / "logs")
