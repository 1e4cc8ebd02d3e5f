import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.planning.config import HOVER_PWM, CostConfig, hover_pwm
from mbrl_jax.planning.costs import COSTS, make_cost, trajectory_cost


def test_hover_pwm_matches_reference():
    # REFERENCE.md: hover at 27 g ~ u 36,344 from Förster's curve
    assert abs(hover_pwm() - 36344) < 1.0
    assert HOVER_PWM == pytest.approx(36344, abs=1.0)


def test_hover_cost_by_hand():
    cost = make_cost(CostConfig(angle_weight=3.0))
    s = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])  # wx wy wz roll pitch yaw ...
    a = jnp.full((4,), HOVER_PWM)
    # 3 * (4² + 5²) + 1 + 4 + 9
    assert float(cost.stage(s, a)) == pytest.approx(3.0 * 41 + 14)
    assert float(cost.terminal(s)) == 0.0


def test_optional_terms():
    cfg = CostConfig(angle_weight=1.0, action_weight=2.0, terminal_weight=0.5, yaw_weight=1.0)
    cost = make_cost(cfg)
    s = jnp.zeros((2, 3, 9)).at[..., 5].set(2.0)  # yaw only
    a = jnp.full((2, 3, 4), HOVER_PWM).at[..., 0].add(1000.0)  # one motor 1000 off
    per_step = 4.0 + 2.0 * 1.0
    total = trajectory_cost(cost, s, a)
    np.testing.assert_allclose(total, 3 * per_step + 0.5 * 4.0, rtol=1e-6)


def test_level_cost_ignores_rates():
    cost = make_cost(dataclasses.replace(CostConfig(), name="level"))
    s = jnp.zeros(9).at[0].set(10.0)
    assert float(cost.stage(s, jnp.zeros(4))) == 0.0


def test_unknown_cost_lists_known():
    with pytest.raises(ValueError, match="known") as err:
        make_cost(CostConfig(name="nope"))
    for name in COSTS:
        assert name in str(err.value)


def test_quadratic_form_matches_stage():
    cfg = CostConfig(angle_weight=7.0, yaw_weight=0.5, action_weight=0.3, terminal_weight=2.0)
    cost = make_cost(cfg)
    s = jnp.arange(1.0, 10.0)
    a = jnp.array([30000.0, 31000.0, 40000.0, 36000.0])
    quad = float(jnp.sum(jnp.asarray(cost.state_weights) * s**2))
    assert float(cost.stage(s, a)) == pytest.approx(quad + float(cost.action(a)), rel=1e-6)
    assert float(cost.terminal(s)) == pytest.approx(cost.terminal_weight * quad, rel=1e-6)
