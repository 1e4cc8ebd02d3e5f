"""Random shooter, CEM and MPPI: hand-solvable costs, grid and bounds, batching."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.planning.base import batch_planner
from mbrl_jax.planning.config import CEMConfig, MPPIConfig, RandomShooterConfig
from mbrl_jax.planning.random_shooter import make_random_shooter, sample_candidates
from mbrl_jax.planning.registry import PLANNERS, make_model_planner, make_planner
from mbrl_jax.planning.rollout import ModelProblem
from sim.pwm import grid_bounds, quantize

from .conftest import history


def quadratic(target):
    """score(problem, actions [N, T|1, A]) = Σ_t Σ_j (a_tj - target_tj)² / 1e6; target [T, A]."""

    def score(problem, actions, key):
        del problem, key
        return jnp.sum((actions - target) ** 2, axis=(1, 2)) / 1e6

    return score


def test_random_shooter_finds_hand_solved_argmin():
    # σ = 256: three grid points per motor (81 candidates in all), N = 2000 draws cover them all.
    cfg = RandomShooterConfig(num_samples=2000, horizon=3, sigma=256.0, p_eq=(36352.0,) * 4)
    target = jnp.array([36096.0, 36608.0, 36352.0, 36608.0])  # grid points, each p_eq ± 256 or 0
    rs = make_random_shooter(cfg, quadratic(jnp.broadcast_to(target, (3, 4))))
    _, res = jax.jit(rs.plan)(rs.init(), None, jax.random.key(0))
    np.testing.assert_array_equal(res.action, target)
    assert float(res.cost) == pytest.approx(0.0, abs=1e-9)


def test_random_shooter_is_argmin_of_model_costs(small):
    model, params, norm = small
    cfg = RandomShooterConfig(num_samples=300, horizon=4)
    planner, rollout = make_model_planner(model, cfg)
    states, past = history(model.spec)
    problem = ModelProblem(params, norm, states, past)
    key = jax.random.key(5)
    _, res = jax.jit(planner.plan)(planner.init(), problem, key)
    k_sample, k_roll = jax.random.split(key)
    cand = sample_candidates(k_sample, cfg)
    costs = np.asarray(jax.jit(rollout.score)(problem, cand[:, None], k_roll))
    np.testing.assert_array_equal(res.action, cand[np.argmin(costs)])
    assert float(res.cost) == pytest.approx(costs.min(), rel=1e-5)


def test_candidates_on_grid_inside_bounds():
    cfg = RandomShooterConfig(
        num_samples=20000, sigma=20000.0, p_eq=(30000.0, 36000.0, 50000.0, 60000.0)
    )
    cand = np.asarray(sample_candidates(jax.random.key(1), cfg))
    assert cand.shape == (20000, 4)
    np.testing.assert_array_equal(cand % 256, 0)
    assert cand.min() >= cfg.pwm_min and cand.max() <= cfg.pwm_max
    p_eq = np.asarray(cfg.p_eq)
    assert np.all(cand >= np.minimum(p_eq - cfg.sigma - 256, cfg.pwm_max))
    assert np.all(cand <= p_eq + cfg.sigma)
    # uniform over the box's grid points: both ends are reached for the unclipped motor 2
    lo, hi = np.ceil((36000 - 20000) / 256) * 256, np.floor((36000 + 20000) / 256) * 256
    assert cand[:, 1].min() == max(lo, 20224) and cand[:, 1].max() == hi
    q = np.asarray(quantize(jnp.array([19000.0, 36300.0, 70000.0]), 20000, 65535))
    np.testing.assert_array_equal(q, [20224.0, 36096.0, 65280.0])  # floored, as the firmware
    assert grid_bounds(20000, 65535) == (79, 255)


def test_cem_beats_random_shooting_at_equal_samples():
    # a time-varying optimum: constant candidates cannot follow it, refitted sequences can
    t = jnp.arange(6.0)[:, None]
    target = 36352.0 + 4000.0 * jnp.sin(t + jnp.arange(4.0)) + 0.0 * t
    score = quadratic(target)
    rs = make_random_shooter(RandomShooterConfig(num_samples=1000, horizon=6), score)
    cem = make_planner(CEMConfig(num_samples=200, iterations=5, num_elites=20, horizon=6), score)
    rs_costs, cem_costs = [], []
    for seed in range(3):
        key = jax.random.key(seed)
        rs_costs.append(float(jax.jit(rs.plan)(rs.init(), None, key)[1].cost))
        cem_costs.append(float(jax.jit(cem.plan)(cem.init(), None, key)[1].cost))
    assert max(cem_costs) < 0.5 * min(rs_costs), (cem_costs, rs_costs)


def test_mppi_and_cem_warm_start_improves():
    target = jnp.broadcast_to(jnp.array([30000.0, 40000.0, 35000.0, 38000.0]), (6, 4))
    score = quadratic(target)
    for cfg in (MPPIConfig(num_samples=200, horizon=6), CEMConfig(num_samples=200, horizon=6)):
        planner = make_planner(cfg, score)
        plan = jax.jit(planner.plan)
        state = planner.init()
        costs = []
        for i in range(4):
            state, res = plan(state, None, jax.random.key(i))
            costs.append(float(score(None, res.sequence[None], None)[0]))
        assert costs[-1] < costs[0], (cfg.name, costs)
        np.testing.assert_array_equal(np.asarray(res.action) % 256, 0)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_batched_plan_equals_per_state(small, name):
    model, params, norm = small
    base = {"random_shooter": RandomShooterConfig, "cem": CEMConfig, "mppi": MPPIConfig}[name]
    cfg = dataclasses.replace(base(), num_samples=64, horizon=3)
    if name != "random_shooter":
        cfg = dataclasses.replace(cfg, iterations=2, **({"num_elites": 8} if name == "cem" else {}))
    planner, _ = make_model_planner(model, cfg)
    b = 3
    hs = [history(model.spec, seed=10 + i) for i in range(b)]
    keys = jax.random.split(jax.random.key(0), b)
    bp = batch_planner(planner)
    problem = ModelProblem(
        params, norm, jnp.stack([h[0] for h in hs]), jnp.stack([h[1] for h in hs])
    )
    _, res_b = jax.jit(bp.plan)(bp.init(b), problem, keys)
    plan = jax.jit(planner.plan)
    for i in range(b):
        _, res = plan(planner.init(), ModelProblem(params, norm, *hs[i]), keys[i])
        np.testing.assert_allclose(res_b.action[i], res.action, rtol=1e-6)
        np.testing.assert_allclose(res_b.cost[i], res.cost, rtol=1e-4)


def test_unknown_planner_lists_known():
    with pytest.raises(ValueError, match="random_shooter"):
        make_planner(dataclasses.replace(CEMConfig(), name="ilqr"), quadratic(jnp.zeros((12, 4))))


def test_mppi_collective_noise_in_the_mixer_basis():
    from mbrl_jax.planning.mppi import MIXER, make_mppi, perturbation

    np.testing.assert_allclose(MIXER @ MIXER.T, np.eye(4), atol=1e-6)  # orthonormal rows
    eps = jax.random.normal(jax.random.key(0), (40000, 1, 4))
    base = MPPIConfig(sigma=1000.0)
    # the default: iid motor noise; collective_sigma == sigma: the same distribution
    for cfg in (base, dataclasses.replace(base, collective_sigma=1000.0)):
        cov = np.cov(np.asarray(perturbation(cfg, eps))[:, 0].T)
        np.testing.assert_allclose(cov, 1e6 * np.eye(4), atol=3e4)
    big = np.asarray(perturbation(dataclasses.replace(base, collective_sigma=3000.0), eps))[:, 0]
    collective = big.mean(axis=1)  # the motors' common part: 3000 / 2 std
    assert abs(collective.std() - 1500.0) < 30.0
    diff = big - collective[:, None]  # what is left is the three torques' 1000 each
    np.testing.assert_allclose(diff.std(axis=0), 1000.0 * np.sqrt(3) / 2, rtol=0.03)
    with pytest.raises(ValueError, match="collective_sigma needs 4 motors"):
        make_mppi(dataclasses.replace(base, collective_sigma=1.0), lambda *a: None, action_dim=2)


def test_mppi_collective_sigma_is_validated():
    from mbrl_jax.config import ConfigError, compose, freeze

    cfg = freeze(compose(["planner=mppi", "planner.collective_sigma=6000"]))
    assert cfg.planner.collective_sigma == 6000.0
    with pytest.raises(ConfigError, match="planner.collective_sigma"):
        freeze(compose(["planner=mppi", "planner.collective_sigma=-1"]))


@pytest.mark.parametrize(
    "cfg",
    [
        RandomShooterConfig(num_samples=2000, horizon=3, sigma=12000.0),
        CEMConfig(num_samples=300, horizon=3, sigma=6000.0, iterations=4, num_elites=30),
        MPPIConfig(num_samples=300, horizon=3, sigma=6000.0, iterations=4),
    ],
    ids=["random_shooter", "cem", "mppi"],
)
def test_data_box_keeps_every_planner_inside_the_models_training_range(cfg):
    """``data_box``: a cost that pays for high PWMs drives each planner to ``pwm_max`` (off),
    or to the top of the normaliser's action interval, scaled about its centre (1 and 1.5); the
    floor of a cost that pays for low PWMs likewise."""
    from mbrl_jax.models.dynamics import Normalizer

    low = jnp.array([30000.0, 31000.0, 32000.0, 33000.0])
    high = jnp.array([40000.0, 41000.0, 42000.0, 43000.0])
    z = jnp.zeros(9)
    norm = Normalizer(z, z + 1, low, high, z, z + 1)
    problem = ModelProblem(None, norm, None, None)
    for sign in (1.0, -1.0):  # +: the higher the better; -: the lower
        score = lambda problem, a, key, sign=sign: -sign * jnp.sum(a, axis=(1, 2))  # noqa: E731
        for k in (0.0, 1.0, 1.5):
            c = dataclasses.replace(cfg, data_box=k, p_eq=(36000.0,) * 4)
            planner = make_planner(c, score)
            state = planner.init()
            for i in range(3):  # warm starts walk MPPI's and CEM's nominal to the bound
                state, res = jax.jit(planner.plan)(state, problem, jax.random.key(i))
            a = np.asarray(res.sequence[0])
            mid, half = (low + high) / 2, max(k, 1.5) * (high - low) / 2
            edge = np.asarray(mid + sign * half)
            if k == 0:  # off: the planner goes past the widest box
                assert np.any(sign * (a - edge) > 1000.0), (k, sign, a, edge)
                continue
            edge = np.asarray(mid + sign * k * (high - low) / 2)
            assert np.all(sign * (a - edge) <= 1e-3), (k, sign, a, edge)  # never beyond it
            assert np.all(np.abs(a - edge) < 2500.0), (k, sign, a, edge)  # and driven to it


def test_data_box_is_validated():
    from mbrl_jax.config import ConfigError, compose, freeze

    assert freeze(compose(["planner.data_box=1.2"])).planner.data_box == 1.2
    with pytest.raises(ConfigError, match="planner.data_box"):
        freeze(compose(["planner=mppi", "planner.data_box=-1"]))
