"""The batched flight runner: what the policy observes (the logged state and extra channels)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.experiment import flights
from sim.collect import Trajectory
from sim.config import SimConfig
from sim.episode import TakeoffProfile, takeoff_schedule
from sim.fast_env import make_env
from sim.pwm import hover_pwm

STEPS, B = 16, 2


def _recorder(p_eq) -> flights.FlightPolicy:
    """A policy that logs every observation it is shown into its state ``(t, [T, B, S'])``."""

    def log(ps, obs):
        t, buf = ps
        return t + 1, buf.at[t].set(obs)

    def step(ps, obs, key):
        return log(ps, obs), jnp.broadcast_to(p_eq, (obs.shape[0], 4))

    return flights.FlightPolicy(step=step, record=lambda ps, obs, pwm: log(ps, obs))


def test_policy_observation_carries_the_height_reading_and_vbat():
    """The chunk that :func:`flights.fly` runs shows the policy ``[obs, zrange, vbat]`` (the
    state-vector order, whatever order the channels are named in), open loop and closed."""
    cfg = SimConfig(zrange_drop_prob=0.0)
    env = make_env(cfg, 50)
    p_eq = hover_pwm(cfg)
    takeoff = takeoff_schedule(TakeoffProfile(), p_eq, 50)  # 13 steps: then the policy
    assert len(takeoff) < STEPS
    tk = tuple(np.asarray(takeoff, np.float32).reshape(-1).tolist())
    advance = flights._chunk_fn(env, _recorder(jnp.asarray(p_eq)), STEPS, tk, ("zrange", "vbat"))
    k_reset, k_run = jax.random.split(jax.random.key(0))
    ps0 = (jnp.int32(0), jnp.zeros((STEPS, B, 11), jnp.float32))
    carry = flights.FlightCarry(flights._reset_fn(env, B)(k_reset), ps0, k_run, jnp.int32(0))
    carry, outs = advance(carry)
    traj = Trajectory(*outs, reason=None, flight_time=None, num_steps=None)
    seen = np.asarray(carry.policy_state[1])
    np.testing.assert_array_equal(seen[..., :9], np.asarray(traj.obs))
    np.testing.assert_array_equal(seen[..., 9], np.asarray(traj.zrange))
    np.testing.assert_array_equal(seen[..., 10], np.asarray(traj.vbat))
    z = np.asarray(traj.zrange)
    assert np.all((z > 0.0) & (z < 0.5)) and np.unique(z).size > 1  # a live reading, in metres
    # the observation of a bare env state: the same order
    s = flights._reset_fn(env, B)(k_reset)
    obs = np.asarray(flights.observation(s, ("vbat", "zrange")))
    assert obs.shape == (B, 11) and np.all(obs[:, 9] == np.asarray(s.zrange))
    assert flights.observation(s).shape == (B, 9)
