"""MPPI against a numpy re-implementation: softmin weights, filtered noise, sample 0, the shift.

The reference draws the same standard-normal numbers (the planner's key splits, ``jax.random``)
and does everything else in float64 numpy from the equations of ``mbrl_jax/planning/mppi.py``'s
docstring (Williams et al. 2017; PDDM's filter, Nagabandi et al. 2019).
"""

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.planning.base import PlannerState
from mbrl_jax.planning.config import MPPIConfig
from mbrl_jax.planning.mppi import filtered_noise, make_mppi

N, T, A = 64, 5, 4
TARGET = 36000.0 + 1500.0 * np.sin(np.arange(T * A).reshape(T, A))


def score(problem, actions, key):
    """``[N, T, A] -> [N]``: squared distance to ``TARGET`` (in 1e6 PWM²)."""
    del problem, key
    return jnp.sum((actions - TARGET) ** 2, axis=(1, 2)) / 1e6


def np_filter(u, beta):
    out, prev = np.zeros_like(u), np.zeros_like(u[:, 0])
    for t in range(u.shape[1]):
        prev = beta * u[:, t] + (1.0 - beta) * prev
        out[:, t] = prev
    return out


def np_mppi(cfg, mean, key):
    """``(nominal [T, A], weights of the last iteration [N], candidates [N, T, A])``."""
    p_eq = np.asarray(cfg.p_eq, np.float64)
    nominal = np.concatenate([np.asarray(mean, np.float64)[1:], p_eq[None]], axis=0)  # the shift
    for k in jax.random.split(key, cfg.iterations):
        k_eps, _ = jax.random.split(k)
        u = np.asarray(jax.random.normal(k_eps, (N, T, A)), np.float64)
        eps = np_filter(u, cfg.beta)
        eps[0] = 0.0  # sample 0: the unperturbed nominal
        cand = np.clip(nominal + cfg.sigma * eps, cfg.pwm_min, cfg.pwm_max)
        c = ((cand - TARGET) ** 2).sum(axis=(1, 2)) / 1e6
        w = np.exp(-(c - c.min()) / cfg.temperature)
        w /= w.sum()
        nominal = np.einsum("n,nta->ta", w, cand)
    return nominal, w, cand


def _cfg(**kw):
    base = dict(num_samples=N, horizon=T, iterations=2, temperature=10.0, sigma=2000.0, beta=0.6)
    return MPPIConfig(**{**base, "p_eq": (35000.0, 35500.0, 36000.0, 36500.0), **kw})


def test_filtered_noise_is_the_recursion():
    key = jax.random.key(4)
    u = np.asarray(jax.random.normal(key, (N, T, A)), np.float64)
    for beta in (1.0, 0.7, 0.2):
        got = np.asarray(filtered_noise(key, (N, T, A), beta))
        np.testing.assert_allclose(got, np_filter(u, beta), rtol=1e-5, atol=1e-6)
    # the filter's stationary variance beta / (2 - beta) shows over a long horizon
    long = np.asarray(filtered_noise(jax.random.key(5), (4000, 40, 1), 0.3))[:, 20:]
    assert abs(long.var() - 0.3 / 1.7) < 0.01


def test_plan_matches_numpy_reference():
    cfg = _cfg()
    planner = make_mppi(cfg, score)
    prev = np.asarray(36000.0 + 700.0 * jax.random.normal(jax.random.key(1), (T, A)))
    state = PlannerState(mean=jnp.asarray(prev, jnp.float32), std=jnp.full((T, A), cfg.sigma))
    key = jax.random.key(7)
    new_state, res = jax.jit(planner.plan)(state, None, key)
    nominal, w, cand = np_mppi(cfg, prev, key)
    np.testing.assert_allclose(new_state.mean, nominal, rtol=0, atol=0.05)  # PWM units
    np.testing.assert_allclose(res.sequence, nominal, rtol=0, atol=0.05)
    np.testing.assert_allclose(res.cost, (w * ((cand - TARGET) ** 2).sum((1, 2)) / 1e6).sum(),
                               rtol=1e-4)  # fmt: skip
    assert 0.01 < w.max() < 0.99  # the temperature leaves several samples weighted


def test_the_unperturbed_nominal_is_sample_zero():
    """With the previous plan (shifted) at the target and a cold temperature, sample 0 is the
    best by far and takes all the weight: the plan is exactly the shifted previous plan."""
    cfg = _cfg(iterations=1, temperature=1e-4, p_eq=tuple(TARGET[-1]))
    planner = make_mppi(cfg, score)
    prev = np.concatenate([TARGET[-1:], TARGET[:-1]], axis=0)  # shifts onto TARGET
    state = PlannerState(mean=jnp.asarray(prev, jnp.float32), std=jnp.full((T, A), cfg.sigma))
    new_state, res = jax.jit(planner.plan)(state, None, jax.random.key(3))
    np.testing.assert_allclose(new_state.mean, TARGET, rtol=0, atol=1e-2)
    assert float(res.cost) < 1e-6


def test_softmin_weights_follow_the_temperature():
    """Same draws, two temperatures: the reference's weights concentrate as λ falls, and the
    planner's nominal follows the reference at each (a uniform or argmax weighting fails)."""
    prev = np.full((T, A), 36000.0)
    state = PlannerState(mean=jnp.asarray(prev, jnp.float32), std=jnp.full((T, A), 2000.0))
    key = jax.random.key(11)
    for lam in (1.0, 100.0):
        cfg = _cfg(iterations=1, temperature=lam)
        new_state, _ = jax.jit(make_mppi(cfg, score).plan)(state, None, key)
        nominal, w, _ = np_mppi(cfg, prev, key)
        np.testing.assert_allclose(new_state.mean, nominal, rtol=0, atol=0.05)
        assert (w.max() > 0.3) if lam == 1.0 else (w.max() < 0.2), (lam, w.max())
