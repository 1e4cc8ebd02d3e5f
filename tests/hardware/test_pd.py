"""The attitude PD (:mod:`mbrl_jax.hardware.pd`) on the logged state's signs: it levels a tilted
simulated Crazyflie (fast backend, noise-free), whose log reads the pitch as the firmware
does (positive nose up) and the gyro's y positive nose down."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.hardware.pd import AttitudePD, ExploreProfile, explore_cap, pd_command
from sim import dynamics
from sim.config import hover_thrust
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from tests.sim.conftest import clean_cfg, in_air

HZ = 50.0


def _fly_pd(tilt_deg, steps=50):
    """Worlds started in the air at ZYX ``(roll, pitch)`` = ``tilt_deg [B, 2]`` (deg; a ZYX
    pitch > 0 is nose down), flown by the PD for ``steps``; returns ``(obs [T, B, 9], done)``."""
    cfg = clean_cfg(estimator_init_error_deg=0.0)
    env = make_env(cfg, HZ)
    p_eq = jnp.asarray(hover_pwm(cfg), jnp.float32)
    pd = AttitudePD(np.asarray(p_eq))
    gains = (pd.kp, pd.kd, pd.kd_yaw, pd.limit)
    tilt = np.radians(np.asarray(tilt_deg, np.float64))
    rpy = np.concatenate([tilt, np.zeros((len(tilt), 1))], -1)
    q = dynamics.quat_from_euler(jnp.asarray(rpy, jnp.float32))

    def start(k, q):
        s = in_air(env.reset(k), thrust=hover_thrust(cfg))
        sens = s.sensor.replace(q_est=q)  # the estimate starts where the body is
        return s.replace(quat=q, sensor=sens)

    s0 = jax.vmap(start)(jax.random.split(jax.random.key(0), len(tilt)), q)

    def body(s, _):
        s = jax.vmap(env.step)(s, pd_command(s.obs, p_eq, *gains, xp=jnp).astype(jnp.float32))
        return s, (s.obs, s.done)

    obs, done = jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps)[1])(s0)
    return np.asarray(obs), np.asarray(done)


def test_pd_levels_a_tilted_sim():
    """Nose up, nose down, either side up: within a second the logged roll and pitch are back
    near zero and no flight ended (a PD with the pitch's sign wrong tips it past 40 deg)."""
    tilt = [[0.0, 12.0], [0.0, -12.0], [12.0, 0.0], [-12.0, 0.0], [8.0, -8.0]]
    obs, done = _fly_pd(tilt)
    assert not done.any()
    np.testing.assert_array_less(np.abs(obs[-10:, :, 3:5]), 0.5)
    # the first logged pitch has the firmware's sign: ZYX nose down (+12) logs as -12
    assert obs[0, 0, 4] < -8.0 and obs[0, 1, 4] > 8.0


def test_pd_pitch_torque_sign_by_hand():
    """Logged nose up (pitch +10, wy 0): the PD asks for a nose-down torque, ``p > 0``: more
    thrust on the back motors M2, M3 (mixer in the module docstring)."""
    eq = np.full(4, 40000.0)
    pwm = AttitudePD(eq, kp=100.0, kd=0.0, kd_yaw=0.0).act(np.r_[0, 0, 0, 0, 10.0, 0, 0, 0, 9.81])
    np.testing.assert_allclose(pwm - eq, [-1000.0, 1000.0, 1000.0, -1000.0])
    # a nose-down rate (wy > 0) is damped with a nose-up torque
    pwm = AttitudePD(eq, kp=0.0, kd=10.0, kd_yaw=0.0).act(np.r_[0, 50.0, 0, 0, 0, 0, 0, 0, 9.81])
    np.testing.assert_allclose(pwm - eq, [500.0, -500.0, -500.0, 500.0])


def test_explore_cap_is_the_shorter_of_max_s_and_the_flight_cap():
    """``explore.max_s`` caps the random flights only when set and shorter than the flight cap:
    the one rule of the simulated collector (``sim.max_time_s``) and the robot's
    (``hardware.max_flight_s``)."""
    assert explore_cap(ExploreProfile(), 10.0) == 10.0  # 0: off
    assert explore_cap(ExploreProfile(max_s=1.8), 10.0) == 1.8
    assert explore_cap(ExploreProfile(max_s=12.0), 10.0) == 10.0
    assert explore_cap(ExploreProfile(max_s=10.0), 10.0) == 10.0
