"""The sensor and actuation models against their configured values, from long runs.

Spectra of the filtered IMU signals (Welch, numpy) give the white-noise density below the
filters, the -3 dB point of each 2-pole Butterworth and the vibration term's level at a given
thrust; a minute of simulated load gives the battery's discharge rate and sag; the rotor drag
force is checked against ``rotor_drag_xy/z`` times the rotor speeds of the [F15] ``rpm_poly``.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import dynamics
from sim.config import SimConfig
from sim.sensors import SensorModel

FS = 500.0  # physics_hz of the default config
N_STEPS = 2**16  # 131 s of substeps


def run_imu(cfg: SimConfig, thrust_factor: float = 0.0, seed: int = 0):
    """``(gyro [N, 3] deg/s, acc [N, 3] m/s^2)`` filtered, body at rest, level, at a total thrust
    of ``thrust_factor`` x hover (the vibration term's throttle)."""
    model = SensorModel(cfg)
    g = cfg.gravity
    q = jnp.array([1.0, 0.0, 0.0, 0.0])
    s0 = model.init(q, q)
    force = jnp.array([0.0, 0.0, g])
    thrust = thrust_factor * cfg.mass * g
    noise = jax.random.normal(jax.random.key(seed), (N_STEPS, 6))

    def body(s, n):
        s = model.imu_filter(s, jnp.zeros(3), force, thrust, 0.0, n[:3], n[3:])
        return s, (s.gyro, s.acc)

    _, (gyro, acc) = jax.jit(lambda s, n: jax.lax.scan(body, s, n))(s0, noise)
    return np.asarray(gyro, np.float64), np.asarray(acc, np.float64) - np.array([0, 0, g])


def psd(x, fs=FS, nseg=1024):
    """One-sided power spectral density ``([F] Hz, [F, ...])`` by Welch's method (Hann, 50%)."""
    w = np.hanning(nseg)
    step = nseg // 2
    segs = [x[i : i + nseg] for i in range(0, len(x) - nseg + 1, step)]
    spec = [np.abs(np.fft.rfft((s - s.mean(0)) * w[:, None], axis=0)) ** 2 for s in segs]
    p = np.mean(spec, 0) * 2.0 / (fs * (w**2).sum())
    return np.fft.rfftfreq(nseg, 1.0 / fs), p


def band(f, p, lo, hi):
    return p[(f >= lo) & (f <= hi)].mean()


QUIET = dict(gyro_vibration_dps=0.0, accel_vibration=0.0, gyro_noise_growth=0.0)


@pytest.fixture(scope="module")
def white():
    """Only the datasheet white noise, 100x the default density (far above float rounding)."""
    cfg = dataclasses.replace(
        SimConfig(), gyro_noise_density_dps=1.0, accel_noise_density_g=0.03, **QUIET
    )
    return cfg, run_imu(cfg)


def test_white_noise_density_below_the_filters_is_the_configured_one(white):
    cfg, (gyro, acc) = white
    f, pg = psd(gyro)
    _, pa = psd(acc)
    # well below each cutoff the lpf2p passes the noise unchanged: sqrt(PSD) = density
    got_g = np.sqrt(band(f, pg, 2.0, 15.0))
    got_a = np.sqrt(band(f, pa, 1.0, 6.0))
    np.testing.assert_allclose(got_g, cfg.gyro_noise_density_dps, rtol=0.08)
    np.testing.assert_allclose(got_a, cfg.accel_noise_density_g * cfg.gravity, rtol=0.08)


@pytest.mark.parametrize("signal,cutoff", [("gyro", 80.0), ("acc", 30.0)])
def test_lowpass_is_3db_down_at_its_configured_cutoff(white, signal, cutoff):
    cfg, (gyro, acc) = white
    assert cutoff == (cfg.gyro_lpf_hz if signal == "gyro" else cfg.accel_lpf_hz)
    f, p = psd(gyro if signal == "gyro" else acc)
    low = band(f, p, 1.0, cutoff / 8)
    at = band(f, p, cutoff - 2.0, cutoff + 2.0)
    above = band(f, p, 2 * cutoff - 2.0, 2 * cutoff + 2.0)
    assert at / low == pytest.approx(0.5, rel=0.12)  # -3 dB at the cutoff
    # a 2-pole Butterworth: -12 dB/octave, so an octave up |H|^2 ~ 1/17 (bilinear: a bit less)
    assert above / low < 0.09


@pytest.mark.parametrize("thrust_factor", [1.0, 2.0])
def test_vibration_noise_scales_with_thrust(thrust_factor):
    cfg = dataclasses.replace(
        SimConfig(), gyro_noise_density_dps=0.0, accel_noise_density_g=0.0,
        gyro_vibration_dps=4.0, accel_vibration=0.5, gyro_noise_growth=0.0,
    )  # fmt: skip
    gyro, acc = run_imu(cfg, thrust_factor, seed=1)
    f, pg = psd(gyro)
    _, pa = psd(acc)
    # white noise of std sigma at FS has the one-sided density 2 sigma^2 / FS
    sigma_g = np.sqrt(band(f, pg, 2.0, 15.0) * FS / 2)
    sigma_a = np.sqrt(band(f, pa, 1.0, 6.0) * FS / 2)
    np.testing.assert_allclose(sigma_g, cfg.gyro_vibration_dps * thrust_factor, rtol=0.08)
    np.testing.assert_allclose(sigma_a, cfg.accel_vibration * thrust_factor, rtol=0.08)


def test_no_thrust_no_vibration():
    cfg = dataclasses.replace(
        SimConfig(), gyro_noise_density_dps=0.0, accel_noise_density_g=0.0,
        gyro_vibration_dps=4.0, accel_vibration=0.5,
    )  # fmt: skip
    gyro, acc = run_imu(cfg, 0.0)
    assert np.abs(gyro).max() == 0.0 and np.abs(acc).max() < 1e-5


def test_battery_discharges_and_sags_as_configured():
    """A minute at 1.5x hover thrust: the open-circuit voltage falls at the rate the capacity
    gives, and the terminal voltage sits ``R_int * I`` below it."""
    cfg = SimConfig()
    thrust = jnp.full(4, 1.5 * cfg.mass * cfg.gravity / 4)
    h, seconds = 1.0 / FS, 60.0

    def body(v_oc, _):
        v_oc, vbat = dynamics.battery_update(v_oc, thrust, h, cfg)
        return v_oc, vbat

    v0 = 4.1
    _, vbat = jax.lax.scan(body, jnp.float32(v0), None, length=int(seconds * FS))
    vbat = np.asarray(vbat, np.float64)
    current = cfg.battery_amps_per_newton * 1.5 * cfg.mass * cfg.gravity  # A
    rate = (cfg.battery_v_full - cfg.battery_v_empty) / (cfg.battery_capacity_ah * 3600) * current
    t = np.arange(1, vbat.size + 1) * h
    slope, intercept = np.polyfit(t, vbat, 1)
    # float32 v_oc: each 500 Hz decrement (8.5 uV) rounds to whole ulps of ~4 V (0.48 uV), 17.8
    # -> 18: the sim discharges 1.3% faster than configured (a bias of the model, kept in sight)
    np.testing.assert_allclose(-slope, rate, rtol=0.02)  # V/s
    np.testing.assert_allclose(intercept, v0 - cfg.battery_r_int * current, atol=2e-4)  # sag
    off = dataclasses.replace(cfg, battery_enabled=False)
    assert float(dynamics.battery_update(jnp.float32(v0), thrust, h, off)[1]) == np.float32(v0)


def test_rotor_drag_is_the_configured_coefficient_times_rotor_speed():
    cfg = SimConfig()
    p = dynamics.make_params(cfg)
    u = jnp.array([30000.0, 35000.0, 40000.0, 45000.0])  # PWMs at the reference voltage
    thrust = dynamics.thrust_command(u, p.v_ref, 1.0, p)
    a, b = cfg.rpm_poly
    speed = float(jnp.sum(a * u + b))  # [F15]: omega = a u + b, summed over the rotors
    np.testing.assert_allclose(float(jnp.sum(dynamics.rotor_speed(thrust, p))), speed, rtol=1e-4)
    vel = jnp.array([0.8, -0.5, 0.3])  # m/s, body frame
    force, _ = dynamics.rotor_wrench(thrust, vel, p)
    want = (
        -np.array([cfg.rotor_drag_xy, cfg.rotor_drag_xy, cfg.rotor_drag_z])
        * speed
        * np.asarray(vel)
    )
    want[2] += float(jnp.sum(thrust))
    np.testing.assert_allclose(np.asarray(force), want, rtol=1e-4, atol=1e-9)
    assert abs(want[0]) > 1e-4  # a drag worth checking: ~0.7 mN at 0.8 m/s
    off = dynamics.make_params(dataclasses.replace(cfg, rotor_drag=False))
    force_off, _ = dynamics.rotor_wrench(thrust, vel, off)
    np.testing.assert_allclose(np.asarray(force_off)[:2], 0.0)


# ---- the logged attitude's signs: the firmware's, not the ZYX angles' -------------------------
def _angle_rate_slopes(obs, hz, live=None):
    """``{dim: (corr, slope)}`` of the logged angle's step change (roll 3, pitch 4) against the
    gyro (wx 0, wy 1) times the period, over ``obs [T, B, 9]``, the step pairs where ``live
    [T - 1, B]`` (default all); the check the authors' real flights pass
    (tests/data/test_dynamicslearn.py)."""
    obs = np.asarray(obs, np.float64)
    live = np.ones(obs.shape[:2], bool)[1:] if live is None else live
    out = {}
    for angle, rate in ((3, 0), (4, 1)):
        d = (obs[1:, :, angle] - obs[:-1, :, angle])[live]
        w = (0.5 * (obs[1:, :, rate] + obs[:-1, :, rate]) / hz)[live]
        out[angle] = (np.corrcoef(d, w)[0, 1], float(d @ w / (w @ w)))
    return out


def test_logged_pitch_is_nose_up_against_the_gyro_as_on_a_crazyflie():
    """Random PWMs around hover (noise, filters and the estimator on): the logged pitch falls
    while the gyro's y (body frame, positive nose down) is positive, the roll rises with the
    gyro's x. A real Crazyflie logs ``stabilizer.pitch`` that way (corr -0.95, slope -1.08 on
    the authors' flights); the ZYX pitch, logged before, gave +0.97."""
    from sim.config import hover_thrust
    from sim.fast_env import make_env
    from sim.pwm import hover_pwm
    from tests.sim.conftest import in_air

    hz, steps, worlds = 25.0, 12, 32
    cfg = SimConfig(init_attitude_deg=0.0)
    env = make_env(cfg, hz)
    keys = jax.random.split(jax.random.key(3), worlds)
    s0 = jax.vmap(lambda k: in_air(env.reset(k), thrust=hover_thrust(cfg)))(keys)
    pwm = np.asarray(hover_pwm(cfg)) + np.random.default_rng(0).uniform(
        -2500.0, 2500.0, (steps, worlds, 4)
    )

    def body(s, a):
        s = jax.vmap(env.step)(s, a)
        return s, (s.obs, s.done)

    run = jax.jit(lambda s, a: jax.lax.scan(body, s, a)[1])
    obs, done = run(s0, jnp.asarray(pwm, jnp.float32))
    obs, done = np.asarray(obs), np.asarray(done)
    live = ~done[1:]  # a finished flight's state stands still
    assert live.sum() >= steps * worlds // 2
    got = _angle_rate_slopes(obs, hz, live)
    assert np.abs(obs[1:, :, 4][live]).max() > 2.0  # the random PWMs did tilt it
    corr_roll, slope_roll = got[3]
    corr_pitch, slope_pitch = got[4]
    assert corr_roll > 0.9 and 0.7 < slope_roll < 1.3
    assert corr_pitch < -0.9 and -1.3 < slope_pitch < -0.7, got


def test_c_backend_logs_the_same_signs():
    """The MuJoCo C backend (the UDP simulated Crazyflie's physics) reads the same log state."""
    from sim.c_env import CrazyflieC
    from sim.config import hover_thrust
    from sim.pwm import hover_pwm

    hz = 25.0
    cfg = SimConfig(init_attitude_deg=0.0, max_time_s=100.0)
    rng = np.random.default_rng(1)
    runs = []
    for seed in range(4):
        cf = CrazyflieC(cfg, seed=seed)
        pos = np.asarray(cf.true_state()["pos"], np.float64) + [0.0, 0.0, 1.5]
        cf.set_body(pos, np.array([1.0, 0.0, 0.0, 0.0]), thrust=hover_thrust(cfg))
        obs = []
        for _ in range(10):
            cf.set_pwm(np.asarray(hover_pwm(cfg)) + rng.uniform(-2500.0, 2500.0, 4))
            cf.advance(1.0 / hz)
            obs.append(cf.observe()[0])
            if cf.done:
                break
        if not cf.done:
            runs.append(np.array(obs))
    assert runs
    got = _angle_rate_slopes(np.stack(runs, 1), hz)
    assert got[3][0] > 0.9 and got[4][0] < -0.9
