import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax.planning.config import HOVER_PWM, CostConfig
from mbrl_jax.planning.costs import COSTS, make_cost, trajectory_cost


def test_hover_pwm_matches_reference():
    # REFERENCE.md: hover at 27 g ~ u 36,344 from Förster's curve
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


def test_level_cost_builds_from_the_frozen_config():
    """``learn.py cost.name=level``: the cost is built from the frozen config as learn.py makes
    it, the config is left as it was, and the cost weighs attitude only."""
    from mbrl_jax import config as config_lib

    cfg = config_lib.freeze(config_lib.compose(["cost.name=level"]))
    cost = make_cost(cfg.cost)
    assert cfg.cost.rate_weight == 1.0  # read, not edited
    s = jnp.zeros(9).at[0].set(10.0).at[3].set(2.0)  # 10 deg/s roll rate, 2 deg roll
    assert float(cost.stage(s, jnp.asarray(cfg.cost.p_eq))) == pytest.approx(40.0)
    assert cost.state_weights[:3] == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("name", sorted(COSTS))
def test_every_registered_cost_builds_from_the_frozen_config(name):
    from mbrl_jax import config as config_lib
    from mbrl_jax.planning.config import COST_CHANNELS
    from mbrl_jax.training import dynamics_spec

    extra = COST_CHANNELS.get(name, ())
    overrides = [f"cost.name={name}"] + [f"model.extra_channels=[{','.join(extra)}]"] * bool(extra)
    cfg = config_lib.freeze(config_lib.compose(overrides))
    spec = dynamics_spec(cfg.model)  # as learn.py's Experiment builds it
    cost = make_cost(cfg.cost, spec)
    s = jnp.zeros(spec.state_dim)
    assert np.isfinite(float(cost.stage(s, jnp.asarray(cfg.cost.p_eq))))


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


def _height_spec():
    from mbrl_jax.models.dynamics import DynamicsSpec

    return DynamicsSpec(extra_channels=("zrange", "vbat"), state_dim=10, delta_dims=(3, 4, 5, 9))


def test_hover_height_lowest_at_the_target_and_by_hand():
    cfg = CostConfig(name="hover_height", target_height=0.5, height_weight=1000.0,
                     vz_weight=100.0, control_hz=50.0)  # fmt: skip
    cost = make_cost(cfg, _height_spec())
    h = jnp.linspace(0.0, 1.0, 101)
    s = jnp.zeros((101, 10)).at[:, 9].set(h)
    stage = np.asarray(cost.stage(s, jnp.full((101, 4), HOVER_PWM)))
    assert h[np.argmin(stage)] == pytest.approx(0.5) and stage.min() == pytest.approx(0.0, abs=1e-6)
    # the hover terms on top, as the paper's cost; the height term 1000 * 0.2²
    s1 = jnp.array([1.0, 2.0, 3.0, 4.0, 5.0, 0.0, 0.0, 0.0, 9.81, 0.3])
    assert float(cost.stage(s1, jnp.zeros(4))) == pytest.approx(
        10 * 41 + 14 + 1000 * 0.04, rel=1e-5
    )
    # vertical rate from consecutive heights: 1 cm a step at 50 Hz is 0.5 m/s
    a = s1.at[9].set(0.50)
    b = s1.at[9].set(0.51)
    assert float(cost.transition(a, b)) == pytest.approx(100 * 0.25, rel=1e-4)
    # a trajectory holding the target still beats one climbing through it
    hold = jnp.zeros((3, 10)).at[:, 9].set(0.5)
    climb = jnp.zeros((3, 10)).at[:, 9].set(jnp.array([0.49, 0.5, 0.51]))
    acts = jnp.zeros((3, 4))
    c_hold = float(trajectory_cost(cost, hold, acts, first_state=hold[0]))
    c_climb = float(trajectory_cost(cost, climb, acts, first_state=climb[0].at[9].set(0.48)))
    assert c_hold == pytest.approx(0.0, abs=1e-6) and c_climb > 1.0
    with pytest.raises(ValueError, match="first_state"):
        trajectory_cost(cost, hold, acts)
    assert cost.state_weights is None  # not the fused kernel's quadratic form


def test_hover_height_needs_the_height_channel():
    from mbrl_jax.models.dynamics import DynamicsSpec

    cfg = CostConfig(name="hover_height")
    with pytest.raises(ValueError, match=r"needs the model's zrange channel: set model.extra_chan"):
        make_cost(cfg, DynamicsSpec(extra_channels=("vbat",)))
    with pytest.raises(ValueError, match="needs the model's spec"):
        make_cost(cfg)
    # the paper's hover cost reads the logged dims of a 10-dim state, the height not at all
    hover = make_cost(CostConfig(), _height_spec())
    s = jnp.zeros(10).at[9].set(3.0)
    assert float(hover.stage(s, jnp.zeros(4))) == 0.0


def test_hover_height_flow_term_scores_the_speed_over_the_floor_not_the_rotation():
    from mbrl_jax.models.dynamics import DynamicsSpec
    from sim.config import SimConfig
    from sim.flow import counts_per_rad, flow_counts

    spec = DynamicsSpec(extra_channels=("zrange", "flow_x", "flow_y"), state_dim=12)
    cfg = CostConfig(name="hover_height", target_height=0.5, flow_weight=3000.0, rate_weight=0.0,
                     vz_weight=0.0)  # fmt: skip
    assert cfg.flow_counts_per_rad == pytest.approx(counts_per_rad(SimConfig()), rel=1e-4)
    cost = make_cost(cfg, spec)
    base = make_cost(dataclasses.replace(cfg, flow_weight=0.0), spec)

    def state(vel, omega):
        """A level body at 0.5 m as the sensors read it: gyro (deg/s), zrange, flow counts."""
        z = 0.5 + SimConfig().leg_z
        f = flow_counts(0.5, jnp.asarray(vel), jnp.array([1.0, 0, 0, 0]), jnp.asarray(omega),
                        jnp.zeros(2), SimConfig())  # fmt: skip
        gyro = jnp.asarray(omega) * 180.0 / math.pi
        return jnp.concatenate([gyro, jnp.zeros(5), jnp.array([9.81, z]), f])

    def flow_part(s):
        return float(cost.stage(s, jnp.zeros(4)) - base.stage(s, jnp.zeros(4)))

    # 0.3 m/s of drift costs ~3000 * 0.09 (whole counts: within their rounding)
    assert flow_part(state([0.3, 0.0, 0.0], [0, 0, 0])) == pytest.approx(270.0, rel=0.12)
    assert flow_part(state([0.0, -0.3, 0.0], [0, 0, 0])) == pytest.approx(270.0, rel=0.12)
    # a body turning in place makes flow but no drift: the term is ~0 (rounding only)
    assert flow_part(state([0.0, 0.0, 0.0], [0.8, -0.6, 0.0])) < 3000 * 0.03**2
    assert flow_part(state([0.0, 0.0, 0.0], [0, 0, 0])) == 0.0
    with pytest.raises(ValueError, match=r"flow_weight > 0 needs the model's flow_x channel"):
        make_cost(cfg, DynamicsSpec(extra_channels=("zrange",), state_dim=10))


def test_hover_height_drift_term_reads_the_velocity_estimate_in_any_channel_order():
    from mbrl_jax.models.dynamics import DynamicsSpec

    cfg = CostConfig(name="hover_height", target_height=0.5, drift_weight=3000.0)
    base = dataclasses.replace(cfg, drift_weight=0.0)
    for chans in [("zrange", "vel_x", "vel_y"), ("vel_y", "flow_x", "zrange", "vel_x", "flow_y")]:
        spec = DynamicsSpec(extra_channels=chans, state_dim=9 + len(chans))
        s = jnp.zeros(spec.state_dim).at[8].set(9.81).at[spec.channel_index("zrange")].set(0.5)
        s = s.at[spec.channel_index("vel_x")].set(0.3).at[spec.channel_index("vel_y")].set(-0.4)
        a = jnp.zeros(4)
        extra = float(make_cost(cfg, spec).stage(s, a) - make_cost(base, spec).stage(s, a))
        assert extra == pytest.approx(3000.0 * 0.25, rel=1e-5)  # 0.5 m/s
    with pytest.raises(ValueError, match=r"drift_weight > 0 needs the model's vel_x channel"):
        make_cost(cfg, DynamicsSpec(extra_channels=("zrange",), state_dim=10))


def test_hover_height_lookahead_pays_for_where_the_climb_is_heading():
    from mbrl_jax.models.dynamics import DynamicsSpec

    cfg = CostConfig(name="hover_height", target_height=0.5, height_weight=1000.0,
                     vz_weight=100.0, control_hz=50.0, height_lookahead_s=0.4)  # fmt: skip
    cost = make_cost(cfg, _height_spec())
    plain = make_cost(dataclasses.replace(cfg, height_lookahead_s=0.0), _height_spec())
    s = jnp.zeros(10).at[8].set(9.81)
    a, b = s.at[9].set(0.60), s.at[9].set(0.62)  # 10 cm above the target, climbing 1 m/s
    # the height term moves from the stage to the transition, on the height 0.4 s ahead
    assert float(cost.stage(b, jnp.zeros(4))) == pytest.approx(0.0, abs=1e-4)
    assert float(cost.transition(a, b)) == pytest.approx(
        1000 * (0.62 + 0.4 * 1.0 - 0.5) ** 2 + 100 * 1.0, rel=1e-4
    )
    # above the target, a descent towards it now pays less than a climb away from it; the plain
    # term cannot tell them apart (the same height, the same speed)
    down = s.at[9].set(0.64)
    assert float(cost.transition(down, b)) < 0.6 * float(cost.transition(a, b))  # 178 vs 370
    assert float(plain.transition(down, b) + plain.stage(b, jnp.zeros(4))) == pytest.approx(
        float(plain.transition(a, b) + plain.stage(b, jnp.zeros(4))), rel=1e-5
    )
    # with the estimate's climb rate the projection reads vel_z, in the stage
    spec = DynamicsSpec(extra_channels=("zrange", "vel_z"), state_dim=11)
    sz = jnp.zeros(11).at[9].set(0.62).at[10].set(-0.3)
    cz = make_cost(cfg, spec)
    assert cz.transition is None
    assert float(cz.stage(sz, jnp.zeros(4))) == pytest.approx(
        1000 * (0.62 - 0.4 * 0.3 - 0.5) ** 2 + 100 * 0.09, rel=1e-4
    )
    from mbrl_jax import config as config_lib

    with pytest.raises(config_lib.ConfigError, match="height_lookahead_s"):
        config_lib.freeze(config_lib.compose(["experiment=hover_height",
                                               "cost.height_lookahead_s=-0.1"]))  # fmt: skip


def test_shipped_costs_weigh_rates_as_configured():
    """The composed configs reach the cost: the paper's ``hover`` weighs each squared rate 1,
    ``experiment=hover_height`` 0.1 (benchmarks/oracle_mpc.py: at 1 even a planner scored by the
    true sim cannot level the takeoff's hand-over)."""
    from mbrl_jax import config as config_lib

    s = jnp.zeros(10).at[0].set(10.0).at[9].set(0.5)  # 10 deg/s roll rate, at the target height
    stages = {}
    for exp in ("learn_hover", "hover_height"):
        cfg = config_lib.freeze(config_lib.compose([f"experiment={exp}"]))
        stages[exp] = float(
            make_cost(cfg.cost, _height_spec()).stage(s, jnp.asarray(cfg.cost.p_eq))
        )
    assert stages == pytest.approx({"learn_hover": 100.0, "hover_height": 10.0}, rel=1e-5)
