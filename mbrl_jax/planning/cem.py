"""Cross-entropy method over time-varying PWM sequences (Botev et al. 2013; PETS, Chua et al. 2018).

Each plan starts from the previous solution shifted by one step (the last step refilled with
``p_eq``) and the initial ``σ``; every iteration samples ``N`` sequences ``[T, A]`` from the
diagonal Gaussian, clips them to the PWM range, scores them, and refits the Gaussian to the
``num_elites`` best with smoothing ``alpha``. The iterations run in one ``lax.scan`` inside the
jit. The previous solution is always one of the candidates (sample 0 of iteration 0), so a plan
is never worse than the shifted warm start under the model.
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
    shift_sequence,
)
from mbrl_jax.planning.config import CEMConfig


def make_cem(cfg: CEMConfig, score, action_dim: int = 4) -> Planner:
    """Builds CEM over ``score(problem, actions [N, T, A], key) -> [N]``.

    Returns:
      :class:`~mbrl_jax.planning.base.Planner`; ``plan`` returns the best sample seen (or the final
      elite mean with ``return_mean_elites``); the state keeps the final elite mean.
    """
    if not 1 <= cfg.num_elites <= cfg.num_samples:
        raise ValueError(f"num_elites must be in [1, num_samples], got {cfg.num_elites}")
    t_len, n, k_el = cfg.horizon, cfg.num_samples, cfg.num_elites

    def init() -> PlannerState:
        return initial_state(cfg, action_dim)

    def plan(state: PlannerState, problem, key: jax.Array):
        p_eq = p_eq_array(cfg, action_dim)
        mean = shift_sequence(state.mean, p_eq)
        std = jnp.full_like(mean, float(cfg.sigma))
        lo, hi = search_bounds(cfg, problem)

        def iteration(carry, xs):
            mean, std, best_seq, best_cost = carry
            i, k = xs
            k_eps, k_roll = jax.random.split(k)
            eps = jax.random.normal(k_eps, (n, t_len, action_dim))
            eps = eps.at[0].multiply(jnp.where(i == 0, 0.0, 1.0))
            cand = jnp.clip(mean + std * eps, lo, hi)
            costs = jnp.nan_to_num(score(problem, cand, k_roll), nan=jnp.inf)
            neg, idx = jax.lax.top_k(-costs, k_el)
            elites = cand[idx]
            mean = cfg.alpha * mean + (1.0 - cfg.alpha) * elites.mean(0)
            std = cfg.alpha * std + (1.0 - cfg.alpha) * elites.std(0)
            std = jnp.maximum(std, cfg.min_sigma)
            better = -neg[0] < best_cost
            best_seq = jnp.where(better, elites[0], best_seq)
            best_cost = jnp.where(better, -neg[0], best_cost)
            return (mean, std, best_seq, best_cost), None

        keys = jax.random.split(key, cfg.iterations)
        carry = (mean, std, mean, jnp.asarray(jnp.inf, jnp.float32))
        carry, _ = jax.lax.scan(iteration, carry, (jnp.arange(cfg.iterations), keys))
        mean, std, best_seq, best_cost = carry
        seq = mean if cfg.return_mean_elites else best_seq
        return finish(cfg, PlannerState(mean=mean, std=std), seq, best_cost)

    return Planner(init=init, plan=plan, config=cfg)
