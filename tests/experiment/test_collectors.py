"""The learning loop's collector interface, on the simulator (the radio's is flown in
``tests/hardware/test_fly_script.py``): what :class:`SimCollector` returns, and what the loop of
:class:`~mbrl_jax.experiment.learn_hover.Experiment` hands a collector."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mbrl_jax.config import compose, freeze
from mbrl_jax.experiment.collectors import SimCollector, identity_normalizer
from mbrl_jax.experiment.learn_hover import Experiment, load_state
from mbrl_jax.models.dynamics import make_dynamics
from mbrl_jax.training import dynamics_spec
from mbrl_jax.training.checkpoint import CheckpointManager
from sim import constants as sim_constants

SMALL = ["experiment=tiny", "experiment.flights_per_rollout=2", "experiment.initial_points=60",
         "experiment.num_rollouts=1", "experiment.plots=false", "sim.max_time_s=1.0",
         "planner.num_samples=16", "train.epochs=2"]  # fmt: skip


@pytest.fixture(scope="module")
def collector():
    cfg = freeze(compose(SMALL))
    model = make_dynamics(dynamics_spec(cfg.model))
    return cfg, model, SimCollector(cfg, model)


def _consistent(got, rollout: int, first_id: int) -> None:
    ids = [f["flight_id"] for f in got.flights]
    assert ids == list(range(first_id, first_id + len(ids)))
    assert {f["rollout"] for f in got.flights} == {rollout}
    assert sum(f["points"] for f in got.flights) == len(got.dataset)
    assert set(np.unique(got.dataset.flight_ids).tolist()) == set(ids)
    assert got.reason_names == sim_constants.REASONS and got.time_cap_s == 1.0
    assert len(got.times_s) == len(got.reasons) == len(got.heights_m)
    assert got.pitch_roll_deg.ndim == 2 and got.pitch_roll_deg.shape[1] == 2


def test_random_rollout_is_the_initial_points_with_ids_from_the_first_flight_id(collector):
    _, _, c = collector
    got = c.collect(None, jax.random.key(3), 0, 7)
    assert len(got.dataset) == 60
    _consistent(got, 0, 7)
    again = c.collect(None, jax.random.key(3), 0, 7)  # the key's randomness only
    assert again.dataset.fingerprint() == got.dataset.fingerprint()


def test_random_rollout_flies_the_explore_profile_to_its_own_cap():
    """``explore`` with the PD and ``max_s``: the random-action flights end at ``max_s``
    airborne (the MPC's flights keep ``sim.max_time_s``), as the hardware's do."""
    ov = ["explore.kp=150", "explore.kd=15", "explore.kd_yaw=10", "explore.collective=1500",
          "explore.max_s=0.3"]  # fmt: skip
    cfg = freeze(compose(SMALL + ov))
    c = SimCollector(cfg, make_dynamics(dynamics_spec(cfg.model)))
    assert c.max_steps_random < c.max_steps
    got = c.collect(None, jax.random.key(3), 0, 0)
    assert len(got.dataset) == 60
    assert max(got.times_s) <= 0.3 + 1e-6 < cfg.sim.max_time_s
    assert got.time_cap_s == pytest.approx(0.3)  # the table's "at cap" of rollout 0: its cap
    assert "time_cap" in {f["reason"] for f in got.flights}


def test_mpc_rollout_flies_the_given_model_for_each_flight(collector):
    cfg, model, c = collector
    params = model.init(jax.random.key(1))
    got = c.collect((params, identity_normalizer(model.spec)), jax.random.key(4), 3, 100)
    assert len(got.flights) == len(got.times_s) == cfg.experiment.flights_per_rollout
    _consistent(got, 3, 100)
    other = c.collect((model.init(jax.random.key(2)), identity_normalizer(model.spec)),
                      jax.random.key(4), 3, 100)  # fmt: skip
    assert other.dataset.fingerprint() != got.dataset.fingerprint()  # the params are flown


class _Recording:
    """A collector: the simulator's, noting what the loop asked for."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []

    def collect(self, model, key, rollout, first_flight_id, progress=None):
        self.calls.append((model, rollout, first_flight_id))
        return self.inner.collect(model, key, rollout, first_flight_id, progress)


def test_the_loop_asks_for_random_flights_then_flies_each_rollouts_previous_model(tmp_path):
    cfg = freeze(compose(SMALL))
    made = []

    def collector(model):
        made.append(_Recording(SimCollector(cfg, model)))
        return made[0]

    exp = Experiment(cfg, str(tmp_path), collector=collector)
    rows = exp.run(progress=False)
    (rec,) = made
    assert [(m is None, r) for m, r, _ in rec.calls] == [(True, 0), (False, 1)]
    first = [f["flight_id"] for f in load_state(str(tmp_path)).flights if f["rollout"] == 0]
    assert rec.calls[0][2] == 0 and rec.calls[1][2] == 1 + max(first)
    params, norm = rec.calls[1][0]
    ck = CheckpointManager(str(tmp_path / "checkpoints"), create=False).restore(0)
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(ck.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(norm.state_mean), np.asarray(ck.normalizer.state_mean))
    assert [r.rollout for r in rows] == [0, 1]
