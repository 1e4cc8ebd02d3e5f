"""Hover with a trained model: random-action flights -> a tiny ensemble -> MPC flight, all
through cflib and the simulated Crazyflie (the wiring, not the model's quality)."""

import jax
import numpy as np

from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.pd import RandomActions
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import FLIGHT_ENDINGS, run_flights
from tests.hardware.conftest import make_cfg, open_link, set_faults


def test_fly_mpc_with_a_model_trained_on_logged_flights(sim, tmp_path):
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.planning.config import CostConfig, RandomShooterConfig
    from mbrl_jax.planning.controller import MPCController
    from mbrl_jax.training.config import ModelConfig, TrainConfig, dynamics_spec
    from mbrl_jax.training.fit import fit

    cfg = make_cfg(sim, tmp_path, max_flight_s=1.5, sigma=3000.0)
    link = open_link(cfg)
    try:
        set_faults(link)
        rand = RandomActions(cfg.equilibrium_pwm, cfg.sigma, np.random.default_rng(0))
        # random actions tip over a few tenths of a second after the takeoff burst
        random_flights = run_flights(cfg, rand, 12, link=link, verbose=False)
        data = flightlog.load_flights(cfg.log_dir)
        model = make_dynamics(dynamics_spec(ModelConfig(num_members=2, hidden=[32, 32])))
        fitted = fit(model, data, TrainConfig(epochs=5, progress=False), jax.random.key(0))
        planner = RandomShooterConfig(
            num_samples=256, horizon=5, p_eq=cfg.equilibrium_pwm, sigma=cfg.sigma
        )
        ctrl = MPCController(model, fitted.params, fitted.normalizer, planner, CostConfig())
        (result,) = run_flights(cfg, ctrl, 1, link=link)
    finally:
        link.close()
    assert all(r.reason in FLIGHT_ENDINGS for r in random_flights)
    assert len(data) > 100
    assert result.reason in (StopReason.COMPLETED, StopReason.ANGLE_LIMIT), result.message
    fl = flightlog.read_flight(result.journal)
    # the MPC flew after the takeoff (a 5-epoch model of random flights, handed a body the
    # open-loop burst tilted, tips over within a few steps: its quality is not tested here)
    assert (fl.steps["phase"] == 1).sum() >= 1
    assert ctrl.trace_count == 1  # compiled once, before the flight
