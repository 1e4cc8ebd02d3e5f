"""Planner registry: names to factories, and the model-based planner built from configs.

``make_model_planner(model, planner_cfg, cost_cfg)`` is the usual entry point: it builds the cost,
the rollout of ``model`` under it (propagation, particles and precision from ``planner_cfg``) and
the planner named by ``planner_cfg.name`` over the rollout's score.
"""

from __future__ import annotations

from collections.abc import Callable

from mbrl_jax.models.dynamics import DynamicsModel, DynamicsSpec
from mbrl_jax.planning.base import Planner
from mbrl_jax.planning.cem import make_cem
from mbrl_jax.planning.config import CostConfig
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.mppi import make_mppi
from mbrl_jax.planning.random_shooter import make_random_shooter
from mbrl_jax.planning.rollout import Rollout, make_rollout

PLANNERS: dict[str, Callable[..., Planner]] = {
    "random_shooter": make_random_shooter,
    "cem": make_cem,
    "mppi": make_mppi,
}


def make_planner(cfg, score: Callable, action_dim: int = 4) -> Planner:
    """The planner named ``cfg.name`` over ``score(problem, actions, key) -> [N]``."""
    if cfg.name not in PLANNERS:
        raise ValueError(f"unknown planner '{cfg.name}'; known: {sorted(PLANNERS)}")
    return PLANNERS[cfg.name](cfg, score, action_dim)


def make_model_planner(
    model: DynamicsModel | DynamicsSpec, planner_cfg, cost_cfg: CostConfig | None = None
) -> tuple[Planner, Rollout]:
    """Planner over a rollout of ``model``; its ``plan`` takes a
    :class:`~mbrl_jax.planning.rollout.ModelProblem` (params, normaliser, histories).
    """
    spec = model.spec if isinstance(model, DynamicsModel) else model
    rollout = make_rollout(
        spec,
        make_cost(cost_cfg, spec),
        planner_cfg.horizon,
        propagation=planner_cfg.propagation,
        num_particles=planner_cfg.num_particles,
        deterministic=planner_cfg.deterministic,
        precision=planner_cfg.precision,
        backend=getattr(planner_cfg, "backend", "xla"),
        chunk=getattr(planner_cfg, "chunk", -1),
        devices=getattr(planner_cfg, "devices", 1),
    )
    return make_planner(planner_cfg, rollout.score, spec.action_dim), rollout
