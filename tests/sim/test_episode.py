"""What a flight is (sim/episode.py), the same in every backend: airborne time, no liftoff,
landing as a crash, the takeoff profile."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import constants
from sim import dynamics as dyn
from sim.c_env import CrazyflieC
from sim.config import SimConfig, hover_thrust
from sim.episode import (
    TakeoffProfile,
    episode_steps,
    rest_height,
    takeoff_fraction,
    takeoff_gains,
    takeoff_schedule,
)
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from tests.sim.conftest import clean_cfg, in_air, rollout

HZ = 50
CFG = clean_cfg(max_time_s=1.0, liftoff_window_s=0.6)


@functools.cache
def _env(backend):
    """One env and one jitted rollout a backend for the module (every flight here is 80 steps
    of the same shape, so each backend compiles its rollout once)."""
    if backend == "mjx":
        from sim.mjx_env import make_mjx_env

        env = make_mjx_env(CFG, HZ)
    else:
        env = make_env(CFG, HZ)
    return env, jax.jit(lambda s, seq: rollout(env, s, seq))


def _fly_backend(backend, seq):
    env, fly = _env(backend)
    return fly(env.reset(jax.random.key(0)), jnp.asarray(seq, jnp.float32))


def _fly_jax(env, s0, seq):
    return jax.jit(lambda s: rollout(env, s, jnp.asarray(seq, jnp.float32)))(s0)


def _fly_c(seq, body=None, sensors=True):
    cf = CrazyflieC(CFG, seed=0)
    if body is not None:
        cf.set_body(*body)
    for u in seq:
        cf.set_pwm(u)
        cf.advance(1.0 / HZ, sensors=sensors)
        if cf.done:
            break
    return cf


@pytest.mark.parametrize("backend", ["fast", "mjx", "c", "c_physics_only"])
def test_resting_on_the_floor_is_no_liftoff_with_zero_seconds(backend):
    """Motors at 90% of hover for the whole cap: the body sits on its legs. Before the airborne
    rule this counted as a 10 s hover at the cap; now it ends at the liftoff window, 0 s."""
    seq = np.tile(0.9 * hover_pwm(CFG), (80, 1))
    n_window = int(round(CFG.liftoff_window_s * HZ))
    if backend.startswith("c"):
        cf = _fly_c(seq, sensors=backend == "c")
        assert cf.done and cf.reason == constants.NO_LIFTOFF
        assert cf.flight_time == 0.0 and abs(cf.time - CFG.liftoff_window_s) < 1e-6
        assert cf.true_state()["pos"][2] < rest_height(CFG) + 0.01  # it never left the floor
        return
    states = _fly_backend(backend, seq)
    reason, done = np.asarray(states.reason), np.asarray(states.done)
    assert int(np.argmax(done)) == n_window - 1  # ends at the window's step, not at the cap
    assert reason[-1] == constants.NO_LIFTOFF and not bool(states.airborne[-1])
    assert float(states.flight_time[-1]) == 0.0
    assert float(jnp.max(states.pos[:, 2])) < rest_height(CFG) + 0.01


@pytest.mark.parametrize("backend", ["fast", "mjx", "c"])
def test_liftoff_starts_the_clock_and_a_landing_ends_the_flight(backend):
    """A climb at 1.3 x hover, then motors at 80%: the flight time counts from the step the body
    passes 5 cm above rest, and touching the floor again is a crash (a landing counts)."""
    up = np.tile(1.3 * hover_pwm(CFG), (12, 1))
    down = np.tile(0.8 * hover_pwm(CFG), (68, 1))  # 80 steps in all, as the floor test
    seq = np.concatenate([up, down])
    if backend == "c":
        cf = CrazyflieC(CFG, seed=0)
        t_lift = None
        for u in seq:
            cf.set_pwm(u)
            cf.advance(1.0 / HZ)
            if cf.airborne and t_lift is None:
                t_lift = cf.time
                assert cf.true_state()["pos"][2] >= rest_height(CFG) + CFG.liftoff_height
            if cf.done:
                break
        assert cf.reason == constants.CRASH and t_lift is not None
        assert abs(cf.flight_time - (cf.time - t_lift)) < 1e-6 and cf.flight_time > 0.05
        return
    states = _fly_backend(backend, seq)
    air, h = np.asarray(states.airborne), np.asarray(states.pos[:, 2]) - rest_height(CFG)
    k = int(np.argmax(air))  # first step that ends airborne
    assert air[k] and h[k] >= CFG.liftoff_height and np.all(h[:k] < CFG.liftoff_height)
    t = np.asarray(states.time)
    end = int(np.argmax(np.asarray(states.done)))
    assert np.asarray(states.reason)[end] == constants.CRASH
    assert abs(float(states.flight_time[end]) - (t[end] - t[k])) < 1e-5
    assert float(states.t_liftoff[end]) == pytest.approx(t[k])


def test_skimming_below_the_liftoff_height_is_not_flight():
    """A hop to ~3 cm and back (below the 5 cm threshold) is neither liftoff nor a crash."""
    env = make_env(CFG, HZ)
    seq = np.concatenate([np.tile(1.15 * hover_pwm(CFG), (8, 1)), np.zeros((40, 4))])
    states = _fly_jax(env, env.reset(jax.random.key(0)), seq)
    peak = float(jnp.max(states.pos[:, 2])) - rest_height(CFG)
    assert 0.005 < peak < CFG.liftoff_height  # it did leave the floor, below the threshold
    assert not bool(states.airborne[-1]) and int(states.reason[-1]) == constants.NO_LIFTOFF


def test_time_cap_counts_airborne_time_only():
    cfg = dataclasses.replace(CFG, max_time_s=0.4)
    env = make_env(cfg, HZ)
    s0 = in_air(env.reset(jax.random.key(0)), z=1.0, thrust=hover_thrust(cfg))
    s0 = s0.replace(time=jnp.float32(0.3), t_liftoff=jnp.float32(0.3), step_count=15)
    states = _fly_jax(env, s0, np.tile(hover_pwm(cfg), (40, 1)))
    end = int(np.argmax(np.asarray(states.done)))
    assert np.asarray(states.reason)[end] == constants.TIME_CAP
    assert float(states.flight_time[end]) == pytest.approx(0.4, abs=1e-4)
    assert float(states.time[end]) == pytest.approx(0.7, abs=1e-4)
    assert episode_steps(SimConfig(), 50) == 550  # 1 s window + 10 s airborne cap


def test_takeoff_schedule_shapes_and_grid():
    p_eq = np.array([36334.0, 36847.0, 39682.0, 33483.0])
    prof = TakeoffProfile()
    sched = takeoff_schedule(prof, p_eq, 50)
    k = int(round(prof.duration_s * 50))
    assert sched.shape == (k, 4) and np.all(sched % 256 == 0)
    frac = takeoff_fraction(prof, np.arange(1, k + 1) / k * prof.duration_s)
    np.testing.assert_array_equal(sched, np.floor(frac[:, None] * p_eq / 256) * 256)
    assert frac.max() == pytest.approx(prof.peak_frac) and frac[-1] == pytest.approx(prof.end_frac)
    lin = takeoff_schedule(TakeoffProfile(shape="linear", start_frac=0.5, peak_frac=1.0), p_eq, 50)
    assert np.all(np.diff(lin[:, 0]) >= 0) and lin[-1, 0] == np.floor(p_eq[0] / 256) * 256
    none = dataclasses.replace(prof, duration_s=0.0, rise_s=0.0, fall_s=0.0)
    assert takeoff_schedule(none, p_eq, 50).shape == (0, 4)
    with pytest.raises(ValueError, match="takeoff.shape"):
        takeoff_schedule(TakeoffProfile(shape="cubic"), p_eq, 50)
    with pytest.raises(ValueError, match="rise_s"):
        takeoff_schedule(TakeoffProfile(rise_s=0.2, fall_s=0.1), p_eq, 50)


def test_takeoff_feedback_is_off_by_default_and_its_gains_are_checked():
    assert takeoff_gains(TakeoffProfile()) is None
    fb = TakeoffProfile(kp=300.0, kd=20.0)
    assert takeoff_gains(fb) == (300.0, 20.0, 0.0, 8000.0)
    assert takeoff_gains(TakeoffProfile(kd_yaw=5.0)) == (0.0, 0.0, 5.0, 8000.0)
    for bad, field in ((dict(kp=-1.0), "takeoff.kp"), (dict(kd=float("nan")), "takeoff.kd"),
                       (dict(kd_yaw=float("inf")), "takeoff.kd_yaw"),
                       (dict(kp=1.0, torque_limit=0.0), "takeoff.torque_limit")):  # fmt: skip
        with pytest.raises(ValueError, match=field):
            takeoff_gains(TakeoffProfile(**bad))
        with pytest.raises(ValueError, match=field):  # the schedule checks the same profile
            takeoff_schedule(TakeoffProfile(**bad), 36000.0, 50)


def test_default_takeoff_leaves_the_floor_on_the_nominal_sim():
    """At the hand-over (end of the 250 ms profile) the nominal robot is >= 5 cm above rest in
    >= 95% of flights, with the noise, asymmetry and battery spread of the default sim."""
    cfg = SimConfig()
    env = make_env(cfg, HZ)
    p_eq = np.full(4, 36344.1)  # the planner's default equilibrium PWM, not the true hover
    sched = jnp.asarray(takeoff_schedule(TakeoffProfile(), p_eq, HZ))
    b = 64

    @jax.jit
    def run(key):
        s = jax.vmap(env.reset)(jax.random.split(key, b))
        s, _ = jax.lax.scan(lambda s, u: (jax.vmap(env.step)(s, jnp.tile(u, (b, 1))), None),
                            s, sched)  # fmt: skip
        return s

    s = run(jax.random.key(1))
    h = np.asarray(s.pos[:, 2]) - rest_height(cfg)
    assert np.mean(h >= cfg.liftoff_height) >= 0.95
    assert np.all(~np.asarray(s.done))  # none flipped over during the takeoff
    assert np.median(np.asarray(s.vel[:, 2])) < 1.0  # a burst, not a launch
    # open loop, thrust asymmetry tilts the body: the burst is short so that the hand-over tilt
    # stays moderate (the 250 ms profile at 1.35 x p_eq: median 13 deg, 1% past 40 deg)
    tilt = np.degrees(np.max(np.abs(np.asarray(jax.vmap(dyn.euler_from_quat)(s.quat))[:, :2]), 1))
    assert np.median(tilt) < 12.0 and tilt.max() < 40.0
