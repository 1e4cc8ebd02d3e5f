"""The fast batched backend: a pure-JAX Crazyflie 2.x env, ``jit``/``vmap``-able over worlds.

``env = make_env(cfg, control_hz)`` returns an :class:`Env` with pure ``reset(key) -> EnvState`` and
``step(EnvState, pwm[4]) -> EnvState`` for one world (``vmap`` both for batches). One control step
is a ``lax.scan`` over ``physics_hz / control_hz`` substeps of: command delay -> 8-bit PWM ->
battery-dependent thrust with first-order motor lag -> rotor wrench (+ rotor drag) -> spring-damper
floor contact -> semi-implicit rigid body with full inertia -> IMU, low-pass, complementary filter.
After the scan the observation snapshot (taken ``obs_latency_s`` before the step's end) is
quantised, possibly dropped (previous observation repeated), and termination is checked. Once
``done``, further steps return the state unchanged, so batched scans can run to a fixed length.

MJX (:mod:`sim.mjx_env`) is the reference; this backend is parity-tested against it in the air.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from statistics import NormalDist
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from sim import constants
from sim import dynamics as dyn
from sim.config import SimConfig, latency_split, substeps, validate
from sim.episode import check_termination
from sim.flow import flow_step, frame_due
from sim.pwm import quantize
from sim.sensors import (
    DEG,
    SensorModel,
    SensorState,
    normals_from_words,
    quantise_vbat,
    random_pairs,
)
from sim.velocity import velocity_step
from sim.zranger import sample_due, zrange_at_rest, zrange_step

Integrator = Callable[..., tuple]


@struct.dataclass
class EnvState:
    """One world (add a leading batch axis under ``vmap``).

    Attributes:
      zrange: height sensor reading (m, whole mm; :mod:`sim.zranger`), sampled at its own rate.
      flow: ``[2]`` optical-flow reading (counts a frame; :mod:`sim.flow`), its own rate.
      vel_est: ``[3]`` the onboard velocity estimate (m/s, heading frame, z up;
        :mod:`sim.velocity`) from the readings above and the IMU. z_est: its filter's height.
      obs: ``[9]`` what the log block delivers (``dataset.STATE_NAMES`` order and units),
        quantised, delayed by ``obs_latency_s``; a dropped packet repeats the previous one.
      vbat: measured battery voltage (V, whole mV). applied_pwm: ``[4]`` PWM the motors run now.
      time: time since reset (s). step_count: control steps taken. done: flight over.
      reason: int32 index into ``constants.REASONS`` (the rules: :mod:`sim.episode`).
      pos, quat, vel, omega: true body state (world m, ``[w,x,y,z]``, world m/s, body rad/s).
      thrust: ``[4]`` rotor thrust (N), the motor lag state. v_oc: battery open-circuit voltage.
      thrust_scale: ``[4]`` per-motor thrust factor (asymmetry, collision shift).
      sensor: IMU filter and estimator states. obs_pipe: ``[k, 9]`` observations in flight.
      cmd_queue: ``[k + 2, 4]`` commands not yet (fully) applied, oldest first.
      airborne: the body has lifted off. t_liftoff: ``time`` of liftoff (0 before it); the
        flight time is :attr:`flight_time`. key: PRNG key of the world's noise, constant:
        control step ``n`` draws Threefry of ``(key, n, index)`` (:func:`sim.sensors.random_pairs`).
    """

    obs: jnp.ndarray
    vbat: jnp.ndarray
    zrange: jnp.ndarray
    flow: jnp.ndarray
    vel_est: jnp.ndarray
    z_est: jnp.ndarray
    applied_pwm: jnp.ndarray
    time: jnp.ndarray
    step_count: jnp.ndarray
    done: jnp.ndarray
    reason: jnp.ndarray
    pos: jnp.ndarray
    quat: jnp.ndarray
    vel: jnp.ndarray
    omega: jnp.ndarray
    thrust: jnp.ndarray
    v_oc: jnp.ndarray
    thrust_scale: jnp.ndarray
    sensor: SensorState
    obs_pipe: jnp.ndarray
    cmd_queue: jnp.ndarray
    airborne: jnp.ndarray
    t_liftoff: jnp.ndarray
    key: jnp.ndarray

    @property
    def flight_time(self) -> jnp.ndarray:
        """Airborne time (s): since liftoff, 0 before it."""
        return jnp.where(self.airborne, self.time - self.t_liftoff, 0.0)

    @property
    def flow_x(self) -> jnp.ndarray:
        """The ``flow_x`` channel (``flow[..., 0]``)."""
        return self.flow[..., 0]

    @property
    def flow_y(self) -> jnp.ndarray:
        """The ``flow_y`` channel (``flow[..., 1]``)."""
        return self.flow[..., 1]

    @property
    def vel_x(self) -> jnp.ndarray:
        """The ``vel_x`` channel (``vel_est[..., 0]``, m/s forward)."""
        return self.vel_est[..., 0]

    @property
    def vel_y(self) -> jnp.ndarray:
        """The ``vel_y`` channel (``vel_est[..., 1]``, m/s left)."""
        return self.vel_est[..., 1]

    @property
    def vel_z(self) -> jnp.ndarray:
        """The ``vel_z`` channel (``vel_est[..., 2]``, m/s up)."""
        return self.vel_est[..., 2]


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """A built environment: pure ``reset``/``step`` plus the numbers they were built with."""

    reset: Callable[[jax.Array], EnvState]
    step: Callable[[EnvState, jax.Array], EnvState]
    cfg: SimConfig
    control_hz: float
    n_substeps: int
    dt: float


def initial_pose(key, cfg: SimConfig, settle_s: float = 0.2):
    """``(pos [3], quat [4])`` at rest on the floor after a random drop.

    The body starts with random attitude (std ``init_attitude_deg``, ``init_yaw_deg``), its lowest
    leg touching, and settles for ``settle_s`` with motors off under the fast contact model, so a
    flight does not begin with a landing transient.
    """
    k1, k2 = jax.random.split(key)
    p = dyn.make_params(cfg)
    std = jnp.array([cfg.init_attitude_deg, cfg.init_attitude_deg, cfg.init_yaw_deg]) / DEG
    quat = dyn.quat_from_euler(std * jax.random.normal(k1, (3,)))
    legs_rel = dyn.quat_to_mat(quat)[2] @ p.leg_pos.T
    xy = cfg.init_xy * jax.random.normal(k2, (2,))
    pos = jnp.concatenate([xy, (cfg.leg_radius - jnp.min(legs_rel))[None]])
    h = 1.0 / cfg.physics_hz

    def body(carry, _):
        pos, quat, vel, omega = carry
        rot = dyn.quat_to_mat(quat)
        f_c, tau_c = dyn.contact_wrench(pos, rot, vel, omega, cfg, p)
        return dyn.rigid_step(pos, quat, vel, omega, f_c, tau_c, h, p)[:4], None

    zero = jnp.zeros(3)
    n = int(round(settle_s * cfg.physics_hz))
    (pos, quat, _, _), _ = jax.lax.scan(body, (pos, quat, zero, zero), None, length=n)
    return pos, quat


def make_integrator(cfg: SimConfig, lazy_contact: bool | None = None) -> Integrator:
    """The fast backend's physics substep: rotor wrench + drag, spring-damper floor, rigid body.

    ``integrate(pos, quat, vel, omega, thrust, thrust_cmd) -> (pos, quat, vel, omega, thrust,
    acc_world, rot)`` advances one physics step; ``acc_world`` and ``rot`` describe the state
    *before* the step (what an IMU sampled at its start reads, as MuJoCo's sensors do).
    ``lazy_contact`` (default: on for the CPU backend) skips the floor model for a batch with no
    leg on the floor (:func:`sim.dynamics.contact_wrench_lazy`; same results). Off on GPU, where a
    conditional in the substep loop would cost a device-to-host round trip, untested.
    """
    p = dyn.make_params(cfg)
    h = 1.0 / cfg.physics_hz
    if lazy_contact is None:
        lazy_contact = jax.default_backend() == "cpu"

    def integrate(pos, quat, vel, omega, thrust, thrust_cmd):
        rot = dyn.quat_to_mat(quat)
        f_body, tau_body = dyn.rotor_wrench(thrust, dyn.mat_t_vec(rot, vel), p)
        if lazy_contact:
            f_c, tau_c = dyn.contact_wrench_lazy(pos, quat, vel, omega, cfg, p)
        else:
            f_c, tau_c = dyn.contact_wrench(pos, rot, vel, omega, cfg, p)
        f_world = dyn.mat_vec(rot, f_body) + f_c
        pos, quat, vel, omega, acc = dyn.rigid_step(
            pos, quat, vel, omega, f_world, tau_body + tau_c, h, p
        )
        return pos, quat, vel, omega, dyn.motor_update(thrust, thrust_cmd, h, p), acc, rot

    return integrate


class SubstepCarry(NamedTuple):
    """The carry of one control step's substep loop (one world).

    Attributes:
      pos, quat, vel, omega: true body state (as :class:`EnvState`). thrust: ``[4]`` rotor
        thrust (N). v_oc: battery open-circuit voltage. vbat: terminal voltage of the last
        substep (V). sens: IMU filter and estimator states.
      snap: ``(gyro, q_est, acc)`` of the observation snapshot (:func:`_read_fields`).
      noise: complex64 ``[3 n_sub + 1]`` the control step's normals (gyro + i accel per
        substep, then obs drop + i command drop), or ``None`` when nothing is random.
      queue: ``[k + 2, 4]`` the command queue after this step's command. scale: ``[4]`` per-motor
        thrust factor. step: the control step's index. t0: its start time (s).
    """

    pos: jnp.ndarray
    quat: jnp.ndarray
    vel: jnp.ndarray
    omega: jnp.ndarray
    thrust: jnp.ndarray
    v_oc: jnp.ndarray
    vbat: jnp.ndarray
    sens: SensorState
    snap: tuple
    noise: jnp.ndarray | None
    queue: jnp.ndarray
    scale: jnp.ndarray
    step: jnp.ndarray
    t0: jnp.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class _Setup:
    """The static numbers one env's ``reset``/``step`` are traced with (from :func:`_setup`).

    ``k_obs, r_obs`` / ``k_cmd, r_cmd``: observation latency / command delay as whole control
    steps and remaining substeps (:func:`sim.config.latency_split`); ``snap_j``: the substep
    whose state is the observation snapshot; ``per_iter``: substeps per iteration of the scan
    (the estimator period where ``aligned``); ``z_*_drop``: the normal quantiles of the drop
    probabilities.
    """

    cfg: SimConfig
    integrate: Integrator
    n_sub: int
    h: float
    p: dyn.Params
    sensors: SensorModel
    k_obs: int
    r_obs: int
    k_cmd: int
    r_cmd: int
    snap_j: int
    aligned: bool
    per_iter: int
    need_block: bool
    z_obs_drop: float
    z_cmd_drop: float
    grav: jnp.ndarray


def _setup(cfg: SimConfig, control_hz: float, integrator: Integrator | None) -> _Setup:
    """Validates ``cfg`` and derives the static numbers of :class:`_Setup`."""
    validate(cfg)
    n_sub = substeps(cfg, control_hz)
    sensors = SensorModel(cfg)
    k_obs, r_obs = latency_split(cfg.obs_latency_s, cfg.physics_hz, n_sub)
    k_cmd, r_cmd = latency_split(cfg.cmd_delay_s, cfg.physics_hz, n_sub)
    aligned = n_sub % sensors.est_ratio == 0  # Mahony at fixed substeps: run it once per period
    z_obs_drop, z_cmd_drop = (NormalDist().inv_cdf(max(q, 1e-12)) for q in
                              (cfg.obs_drop_prob, cfg.cmd_drop_prob))  # fmt: skip
    return _Setup(
        cfg=cfg,
        integrate=make_integrator(cfg) if integrator is None else integrator,
        n_sub=n_sub,
        h=1.0 / cfg.physics_hz,
        p=dyn.make_params(cfg),
        sensors=sensors,
        k_obs=k_obs,
        r_obs=r_obs,
        k_cmd=k_cmd,
        r_cmd=r_cmd,
        snap_j=n_sub - r_obs - 1,
        aligned=aligned,
        per_iter=sensors.est_ratio if aligned else 1,
        need_block=sensors.noisy or cfg.obs_drop_prob > 0 or cfg.cmd_drop_prob > 0,
        z_obs_drop=z_obs_drop,
        z_cmd_drop=z_cmd_drop,
        grav=jnp.array([0.0, 0.0, -cfg.gravity]),
    )


def make_env(
    cfg: SimConfig,
    control_hz: float,
    integrator: Integrator | None = None,
    unroll: int | bool = 1,
) -> Env:
    """Builds the env for one world at ``control_hz`` (must divide ``cfg.physics_hz``).

    ``integrator`` replaces the physics substep (see :func:`make_integrator`); the MJX backend
    passes one built on ``mjx.step``, keeping actuation, sensors and episode logic identical.
    ``unroll``: ``lax.scan`` unroll of the substep loop (``True``: straight-line code for all
    substeps of a control step, so XLA can fuse across substeps; same results, longer compile).
    """
    b = _setup(cfg, control_hz, integrator)
    return Env(
        reset=functools.partial(_reset, b),
        step=functools.partial(_step, b, unroll),
        cfg=cfg,
        control_hz=float(control_hz),
        n_substeps=b.n_sub,
        dt=b.h,
    )


def _reset(b: _Setup, key) -> EnvState:
    """A world at rest on the floor: random pose, battery, motor asymmetry, estimator error."""
    cfg, sensors = b.cfg, b.sensors
    k_pose, k_bat, k_scale, k_est, k_next = jax.random.split(key, 5)
    pos, quat = initial_pose(k_pose, cfg)
    est_err = cfg.estimator_init_error_deg / DEG * jax.random.normal(k_est, (3,))
    q_est = dyn.quat_mul(quat, dyn.quat_from_euler(est_err * jnp.array([1.0, 1.0, 0.0])))
    sens = sensors.init(quat, q_est)
    lo, hi = cfg.battery_v0_range
    v_oc = jax.random.uniform(k_bat, (), minval=lo, maxval=hi)
    scale = jnp.asarray(cfg.thrust_scale, jnp.float32) * (
        1.0 + cfg.thrust_scale_std * jax.random.normal(k_scale, (4,))
    )
    obs = sensors.quantise_obs(sensors.read_obs(sens))
    return EnvState(
        obs=obs,
        vbat=quantise_vbat(v_oc),
        zrange=jnp.float32(zrange_at_rest(cfg)),
        flow=jnp.zeros(2, jnp.float32),
        vel_est=jnp.zeros(3, jnp.float32),
        z_est=jnp.float32(zrange_at_rest(cfg)),
        applied_pwm=jnp.zeros(4),
        time=jnp.zeros(()),
        step_count=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        reason=jnp.zeros((), jnp.int32),
        pos=pos,
        quat=quat,
        vel=jnp.zeros(3),
        omega=jnp.zeros(3),
        thrust=jnp.zeros(4),
        v_oc=v_oc,
        thrust_scale=scale,
        sensor=sens,
        obs_pipe=jnp.tile(obs[None], (b.k_obs, 1)),
        cmd_queue=jnp.zeros((b.k_cmd + 2, 4)),
        airborne=jnp.zeros((), bool),
        t_liftoff=jnp.zeros(()),
        key=k_next,
    )


def _read_fields(sens: SensorState) -> tuple:
    """What :meth:`SensorModel.read_obs` reads: the snapshot keeps only these."""
    return sens.gyro, sens.q_est, sens.acc


def _substep(b: _Setup, c: SubstepCarry, j) -> SubstepCarry:
    """Physics and IMU filters of substep ``j`` (static or traced) of a control step."""
    u = jnp.where(j >= b.r_cmd, c.queue[1], c.queue[0])
    v_oc, vbat = dyn.battery_update(c.v_oc, c.thrust, b.h, b.cfg)
    cmd = dyn.thrust_command(u, vbat, c.scale, b.p)
    omega0, thrust0 = c.omega, c.thrust
    pos, quat, vel, omega, thrust, acc, rot = b.integrate(c.pos, c.quat, c.vel, omega0, thrust0,
                                                          cmd)  # fmt: skip
    specific = dyn.mat_t_vec(rot, acc - b.grav)
    if b.sensors.noisy:
        n = jax.lax.dynamic_slice_in_dim(c.noise, 3 * j, 3)
        n_gyro, n_acc = jnp.real(n), jnp.imag(n)
    else:
        n_gyro = n_acc = 0.0
    t = c.t0 + (j + 1) * b.h
    sens = b.sensors.imu_filter(c.sens, omega0, specific, dyn.sum_last(thrust0), t, n_gyro, n_acc)
    return c._replace(pos=pos, quat=quat, vel=vel, omega=omega, thrust=thrust, v_oc=v_oc,
                      vbat=vbat, sens=sens)  # fmt: skip


def _period(b: _Setup, c: SubstepCarry, i) -> tuple[SubstepCarry, None]:
    """``per_iter`` substeps from ``i * per_iter``, Mahony and the observation snapshot."""
    est_ratio = b.sensors.est_ratio
    for k in range(b.per_iter):
        j = i * b.per_iter + k
        c = _substep(b, c, j)
        if b.aligned and k == b.per_iter - 1:
            c = c._replace(sens=b.sensors.estimate(c.sens))
        elif not b.aligned:  # estimator phase drifts across control steps: select per substep
            est = b.sensors.estimate(c.sens)
            do_est = (c.step * b.n_sub + j) % est_ratio == est_ratio - 1
            c = c._replace(sens=jax.tree.map(functools.partial(jnp.where, do_est), est, c.sens))
        if k == b.snap_j % b.per_iter:
            pick = functools.partial(jnp.where, i == b.snap_j // b.per_iter)
            c = c._replace(snap=jax.tree.map(pick, _read_fields(c.sens), c.snap))
    return c, None


def _step_noise(b: _Setup, s: EnvState):
    """The control step's normals: complex64 ``[3 n_sub + 1]``, or ``None`` if none is needed.

    One block per control step, a loop input (else XLA fuses the hash into every consumer):
    gyro + i accel noise of each substep, then (obs drop + i command drop), so both normals of a
    pair come out of one hash evaluation. A drop with probability p is a normal below its
    p-quantile.
    """
    if not b.need_block:
        return None
    words = random_pairs(s.key, s.step_count, jnp.arange(3 * b.n_sub + 1))
    return jax.lax.complex(*normals_from_words(*words))


def _command_queue(b: _Setup, s: EnvState, pwm, noise) -> jnp.ndarray:
    """``[k + 2, 4]`` the queue with the step's quantised command (or, dropped, the last) in."""
    u_new = quantize(jnp.asarray(pwm, jnp.float32), step=b.p.pwm_step)
    if b.cfg.cmd_drop_prob > 0:
        lost = jnp.imag(noise[-1]) < b.z_cmd_drop
        u_new = jnp.where(lost, s.cmd_queue[-1], u_new)
    return jnp.concatenate([s.cmd_queue[1:], u_new[None]])


def _deliver(b: _Setup, s: EnvState, c: SubstepCarry) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(obs [9] delivered this step, the observation pipe [k, 9] after it)``."""
    gyro, q_est, acc = c.snap
    fresh = b.sensors.quantise_obs(
        b.sensors.read_obs(c.sens.replace(gyro=gyro, q_est=q_est, acc=acc))
    )
    if b.k_obs > 0:
        delivered, pipe = s.obs_pipe[0], jnp.concatenate([s.obs_pipe[1:], fresh[None]])
    else:
        delivered, pipe = fresh, s.obs_pipe
    if b.cfg.obs_drop_prob > 0:
        dropped = jnp.real(c.noise[-1]) < b.z_obs_drop
        delivered = jnp.where(dropped, s.obs, delivered)
    return delivered, pipe


def _crash_shift(b: _Setup, s: EnvState, scale, reason) -> jnp.ndarray:
    """``[4]`` thrust factors after a crash weakens one random motor (``collision_shift``)."""
    if not b.cfg.collision_shift:
        return scale
    w_coll, _ = random_pairs(s.key, s.step_count, 3 * b.n_sub + 1)
    hit = jax.nn.one_hot(w_coll % 4, 4)
    crashed = reason == constants.CRASH
    return scale * (1.0 - b.cfg.collision_shift * hit * crashed)


def _step(b: _Setup, unroll: int | bool, s: EnvState, pwm) -> EnvState:
    """One control step of ``pwm [4]``: the substep scan, then observation and termination."""
    n_sub, h = b.n_sub, b.h
    noise = _step_noise(b, s)
    queue = _command_queue(b, s, pwm, noise)
    c = SubstepCarry(pos=s.pos, quat=s.quat, vel=s.vel, omega=s.omega, thrust=s.thrust,
                     v_oc=s.v_oc, vbat=s.v_oc, sens=s.sensor, snap=_read_fields(s.sensor),
                     noise=noise, queue=queue, scale=s.thrust_scale, step=s.step_count,
                     t0=s.time)  # fmt: skip
    c, _ = jax.lax.scan(
        functools.partial(_period, b), c, jnp.arange(n_sub // b.per_iter), unroll=unroll
    )
    t = (s.step_count + 1).astype(jnp.float32) * (n_sub * h)  # no float drift over a flight
    delivered, pipe = _deliver(b, s, c)
    airborne, t_liftoff, reason = check_termination(c.pos, c.quat, s.airborne, s.t_liftoff, t,
                                                    b.cfg)  # fmt: skip
    zrange = zrange_step(s.zrange, s.pos[2], dyn.quat_to_mat(s.quat)[2, 2], s.time, t, s.key,
                         s.step_count, 3 * n_sub + 2, b.cfg)  # fmt: skip
    flow = flow_step(s.flow, s.pos[2], s.vel, s.quat, s.omega, s.time, t, s.key, s.step_count,
                     3 * n_sub + 4, b.cfg)  # fmt: skip
    fresh_z = sample_due(s.time, t, b.cfg)
    vel_est, z_est = velocity_step(s.vel_est, s.z_est, s.sensor.q_est, c.sens.q_est, c.sens.acc,
                                   c.sens.gyro, zrange, flow, frame_due(s.time, t, b.cfg),
                                   fresh_z, n_sub * h, b.cfg)  # fmt: skip
    new = EnvState(
        obs=delivered,
        vbat=quantise_vbat(c.vbat),
        zrange=zrange,
        flow=flow,
        vel_est=vel_est,
        z_est=z_est,
        applied_pwm=queue[1],
        time=t,
        step_count=s.step_count + 1,
        done=reason != constants.RUNNING,
        reason=reason,
        pos=c.pos,
        quat=c.quat,
        vel=c.vel,
        omega=c.omega,
        thrust=c.thrust,
        v_oc=c.v_oc,
        thrust_scale=_crash_shift(b, s, c.scale, reason),
        sensor=c.sens,
        obs_pipe=pipe,
        cmd_queue=queue,
        airborne=airborne,
        t_liftoff=t_liftoff,
        key=s.key,
    )
    return jax.tree.map(lambda old, nw: jnp.where(s.done, old, nw), s, new)
