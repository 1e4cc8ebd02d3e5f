"""The paper's random shooter (Lambert et al. 2019, sec. V).

Each plan draws N candidate PWM vectors, constant over the horizon: motor ``j`` of every candidate
is uniform on the 256-grid points inside ``[p_eq_j - σ, p_eq_j + σ]``, clipped to the valid PWM
range (the clip keeps them on the grid). The candidate of least predicted cost is applied. The
candidates go to the score function as ``[N, 1, A]`` so the rollout can hoist their action block.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp

from mbrl_jax.planning.base import (
    Planner,
    PlannerState,
    finish,
    grid_bounds,
    initial_state,
    p_eq_array,
)
from mbrl_jax.planning.config import PWM_GRID, RandomShooterConfig


def sample_candidates(key: jax.Array, cfg: RandomShooterConfig, action_dim: int = 4) -> jax.Array:
    """``[N, A]`` PWMs on the 256 grid, uniform over the grid points of the sampling box.

    Each motor's box ``[p_eq_j - σ, p_eq_j + σ]`` is first intersected with the grid, then every
    draw is clipped into ``[pwm_min, pwm_max]`` (rounded inwards to grid points).
    """
    p_eq = p_eq_array(cfg, action_dim)
    lo = jnp.ceil((p_eq - cfg.sigma) / PWM_GRID).astype(jnp.int32)
    hi = jnp.floor((p_eq + cfg.sigma) / PWM_GRID).astype(jnp.int32)
    hi = jnp.maximum(hi, lo)
    k = jax.random.randint(key, (cfg.num_samples, action_dim), lo, hi + 1)
    g_lo, g_hi = grid_bounds(cfg.pwm_min, cfg.pwm_max)
    return (jnp.clip(k, g_lo, g_hi) * PWM_GRID).astype(jnp.float32)


def make_random_shooter(cfg: RandomShooterConfig, score, action_dim: int = 4) -> Planner:
    """Builds the random shooter over ``score(problem, actions [N, 1, A], key) -> [N]``.

    Returns:
      :class:`~mbrl_jax.planning.base.Planner`; ``plan`` returns the argmin candidate, its cost,
      and keeps it (repeated ``[T, A]``) as the state's ``mean`` for inspection.
    """
    cfg = copy.deepcopy(cfg)  # a snapshot: later edits of the caller's config change nothing

    def init() -> PlannerState:
        return initial_state(cfg, action_dim)

    def plan(state: PlannerState, problem, key: jax.Array):
        k_sample, k_roll = jax.random.split(key)
        cand = sample_candidates(k_sample, cfg, action_dim)
        costs = jnp.nan_to_num(score(problem, cand[:, None, :], k_roll), nan=jnp.inf)
        best = jnp.argmin(costs)
        seq = jnp.broadcast_to(cand[best], state.mean.shape)
        return finish(cfg, state._replace(mean=seq), seq, costs[best])

    return Planner(init=init, plan=plan, config=cfg)
