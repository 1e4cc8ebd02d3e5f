"""Tests of :mod:`mbrl_jax.config`: composing, freezing and writing back the project's config."""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
import pytest
from omegaconf import OmegaConf

from mbrl_jax.config import (
    CONF_DIR,
    Config,
    ConfigError,
    VehicleConfig,
    compose,
    freeze,
    to_yaml,
)
from mbrl_jax.hardware.config import AUTHORS_EQUILIBRIUM_PWM, HardwareConfig
from mbrl_jax.planning.config import (
    HOVER_PWM,
    CEMConfig,
    CostConfig,
    MPPIConfig,
    RandomShooterConfig,
)
from mbrl_jax.schema import schema_node
from mbrl_jax.training.config import ModelConfig
from sim import pwm
from sim.config import SimConfig
from sim.episode import takeoff_gains, takeoff_schedule


@pytest.mark.parametrize(
    "experiment", ["learn_hover", "tiny", "paper", "hover_height", "hover_flow", "hover_drift"]
)
def test_to_yaml_of_a_frozen_config_equals_the_composed_one(experiment):
    # dict fields (train.prune_params, a dict of dicts) freeze to read-only mappings and tuples
    # and must come back as mappings and lists: the run directory's config.yaml is what a reader
    # trusts
    composed = compose([f"experiment={experiment}"])
    text = to_yaml(freeze(composed))
    assert OmegaConf.to_container(OmegaConf.create(text)) == OmegaConf.to_container(
        composed, resolve=True
    )
    assert "prune_params:\n" in text and "max_jump: 8.0" in text


def test_hover_height_preset_plans_with_mppi_on_more_random_data():
    """``experiment=hover_height`` plans with MPPI on a first model of 1600 random-action points
    (benchmarks/RESULTS.md, "What the learned model lacks"); the paper's planner and data stay a
    pair of overrides away, and the main job and the GPU preset keep the paper's planner."""
    cfg = freeze(compose(["experiment=hover_height"]))
    assert (cfg.planner.name, cfg.planner.num_samples, cfg.experiment.initial_points) == (
        "mppi", 400, 1600,
    )  # fmt: skip
    assert cfg.model.extra_channels == ("zrange",) and cfg.cost.name == "hover_height"
    assert cfg.planner.offset_rate == 0.2  # the MPC's offset estimate: this preset only
    old = ["experiment=hover_height", "planner=random_shooter", "experiment.initial_points=394"]
    old = freeze(compose(old))
    assert (old.planner.name, old.planner.num_samples, old.experiment.initial_points) == (
        "random_shooter", 400, 394,
    )  # fmt: skip
    main = freeze(compose([]))
    assert (main.planner.name, main.experiment.initial_points, main.cost.name) == (
        "random_shooter", 394, "hover",
    )  # fmt: skip
    paper = freeze(compose(["experiment=hover_height_paper"]))
    assert (paper.planner.name, paper.planner.num_samples) == ("random_shooter", 5000)
    assert main.planner.offset_rate == paper.planner.offset_rate == 0.0


def test_hover_flow_preset_is_hover_height_with_the_flow_and_its_cost_term():
    flow = freeze(compose(["experiment=hover_flow"]))
    height = freeze(compose(["experiment=hover_height"]))
    assert flow.model.extra_channels == ("zrange", "flow_x", "flow_y")
    assert flow.cost.flow_weight == 3000.0 and height.cost.flow_weight == 0.0
    assert flow.planner == height.planner and flow.experiment.name == "hover_flow"
    assert flow.experiment.initial_points == height.experiment.initial_points
    # the flow term without the flow channels is refused before anything runs
    with pytest.raises(ConfigError, match="flow_weight > 0 needs the model's flow_x channel"):
        freeze(compose(["experiment=hover_height", "cost.flow_weight=10"]))
    with pytest.raises(ConfigError, match="cost.flow_weight"):
        freeze(compose(["experiment=hover_flow", "cost.flow_weight=-1"]))


def test_hover_drift_preset_is_hover_height_with_the_velocity_estimate_and_its_term():
    drift = freeze(compose(["experiment=hover_drift"]))
    height = freeze(compose(["experiment=hover_height"]))
    assert drift.model.extra_channels == ("zrange", "vel_x", "vel_y", "vel_z")
    assert drift.cost.height_lookahead_s == 0.4 and height.cost.height_lookahead_s == 0.0
    assert drift.cost.drift_weight > 0 and height.cost.drift_weight == 0.0
    assert drift.experiment.name == "hover_drift"
    # the planner inside the training data's PWM range, else hover_height's
    assert drift.planner.data_box == 1.0 and height.planner.data_box == 0.0
    assert dataclasses.replace(drift.planner, data_box=0.0) == height.planner
    assert (drift.experiment.num_rollouts, height.experiment.num_rollouts) == (7, 5)
    assert drift.model.blind_inputs == ("yaw",) and drift.model.relative_inputs == ("zrange",)
    assert drift.cost.height_weight == 5 * height.cost.height_weight
    # the takeoff with attitude feedback (the PD's torques on the ramp), the other presets open loop
    assert takeoff_gains(drift.takeoff) == (300.0, 20.0, 10.0, 8000.0)
    assert takeoff_gains(height.takeoff) is None
    assert drift.takeoff.peak_frac == height.takeoff.peak_frac
    # the random-action flights around the attitude PD, one collective offset in +-5000 a
    # flight; hover_height's are the paper's i.i.d. random PWMs
    assert (drift.explore.kp, drift.explore.collective) == (150.0, 5000.0)
    assert (height.explore.kp, height.explore.collective) == (0.0, 0.0)
    with pytest.raises(ConfigError, match="drift_weight > 0 needs the model's vel_x channel"):
        freeze(compose(["experiment=hover_height", "cost.drift_weight=10"]))
    with pytest.raises(ConfigError, match="sim.vel_est_gain"):
        freeze(compose(["experiment=hover_drift", "sim.vel_est_gain=1.5"]))


def test_paper_presets_fly_the_paper_sizes_with_their_rollout_backends():
    paper = freeze(compose(["experiment=paper"]))
    assert (paper.planner.precision, paper.planner.backend) == ("bfloat16", "auto")
    assert (paper.experiment.num_rollouts, paper.experiment.flights_per_rollout) == (12, 10)
    height = freeze(compose(["experiment=hover_height_paper"]))  # kept as measured: fp32 XLA
    assert (height.planner.precision, height.planner.backend) == ("float32", "xla")
    drift = freeze(compose(["experiment=hover_drift_paper"]))
    small = freeze(compose(["experiment=hover_drift"]))
    assert (drift.model.num_members, drift.model.hidden) == (5, (250, 250))
    assert (drift.experiment.num_rollouts, drift.experiment.flights_per_rollout) == (12, 10)
    assert drift.planner.name == "mppi" and drift.planner.num_samples == 1700
    assert drift.planner.offset_rate == small.planner.offset_rate > 0  # needs the XLA rollout
    assert drift.planner.backend == "xla" and drift.cost == small.cost
    assert drift.planner.data_box == small.planner.data_box == 1.0
    assert drift.model.extra_channels == small.model.extra_channels
    assert drift.experiment.initial_points == small.experiment.initial_points == 1600
    assert drift.takeoff == small.takeoff and takeoff_gains(paper.takeoff) is None
    assert drift.explore == small.explore


def test_frozen_config_refuses_writes_and_hashes():
    cfg = freeze(compose(["experiment=tiny"]))
    with pytest.raises(dataclasses.FrozenInstanceError, match="seed"):
        cfg.seed = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.planner.num_samples = 1
    assert hash(cfg) == hash(freeze(compose(["experiment=tiny"])))
    assert isinstance(cfg.model.hidden, tuple)
    with pytest.raises(TypeError):
        cfg.train.prune_params["pwm_range"] = {}
    with pytest.raises(TypeError):  # a class-level schema check: no class swapping at freeze
        schema_node(type("Loose", (), {}))
    assert type(cfg) is Config and type(cfg.sim) is SimConfig


# ---- the vehicle node: one owner of the vehicle's facts ------------------------------------------


def test_simulated_vehicle_is_the_simulators_hover_point():
    """``vehicle=sim_crazyflie`` (learn.py's default) hovers the default simulated body: Förster's
    thrust curve ``c2 u^2 + c1 u + c0 = m g / 4`` solved by hand for the 27 g body."""
    c2, c1, c0 = 2.130295e-11, 1.032633e-6, 5.484560e-4
    u = (-c1 + math.sqrt(c1 * c1 + 4 * c2 * (0.027 * 9.81 / 4 - c0))) / (2 * c2)
    cfg = freeze(compose([]))
    assert cfg.vehicle.name == "sim_crazyflie"
    assert cfg.vehicle.equilibrium_pwm == pytest.approx((u,) * 4, abs=0.05)
    assert cfg.vehicle.equilibrium_pwm == (HOVER_PWM,) * 4 == (36344.1,) * 4
    assert cfg.vehicle.equilibrium_pwm == pytest.approx(pwm.hover_pwm(cfg.sim), abs=0.05)
    assert cfg.vehicle.pwm_max == pwm.PWM_MAX and cfg.sim.max_angle_deg == 40.0


@pytest.mark.parametrize("config_name", ["config", "fly"])
@pytest.mark.parametrize("planner", ["random_shooter", "cem", "mppi"])
def test_vehicle_equilibrium_reaches_planner_cost_hardware_and_takeoff(config_name, planner):
    """One override of ``vehicle.equilibrium_pwm`` moves every consumer (learn.py's and fly.py's
    configs, every planner, both costs); the takeoff ramp is a fraction of the planner's p_eq."""
    eq = (37000.0, 37100.0, 37200.0, 37300.0)
    for cost in ("hover", "hover_height"):
        over = [f"vehicle.equilibrium_pwm=[{','.join(str(x) for x in eq)}]", f"planner={planner}",
                f"cost={cost}", "model.extra_channels=[zrange]"]  # fmt: skip
        cfg = freeze(compose(over, config_name=config_name))
        assert cfg.planner.p_eq == cfg.cost.p_eq == cfg.hardware.equilibrium_pwm == eq
    ramp = takeoff_schedule(cfg.takeoff, np.asarray(cfg.planner.p_eq), cfg.control.hz)
    peak = cfg.takeoff.peak_frac * np.asarray(eq)  # held at the top, on the 256 grid
    assert np.all((ramp.max(axis=0) <= peak) & (ramp.max(axis=0) > peak - 256)), ramp


@pytest.mark.parametrize("planner", ["random_shooter", "cem", "mppi"])
def test_vehicle_limits_reach_sim_hardware_and_the_planners_search_ceiling(planner):
    """The angle limit ends a flight in the simulator and on the robot; the PWM range the vehicle
    accepts is the hardware loop's clamp and every planner's search ceiling; the planner's search
    floor is its own setting, refused outside the vehicle's range."""
    cfg = freeze(compose(["vehicle.angle_limit_deg=30", "vehicle.pwm_max=50000",
                          "vehicle.sigma=4000", f"planner={planner}"]))  # fmt: skip
    assert cfg.sim.max_angle_deg == cfg.hardware.angle_limit_deg == 30.0
    assert (cfg.hardware.pwm_min, cfg.hardware.pwm_max) == (0.0, 50000.0)
    assert (cfg.planner.pwm_min, cfg.planner.pwm_max) == (20000.0, 50000.0)
    assert freeze(compose([f"planner={planner}"])).planner.pwm_max == 65535.0  # the sim's range
    with pytest.raises(ConfigError, match="planner.pwm_min/pwm_max.*inside the vehicle's range"):
        freeze(compose(["vehicle.pwm_max=50000", f"planner={planner}", "planner.pwm_max=60000"]))
    with pytest.raises(ConfigError, match="planner.pwm_min/pwm_max"):
        freeze(compose(["vehicle.pwm_min=25000", f"planner={planner}"]))
    if planner != "random_shooter":
        return
    assert cfg.planner.sigma == cfg.hardware.sigma == 4000.0  # the random shooter's box
    mppi = freeze(compose(["planner=mppi", "vehicle.sigma=4000"]))
    assert mppi.planner.sigma == 3000.0  # learn.py: MPPI's own noise
    fly = freeze(compose(["planner=mppi", "vehicle.sigma=4000"], config_name="fly"))
    assert fly.planner.sigma == 4000.0  # fly.py: every planner in the vehicle's box


def test_authors_vehicle_is_the_hardware_schemas_default():
    """``conf/vehicle/crazyflie.yaml`` holds the numbers ``HardwareConfig()`` defaults to (the
    authors' robot), so a config built in code and the composed one fly the same robot."""
    cfg = freeze(compose(["vehicle=crazyflie"]))
    hw = HardwareConfig()
    assert cfg.vehicle.equilibrium_pwm == AUTHORS_EQUILIBRIUM_PWM == hw.equilibrium_pwm
    for f in ("sigma", "pwm_min", "pwm_max", "angle_limit_deg"):
        assert getattr(cfg.vehicle, f) == getattr(hw, f) == getattr(cfg.hardware, f), f
    assert cfg.planner.p_eq == cfg.cost.p_eq == AUTHORS_EQUILIBRIUM_PWM


GROUP_SCHEMAS = {
    "vehicle": {"base_vehicle": VehicleConfig},
    "model": {"base_model": ModelConfig},
    "planner": {
        "base_random_shooter": RandomShooterConfig,
        "base_cem": CEMConfig,
        "base_mppi": MPPIConfig,
    },
    "cost": {"base_cost": CostConfig},
    "sim": {"base_sim": SimConfig},
    "hardware": {"base_hardware": HardwareConfig},
}


def _inherited(group: str, name: str) -> tuple[dict, dict]:
    """(the file's own values, what it inherits: its schema's defaults under its parents'
    values)."""
    raw = OmegaConf.to_container(OmegaConf.load(os.path.join(CONF_DIR, group, f"{name}.yaml")))
    own = {k: v for k, v in raw.items() if k != "defaults"}
    base: dict = {}
    for parent in (d for d in raw.get("defaults", []) if d != "_self_"):
        if parent in GROUP_SCHEMAS[group]:
            base.update(dataclasses.asdict(GROUP_SCHEMAS[group][parent]()))
        else:
            p_own, p_base = _inherited(group, parent)
            base.update({**p_base, **p_own})
    return own, base


@pytest.mark.parametrize(
    "group,name",
    [(g, f[:-5]) for g in GROUP_SCHEMAS for f in sorted(os.listdir(os.path.join(CONF_DIR, g)))],
)
def test_group_yamls_hold_only_what_differs_from_their_schema(group, name):
    """Every value a group YAML writes differs from what it inherits (its schema's default, or the
    option it extends): a value restated in two places has two owners."""
    own, base = _inherited(group, name)
    assert base, f"{group}/{name}.yaml extends no schema"
    for k, v in own.items():
        assert k in base, (group, name, k)
        old = base[k]
        same = list(old) == list(v) if isinstance(v, list) else old == v
        assert not same, f"{group}/{name}.yaml restates {k}={v!r}, its inherited value"
