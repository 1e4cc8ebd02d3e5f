"""Flying F simulated flights at once: batched env, batched policy, chunked so they can end early.

One compiled chunk advances every flight ``chunk`` control steps (``lax.scan`` over steps, the env
``vmap``-ed over flights, the policy called once per step on the batch); a thin Python loop runs
chunks until every flight is done or the time cap is reached, so a rollout of flights that crash
in 0.3 s costs 0.3 s of planning, not the 10 s cap, and a progress bar can follow the flights.

The first K steps of every flight are the paper's open-loop takeoff ramp; the policy still sees
them (its history records the ramp's observations and PWMs, via ``record``) so that its first
plan starts from a true 4-step history.

Rows and fields are those of :class:`sim.collect.Trajectory`, so
:func:`sim.collect.trajectory_to_dataset` turns the result into the project's dataset format.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data.history import ordered_channels
from mbrl_jax.experiment.sharding import batch_mesh, shard_batch, shard_policy_state
from sim.collect import Trajectory, step_record
from sim.episode import rest_height
from sim.fast_env import Env
from sim.pwm import quantize, sample


class FlightPolicy(NamedTuple):
    """A batched policy for :func:`fly`.

    Attributes:
      step: ``(state, obs [B, S'], key) -> (state, pwm [B, 4])``, pure.
      record: ``(state, obs [B, S'], pwm [B, 4]) -> state`` for a step flown open loop.
    """

    step: Callable[[Any, jax.Array, jax.Array], tuple[Any, jax.Array]]
    record: Callable[[Any, jax.Array, jax.Array], Any]


def random_flight_policy(p_eq, sigma: float) -> FlightPolicy:
    """The paper's random-action controller (uniform on the 256 grid around ``p_eq``)."""
    p_eq = jnp.asarray(p_eq, jnp.float32)

    def step(state, obs, key):
        return state, sample(key, jnp.broadcast_to(p_eq, (obs.shape[0], 4)), sigma)

    return FlightPolicy(step=step, record=lambda state, obs, pwm: state)


def mpc_flight_policy(policy) -> FlightPolicy:
    """Wraps :func:`mbrl_jax.planning.controller.make_policy`'s policy for :func:`fly`."""
    from mbrl_jax.planning.controller import record_step

    return FlightPolicy(step=policy.step, record=record_step)


class FlightCarry(NamedTuple):
    env_state: Any
    policy_state: Any
    key: jax.Array
    t: jax.Array


def observation(s, channels: tuple[str, ...] = ()) -> jax.Array:
    """``[B, 9 + len(channels)]`` the policy's observation of the batched env state ``s``: the
    logged state and the extra channels' readings (``zrange``, ``vbat``: fields of
    :class:`sim.fast_env.EnvState`) in state-vector order
    (:func:`mbrl_jax.data.history.ordered_channels`)."""
    cols = [s.obs] + [getattr(s, c)[:, None] for c in ordered_channels(channels)]
    return jnp.concatenate(cols, axis=1) if len(cols) > 1 else s.obs


@functools.lru_cache(maxsize=16)
def _chunk_fn(env: Env, policy: FlightPolicy, chunk: int, takeoff_key: tuple, channels: tuple):
    takeoff = jnp.asarray(np.array(takeoff_key, np.float32).reshape(-1, 4))
    k_takeoff = int(takeoff.shape[0])
    v_step = jax.vmap(env.step)
    rest = rest_height(env.cfg)

    def body(carry: FlightCarry, _):
        s, ps, key, t = carry
        key, kp = jax.random.split(key)
        obs = observation(s, channels)

        def open_loop(ps):
            pwm = jnp.broadcast_to(takeoff[jnp.minimum(t, k_takeoff - 1)], (obs.shape[0], 4))
            return policy.record(ps, obs, pwm), pwm

        def closed_loop(ps):
            ps, pwm = policy.step(ps, obs, kp)
            return ps, jnp.asarray(pwm, jnp.float32)

        if k_takeoff:
            ps, pwm = jax.lax.cond(t < k_takeoff, open_loop, closed_loop, ps)
        else:
            ps, pwm = closed_loop(ps)
        pwm = quantize(pwm)
        s2 = v_step(s, pwm)
        return FlightCarry(s2, ps, key, t + 1), step_record(s, s2, pwm, rest)

    @jax.jit
    def advance(carry: FlightCarry):
        return jax.lax.scan(body, carry, None, length=chunk)

    return advance


@functools.lru_cache(maxsize=16)
def _reset_fn(env: Env, num_flights: int):
    return jax.jit(lambda key: jax.vmap(env.reset)(jax.random.split(key, num_flights)))


def fly(
    env: Env,
    policy: FlightPolicy,
    policy_state: Any,
    key: jax.Array,
    num_flights: int,
    max_steps: int,
    takeoff: np.ndarray,
    chunk: int = 25,
    channels: tuple[str, ...] = (),
    progress: Callable[[int, int], None] | None = None,
    devices: list | None = None,
) -> Trajectory:
    """Flies ``num_flights`` flights from the ground at once, until all are done.

    Args:
      env: the fast batched env (``sim.fast_env.make_env``); its config's episode rule
        (:mod:`sim.episode`) ends flights.
      policy / policy_state: see :class:`FlightPolicy`; the state must be batched for the flights.
      key: PRNG key (resets, policy sampling).
      max_steps: upper bound on control steps (:func:`sim.episode.episode_steps`).
      takeoff: ``[K, 4]`` PWMs of the open-loop takeoff ramp.
      chunk: control steps per compiled call (the granularity of early exit).
      channels: extra state channels appended to the policy's observation (the model's
        ``extra_channels``: ``zrange`` the height reading, ``vbat`` the battery voltage).
      progress: called with (flights done, steps flown) after each chunk.
      devices: devices to spread the flights over (default: all; the most that divide
        ``num_flights`` are used, see :mod:`mbrl_jax.experiment.sharding`).

    Returns:
      a :class:`sim.collect.Trajectory` with ``T`` = the steps flown (a multiple of ``chunk``).
    """
    k_reset, k_run = jax.random.split(key)
    tk = tuple(np.asarray(takeoff, np.float32).reshape(-1).tolist())
    advance = _chunk_fn(env, policy, int(chunk), tk, ordered_channels(tuple(channels)))
    mesh = batch_mesh(int(num_flights), devices)
    carry = FlightCarry(
        shard_batch(_reset_fn(env, int(num_flights))(k_reset), mesh),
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
    valid = cols[5]
    return Trajectory(
        *cols,
        reason=np.asarray(sf.reason),
        flight_time=np.asarray(sf.flight_time),
        num_steps=valid.sum(0),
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
