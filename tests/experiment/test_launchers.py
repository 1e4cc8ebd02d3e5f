"""Hydra launchers and the control-rate configs, through the real ``scripts/learn.py``.

``local_parallel`` (joblib) is run by ``test_learn``'s multirun over two control rates; the
Slurm launcher is only composed (``--cfg hydra``, which hydra does not combine with ``-m``: no
cluster here); the 75 and 100 Hz control configs compose, validate, and fly one control step of
the experiment's batched flights with the MPC.
"""

from __future__ import annotations

import subprocess
import sys

import jax
import numpy as np
import pytest
import yaml

from mbrl_jax.config import compose, freeze
from tests.experiment.test_learn import ENV, LEARN


def test_slurm_launcher_composes(tmp_path):
    p = subprocess.run(
        [sys.executable, LEARN, "hydra/launcher=slurm", "control=100hz",
         "hydra.launcher.partition=gpu", "--cfg", "hydra"],
        cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    launcher = yaml.safe_load(p.stdout)["hydra"]["launcher"]
    assert (
        launcher["_target_"]
        == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    )  # noqa: E501
    assert (launcher["gpus_per_node"], launcher["cpus_per_task"]) == (1, 8)
    assert launcher["partition"] == "gpu" and launcher["timeout_min"] == 60
    assert not (tmp_path / "multirun").exists()  # composed only, nothing submitted or run


@pytest.mark.parametrize("control,hz,horizon", [("75hz", 75.0, 9), ("100hz", 100.0, 6)])
def test_control_config_composes_and_flies_one_step(control, hz, horizon):
    from mbrl_jax.experiment.collectors import identity_normalizer
    from mbrl_jax.experiment.flights import fly, mpc_flight_policy
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.planning.base import p_eq_array
    from mbrl_jax.planning.controller import make_policy
    from mbrl_jax.training.config import dynamics_spec
    from sim.episode import takeoff_schedule
    from sim.fast_env import make_env

    cfg = freeze(compose([f"control={control}", "experiment=tiny", "planner.num_samples=16"]))
    assert (cfg.control.hz, cfg.planner.horizon) == (hz, horizon)
    assert cfg.sim.physics_hz % hz == 0
    env = make_env(cfg.sim, cfg.control.hz)
    model = make_dynamics(dynamics_spec(cfg.model))
    params = model.init(jax.random.key(0))
    norm = identity_normalizer(model.spec)
    policy = make_policy(model, params, norm, cfg.planner, cfg.cost)
    ramp = takeoff_schedule(cfg.takeoff, np.asarray(p_eq_array(cfg.planner)), cfg.control.hz)
    assert len(ramp) == round(cfg.takeoff.duration_s * hz)
    traj = fly(env, mpc_flight_policy(policy), policy.init(2, params, norm), jax.random.key(1),
               2, 1, ramp, chunk=1)  # fmt: skip
    assert np.asarray(traj.obs).shape[:2] == (1, 2)  # one control step of both flights
    assert np.isfinite(np.asarray(traj.obs)).all() and np.asarray(traj.valid).all()
    # one step of the takeoff: still on the floor, so no airborne time yet
    np.testing.assert_array_equal(np.asarray(traj.flight_time), 0.0)
    np.testing.assert_array_equal(np.asarray(traj.actions[0]), np.stack([ramp[0]] * 2))
