"""Planner and cost configs: plain typed dataclasses (hydra ConfigStore schemas, groups
``planner/`` and ``cost/``; registered by :mod:`mbrl_jax.config`).

Every field is a plain value with a default, so a config can be built in code (``CEMConfig()``),
from YAML (``conf/planner/*.yaml``) or from hydra overrides. Nothing here imports hydra. Planners
read a config once, at factory time; the values are static under ``jit`` (changing one recompiles).

The default equilibrium PWM is the analytic hover point of a 27 g Crazyflie 2.x from Förster's
thrust curve (Förster 2015, "System Identification of the Crazyflie 2.0 Nano Quadrocopter"):
``F(u) = 2.130295e-11 u² + 1.032633e-6 u + 5.484560e-4`` [N], solved for ``4 F(u) = m g``.
In the hydra tree ``p_eq`` (and the random shooter's ``sigma``) is the flown vehicle's
(``${vehicle.equilibrium_pwm}``, :class:`mbrl_jax.config.VehicleConfig`), whose default is the
same :data:`HOVER_PWM`.
"""

from __future__ import annotations

import dataclasses

from sim import pwm
from sim.config import SimConfig

# per motor, of the default 27 g Crazyflie 2.x (Förster's thrust curve, sim.pwm.hover_pwm)
HOVER_PWM = round(float(pwm.hover_pwm(SimConfig())[0]), 1)  # 36344.1


def _eq() -> tuple[float, ...]:
    return (HOVER_PWM,) * 4


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Fields every sampling planner has (the random shooter uses exactly these).

    Attributes:
      name: registry name (``random_shooter``).
      num_samples: N candidates, each constant over the horizon.
      horizon: T model steps (the ``control/`` group sets it: 12 at 25/50 Hz, 9 at 75, 6 at 100).
      sigma: half-width of the uniform sampling box around ``p_eq``, in PWM counts
        (``conf/planner/random_shooter.yaml``: the vehicle's random-action box,
        ``${vehicle.sigma}``).
      p_eq: per-motor equilibrium PWM, the centre of the box (m1..m4;
        ``${vehicle.equilibrium_pwm}`` in every ``conf/planner/*.yaml``).
      pwm_min / pwm_max: the planner's search range: candidates are drawn from (CEM, MPPI:
        clipped to) the grid points inside it (:func:`sim.pwm.sample`), and the planned action
        is quantised into it. A planner setting (its floor 20000 is the training data's
        ``pwm_range`` pruning floor), not the PWM range the vehicle accepts
        (``vehicle.pwm_min/pwm_max``, which the hardware loop clamps every command into: on the
        authors' robot 0..60000, so a planned PWM above 60000 is flown as 60000).
      propagation: ensemble propagation, one of ``ts1``, ``tsinf``, ``expectation``, ``mean``
        (mbrl-lib / PETS names; ``mean``: every candidate through every member, costs averaged).
      num_particles: P particles per candidate for ``ts1``/``tsinf``/``expectation``; ``mean``
        always uses one per member.
      deterministic: for ``ts1``/``tsinf``, propagate means instead of sampling the predicted
        Gaussian.
      quantize: return the action as the firmware applies it (:func:`sim.pwm.quantize`: floored
        to the 256 grid, inside ``[pwm_min, pwm_max]``).
      precision: ``float32``, ``tf32`` (GPU TensorCore fp32 inputs) or ``bfloat16`` matmuls.
      backend: rollout implementation: ``xla``, ``pallas`` (the fused GPU kernel of
        :mod:`mbrl_jax.planning.fused`; propagation ``mean`` and quadratic costs only) or ``auto``
        (``pallas`` where it applies on a GPU, else ``xla``). Default ``xla``, which runs every
        propagation and cost; the kernel is chosen explicitly (its timings against ``xla`` on an
        H100: benchmarks/RESULTS.md).
      chunk: candidates per sequential chunk of the XLA rollout (cache blocking); ``0``: none;
        ``-1``: ``5000 / (P·devices)`` candidates per chunk on a CPU, none on a GPU.
      devices: split each plan's candidates over this many local devices of the default backend
        (``shard_map``; ``0``: all of them; ``1``: no split). On a CPU with virtual devices
        (:func:`mbrl_jax.experiment.sharding.use_cpu_devices`) this puts every core to work on
        its share (XLA:CPU runs the activations on one thread); for batches of states, shard the
        batch instead (:mod:`mbrl_jax.experiment.sharding`).
      offset_rate: ``a`` in [0, 1] of the MPC's online offset estimate (0: off): an exponential
        mean ``d <- (1 - a) d + a r`` of the model's one-step residual ``r`` (observed minus
        predicted state), per flight, added to every predicted step of the rollout
        (:mod:`mbrl_jax.planning.controller`); needs ``backend`` ``xla`` (or ``auto`` off the GPU).
      offset_dims: the predicted state dims the offset estimate corrects (indices into the
        model's predicted state, e.g. ``[0, 1, 2, 3, 4, 5]``: rates and Euler angles); empty:
        every predicted dim. The others keep ``d = 0``.
      data_box: 0 (the default, the paper): candidates span ``[pwm_min, pwm_max]``. ``k > 0``:
        each motor's candidates are also clipped to its training interval (the model's
        normaliser: the data's min..max under ``train.action_scaling=minmax``, mean +- std
        under ``standard``) scaled by ``k`` about its centre, so the planner does not pick
        PWMs the model never saw (a model extrapolated there can promise what the body does
        not do). ``1``: the training range itself.
      stale_predict: a step whose 9 logged dims repeat the last observation exactly (a log
        packet that never arrived: the sim's ``obs_drop_prob``, the host loop re-reading its
        newest sample) is not taken as a new observation: the model's mean one-step prediction
        for the action applied stands in for its predicted dims, and the offset estimate is not
        updated (:mod:`mbrl_jax.planning.controller`). Off: the repeat is planned from as is.
    """

    name: str = "random_shooter"
    num_samples: int = 5000
    horizon: int = 12
    sigma: float = 5000.0
    p_eq: tuple[float, ...] = dataclasses.field(default_factory=_eq)
    pwm_min: float = 20000.0
    pwm_max: float = float(pwm.PWM_MAX)
    propagation: str = "mean"
    num_particles: int = 5
    deterministic: bool = False
    quantize: bool = True
    precision: str = "float32"
    backend: str = "xla"
    chunk: int = -1
    devices: int = 1
    offset_rate: float = 0.0
    offset_dims: tuple[int, ...] = ()
    stale_predict: bool = False
    data_box: float = 0.0


@dataclasses.dataclass(frozen=True)
class RandomShooterConfig(PlannerConfig):
    """The paper's random shooter (Lambert et al. 2019 sec. V); fields of :class:`PlannerConfig`."""


@dataclasses.dataclass(frozen=True)
class CEMConfig(PlannerConfig):
    """Cross-entropy method over time-varying sequences ``[T, 4]`` (PETS, Chua et al. 2018).

    Attributes (besides those of :class:`PlannerConfig`):
      num_samples: candidates per iteration (total model rollouts = ``num_samples * iterations``).
      iterations: CEM refits per plan (inside the jit, ``lax.scan``).
      num_elites: best candidates the Gaussian is refit to.
      alpha: smoothing of the refit, ``new = alpha * old + (1 - alpha) * elite`` (PETS: 0.1).
      sigma: initial per-step standard deviation in PWM counts, reset every plan.
      min_sigma: floor of the standard deviation.
      return_mean_elites: return the final elite mean's first action instead of the best sample.
    """

    name: str = "cem"
    num_samples: int = 1000
    iterations: int = 5
    num_elites: int = 100
    alpha: float = 0.1
    min_sigma: float = 64.0
    return_mean_elites: bool = False


@dataclasses.dataclass(frozen=True)
class MPPIConfig(PlannerConfig):
    """Model-predictive path integral control (Williams et al. 2017; the filtered form of
    Nagabandi et al. 2019, PDDM) over time-varying sequences ``[T, 4]``.

    Attributes (besides those of :class:`PlannerConfig`):
      num_samples: candidates per iteration.
      iterations: refits per plan (inside the jit).
      temperature: λ of the exponential weights ``exp(-(c - min c) / λ)``, in cost units.
      sigma: per-step standard deviation of the perturbation, PWM counts.
      beta: temporal smoothing of the noise, ``n_t = β u_t + (1-β) n_{t-1}`` (PDDM; 1 = white).
      collective_sigma: 0 (the default): each motor's noise is independent with std ``sigma``.
        > 0: the noise is drawn in the mixer's orthonormal basis (:data:`~mbrl_jax.planning.mppi.
        MIXER`: the collective, all four motors together, and three differential directions,
        roll, pitch and yaw torques of the X frame), the collective with this std and the
        differential ones with ``sigma``; equal to ``sigma`` it is the default's distribution.
    """

    name: str = "mppi"
    num_samples: int = 1000
    iterations: int = 3
    temperature: float = 10.0
    sigma: float = 3000.0
    beta: float = 0.7
    collective_sigma: float = 0.0


@dataclasses.dataclass(frozen=True)
class CostConfig:
    """Planning cost (registry name ``name``; see :mod:`mbrl_jax.planning.costs`).

    The paper's hover cost per predicted step: ``λ (roll² + pitch²) + ωx² + ωy² + ωz²``
    (degrees, deg/s).

    Attributes:
      name: registry name.
      angle_weight: λ on squared roll and pitch.
      rate_weight: weight on each squared angular rate (1 in the paper).
      yaw_weight: weight on squared yaw angle (0 in the paper).
      action_weight: weight on ``Σ_j ((a_j - p_eq_j) / action_scale)²`` per step (0 in the paper).
      action_scale: PWM counts that make one unit of the action term.
      terminal_weight: extra weight on the state cost of the last predicted step (0: paper).
      p_eq: reference PWMs of the action term (``${vehicle.equilibrium_pwm}`` in
        ``conf/cost/*.yaml``).
      target_height: ``hover_height`` only: the height to hold, as the height sensor reads it
        (m from the sensor to the floor; a level body on its legs reads ~3 mm; the simulated
        room is 3 m high).
      height_weight: ``hover_height``: weight on ``(zrange - target_height)²`` per step (per
        m²: 10 cm off weighs like 1 deg of roll and pitch at ``angle_weight`` 10).
      vz_weight: ``hover_height``: weight on the squared vertical rate ``(Δzrange · control_hz)²``
        between consecutive predicted heights (per (m/s)²).
      control_hz: the model's step rate, for the vertical rate (``conf/cost/hover_height.yaml``
        takes it from ``control.hz``).
      flow_weight: ``hover_height``: weight on the squared horizontal speed over the floor that
        the predicted optical flow gives, ``v = zrange (flow / k + rotation)``, the body's own
        rotation taken out (per (m/s)², :mod:`sim.flow`; ~1 count a frame is 0.1 m/s at
        0.5 m): the drift. 0 (the default) reads no flow channel, > 0 needs ``flow_x`` and
        ``flow_y`` in the model.
      flow_counts_per_rad: ``k``, counts a frame per rad/s of rotation (the Flow v2 deck's
        100 Hz frames: 4.883, :func:`sim.flow.counts_per_rad`).
      drift_weight: ``hover_height``: weight on the squared predicted velocity estimate,
        ``vel_x² + vel_y²`` (per (m/s)²; the onboard filter of :mod:`sim.velocity`): the drift,
        read from a smooth channel. 0 (the default) reads none, > 0 needs ``vel_x`` and
        ``vel_y`` in the model.
      height_lookahead_s: ``hover_height``: ``τ`` (s), the height term reads the height
        projected ``τ`` ahead at the predicted climb rate, ``(h' + τ ḣ' - h*)²``
        (:func:`~mbrl_jax.planning.costs.make_hover_height_cost`); 0 (the default): the plain
        ``(h' - h*)²``.
    """

    name: str = "hover"
    angle_weight: float = 10.0
    rate_weight: float = 1.0
    yaw_weight: float = 0.0
    action_weight: float = 0.0
    action_scale: float = 1000.0
    terminal_weight: float = 0.0
    p_eq: tuple[float, ...] = dataclasses.field(default_factory=_eq)
    target_height: float = 0.5
    height_weight: float = 1000.0
    vz_weight: float = 100.0
    control_hz: float = 50.0
    flow_weight: float = 0.0
    flow_counts_per_rad: float = 4.883
    drift_weight: float = 0.0
    height_lookahead_s: float = 0.0


# cost name -> the model's extra channels it reads (the cost cannot be built without them)
COST_CHANNELS: dict[str, tuple[str, ...]] = {"hover_height": ("zrange",)}


def cost_channels(cfg: CostConfig) -> tuple[str, ...]:
    """The model's extra channels cost ``cfg`` reads (its name's, and the flow and velocity
    estimate where weighted)."""
    height = cfg.name == "hover_height"
    flow = ("flow_x", "flow_y") if height and cfg.flow_weight else ()
    vel = ("vel_x", "vel_y") if height and cfg.drift_weight else ()
    return COST_CHANNELS.get(cfg.name, ()) + flow + vel


def missing_cost_channels(cfg: CostConfig, extra_channels) -> str | None:
    """A one-line error when cost ``cfg`` needs a channel ``extra_channels`` lacks."""
    cost_name = cfg.name
    need = [c for c in cost_channels(cfg) if c not in tuple(extra_channels)]
    if not need:
        return None
    return (
        f"cost '{cost_name}'"
        + (" with flow_weight > 0" if need[0].startswith("flow") else "")
        + (" with drift_weight > 0" if need[0].startswith("vel") else "")
        + f" needs the model's {need[0]} channel: set "
        f"model.extra_channels=[{', '.join([*extra_channels, *need])}]"
    )


PLANNER_CONFIGS = {
    "random_shooter": RandomShooterConfig,
    "cem": CEMConfig,
    "mppi": MPPIConfig,
}
