"""Model-predictive path integral control over time-varying PWM sequences.

The information-theoretic MPPI update (Williams et al. 2017) with the temporally filtered noise
of PDDM (Nagabandi et al. 2019): each iteration perturbs the nominal sequence ``[T, A]`` with
Gaussian noise smoothed along time, ``n_t = β u_t + (1 - β) n_{t-1}``, clips to the PWM range,
scores the ``N`` sequences and replaces the nominal by their softmin-weighted mean
``Σ_i w_i a_i``, ``w ∝ exp(-(c_i - min c) / λ)``. The nominal is warm-started from the previous
plan shifted by one step; sample 0 is always the unperturbed nominal. Iterations run in one
``lax.scan`` inside the jit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.planning.base import (
    Planner,
    PlannerState,
    finish,
    initial_state,
    p_eq_array,
    search_bounds,
    shift_sequence,
)
from mbrl_jax.planning.config import MPPIConfig


def filtered_noise(key: jax.Array, shape: tuple[int, ...], beta: float) -> jax.Array:
    """``[N, T, A]`` standard normal noise low-pass filtered along ``T`` (``beta=1``: white)."""
    u = jax.random.normal(key, shape)

    def f(prev, u_t):
        n_t = beta * u_t + (1.0 - beta) * prev
        return n_t, n_t

    _, out = jax.lax.scan(f, jnp.zeros_like(u[:, 0]), jnp.swapaxes(u, 0, 1))
    return jnp.swapaxes(out, 0, 1)


# Rows: the collective (every motor) and three differential directions of the X frame, each of
# unit norm and orthogonal to the others (a 4x4 Hadamard matrix / 2): noise drawn iid in this
# basis with one std everywhere has the same distribution as iid noise on the motors.
MIXER = 0.5 * np.array(  # numpy: a module constant must not start JAX's backend at import
    [[1, 1, 1, 1], [1, -1, -1, 1], [1, 1, -1, -1], [1, -1, 1, -1]], np.float32
)


def perturbation(cfg: MPPIConfig, eps: jax.Array) -> jax.Array:
    """PWM perturbations ``[N, T, A]`` from standard filtered noise ``eps [N, T, A]``."""
    if cfg.collective_sigma <= 0:
        return cfg.sigma * eps
    scale = jnp.array([cfg.collective_sigma, cfg.sigma, cfg.sigma, cfg.sigma], jnp.float32)
    return jnp.einsum("nta,a,ab->ntb", eps, scale, MIXER)


def make_mppi(cfg: MPPIConfig, score, action_dim: int = 4) -> Planner:
    """Builds MPPI over ``score(problem, actions [N, T, A], key) -> [N]``.

    Returns:
      :class:`~mbrl_jax.planning.base.Planner`; ``plan`` returns the final nominal sequence's first
      action with the weighted cost of the last iteration; the state keeps the nominal.
    """
    if cfg.temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {cfg.temperature}")
    if cfg.collective_sigma > 0 and action_dim != 4:
        raise ValueError(f"collective_sigma needs 4 motors, got action_dim={action_dim}")
    t_len, n = cfg.horizon, cfg.num_samples

    def init() -> PlannerState:
        return initial_state(cfg, action_dim)

    def plan(state: PlannerState, problem, key: jax.Array):
        p_eq = p_eq_array(cfg, action_dim)
        nominal = shift_sequence(state.mean, p_eq)
        lo, hi = search_bounds(cfg, problem)

        def iteration(carry, k):
            nominal, _ = carry
            k_eps, k_roll = jax.random.split(k)
            eps = filtered_noise(k_eps, (n, t_len, action_dim), cfg.beta).at[0].set(0.0)
            cand = jnp.clip(nominal + perturbation(cfg, eps), lo, hi)
            costs = jnp.nan_to_num(score(problem, cand, k_roll), nan=jnp.inf)
            w = jax.nn.softmax(-(costs - costs.min()) / cfg.temperature)
            nominal = jnp.einsum("n,nta->ta", w, cand)
            return (nominal, jnp.sum(w * jnp.where(jnp.isfinite(costs), costs, 0.0))), None

        keys = jax.random.split(key, cfg.iterations)
        (nominal, cost), _ = jax.lax.scan(iteration, (nominal, jnp.float32(0.0)), keys)
        return finish(cfg, state._replace(mean=nominal), nominal, cost)

    return Planner(init=init, plan=plan, config=cfg)
