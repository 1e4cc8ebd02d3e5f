"""Batched flight collection from the fast env into the core `TransitionDataset`.

A flight starts on the floor, runs the paper's open-loop takeoff ramp for its first K control
steps (whatever the policy says), then the policy, until the env reports ``done`` or
``max_steps``. The whole batch of flights is ONE ``jax.jit``: ``lax.scan`` over steps, the env
``vmap``-ed over flights, the policy called once per step on the batch ``obs [B, 9]``.

Row ``t`` of a flight is ``(obs_t, pwm_t, obs_{t+1})``, ``pwm_t`` the command sent after seeing
``obs_t``; rows stop at ``done``. Sequence ids are the 16-bit command ids (``step % 65536``),
timestamps are sim seconds when ``obs_t`` arrived, ``vbat`` the logged battery voltage and
``zrange`` the height sensor's reading (m, :mod:`sim.zranger`) at ``obs_t`` -- the same columns the
hardware logger writes.

Policy contract: ``policy_step(policy_state, obs [B, 9], key) -> (policy_state, pwm [B, 4])``, pure.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data import dataset as ds_lib
from sim.episode import TakeoffProfile, episode_steps, rest_height, takeoff_schedule
from sim.fast_env import Env
from sim.pwm import hover_pwm, quantize, sample

PolicyStep = Callable[[Any, jax.Array, jax.Array], tuple[Any, jax.Array]]


class Trajectory(NamedTuple):
    """Flights of one batch, step-major. ``T`` = max_steps, ``B`` = flights.

    Attributes:
      obs: ``[T, B, 9]`` obs_t. actions: ``[T, B, 4]`` commanded PWM (on the 256 grid).
      next_obs: ``[T, B, 9]`` obs_{t+1}. time: ``[T, B]`` sim time of obs_t (s).
      vbat: ``[T, B]`` logged volts at obs_t. valid: ``[T, B]`` the row exists (flight not done).
      applied_pwm: ``[T, B, 4]`` PWM the motors ran at the end of step t (after the delay).
      pos: ``[T, B, 3]`` and quat ``[T, B, 4]``: true pose after step t (for plots/renders).
      airborne: ``[T, B]`` the row is valid and the body had lifted off when obs_t was taken.
      height: ``[T, B]`` true height of the COM above its resting height when obs_t was taken.
      zrange: ``[T, B]`` the height sensor's reading (m) at obs_t.
      reason: ``[B]`` int32 termination reason (``constants.REASONS``; 0 = hit max_steps).
      flight_time: ``[B]`` airborne seconds (:mod:`sim.episode`). num_steps: ``[B]`` valid rows.
    """

    obs: jax.Array
    actions: jax.Array
    next_obs: jax.Array
    time: jax.Array
    vbat: jax.Array
    valid: jax.Array
    applied_pwm: jax.Array
    pos: jax.Array
    quat: jax.Array
    airborne: jax.Array
    height: jax.Array
    zrange: jax.Array
    reason: jax.Array
    flight_time: jax.Array
    num_steps: jax.Array


def step_record(s, s2, pwm, rest: float) -> tuple:
    """The per-step fields of a :class:`Trajectory` (up to ``reason``) for the step ``s -> s2``
    under ``pwm [B, 4]`` (``rest``: the resting height); every flight runner logs with it."""
    return (s.obs, pwm, s2.obs, s.time, s.vbat, ~s.done, s2.applied_pwm, s2.pos, s2.quat,
            s.airborne & ~s.done, s.pos[..., 2] - rest, s.zrange)  # fmt: skip


def make_run_flights(
    env: Env,
    policy_step: PolicyStep,
    num_flights: int,
    max_steps: int,
    takeoff: jax.Array | None = None,
) -> Callable[[jax.Array, Any], tuple[Trajectory, Any]]:
    """Compiles ``run(key, policy_state) -> (Trajectory, policy_state)`` for a fixed batch.

    Args:
      env: from :func:`sim.fast_env.make_env`.
      policy_step: pure batched policy (see module docstring).
      num_flights: ``B``. max_steps: ``T`` control steps per flight (the scan length).
      takeoff: ``[K, 4]`` PWMs forced for the first K steps; default the default
        :class:`sim.episode.TakeoffProfile` of :func:`hover_pwm`. ``jnp.zeros((0, 4))``: none.
    """
    if takeoff is None:
        takeoff = takeoff_schedule(TakeoffProfile(), hover_pwm(env.cfg), env.control_hz)
    takeoff = jnp.asarray(takeoff, jnp.float32)
    k_takeoff = int(takeoff.shape[0])
    v_reset, v_step = jax.vmap(env.reset), jax.vmap(env.step)
    rest = rest_height(env.cfg)

    def run(key, policy_state):
        k_reset, k_pol = jax.random.split(key)
        states = v_reset(jax.random.split(k_reset, num_flights))

        def body(carry, t):
            s, ps, k = carry
            k, kp = jax.random.split(k)
            ps, pwm = policy_step(ps, s.obs, kp)
            pwm = jnp.asarray(pwm, jnp.float32)
            if k_takeoff:
                ramp = takeoff[jnp.minimum(t, k_takeoff - 1)]
                pwm = jnp.where(t < k_takeoff, jnp.broadcast_to(ramp, pwm.shape), pwm)
            pwm = quantize(pwm)
            s2 = v_step(s, pwm)
            return (s2, ps, k), step_record(s, s2, pwm, rest)

        (sf, ps, _), outs = jax.lax.scan(body, (states, policy_state, k_pol), jnp.arange(max_steps))
        traj = Trajectory(
            *outs, reason=sf.reason, flight_time=sf.flight_time, num_steps=jnp.sum(outs[5], 0)
        )
        return traj, ps

    return jax.jit(run)


@functools.lru_cache(maxsize=32)
def _cached_runner(env, policy_step, num_flights, max_steps, takeoff_key):
    takeoff = None if takeoff_key is None else jnp.asarray(np.array(takeoff_key, np.float32))
    return make_run_flights(env, policy_step, num_flights, max_steps, takeoff)


def run_flights(env, policy_step, policy_state, key, num_flights, max_steps, takeoff=None):
    """Runs ``num_flights`` flights in one compiled call (compiled once per static signature).

    Returns ``(Trajectory, policy_state)``; see :func:`make_run_flights`.
    """
    tk = None if takeoff is None else tuple(map(tuple, np.asarray(takeoff).tolist()))
    runner = _cached_runner(env, policy_step, int(num_flights), int(max_steps), tk)
    return runner(key, policy_state)


def trajectory_to_dataset(
    traj: Trajectory, flight_id_offset: int = 0, skip_steps: int = 0
) -> ds_lib.TransitionDataset:
    """Valid rows of a :class:`Trajectory` as a dataset, flight-major, flight ids from the offset.

    ``skip_steps`` drops each flight's first rows (e.g. the takeoff ramp) without renumbering.
    """
    valid = np.asarray(traj.valid)  # [T, B]
    t_len, b = valid.shape
    steps = np.broadcast_to(np.arange(t_len)[:, None], (t_len, b))
    keep = valid & (steps >= skip_steps)
    # flight-major order: transpose to [B, T]
    k = keep.T

    def rows(x):
        x = np.asarray(x)
        return np.swapaxes(x, 0, 1)[k]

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
    )


def random_policy(p_eq, sigma: float) -> PolicyStep:
    """The paper's random-action policy: per step, per motor, uniform on the 256 grid."""
    p_eq = jnp.asarray(p_eq, jnp.float32)

    def policy_step(state, obs, key):
        return state, sample(key, jnp.broadcast_to(p_eq, (obs.shape[0], 4)), sigma)

    return policy_step


def collect_random(
    env: Env,
    key: jax.Array,
    num_points: int,
    p_eq=None,
    sigma: float = 5000.0,
    batch_flights: int = 16,
    max_steps: int | None = None,
    flight_id_offset: int = 0,
) -> ds_lib.TransitionDataset:
    """Random-action initial data: exactly ``num_points`` rows from whole batches of flights.

    Flights take off with the ramp, then fly random PWMs around ``p_eq`` (default
    :func:`hover_pwm`); batches are collected until ``num_points`` rows exist and the last flight
    is cut. The paper: 124 points at 25 Hz, 394 at 50 Hz.
    """
    p_eq = hover_pwm(env.cfg) if p_eq is None else np.asarray(p_eq, np.float32)
    if max_steps is None:
        max_steps = episode_steps(env.cfg, env.control_hz)
    policy = _random_policy_cached(tuple(np.broadcast_to(p_eq, (4,)).tolist()), float(sigma))
    parts, total, offset = [], 0, flight_id_offset
    while total < num_points:
        key, k = jax.random.split(key)
        traj, _ = run_flights(env, policy, None, k, batch_flights, max_steps)
        part = trajectory_to_dataset(traj, offset)
        parts.append(part)
        total += len(part)
        offset += batch_flights
    return ds_lib.concatenate(parts).select(np.arange(num_points))


@functools.lru_cache(maxsize=16)
def _random_policy_cached(p_eq: tuple, sigma: float) -> PolicyStep:
    return random_policy(np.array(p_eq, np.float32), sigma)
