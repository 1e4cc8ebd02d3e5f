"""Batched flight collection into the core dataset type."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data import dataset as ds_lib
from sim import collect, constants
from sim.config import SimConfig
from sim.episode import TakeoffProfile, takeoff_schedule
from sim.fast_env import make_env
from sim.pwm import hover_pwm


def test_random_collection_has_exact_points_and_schema():
    env = make_env(SimConfig(max_time_s=2.0), 25)
    ds = collect.collect_random(env, jax.random.key(0), 124, batch_flights=4)
    ds_lib.validate(ds)
    assert len(ds) == 124
    for f in np.unique(ds.flight_ids):
        rows = ds.select(ds.flight_ids == f)
        np.testing.assert_array_equal(rows.steps, np.arange(len(rows)))
        np.testing.assert_array_equal(rows.states[1:], rows.next_states[:-1])
        np.testing.assert_allclose(np.diff(rows.timestamps), 1 / 25, atol=1e-5)
    assert np.all(ds.actions % 256 == 0)
    assert np.all((ds.vbat > 3.0) & (ds.vbat < 4.3))
    assert np.all((ds.zrange >= 0.0) & (ds.zrange < 3.0))  # the height sensor, metres
    assert ds.zrange.max() > 0.05  # the takeoff lifts every flight above 5 cm


def test_policy_flights_one_compile_ramp_and_stop_at_done():
    env = make_env(SimConfig(max_time_s=1.0), 50)
    traces = []
    p_eq = jnp.asarray(hover_pwm(env.cfg))

    def policy(ps, obs, key):
        traces.append(1)
        return ps + 1, jnp.broadcast_to(p_eq, (obs.shape[0], 4))

    for seed in range(2):
        traj, ps = collect.run_flights(env, policy, jnp.zeros(()), jax.random.key(seed), 3, 120)
    assert len(traces) == 1 and int(ps) == 120
    ramp = takeoff_schedule(TakeoffProfile(), hover_pwm(env.cfg), 50)
    np.testing.assert_array_equal(np.asarray(traj.actions[: len(ramp)]), np.stack([ramp] * 3, 1))
    n = np.asarray(traj.num_steps)
    assert all(int(r) != constants.RUNNING for r in np.asarray(traj.reason))
    # airborne time: from liftoff (the first airborne row) to the end of the flight
    air = np.asarray(traj.airborne)
    for b in range(3):
        rows = np.flatnonzero(air[:, b])
        flown = 0.0 if len(rows) == 0 else (n[b] - rows[0]) / 50  # from its first row
        assert abs(float(traj.flight_time[b]) - flown) < 1e-4
        assert np.all(np.asarray(traj.height)[rows, b] >= env.cfg.liftoff_height)
        assert float(traj.flight_time[b]) <= 1.0 + 1e-4  # the airborne cap
    ds = collect.trajectory_to_dataset(traj, flight_id_offset=10)
    assert len(ds) == n.sum() and set(np.unique(ds.flight_ids)) == {10, 11, 12}
    skipped = collect.trajectory_to_dataset(traj, skip_steps=len(ramp))
    assert len(skipped) == n.sum() - 3 * len(ramp) and skipped.steps.min() == len(ramp)
