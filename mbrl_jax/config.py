"""Typed configuration: dataclass schemas registered with hydra's ConfigStore, frozen before use.

The hydra tree lives in ``conf/``; ``conf/config.yaml`` extends ``base_config`` (the
:class:`Config` schema below), and each group yaml extends its own schema (``base_<name>``), so
a wrong type or an unknown key fails with hydra's message before any work starts.

Values of the right type but out of range (a negative horizon, a drop probability of 2, a control
rate that does not divide the physics rate) are refused by :func:`validate`, which
:func:`freeze` runs first: every group is checked, and the first bad field raises
:class:`ConfigError` with a one-line message naming it, before any work starts.

At run time :func:`freeze` turns the composed ``DictConfig`` into the schema's dataclass objects
(lists become tuples) whose attributes can no longer be set: nothing writes into a config at run
time, and a frozen config hashes, so it can be closed over or passed as a static jit argument.
Derived values (the model's input width, the number of control steps of a flight) come from pure
functions of the config, never from writing into it.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from mbrl_jax.hardware.config import HardwareConfig
from mbrl_jax.hardware.config import validate as validate_hardware
from mbrl_jax.hardware.pd import ExploreProfile, validate_explore
from mbrl_jax.models.propagation import PRECISIONS, PROPAGATIONS
from mbrl_jax.planning.config import (
    HOVER_PWM,
    CEMConfig,
    CostConfig,
    MPPIConfig,
    RandomShooterConfig,
    missing_cost_channels,
)
from mbrl_jax.schema import immutable, plain, schema_node
from mbrl_jax.training.config import (
    ModelConfig,
    TrainConfig,
    dynamics_spec,
    validate_train_config,
)
from sim import pwm
from sim.config import SimConfig, substeps
from sim.config import validate as validate_sim
from sim.episode import TakeoffProfile, validate_takeoff

CONF_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "conf")


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """Control loop rate; the planner's horizon is set beside it by each ``conf/control/*.yaml``."""

    name: str = "50hz"
    hz: float = 50.0


@dataclasses.dataclass(frozen=True)
class VehicleConfig:
    """The flown vehicle's facts: the root ``vehicle`` node (group ``conf/vehicle/``).

    Each value has this one owner; the groups that need it interpolate it in their YAML:
    ``planner.p_eq`` and ``cost.p_eq`` are ``${vehicle.equilibrium_pwm}`` (and the random
    shooter's ``sigma`` is ``${vehicle.sigma}``), ``hardware.equilibrium_pwm / sigma / pwm_min /
    pwm_max / angle_limit_deg`` are the fields of the same names, ``sim.max_angle_deg`` is
    ``${vehicle.angle_limit_deg}``. ``scripts/learn.py`` flies ``sim_crazyflie`` (these
    defaults); ``scripts/fly.py`` (``conf/fly.yaml``) the vehicle named like its ``hardware``
    link (``crazyflie``: the authors' robot, ``sim_udp``: the simulated Crazyflie over cflib),
    or the one ``vehicle=`` names. The takeoff (fractions of ``equilibrium_pwm``, optional
    attitude feedback) is the root ``takeoff`` node and the rate ``control.hz``; both are shared
    by every vehicle.

    Attributes:
      name: label of the vehicle (its ``conf/vehicle/<name>.yaml``).
      equilibrium_pwm: ``[4]`` hover PWMs m1..m4: the centre of the planners' action box, the
        random-action flights' and the cost's action term, and the reference of the takeoff.
        Default: the analytic hover point of the default simulated 27 g body
        (:func:`sim.pwm.hover_pwm` of :class:`sim.config.SimConfig`, Förster's thrust curve at
        ``thrust_ref_voltage``: 36344.1 per motor).
      sigma: half-width of the random-action box ``equilibrium_pwm +- sigma`` (PWM counts; the
        paper's initial data and its random shooter's candidates).
      pwm_min / pwm_max: the PWM commands the vehicle accepts: the hardware loop clamps every
        command into this range, and the planners search below ``pwm_max`` (``planner.pwm_max``
        is ``${vehicle.pwm_max}``; ``planner.pwm_min``, the search floor, is a planner setting
        that must lie inside this range). The simulated body takes the whole 16-bit domain.
      angle_limit_deg: a flight ends when ``|roll|`` or ``|pitch|`` exceeds it (paper: 40 deg),
        in the simulator (``sim.max_angle_deg``) and on the robot (``hardware.angle_limit_deg``).
    """

    name: str = "sim_crazyflie"
    equilibrium_pwm: tuple[float, float, float, float] = (HOVER_PWM,) * 4
    sigma: float = 5000.0
    pwm_min: float = 0.0
    pwm_max: float = float(pwm.PWM_MAX)
    angle_limit_deg: float = 40.0


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """The learning experiment of ``scripts/learn.py`` (Lambert et al. 2019 sec. VI).

    Attributes:
      name: label printed and saved with the results.
      num_rollouts: R, rollouts after the initial random-action data (also ``scripts/fly.py``'s
        learning loop on a robot, ``fly.learn=true``).
      flights_per_rollout: F, flights flown at once (batched sim and planner) per rollout (on a
        robot: one after the other).
      initial_points: transitions of random-action data for the initial model (paper: 124 at
        25 Hz, 394 at 50 Hz).
      retrain_from_scratch: re-initialise the ensemble before each retraining (the paper did);
        ``False`` warm-starts from the previous rollout's parameters.
      eval_multistep: horizon of the multi-step prediction plot.
      chunk_steps: control steps per compiled chunk of flying (early exit granularity).
      keep_checkpoints: how many rollout checkpoints to keep (``None``: all).

    What a flight is (liftoff, airborne-time cap, the termination limits) is the simulator's
    episode rule (``sim.liftoff_height``, ``sim.max_time_s``, ``sim.max_angle_deg``, ...,
    :mod:`sim.episode`); the takeoff is the root ``takeoff`` node, the random-action flights
    of ``initial_points`` the root ``explore`` node (:class:`~mbrl_jax.hardware.pd.ExploreProfile`).

      plots: write the figures after each rollout.
      note: printed at start (e.g. why the CPU default uses a smaller N and E).
    """

    name: str = "learn_hover"
    num_rollouts: int = 12
    flights_per_rollout: int = 10
    initial_points: int = 394
    retrain_from_scratch: bool = True
    eval_multistep: int = 12
    chunk_steps: int = 25
    keep_checkpoints: int | None = None
    plots: bool = True
    note: str = ""


FLY_CONTROLLERS = ("auto", "mpc", "pd", "hover", "random")


@dataclasses.dataclass(frozen=True)
class FlyConfig:
    """``scripts/fly.py``'s own fields (the root ``fly`` node); the rest of its config is the
    root's groups (``conf/fly.yaml``: the planner's and cost's action box from ``vehicle``).

    Attributes:
      flights: flights to fly (``learn=false``; the learning loop flies
        ``experiment.flights_per_rollout`` per rollout, ``experiment.num_rollouts`` rollouts).
      controller: ``auto`` (``mpc`` if a checkpoint is given, else ``pd``), ``mpc`` (needs
        ``checkpoint``), ``pd`` (attitude PD), ``hover`` (constant equilibrium PWMs) or ``random``
        (uniform PWMs in ``vehicle.equilibrium_pwm +- vehicle.sigma``, the paper's initial data).
      checkpoint: an orbax checkpoint directory of ``mbrl_jax.training.checkpoint`` (its newest
        step is flown), or a directory holding one as ``checkpoints/``: a ``scripts/learn.py``
        run directory or the ``hardware.log_dir`` of a ``learn=true`` run.
      learn: run the paper's learning loop on the robot instead (random-action flights, then per
        rollout: retrain on all flights so far, fly the MPC).
      initial_flights: random-action flights before the first model.
    """

    flights: int = 10
    controller: str = "auto"
    checkpoint: str = ""
    learn: bool = False
    initial_flights: int = 5


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole configuration; group fields are filled by the defaults list of config.yaml."""

    vehicle: VehicleConfig = MISSING
    model: ModelConfig = MISSING
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    planner: Any = MISSING
    cost: CostConfig = MISSING
    control: ControlConfig = MISSING
    sim: SimConfig = MISSING
    hardware: HardwareConfig = dataclasses.field(default_factory=HardwareConfig)
    takeoff: TakeoffProfile = dataclasses.field(default_factory=TakeoffProfile)
    explore: ExploreProfile = dataclasses.field(default_factory=ExploreProfile)
    experiment: ExperimentConfig = MISSING
    fly: FlyConfig = dataclasses.field(default_factory=FlyConfig)
    seed: int = 0
    resume: bool = False
    resume_dir: str | None = None
    progress: bool = True


def register() -> ConfigStore:
    """Stores every schema; idempotent. Called on import of this module."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=schema_node(Config))
    cs.store(group="vehicle", name="base_vehicle", node=schema_node(VehicleConfig))
    cs.store(group="model", name="base_model", node=schema_node(ModelConfig))
    cs.store(group="planner", name="base_random_shooter", node=schema_node(RandomShooterConfig))
    cs.store(group="planner", name="base_cem", node=schema_node(CEMConfig))
    cs.store(group="planner", name="base_mppi", node=schema_node(MPPIConfig))
    cs.store(group="cost", name="base_cost", node=schema_node(CostConfig))
    cs.store(group="control", name="base_control", node=schema_node(ControlConfig))
    cs.store(group="sim", name="base_sim", node=schema_node(SimConfig))
    cs.store(group="hardware", name="base_hardware", node=schema_node(HardwareConfig))
    cs.store(group="experiment", name="base_experiment", node=schema_node(ExperimentConfig))
    return cs


register()

# ---------------------------------------------------------------------------------------------
# validation


class ConfigError(ValueError):
    """A config value out of range; the one-line message names the group and field."""


def _need(ok: bool, where: str, value: Any, what: str) -> None:
    if not ok:
        raise ConfigError(f"{where}={value!r}: must be {what}")


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _positive(group: str, cfg: Any, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(cfg, n)
        _need(_finite(v) and v > 0, f"{group}.{n}", v, "a finite number > 0")


def _non_negative(group: str, cfg: Any, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(cfg, n)
        _need(_finite(v) and v >= 0, f"{group}.{n}", v, "a finite number >= 0")


def _at_least_one(group: str, cfg: Any, names: tuple[str, ...]) -> None:
    for n in names:
        v = getattr(cfg, n)
        _need(v >= 1, f"{group}.{n}", v, ">= 1")


def validate_vehicle(v: Any, group: str = "vehicle") -> None:
    """The vehicle group: a PWM range inside 0..65535 holding 4 equilibrium PWMs, a positive
    random-action half-width and an angle limit in (0, 90] deg."""
    lo, hi = v.pwm_min, v.pwm_max
    _need(
        _finite(lo) and _finite(hi) and 0 <= lo < hi <= pwm.PWM_MAX,
        f"{group}.pwm_min/pwm_max",
        (lo, hi),
        f"0 <= pwm_min < pwm_max <= {pwm.PWM_MAX}",
    )
    eq = list(v.equilibrium_pwm)
    _need(
        len(eq) == 4 and all(_finite(x) and lo <= x <= hi for x in eq),
        f"{group}.equilibrium_pwm",
        eq,
        f"4 PWMs in [pwm_min, pwm_max] = [{lo:g}, {hi:g}]",
    )
    _positive(group, v, ("sigma",))
    a = v.angle_limit_deg
    _need(_finite(a) and 0 < a <= 90, f"{group}.angle_limit_deg", a, "in (0, 90] deg")


def validate_planner(p: Any, group: str = "planner") -> None:
    """The planner group (random shooter, CEM or MPPI)."""
    _at_least_one(group, p, ("num_samples", "horizon", "num_particles"))
    _positive(group, p, ("sigma",))
    _need(len(p.p_eq) == 4, f"{group}.p_eq", list(p.p_eq), "4 PWMs")
    _need(
        0 <= p.pwm_min < p.pwm_max <= 65535,
        f"{group}.pwm_min/pwm_max",
        (p.pwm_min, p.pwm_max),
        "0 <= pwm_min < pwm_max <= 65535",
    )
    _need(
        p.propagation in PROPAGATIONS, f"{group}.propagation", p.propagation, f"in {PROPAGATIONS}"
    )
    _need(p.precision in PRECISIONS, f"{group}.precision", p.precision, f"in {PRECISIONS}")
    backends = ("auto", "xla", "pallas")
    _need(p.backend in backends, f"{group}.backend", p.backend, f"in {backends}")
    _need(p.chunk == -1 or p.chunk >= 1, f"{group}.chunk", p.chunk, "-1 (no chunking) or >= 1")
    _need(p.devices >= 0, f"{group}.devices", p.devices, ">= 0 (0: every device)")
    rate = p.offset_rate
    _need(_finite(rate) and 0 <= rate <= 1, f"{group}.offset_rate", rate, "in [0, 1] (0: off)")
    _need(
        rate == 0 or p.backend != "pallas",
        f"{group}.offset_rate",
        rate,
        "0 with backend pallas (the fused kernel adds no offset)",
    )
    _need(
        not p.stale_predict or p.backend != "pallas",
        f"{group}.stale_predict",
        p.stale_predict,
        "false with backend pallas (its one-step prediction is the XLA rollout's)",
    )
    _non_negative(group, p, ("data_box",))
    if hasattr(p, "num_elites"):  # CEM
        _at_least_one(group, p, ("iterations",))
        _need(
            1 <= p.num_elites <= p.num_samples,
            f"{group}.num_elites",
            p.num_elites,
            f"in 1..num_samples ({p.num_samples})",
        )
        _need(0 <= p.alpha < 1, f"{group}.alpha", p.alpha, "in [0, 1)")
        _non_negative(group, p, ("min_sigma",))
    if hasattr(p, "temperature"):  # MPPI
        _at_least_one(group, p, ("iterations",))
        _positive(group, p, ("temperature",))
        _need(0 < p.beta <= 1, f"{group}.beta", p.beta, "in (0, 1]")
        _non_negative(group, p, ("collective_sigma",))


def validate_cost(c: Any, model: Any = None, group: str = "cost") -> None:
    """The cost's ranges and, given the model group, the state channels the cost reads."""
    weights = ("angle_weight", "rate_weight", "yaw_weight", "action_weight", "terminal_weight")
    heights = ("height_weight", "vz_weight", "flow_weight", "drift_weight", "height_lookahead_s")
    _non_negative(group, c, (*weights, *heights))
    _positive(group, c, ("action_scale", "target_height", "control_hz", "flow_counts_per_rad"))
    _need(len(c.p_eq) == 4, f"{group}.p_eq", list(c.p_eq), "4 PWMs")
    missing = model is not None and missing_cost_channels(c, model.extra_channels)
    if missing:
        raise ConfigError(missing)


def validate_experiment(e: Any, group: str = "experiment") -> None:
    _need(e.num_rollouts >= 0, f"{group}.num_rollouts", e.num_rollouts, ">= 0")
    _at_least_one(group, e, ("flights_per_rollout", "initial_points", "eval_multistep"))
    _at_least_one(group, e, ("chunk_steps",))
    k = e.keep_checkpoints
    _need(k is None or k >= 1, f"{group}.keep_checkpoints", k, "null (keep all) or >= 1")


def _sim_ranges(s: Any, group: str = "sim") -> None:
    _positive(group, s, ("physics_hz", "estimator_hz", "mass", "gravity", "max_time_s"))
    _positive(group, s, ("battery_capacity_ah", "thrust_ref_voltage", "max_angle_deg"))
    _positive(group, s, ("gyro_lpf_hz", "accel_lpf_hz", "gyro_range_dps", "accel_range_g"))
    _non_negative(group, s, ("obs_latency_s", "cmd_delay_s", "thrust_scale_std", "battery_r_int"))
    _non_negative(group, s, ("gyro_noise_density_dps", "accel_noise_density_g"))
    _non_negative(group, s, ("gyro_vibration_dps", "accel_vibration", "gyro_noise_growth"))
    _positive(group, s, ("zrange_hz", "zrange_max_m", "liftoff_height", "liftoff_window_s"))
    _non_negative(group, s, ("zrange_noise_m", "zrange_noise_frac"))
    _positive(group, s, ("flow_hz",))
    _non_negative(group, s, ("flow_noise_px", "flow_min_height_m"))
    _need(0 <= s.vel_est_gain <= 1, f"{group}.vel_est_gain", s.vel_est_gain, "in [0, 1]")
    _need(0 < s.vel_est_z_gain < 1, f"{group}.vel_est_z_gain", s.vel_est_z_gain, "in (0, 1)")
    _need(0 <= s.zrange_drop_prob < 1, f"{group}.zrange_drop_prob", s.zrange_drop_prob, "in [0, 1)")
    _need(1 <= s.pwm_bits <= 16, f"{group}.pwm_bits", s.pwm_bits, "in 1..16")
    for n in ("gyro_lpf_hz", "accel_lpf_hz"):  # a 2-pole filter needs a cutoff below Nyquist
        v = getattr(s, n)
        _need(v < s.physics_hz / 2, f"{group}.{n}", v, f"below physics_hz/2 ({s.physics_hz / 2})")
    _need(
        0 < s.battery_v_empty < s.battery_v_full,
        f"{group}.battery_v_empty/battery_v_full",
        (s.battery_v_empty, s.battery_v_full),
        "0 < empty < full",
    )
    _need(
        all(_finite(x) and x > 0 for x in s.thrust_scale),
        f"{group}.thrust_scale",
        list(s.thrust_scale),
        "4 finite factors > 0",
    )
    try:
        validate_sim(s)
    except ValueError as e:
        raise ConfigError(f"{group}: {e}") from None


def validate_fly(f: Any, group: str = "fly") -> None:
    _need(f.controller in FLY_CONTROLLERS, f"{group}.controller", f.controller,
          f"in {FLY_CONTROLLERS}")  # fmt: skip
    _at_least_one(group, f, ("flights", "initial_flights"))


def validate_model_train(model: Any, train: Any) -> None:
    """The model and train groups (their own checks, fields named ``model.x`` / ``train.x``)."""
    try:
        dynamics_spec(model)
        validate_train_config(train)
    except ValueError as e:  # those name the field as ModelConfig.x / TrainConfig.x
        raise ConfigError(
            str(e).replace("ModelConfig.", "model.").replace("TrainConfig.", "train.")
        ) from None


def validate(cfg: Any) -> Any:
    """Checks every group of a composed :class:`Config` (dataclasses, frozen or not).

    Returns ``cfg``; raises :class:`ConfigError` naming the first out-of-range field. Types and
    unknown keys are hydra's (the schemas); this checks ranges, choices and the rates that must
    fit together (``control.hz`` divides ``sim.physics_hz`` and is the hardware's rate, 25..100 Hz).
    """
    validate_vehicle(cfg.vehicle)
    validate_model_train(cfg.model, cfg.train)
    validate_planner(cfg.planner)
    v, p = cfg.vehicle, cfg.planner
    _need(
        v.pwm_min <= p.pwm_min and p.pwm_max <= v.pwm_max,
        "planner.pwm_min/pwm_max",
        (p.pwm_min, p.pwm_max),
        f"inside the vehicle's range [{v.pwm_min:g}, {v.pwm_max:g}] (vehicle.pwm_min/pwm_max)",
    )
    validate_cost(cfg.cost, cfg.model)
    _positive("control", cfg.control, ("hz",))
    _sim_ranges(cfg.sim)
    try:
        substeps(cfg.sim, cfg.control.hz)
    except ValueError as e:
        raise ConfigError(f"control.hz / sim.physics_hz: {e}") from None
    try:
        validate_hardware(cfg.hardware)
        validate_takeoff(cfg.takeoff)
        validate_explore(cfg.explore)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    _need(
        cfg.hardware.control_hz == cfg.control.hz,
        "hardware.control_hz",
        cfg.hardware.control_hz,
        f"control.hz ({cfg.control.hz:g}): set the rate with control=25hz|50hz|75hz|100hz",
    )
    validate_experiment(cfg.experiment)
    validate_fly(cfg.fly)
    _need(cfg.seed >= 0, "seed", cfg.seed, ">= 0")
    return cfg


# ---------------------------------------------------------------------------------------------
# freezing


def freeze(cfg: DictConfig | Any) -> Any:
    """Composed ``DictConfig`` (or schema dataclass) -> validated, frozen, hashable schema objects
    (tuples for lists, read-only mappings for dicts: :func:`mbrl_jax.schema.immutable`).

    Raises:
      ConfigError: a value out of range (see :func:`validate`).
    """
    obj = OmegaConf.to_object(cfg) if isinstance(cfg, DictConfig) else cfg
    obj = immutable(obj)
    if isinstance(obj, Config):
        validate(obj)
    return obj


def to_yaml(cfg: Any) -> str:
    """The resolved config as YAML (for checkpoints and run directories)."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_yaml(cfg, resolve=True)
    return OmegaConf.to_yaml(OmegaConf.create(plain(cfg)))


def compose(overrides: list[str] | None = None, config_name: str = "config") -> DictConfig:
    """Composes the project's config outside a hydra main (tests, notebooks)."""
    from hydra import compose as _compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        return _compose(config_name=config_name, overrides=list(overrides or []))
