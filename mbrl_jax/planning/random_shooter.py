"""The paper's random shooter (Lambert et al. 2019, sec. V).

Each plan draws N candidate PWM vectors, constant over the horizon: motor ``j`` of every candidate
is uniform on the 256-grid points inside ``[p_eq_j - σ, p_eq_j + σ]`` and the valid PWM range
(:func:`sim.pwm.sample`). The candidate of least predicted cost is applied. The
candidates go to the score function as ``[N, 1, A]`` so the rollout can hoist their action block.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mbrl_jax.planning.base import (
    Planner,
    PlannerState,
    finish,
    initial_state,
    p_eq_array,
    search_bounds,
)
from mbrl_jax.planning.config import RandomShooterConfig
from sim import pwm


def sample_candidates(key: jax.Array, cfg: RandomShooterConfig, action_dim: int = 4) -> jax.Array:
    """``[N, A]`` PWMs on the 256 grid, each uniform over the grid points of its motor's box
    ``[p_eq_j - σ, p_eq_j + σ]`` inside ``[pwm_min, pwm_max]`` (:func:`sim.pwm.sampling_box`)."""
    shape = (cfg.num_samples, action_dim)
    return pwm.sample(key, p_eq_array(cfg, action_dim), cfg.sigma, shape, cfg.pwm_min, cfg.pwm_max)


def make_random_shooter(cfg: RandomShooterConfig, score, action_dim: int = 4) -> Planner:
    """Builds the random shooter over ``score(problem, actions [N, 1, A], key) -> [N]``.

    Returns:
      :class:`~mbrl_jax.planning.base.Planner`; ``plan`` returns the argmin candidate, its cost,
      and keeps it (repeated ``[T, A]``) as the state's ``mean`` for inspection.
    """

    def init() -> PlannerState:
        return initial_state(cfg, action_dim)

    def plan(state: PlannerState, problem, key: jax.Array):
        k_sample, k_roll = jax.random.split(key)
        cand = sample_candidates(k_sample, cfg, action_dim)
        if cfg.data_box > 0:  # the model's training range (base.search_bounds)
            cand = jnp.clip(cand, *search_bounds(cfg, problem))
        costs = jnp.nan_to_num(score(problem, cand[:, None, :], k_roll), nan=jnp.inf)
        best = jnp.argmin(costs)
        seq = jnp.broadcast_to(cand[best], state.mean.shape)
        return finish(cfg, state._replace(mean=seq), seq, costs[best])

    return Planner(init=init, plan=plan, config=cfg)
