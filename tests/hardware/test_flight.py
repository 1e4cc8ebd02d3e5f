"""Flights through real cflib against the simulated Crazyflie: hover, and every safety stop.

Each safety case asserts what the issue asks: the flight ends with a clear message, and the
simulated Crazyflie applies zero PWMs within one control period of the moment the host detected
the condition (link faults: within the firmware watchdog of the last command it received).
"""

import threading
import time

import numpy as np
import pytest

from mbrl_jax.data import dataset
from mbrl_jax.hardware import flightlog, packets
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import run_flights
from tests.hardware.conftest import SimServer, make_cfg, open_link, set_faults, zero_since

PERIOD = 1 / 50.0
SLACK = 0.010  # the simulated Crazyflie's own scheduling on a loaded 2-core CI machine


def _fly(sim, tmp_path, controller=None, faults=None, **cfg_overrides):
    cfg = make_cfg(sim, tmp_path, **cfg_overrides)
    link = open_link(cfg)
    try:
        set_faults(link, **(faults or {}))
        ctrl = controller or AttitudePD(cfg.equilibrium_pwm)
        (result,) = run_flights(cfg, ctrl, 1, link=link, verbose=False)
    finally:
        link.close()
    return cfg, result


def test_take_off_hover_stop_and_find_the_flight(sim, tmp_path):
    cfg = make_cfg(sim, tmp_path, max_flight_s=2.5)
    link = open_link(cfg)
    heights = []
    try:
        set_faults(link)
        from cflib.crazyflie.log import LogConfig

        lc = LogConfig("height", 50)
        lc.add_variable("stateEstimate.z", "float")
        link.cf.log.add_config(lc)
        lc.data_received_cb.add_callback(lambda ts, d, _: heights.append(d["stateEstimate.z"]))
        lc.start()
        (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link)
        lc.stop()
    finally:
        link.close()
    assert result.reason is StopReason.COMPLETED, result.message
    assert max(heights) > 0.1, f"did not take off: max height {max(heights):.3f} m"
    # the flight is in the log: journal + dataset export, readable as training data
    fl = flightlog.read_flight(result.journal)
    assert not fl.truncated and fl.stop["reason"] == "COMPLETED"
    # every period is a step or a counted miss (timing is reported, not asserted: CI is shared)
    assert abs(len(fl.steps["step"]) + result.stats.missed - 2.5 * 50) <= 3
    assert np.abs(fl.steps["state"][:, 3:5]).max() < 15.0  # level hover
    ds = dataset.load(result.journal.replace(".mbrlog", ".npz"))
    assert len(ds) > 100 and ds.num_flights == 1
    assert len(flightlog.load_flights(cfg.log_dir)) == len(ds)
    assert result.stats.paired_frac > 0.8
    # the ramp's PWMs reached the motors, then zero right after the stop
    rows = sim.rows()
    flying = [r for r in rows if r[2] == "app" and r[0] > result.t_stop - 3.0]
    assert max(max(p) for _, p, _ in flying) >= 0.9 * cfg.equilibrium_pwm[0]
    assert zero_since(rows, result.t_trigger) - result.t_trigger < PERIOD + SLACK


class Failing:
    """A controller that misbehaves from its ``at``-th call on."""

    def __init__(self, mode, at=20):
        self.mode, self.at, self.n = mode, at, 0
        self.pd = AttitudePD((37376.0,) * 4)

    def reset(self):
        self.n = 0

    def act(self, obs):
        self.n += 1
        if self.n >= self.at:
            if self.mode == "exception":
                raise RuntimeError("planner crashed")
            if self.mode == "nan":
                return np.array([np.nan, 1.0, 1.0, 1.0])
            if self.mode == "range":
                return np.full(4, 1e6)
            if self.mode == "slow":
                time.sleep(3 * PERIOD)
        return self.pd.act(obs)


@pytest.mark.parametrize(
    "mode, reason",
    [
        ("exception", StopReason.EXCEPTION),
        ("nan", StopReason.NAN_ACTION),
        ("range", StopReason.ACTION_RANGE),
        ("slow", StopReason.MISSED_DEADLINES),
    ],
)
def test_planner_faults_stop_within_one_period(sim, tmp_path, mode, reason):
    _, result = _fly(sim, tmp_path, Failing(mode), max_missed_deadlines=3)
    assert result.reason is reason, result.message
    assert reason.name in result.message
    t_zero = zero_since(sim.rows(), result.t_trigger)
    assert t_zero - result.t_trigger < PERIOD + SLACK, (t_zero, result.t_trigger)


@pytest.mark.parametrize(
    "faults, reason",
    [
        ({"stuckMotor": 1, "stuckPwm": 0, "stuckAt": 350}, StopReason.ANGLE_LIMIT),
        ({"vbatDropAt": 500, "vbatLowMv": 3000}, StopReason.LOW_BATTERY),
        ({"logStopAt": 500}, StopReason.STALE_STATE),
        ({"freezeAt": 500}, StopReason.FROZEN_STATE),
    ],
)
def test_robot_faults_stop_within_one_period(sim, tmp_path, faults, reason):
    _, result = _fly(sim, tmp_path, faults=faults, max_flight_s=3.0)
    assert result.reason is reason, result.message
    t_zero = zero_since(sim.rows(), result.t_trigger)
    assert t_zero - result.t_trigger < PERIOD + SLACK, (t_zero, result.t_trigger)


def test_link_drop_stops_on_both_sides(sim, tmp_path):
    # the link goes silent both ways: the host's stop cannot arrive, the firmware app's
    # watchdog stops the motors 100 ms after the last command it received
    cfg, result = _fly(sim, tmp_path, faults={"linkDropAt": 500, "linkDropFor": 1500})
    assert result.reason is StopReason.STALE_STATE, result.message
    rows = sim.rows()
    t_zero = zero_since(rows, result.t_trigger)
    assert [r for r in rows if r[0] == t_zero][0][2] == "watchdog"
    last_cmd = flightlog.read_flight(result.journal).steps["t_send"][-1]
    assert t_zero - last_cmd < packets.APP_WATCHDOG_MS / 1e3 + PERIOD + SLACK
    assert result.t_trigger - last_cmd < cfg.link_timeout_s + 2 * PERIOD
    time.sleep(1.2)  # let the drop window pass before the next test


def test_link_loss_when_the_crazyflie_vanishes(tmp_path):
    server = SimServer(str(tmp_path / "sim"))
    try:
        cfg = make_cfg(server, tmp_path, max_flight_s=5.0)
        link = open_link(cfg)
        threading.Timer(1.0, server.proc.kill).start()
        t0 = time.monotonic()
        try:
            (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link)
        finally:
            link.close()
    finally:
        server.stop()
    assert result.reason in (StopReason.LINK_LOST, StopReason.STALE_STATE), result.message
    assert time.monotonic() - t0 < 4.0
