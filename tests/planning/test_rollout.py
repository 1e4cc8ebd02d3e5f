"""Rollout: the offset of a ModelProblem is added to every predicted step; the one-step predict."""

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.planning.config import CostConfig
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.rollout import ModelProblem, make_rollout

from .conftest import build, history

COST = make_cost(CostConfig())


def _setup(horizon: int):
    model, params, norm = build()
    states, past = history(model.spec)
    rollout = make_rollout(model, COST, horizon)
    actions = 36000.0 + 1500.0 * jax.random.normal(jax.random.key(3), (6, horizon, 4))
    return model, rollout, ModelProblem(params, norm, states, past), actions


def test_zero_offset_is_bit_identical_to_none():
    _, rollout, problem, actions = _setup(4)
    zero = problem._replace(offset=jnp.zeros(9))
    key = jax.random.key(0)
    np.testing.assert_array_equal(
        rollout.score(problem, actions, key), rollout.score(zero, actions, key)
    )
    np.testing.assert_array_equal(
        rollout.trajectories(problem, actions, key), rollout.trajectories(zero, actions, key)
    )


def test_offset_is_added_to_every_predicted_step():
    model, rollout, problem, actions = _setup(3)
    d = jnp.asarray([0.5, -1.0, 2.0, 3.0, -4.0, 0.25, 10.0, -20.0, 5.0])
    key = jax.random.key(0)
    base = rollout.trajectories(problem, actions, key)  # [E, N, T, S]
    shifted = rollout.trajectories(problem._replace(offset=d), actions, key)
    # the first step is the model's prediction plus d exactly
    np.testing.assert_allclose(shifted[:, :, 0] - base[:, :, 0], np.broadcast_to(d, (3, 6, 9)),
                               atol=1e-3)  # fmt: skip
    # later steps are the model run on the shifted states, plus d: rebuild step 2 by hand
    e = model.spec.num_members
    st = jnp.concatenate([shifted[:, :, 0, None], jnp.broadcast_to(problem.states[None, None],
                          (e, 6, *problem.states.shape))[:, :, :-1]], axis=2)  # fmt: skip
    acts = jnp.concatenate(
        [actions[:, 1::-1], jnp.broadcast_to(problem.past_actions[:2], (6, 2, 4))], 1
    )
    acts = jnp.broadcast_to(acts[None], (e, 6, 4, 4))
    mean, _ = model.predict(problem.params, problem.norm, st, acts, per_member=True)
    np.testing.assert_allclose(shifted[:, :, 1], mean + d, rtol=1e-4, atol=1e-3)


def test_predict_is_the_ensemble_mean_one_step():
    model, rollout, problem, _ = _setup(2)
    a = jnp.asarray([36000.0, 37000.0, 35000.0, 36500.0])
    acts = jnp.concatenate([a[None], problem.past_actions], axis=0)
    mean, _ = model.predict(problem.params, problem.norm, problem.states, acts)
    got = rollout.predict(problem._replace(offset=jnp.ones(9)), a)  # the offset is not added
    np.testing.assert_allclose(got, mean.mean(0), rtol=1e-4, atol=1e-3)
    prepared = problem._replace(params=rollout.prepare(problem.params, problem.norm))
    np.testing.assert_allclose(rollout.predict(prepared, a), got, rtol=1e-6, atol=1e-5)
