"""The flight runner: what the policy observes, one compile, the ramp, the PWM rule, the dataset."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.experiment import flights
from mbrl_jax.hardware.pd import ExploreProfile, explore_centre, explore_gains, pd_command
from sim import constants
from sim import dynamics as dyn
from sim.config import SimConfig
from sim.episode import TakeoffProfile, takeoff_gains, takeoff_schedule
from sim.fast_env import make_env
from sim.pwm import hover_pwm, quantize

STEPS, B = 16, 2


def _recorder(p_eq, channels) -> flights.FlightPolicy:
    """A policy that logs every observation it is shown into its state ``(t, [T, B, S'])``."""

    def log(ps, obs):
        t, buf = ps
        return t + 1, buf.at[t].set(obs)

    def step(ps, obs, key):
        return log(ps, obs), jnp.broadcast_to(p_eq, (obs.shape[0], 4))

    return flights.FlightPolicy(
        step=step, record=lambda ps, obs, pwm: log(ps, obs), observe=flights.Observation(channels)
    )


def test_policy_observation_carries_the_height_flow_and_vbat():
    """The chunk shows the policy ``[obs, zrange, flow_x, flow_y, vbat]`` (the state-vector
    order, whatever order the channels are named in), open loop and closed."""
    cfg = SimConfig(zrange_drop_prob=0.0)
    env = make_env(cfg, 50)
    p_eq = hover_pwm(cfg)
    takeoff = takeoff_schedule(TakeoffProfile(), p_eq, 50)  # 13 steps: then the policy
    assert len(takeoff) < STEPS
    policy = _recorder(jnp.asarray(p_eq), ("zrange", "vbat", "flow_x", "flow_y"))
    advance = jax.jit(flights.make_chunk(env, policy, takeoff, STEPS))
    k_reset, k_run = jax.random.split(jax.random.key(0))
    ps0 = (jnp.int32(0), jnp.zeros((STEPS, B, 13), jnp.float32))
    s0 = jax.vmap(env.reset)(jax.random.split(k_reset, B))
    carry, outs = advance(flights.FlightCarry(s0, ps0, k_run, jnp.int32(0)))
    traj = flights.Trajectory(*outs, reason=None, flight_time=None, num_steps=None)
    seen = np.asarray(carry.policy_state[1])
    np.testing.assert_array_equal(seen[..., :9], np.asarray(traj.obs))
    np.testing.assert_array_equal(seen[..., 9], np.asarray(traj.zrange))
    np.testing.assert_array_equal(seen[..., 10:12], np.asarray(traj.flow))
    np.testing.assert_array_equal(seen[..., 12], np.asarray(traj.vbat))
    f = np.asarray(traj.flow)
    assert np.all(f == np.round(f)) and np.any(f != 0)  # whole counts, live once airborne
    z = np.asarray(traj.zrange)
    assert np.all((z > 0.0) & (z < 0.5)) and np.unique(z).size > 1  # a live reading, in metres
    # the observation of a bare env state: the same order
    obs = np.asarray(flights.observation(s0, ("vbat", "zrange")))
    assert obs.shape == (B, 11) and np.all(obs[:, 9] == np.asarray(s0.zrange))
    assert flights.observation(s0).shape == (B, 9)


def test_flights_compile_once_fly_the_ramp_and_stop_at_done():
    env = make_env(SimConfig(max_time_s=1.0), 50)
    p_eq = jnp.asarray(hover_pwm(env.cfg))
    ramp = takeoff_schedule(TakeoffProfile(), hover_pwm(env.cfg), 50)
    traces = []

    def step(ps, obs, key):
        traces.append(1)
        return ps + 1, jnp.broadcast_to(p_eq, (obs.shape[0], 4))

    policy = flights.FlightPolicy(step=step, record=lambda ps, obs, pwm: ps + 1)
    for seed in range(2):
        traj = flights.fly(env, policy, jnp.zeros(3), jax.random.key(seed), 3, 120, ramp, chunk=20)
    assert len(traces) == 1  # one trace for both calls
    np.testing.assert_array_equal(traj.actions[: len(ramp)], np.stack([ramp] * 3, 1))
    assert len(traj.obs) % 20 == 0 and len(traj.obs) <= 120
    n = traj.num_steps
    assert all(int(r) != constants.RUNNING for r in traj.reason)
    assert not traj.valid[-1].any()  # the runner stopped once every flight was done
    # airborne time: from liftoff (the first airborne row) to the end of the flight
    for b in range(3):
        rows = np.flatnonzero(traj.airborne[:, b])
        flown = 0.0 if len(rows) == 0 else (n[b] - rows[0]) / 50  # from its first row
        assert abs(float(traj.flight_time[b]) - flown) < 1e-4
        assert np.all(traj.height[rows, b] >= env.cfg.liftoff_height)
        assert float(traj.flight_time[b]) <= 1.0 + 1e-4  # the airborne cap
        np.testing.assert_array_equal(traj.valid[:, b], np.arange(len(traj.obs)) < n[b])
    ds = flights.trajectory_to_dataset(traj, flight_id_offset=10)
    assert len(ds) == n.sum() and set(np.unique(ds.flight_ids)) == {10, 11, 12}
    first = np.flatnonzero(ds.flight_ids == 10)  # flight-major: flight 0's rows, then 1's
    np.testing.assert_array_equal(ds.flow_x[first], traj.flow[: n[0], 0, 0])
    np.testing.assert_array_equal(ds.flow_y[first], traj.flow[: n[0], 0, 1])
    np.testing.assert_array_equal(ds.vel_x[first], traj.vel_est[: n[0], 0, 0])
    np.testing.assert_array_equal(ds.vel_y[first], traj.vel_est[: n[0], 0, 1])
    skipped = flights.trajectory_to_dataset(traj, skip_steps=len(ramp))
    assert len(skipped) == n.sum() - 3 * len(ramp) and skipped.steps.min() == len(ramp)


def test_takeoff_feedback_adds_the_pd_torques_on_each_flights_observed_state():
    """With the takeoff's gains, each ramp step commands the ramp plus the attitude PD's torques
    on that flight's observation (the hardware loop's rule), and a weak motor's takeoff hands
    over less tilted than the same flights flown open loop."""
    env = make_env(SimConfig(thrust_scale=(1.0, 0.9, 1.0, 1.0)), 50)
    p_eq = np.full(4, 36344.1, np.float32)  # the nominal robot's, as a user would configure
    prof = TakeoffProfile(kp=300.0, kd=20.0, kd_yaw=10.0)
    ramp, gains = takeoff_schedule(prof, p_eq, 50), takeoff_gains(prof)
    k, b = len(ramp), 16
    hover = flights.FlightPolicy(
        step=lambda ps, obs, key: (ps, jnp.broadcast_to(jnp.asarray(p_eq), (obs.shape[0], 4))),
        record=lambda ps, obs, pwm: ps,
    )

    def handover(g):
        traj = flights.fly(env, hover, None, jax.random.key(3), b, k, ramp, chunk=k,
                           takeoff_gains=g)  # fmt: skip
        rpy = np.asarray(jax.vmap(dyn.euler_from_quat)(jnp.asarray(traj.quat[k - 1])))
        return traj, np.degrees(np.abs(rpy[:, :2]).max(1))

    traj, tilt = handover(gains)
    open_traj, open_tilt = handover(None)
    np.testing.assert_array_equal(open_traj.actions, np.broadcast_to(ramp[:, None], (k, b, 4)))
    # in float32, as flown: a ramp PWM on the 256 grid minus a tiny torque floors a step lower
    obs, rows = jnp.asarray(traj.obs[:k]), jnp.asarray(ramp[:, None])
    want = np.asarray(quantize(pd_command(obs, rows, *gains, xp=jnp).astype(jnp.float32)))
    valid = traj.valid[:k]
    np.testing.assert_array_equal(traj.actions[:k][valid], want[valid])
    assert np.abs(traj.actions[:k][valid] - ramp[:, None].repeat(b, 1)[valid]).max() >= 256
    assert np.median(tilt) < 0.6 * np.median(open_tilt), (np.median(tilt), np.median(open_tilt))


def test_commands_are_applied_as_the_firmware_applies_them():
    """Off-grid PWMs fly floored to the 256 grid (the high byte): logged and applied alike."""
    env = make_env(SimConfig(max_time_s=0.5, cmd_delay_s=0.0), 50)
    offgrid = jnp.asarray(hover_pwm(env.cfg)).at[1].set(36351.9).at[2].set(36352.0)

    def step(ps, obs, key):
        return ps, jnp.broadcast_to(offgrid, (obs.shape[0], 4))

    policy = flights.FlightPolicy(step=step, record=lambda ps, obs, pwm: ps)
    traj = flights.fly(env, policy, None, jax.random.key(0), 2, 10, np.zeros((0, 4)), chunk=10)
    want = np.floor(np.asarray(offgrid) / 256) * 256  # 36096, 36096, 36352, 36096
    np.testing.assert_array_equal(want, [36096, 36096, 36352, 36096])
    np.testing.assert_array_equal(
        traj.actions[traj.valid], np.broadcast_to(want, (traj.valid.sum(), 4))
    )
    np.testing.assert_array_equal(traj.applied_pwm[traj.valid], traj.actions[traj.valid])


def test_random_collection_has_exact_points_and_schema():
    env = make_env(SimConfig(max_time_s=2.0), 25)
    ds, trajs = flights.collect_random(env, jax.random.key(0), 124, num_flights=4)
    ds_lib.validate(ds)
    assert len(ds) == 124 and len(trajs) >= 1
    assert sum(int(t.num_steps.sum()) for t in trajs) >= 124
    for f in np.unique(ds.flight_ids):
        rows = ds.select(ds.flight_ids == f)
        np.testing.assert_array_equal(rows.steps, np.arange(len(rows)))
        np.testing.assert_array_equal(rows.states[1:], rows.next_states[:-1])
        np.testing.assert_allclose(np.diff(rows.timestamps), 1 / 25, atol=1e-5)
    assert np.all(ds.actions % 256 == 0)
    after_ramp = ds.steps >= len(takeoff_schedule(TakeoffProfile(), hover_pwm(env.cfg), 25))
    assert np.all(np.abs(ds.actions[after_ramp] - hover_pwm(env.cfg)) <= 5000.0)
    assert np.all((ds.vbat > 3.0) & (ds.vbat < 4.3))
    assert np.all((ds.zrange >= 0.0) & (ds.zrange < 3.0))  # the height sensor, metres
    assert ds.zrange.max() > 0.05  # the takeoff lifts every flight above 5 cm
    # equal arguments: the same policy object, so the same compiled chunk
    assert flights.random_flight_policy(hover_pwm(env.cfg), 5000) is flights.random_flight_policy(
        np.asarray(hover_pwm(env.cfg), np.float64), 5000.0
    )


def test_explore_flights_centre_each_step_on_the_pd_plus_the_flights_offset():
    """``explore`` with gains and a collective offset: after the ramp every flown PWM lies in
    ``c +- sigma`` of :func:`~mbrl_jax.hardware.pd.explore_centre` on that flight's own
    observation and offset (the hardware's rule), the offsets differ between flights, the PD
    keeps the flights level longer than the paper's random actions, and ``max_s`` (the env's
    ``sim.max_time_s``) ends them at the cap. The paper's profile is the paper's policy."""
    prof = ExploreProfile(sigma=1000.0, kp=150.0, kd=15.0, kd_yaw=10.0, collective=2000.0)
    env = make_env(SimConfig(max_time_s=1.0), 50)
    p_eq = np.asarray(hover_pwm(env.cfg), np.float32)
    ramp = takeoff_schedule(TakeoffProfile(), p_eq, 50)
    k, b = len(ramp), 8
    key = jax.random.key(5)
    ds, (traj, *_) = flights.collect_random(env, key, 8 * 40, p_eq, takeoff=ramp, num_flights=b,
                                            explore=prof)  # fmt: skip
    offsets = np.asarray(flights.explore_offsets(jax.random.fold_in(jax.random.fold_in(key, 0), 1),
                                                 b, prof))  # fmt: skip
    assert offsets.shape == (b, 1) and np.abs(offsets).max() <= 2000.0 and np.ptp(offsets) > 500.0
    obs, act, valid = traj.obs[k:], traj.actions[k:], traj.valid[k:]
    c = np.asarray(explore_centre(jnp.asarray(obs), jnp.asarray(p_eq), jnp.asarray(offsets),
                                  explore_gains(prof), xp=jnp))  # fmt: skip
    dev = (act - c)[valid]
    assert np.abs(dev).max() <= 1000.0 + 1e-3 and abs(dev.mean()) < 150.0
    assert np.all(act[valid] % 256 == 0)
    assert np.abs(c - (p_eq + offsets))[valid].max() > 200.0  # the PD acted
    # level flights to the 1 s cap, against the paper's random actions tipping over
    names = [constants.REASONS[int(r)] for r in traj.reason]
    assert names.count("time_cap") >= b // 2, names
    _, (ptraj, *_) = flights.collect_random(
        env, key, 8 * 40, p_eq, takeoff=ramp, num_flights=b, explore=ExploreProfile()
    )
    assert traj.flight_time.mean() > 2 * ptraj.flight_time.mean()
    assert flights.explore_policy(p_eq, ExploreProfile(sigma=5000.0)) is (
        flights.random_flight_policy(p_eq, 5000.0)
    )
    assert flights.explore_offsets(key, b, ExploreProfile()) is None
