"""The hardware loop's liftoff detector against the simulator's true height (MuJoCo C backend,
full sensor model: noise, vibration, latency, fp16 log quantisation)."""

from __future__ import annotations

import numpy as np
import pytest

from mbrl_jax.hardware.airborne import LiftoffDetector
from sim.c_env import CrazyflieC
from sim.config import SimConfig
from sim.episode import TakeoffProfile, rest_height, takeoff_schedule
from sim.pwm import hover_pwm

HZ = 50


def _fly(cfg: SimConfig, seed: int, pwms: np.ndarray, with_height: bool = False):
    """Flies ``pwms [n, 4]``; returns the true liftoff time, the detector and true heights."""
    cf = CrazyflieC(cfg, seed=seed)
    det = LiftoffDetector(cfg.liftoff_height)
    t_true, heights = None, []
    det.update(cf.observe()[0], 0.0, cf.true_state()["pos"][2] if with_height else None)
    for u in pwms:
        cf.set_pwm(u)
        cf.advance(1.0 / HZ)
        h = cf.true_state()["pos"][2]
        heights.append(h - rest_height(cfg))
        if cf.airborne and t_true is None:
            t_true = cf.time
        det.update(cf.observe()[0], cf.time, h if with_height else None)
        if cf.done:
            break
    return t_true, det, np.array(heights)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_imu_liftoff_is_found_within_a_few_steps_of_the_true_one(seed):
    cfg = SimConfig(max_time_s=1.0, max_angle_deg=90.0)
    p_eq = np.full(4, 36344.1)
    climb = np.concatenate(
        [takeoff_schedule(TakeoffProfile(), p_eq, HZ), np.tile(1.02 * hover_pwm(cfg), (25, 1))]
    )
    t_true, det, _ = _fly(cfg, seed, climb)
    assert t_true is not None and det.t_liftoff is not None
    # the log block is 8 ms old and the estimate integrates noisy samples: within 3 steps
    assert abs(det.t_liftoff - t_true) <= 3.0 / HZ + 1e-9, (det.t_liftoff, t_true)


def test_no_false_liftoff_while_the_body_sits_on_the_floor():
    cfg = SimConfig(max_time_s=1.0, liftoff_window_s=1.5)
    sit = np.tile(0.9 * hover_pwm(cfg), (70, 1))
    t_true, det, heights = _fly(cfg, 3, sit)
    assert t_true is None and heights.max() < 0.01
    assert det.t_liftoff is None and det.airborne_time(1.4) == 0.0
    assert det.height_est < 0.5 * cfg.liftoff_height


def test_a_height_reading_gives_liftoff_and_landing():
    """A hop and a landing; the simulated robot keeps simulating after it (as the UDP Crazyflie
    does: ``liftoff_height`` huge, so its own rule never ends the flight), the detector uses the
    5 cm rule on the height reading."""
    cfg = SimConfig(max_time_s=5.0, liftoff_height=1e9, liftoff_window_s=1e9)
    up = np.tile(1.3 * hover_pwm(cfg), (12, 1))
    down = np.tile(0.7 * hover_pwm(cfg), (60, 1))
    cf = CrazyflieC(cfg, seed=4)
    det = LiftoffDetector(0.05)
    det.update(cf.observe()[0], 0.0, cf.true_state()["pos"][2])
    heights, t_true, t_land = [], None, None
    for u in np.concatenate([up, down]):
        cf.set_pwm(u)
        cf.advance(1.0 / HZ)
        h = cf.true_state()["pos"][2] - rest_height(cfg)
        heights.append(h)
        t_true = cf.time if t_true is None and h >= 0.05 else t_true
        det.update(cf.observe()[0], cf.time, cf.true_state()["pos"][2])
        if det.landed and t_land is None:
            t_land = cf.time
    assert det.t_liftoff == pytest.approx(t_true)
    assert max(heights) > 0.1 and t_land is not None and t_land > t_true
    assert heights[int(round(t_land * HZ)) - 1] < 0.01  # landed means on the floor


def test_vertical_specific_force_reads_the_firmware_pitch():
    """Worked by hand: a body at rest pitched 20 deg NOSE UP (logged pitch +20, the firmware's
    sign) has its x axis tipped up, so its accelerometer reads ``g (sin 20, 0, cos 20)``; rolled
    20 deg left side up, ``g (0, sin 20, cos 20)``. Either way the world vertical is ``g``."""
    g, a = 9.81, np.radians(20.0)
    nose_up = np.array([0, 0, 0, 0.0, 20.0, 0, g * np.sin(a), 0.0, g * np.cos(a)])
    left_up = np.array([0, 0, 0, 20.0, 0.0, 0, 0.0, g * np.sin(a), g * np.cos(a)])
    for obs in (nose_up, left_up):
        assert LiftoffDetector.vertical_specific_force(obs) == pytest.approx(g, abs=1e-9)
    # the other pitch sign is another tilt: 40 deg between the body's z and the vertical
    nose_down = nose_up * np.array([1, 1, 1, 1, -1, 1, 1, 1, 1])
    assert LiftoffDetector.vertical_specific_force(nose_down) == pytest.approx(g * np.cos(2 * a))
