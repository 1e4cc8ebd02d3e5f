"""The flight runner: F simulated flights at once, from the ground until each one ends.

Every flight starts on the floor, flies the open-loop takeoff ramp for its first K control steps
(the policy sees them: its ``record`` takes each observation and the ramp's PWM, so its first plan
starts from a true history), then the policy, until the env's episode rule (:mod:`sim.episode`)
ends it. One compiled chunk advances every flight ``chunk`` control steps (``lax.scan`` over
steps, the env ``vmap``-ed over flights, the policy called once per step on the batch); a thin
Python loop runs chunks until every flight is done or ``max_steps`` is reached, so a rollout of
flights that crash in 0.3 s costs 0.3 s of planning, not the time cap, and a progress bar can
follow the flights. Every PWM is applied as the firmware applies it (:func:`sim.pwm.quantize`).

Row ``t`` of a flight is ``(obs_t, pwm_t, obs_{t+1})``, ``pwm_t`` the command sent after seeing
``obs_t``; rows stop at ``done``. :func:`trajectory_to_dataset` turns the rows into the project's
dataset (the columns the hardware logger writes: 16-bit sequence ids ``step % 65536``, sim seconds
when ``obs_t`` arrived, the logged battery voltage and the height sensor's reading at ``obs_t``).

The runner lives here, not in ``sim/``: it flies the project's policies and writes the project's
dataset, and ``sim/`` (the environment) depends on nothing in ``mbrl_jax``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.data.history import ordered_channels
from mbrl_jax.experiment.sharding import batch_mesh, shard_batch, shard_policy_state
from mbrl_jax.hardware.pd import (
    ExploreProfile,
    explore_centre,
    explore_gains,
    takeoff_command,
)
from sim import pwm
from sim.episode import TakeoffProfile, episode_steps, rest_height, takeoff_schedule
from sim.fast_env import Env


class Trajectory(NamedTuple):
    """Flights of one batch, step-major. ``T`` = steps flown, ``B`` = flights.

    Attributes:
      obs: ``[T, B, 9]`` obs_t. actions: ``[T, B, 4]`` commanded PWM (on the 256 grid).
      next_obs: ``[T, B, 9]`` obs_{t+1}. time: ``[T, B]`` sim time of obs_t (s).
      vbat: ``[T, B]`` logged volts at obs_t. valid: ``[T, B]`` the row exists (flight not done).
      applied_pwm: ``[T, B, 4]`` PWM the motors ran at the end of step t (after the delay).
      pos: ``[T, B, 3]`` and quat ``[T, B, 4]``: true pose after step t (for plots/renders).
      airborne: ``[T, B]`` the row is valid and the body had lifted off when obs_t was taken.
      height: ``[T, B]`` true height of the COM above its resting height when obs_t was taken.
      zrange: ``[T, B]`` the height sensor's reading (m) at obs_t.
      flow: ``[T, B, 2]`` the optical-flow reading (counts a frame, :mod:`sim.flow`) at obs_t.
      vel_est: ``[T, B, 3]`` the onboard velocity estimate (m/s, :mod:`sim.velocity`) at obs_t.
      reason: ``[B]`` int32 termination reason (``sim.constants.REASONS``; 0 = still flying).
      flight_time: ``[B]`` airborne seconds (:mod:`sim.episode`). num_steps: ``[B]`` valid rows.
    """

    obs: Any
    actions: Any
    next_obs: Any
    time: Any
    vbat: Any
    valid: Any
    applied_pwm: Any
    pos: Any
    quat: Any
    airborne: Any
    height: Any
    zrange: Any
    flow: Any
    vel_est: Any
    reason: Any
    flight_time: Any
    num_steps: Any


def step_record(s, s2, pwm_cmd, rest: float) -> tuple:
    """The per-step fields of a :class:`Trajectory` (up to ``reason``) for the step ``s -> s2``
    of batched env states under ``pwm_cmd [B, 4]`` (``rest``: the resting height)."""
    return (s.obs, pwm_cmd, s2.obs, s.time, s.vbat, ~s.done, s2.applied_pwm, s2.pos, s2.quat,
            s.airborne & ~s.done, s.pos[..., 2] - rest, s.zrange, s.flow, s.vel_est)  # fmt: skip


def observation(s, channels: tuple[str, ...] = ()) -> jax.Array:
    """``[B, 9 + len(channels)]`` a policy's observation of the batched env state ``s``: the
    logged state and the extra channels' readings (``zrange``, ``flow_x``, ``vbat``: fields or
    properties of :class:`sim.fast_env.EnvState`) in state-vector order
    (:func:`mbrl_jax.data.history.ordered_channels`)."""
    cols = [s.obs] + [getattr(s, c)[:, None] for c in ordered_channels(channels)]
    return jnp.concatenate(cols, axis=1) if len(cols) > 1 else s.obs


class Observation(NamedTuple):
    """:func:`observation` with its channels bound (a value: equal channels, one compile)."""

    channels: tuple[str, ...] = ()

    def __call__(self, s) -> jax.Array:
        return observation(s, self.channels)


class FlightPolicy(NamedTuple):
    """A batched policy for :func:`fly`.

    Attributes:
      step: ``(state, obs, key) -> (state, pwm [B, 4])``, pure.
      record: ``(state, obs, pwm [B, 4]) -> state`` for a step flown open loop (the takeoff).
      observe: ``env_state -> obs``, what the policy sees of the batched env state (default the
        9 logged dims, ``[B, 9]``).
    """

    step: Callable[[Any, Any, jax.Array], tuple[Any, jax.Array]]
    record: Callable[[Any, Any, jax.Array], Any]
    observe: Callable[[Any], Any] = Observation()


def random_flight_policy(p_eq, sigma: float) -> FlightPolicy:
    """The paper's random-action controller: per step, per motor, uniform on the 256 grid in
    ``p_eq ± sigma`` (:func:`sim.pwm.sample`). Equal arguments give the same (compiled) policy."""
    p_eq = tuple(float(x) for x in np.broadcast_to(np.asarray(p_eq, np.float64), (4,)))
    return _random_flight_policy(p_eq, float(sigma))


@functools.lru_cache(maxsize=16)
def _random_flight_policy(p_eq: tuple[float, ...], sigma: float) -> FlightPolicy:
    centre = jnp.asarray(p_eq, jnp.float32)

    def step(state, obs, key):
        return state, pwm.sample(key, jnp.broadcast_to(centre, (obs.shape[0], 4)), sigma)

    return FlightPolicy(step=step, record=lambda state, obs, pwm_cmd: state)


def pd_random_flight_policy(
    p_eq, sigma: float, kp: float = 150.0, kd: float = 15.0, kd_yaw: float = 10.0,
    limit: float = 8000.0,
) -> FlightPolicy:  # fmt: skip
    """Random actions around an attitude PD: closed-loop flights that hold level and yaw.

    Per step, per motor, uniform on the 256 grid in ``c ± sigma`` where ``c`` is the command of
    :class:`mbrl_jax.hardware.pd.AttitudePD` (``p_eq`` plus the mixed torques
    ``-kp roll - kd wx``, ``+kp pitch - kd wy`` (the logged pitch is positive nose up, ``wy``
    nose down), ``-kd_yaw wz``, each clipped to ``±limit``) for
    the observed ``[B, 9]`` state. ``sigma = 0`` flies the PD alone. Equal arguments give the
    same (compiled) policy.
    """
    p_eq = tuple(float(x) for x in np.broadcast_to(np.asarray(p_eq, np.float64), (4,)))
    gains = (float(kp), float(kd), float(kd_yaw), float(limit))
    return _explore_policy(p_eq, float(sigma), gains)  # explore_policy without an offset


def explore_policy(p_eq, profile: ExploreProfile) -> FlightPolicy:
    """The random-action flights of ``profile`` (:class:`~mbrl_jax.hardware.pd.ExploreProfile`):
    per step, per motor, uniform on the 256 grid in ``c ± profile.sigma``, ``c`` =
    :func:`~mbrl_jax.hardware.pd.explore_centre` of the observed ``[B, 9]`` state and the
    flight's collective offset, the policy state ``[B, 1]`` (:func:`explore_offsets`). The
    paper's profile (no gains, no offset) is :func:`random_flight_policy` itself, state ``None``."""
    p_eq = tuple(float(x) for x in np.broadcast_to(np.asarray(p_eq, np.float64), (4,)))
    if _is_paper(profile):
        return random_flight_policy(p_eq, profile.sigma)
    return _explore_policy(p_eq, float(profile.sigma), explore_gains(profile))


def _is_paper(profile: ExploreProfile) -> bool:
    """No PD and no offset: the paper's stateless random actions."""
    return explore_gains(profile) is None and profile.collective == 0


@functools.lru_cache(maxsize=16)
def _explore_policy(p_eq: tuple[float, ...], sigma: float, gains) -> FlightPolicy:
    centre = jnp.asarray(p_eq, jnp.float32)

    def step(offset, obs, key):  # offset [B, 1] or None (pd_random_flight_policy)
        c = explore_centre(obs, centre, offset, gains, xp=jnp).astype(jnp.float32)  # [B, 4]
        return offset, pwm.sample(key, c, sigma) if sigma > 0 else c

    return FlightPolicy(step=step, record=lambda state, obs, pwm_cmd: state)


def explore_offsets(key: jax.Array, num_flights: int, profile: ExploreProfile):
    """``[B, 1]`` the flights' collective offsets, uniform in ``± profile.collective`` (float32),
    or ``None`` for the paper's profile (the stateless :func:`random_flight_policy`)."""
    if _is_paper(profile):
        return None
    c = float(profile.collective)
    return jax.random.uniform(key, (int(num_flights), 1), jnp.float32, -c, c)


def mpc_flight_policy(policy, channels: tuple[str, ...] = ()) -> FlightPolicy:
    """Wraps :func:`mbrl_jax.planning.controller.make_policy`'s policy for :func:`fly`;
    ``channels``: its model's ``extra_channels``, appended to the observation."""
    from mbrl_jax.planning.controller import record_step

    return FlightPolicy(step=policy.step, record=record_step, observe=Observation(tuple(channels)))


class FlightCarry(NamedTuple):
    """What a chunk carries: batched env and policy states, the PRNG key, the step count."""

    env_state: Any
    policy_state: Any
    key: jax.Array
    t: jax.Array


def make_chunk(env: Env, policy: FlightPolicy, takeoff, chunk: int, takeoff_gains=None):
    """``advance(carry) -> (carry, rows)``: ``chunk`` control steps of every flight, pure.

    Args:
      env: the fast batched env (:func:`sim.fast_env.make_env`).
      policy: see :class:`FlightPolicy`.
      takeoff: ``[K, 4]`` PWMs flown open loop at steps ``0..K-1`` (``K = 0``: none).
      chunk: steps per call.
      takeoff_gains: the takeoff's attitude feedback (:func:`sim.episode.takeoff_gains`; ``None``:
        the ramp alone), added to the ramp on each flight's observed state
        (:func:`mbrl_jax.hardware.pd.takeoff_command`).

    Returns:
      ``advance``; ``rows`` are :func:`step_record`'s fields, each with a leading ``[chunk]`` axis.
    """
    takeoff = jnp.asarray(np.asarray(takeoff, np.float32).reshape(-1, 4))
    k_takeoff = int(takeoff.shape[0])
    v_step = jax.vmap(env.step)
    rest = rest_height(env.cfg)

    def body(carry: FlightCarry, _):
        s, ps, key, t = carry
        key, kp = jax.random.split(key)
        obs = policy.observe(s)

        def open_loop(ps):
            ramp = takeoff[jnp.minimum(t, k_takeoff - 1)]
            pwm_cmd = takeoff_command(ramp, s.obs, takeoff_gains, xp=jnp).astype(jnp.float32)
            return policy.record(ps, obs, pwm_cmd), pwm_cmd

        def closed_loop(ps):
            ps, pwm_cmd = policy.step(ps, obs, kp)
            return ps, jnp.asarray(pwm_cmd, jnp.float32)

        if k_takeoff:
            ps, pwm_cmd = jax.lax.cond(t < k_takeoff, open_loop, closed_loop, ps)
        else:
            ps, pwm_cmd = closed_loop(ps)
        pwm_cmd = pwm.quantize(pwm_cmd)
        s2 = v_step(s, pwm_cmd)
        return FlightCarry(s2, ps, key, t + 1), step_record(s, s2, pwm_cmd, rest)

    def advance(carry: FlightCarry):
        return jax.lax.scan(body, carry, None, length=chunk)

    return advance


@functools.lru_cache(maxsize=16)
def _compiled_chunk(env: Env, policy: FlightPolicy, takeoff: tuple, chunk: int, gains):
    return jax.jit(make_chunk(env, policy, np.array(takeoff, np.float32), chunk, gains))


@functools.lru_cache(maxsize=16)
def _compiled_reset(env: Env, num_flights: int):
    return jax.jit(lambda key: jax.vmap(env.reset)(jax.random.split(key, num_flights)))


def fly(
    env: Env,
    policy: FlightPolicy,
    policy_state: Any,
    key: jax.Array,
    num_flights: int,
    max_steps: int,
    takeoff,
    chunk: int = 25,
    progress: Callable[[int, int], None] | None = None,
    devices: list | None = None,
    takeoff_gains: tuple | None = None,
) -> Trajectory:
    """Flies ``num_flights`` flights from the ground at once, until all are done.

    Compiles once per (env, policy, takeoff, gains, chunk) and batch size; later calls reuse it.

    Args:
      env: the fast batched env (:func:`sim.fast_env.make_env`); its config's episode rule
        (:mod:`sim.episode`) ends flights.
      policy / policy_state: see :class:`FlightPolicy`; the state must be batched for the flights
        (``None`` for a stateless policy).
      key: PRNG key (resets, policy sampling).
      max_steps: upper bound on control steps (:func:`sim.episode.episode_steps`).
      takeoff: ``[K, 4]`` PWMs of the open-loop takeoff ramp (:func:`sim.episode.takeoff_schedule`).
      chunk: control steps per compiled call (the granularity of early exit).
      progress: called with (flights done, steps flown) after each chunk.
      devices: devices to spread the flights over (default: all; the most that divide
        ``num_flights`` are used, see :mod:`mbrl_jax.experiment.sharding`).
      takeoff_gains: the takeoff's attitude feedback (:func:`sim.episode.takeoff_gains`), or
        ``None`` (default): the ramp flown open loop.

    Returns:
      a :class:`Trajectory` (numpy) with ``T`` = the steps flown (a multiple of ``chunk``).
    """
    k_reset, k_run = jax.random.split(key)
    tk = tuple(map(tuple, np.asarray(takeoff, np.float32).reshape(-1, 4).tolist()))
    gains = None if takeoff_gains is None else tuple(float(g) for g in takeoff_gains)
    advance = _compiled_chunk(env, policy, tk, int(chunk), gains)
    mesh = batch_mesh(int(num_flights), devices)
    carry = FlightCarry(
        shard_batch(_compiled_reset(env, int(num_flights))(k_reset), mesh),
        shard_policy_state(policy_state, mesh),
        k_run,
        jnp.int32(0),
    )
    outs, steps = [], 0
    while steps < max_steps:
        carry, out = advance(carry)
        outs.append(jax.device_get(out))
        steps += chunk
        done = np.asarray(carry.env_state.done)
        if progress is not None:
            progress(int(done.sum()), steps)
        if done.all():
            break
    cols = [np.concatenate(c, axis=0) for c in zip(*outs, strict=True)]
    sf = carry.env_state
    return Trajectory(*cols, reason=np.asarray(sf.reason), flight_time=np.asarray(sf.flight_time),
                      num_steps=cols[5].sum(0))  # fmt: skip


def collect_random(
    env: Env,
    key: jax.Array,
    num_points: int,
    p_eq=None,
    sigma: float = 5000.0,
    takeoff=None,
    num_flights: int = 16,
    max_steps: int | None = None,
    chunk: int = 25,
    progress: Callable[[int, int], None] | None = None,
    flight_id_offset: int = 0,
    policy: FlightPolicy | None = None,
    takeoff_gains: tuple | None = None,
    explore: ExploreProfile | None = None,
) -> tuple[ds_lib.TransitionDataset, list[Trajectory]]:
    """Random-action data: exactly ``num_points`` rows from whole batches of flights.

    Batch ``i`` flies :func:`random_flight_policy` (``p_eq``, default :func:`sim.pwm.hover_pwm`)
    with key ``fold_in(key, i)``, flight ids from ``flight_id_offset + i * num_flights``, until
    ``num_points`` rows
    exist; the last flights are cut. The paper: 124 points at 25 Hz, 394 at 50 Hz.

    Args:
      policy: a stateless :class:`FlightPolicy` to fly instead (e.g.
        :func:`pd_random_flight_policy`); ``p_eq`` still sets the takeoff ramp.
      takeoff: ``[K, 4]`` ramp; default the default :class:`sim.episode.TakeoffProfile` of ``p_eq``.
      takeoff_gains: the takeoff's attitude feedback, as :func:`fly`'s.
      explore: fly :func:`explore_policy` of this profile instead (``sigma`` and ``policy``
        unused), each batch's offsets :func:`explore_offsets` of ``fold_in(batch key, 1)``; its
        ``max_s`` is the env's to apply (:class:`~mbrl_jax.experiment.collectors.SimCollector`
        flies an env whose ``sim.max_time_s`` it caps).
      max_steps: default :func:`sim.episode.episode_steps` of the env's config.
      chunk / progress: as :func:`fly`'s.

    Returns:
      ``(dataset, trajectories)``: the rows, and every batch's :class:`Trajectory`.
    """
    p_eq = pwm.hover_pwm(env.cfg) if p_eq is None else np.asarray(p_eq, np.float32)
    if takeoff is None:
        takeoff = takeoff_schedule(TakeoffProfile(), p_eq, env.control_hz)
    if max_steps is None:
        max_steps = episode_steps(env.cfg, env.control_hz)
    if explore is not None:
        policy = explore_policy(p_eq, explore)
    elif policy is None:
        policy = random_flight_policy(p_eq, sigma)
    parts, trajs, total = [], [], 0
    while total < num_points:
        i = len(trajs)
        k = jax.random.fold_in(key, i)
        state = None
        if explore is not None:
            state = explore_offsets(jax.random.fold_in(k, 1), num_flights, explore)
        traj = fly(env, policy, state, k, num_flights, max_steps, takeoff, chunk=chunk,
                   progress=progress, takeoff_gains=takeoff_gains)  # fmt: skip
        parts.append(trajectory_to_dataset(traj, flight_id_offset + i * num_flights))
        trajs.append(traj)
        total += len(parts[-1])
    return ds_lib.concatenate(parts).select(np.arange(num_points)), trajs


def trajectory_to_dataset(
    traj: Trajectory, flight_id_offset: int = 0, skip_steps: int = 0
) -> ds_lib.TransitionDataset:
    """Valid rows of a :class:`Trajectory` as a dataset, flight-major, flight ids from the offset.

    ``skip_steps`` drops each flight's first rows (e.g. the takeoff ramp) without renumbering.
    """
    valid = np.asarray(traj.valid)  # [T, B]
    t_len, b = valid.shape
    steps = np.broadcast_to(np.arange(t_len)[:, None], (t_len, b))
    k = (valid & (steps >= skip_steps)).T  # flight-major: [B, T]

    def rows(x):
        return np.swapaxes(np.asarray(x), 0, 1)[k]

    fids = np.broadcast_to(np.arange(b)[:, None] + flight_id_offset, (b, t_len))[k]
    st = steps.T[k]
    return ds_lib.make_dataset(
        states=rows(traj.obs),
        actions=rows(traj.actions),
        next_states=rows(traj.next_obs),
        flight_ids=fids,
        steps=st,
        seq_ids=st % 65536,
        timestamps=rows(traj.time).astype(np.float64),
        vbat=rows(traj.vbat),
        zrange=rows(traj.zrange),
        flow_x=rows(traj.flow[..., 0]),
        flow_y=rows(traj.flow[..., 1]),
        vel_x=rows(traj.vel_est[..., 0]),
        vel_y=rows(traj.vel_est[..., 1]),
        vel_z=rows(traj.vel_est[..., 2]),
    )


def flown_pitch_roll(traj: Trajectory) -> np.ndarray:
    """``[m, 2]`` logged (pitch, roll) of every step flown after liftoff (airborne time)."""
    air = np.asarray(traj.airborne)
    obs = np.asarray(traj.obs)
    return np.stack([obs[..., 4][air], obs[..., 3][air]], axis=-1)


def airborne_heights(traj: Trajectory) -> list[np.ndarray]:
    """Per flight, the true heights above rest (m) of the steps flown after liftoff."""
    air, h = np.asarray(traj.airborne), np.asarray(traj.height)
    return [h[air[:, b], b] for b in range(air.shape[1])]
