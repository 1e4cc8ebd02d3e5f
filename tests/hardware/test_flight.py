"""Flights through real cflib against the simulated Crazyflie: hover, and every safety stop.

Each safety case asserts that the flight ends with a clear message and bounds the time from the
fault to the first zero PWMs the simulated Crazyflie applied (its record, on the system-wide
monotonic clock), by the bound that kind of fault has by design:

- planner exception, NaN, out-of-range PWMs (injected in the host, their time taken there): one
  control period;
- the robot's log stream stops (injected and timed by the simulated Crazyflie): the host's
  ``link_timeout_s`` plus one period (the fixtures' 0.3 s here, default 0.1 s);
- the link drops both ways (same): the firmware app's watchdog, 100 ms + its 1 ms tick;
- slow planner, stuck motor, low battery, frozen sensor: one period from the host's detection
  (their detection has no fixed delay from the fault; see ``benchmarks/safety_latency.py``).

``SLACK`` is the scheduling allowance of a loaded 2-core CI machine (two processes on loopback);
``benchmarks/safety_latency.py`` reports the full distributions.
"""

import shutil
import threading
import time

import numpy as np
import pytest

from mbrl_jax.data import dataset
from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.pd import (
    AttitudePD,
    ExploreProfile,
    RandomActions,
    explore_centre,
    explore_gains,
    pd_command,
)
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import run_flights
from mbrl_jax.hardware.sim_server import FaultyController, first_zero, injected_at
from sim import fw_core, packets
from sim.episode import TakeoffProfile, takeoff_schedule
from sim.pwm import quantize
from tests.hardware.conftest import SimServer, make_cfg, open_link, set_faults, zero_since

PERIOD = 1 / 50.0
SLACK = 0.015  # scheduling of host and simulated Crazyflie on a loaded 2-core CI machine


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
    # flight time is airborne time: 2.5 s from the detected liftoff (within the takeoff burst)
    assert abs(result.airborne_s - 2.5) < 0.05 and 0.1 < result.duration_s - 2.5 < 0.5
    assert fl.stop["t_liftoff"] is not None
    # every period is a step or a counted miss (timing is reported, not asserted: CI is shared)
    assert abs(len(fl.steps["step"]) + result.stats.missed - result.duration_s * 50) <= 3
    # the open-loop takeoff burst tilts the body (asymmetric thrust); the PD levels it out
    tilt = np.abs(fl.steps["state"][:, 3:5]).max(axis=1)
    assert tilt.max() < 35.0 and tilt[int(1.0 * 50) :].max() < 15.0  # level hover after 1 s
    ds = dataset.load(result.journal.replace(".mbrlog", ".npz"))
    assert len(ds) > 100 and ds.num_flights == 1
    assert len(flightlog.load_flights(cfg.log_dir)) == len(ds)
    assert result.stats.paired_frac > 0.8
    # the ramp's PWMs reached the motors, then zero right after the stop
    rows = sim.rows()
    flying = [r for r in rows if r[2] == "app" and r[0] > result.t_stop - 3.0]
    assert max(max(p) for _, p, _ in flying) >= 0.9 * cfg.equilibrium_pwm[0]
    assert zero_since(rows, result.t_trigger) - result.t_trigger < PERIOD + SLACK


def test_takeoff_feedback_flies_the_ramp_plus_the_pd_on_the_logged_state(sim, tmp_path):
    """With the takeoff's gains set, every takeoff step of a real-time flight sends the ramp
    plus the attitude PD's torques on that step's logged state: the simulated flights' rule."""
    cfg = make_cfg(sim, tmp_path, max_flight_s=0.5)
    prof = TakeoffProfile(kp=300.0, kd=20.0, kd_yaw=10.0)
    link = open_link(cfg)
    try:
        set_faults(link)
        (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link,
                                verbose=False, takeoff=prof)  # fmt: skip
    finally:
        link.close()
    assert result.reason is StopReason.COMPLETED, result.message
    st = flightlog.read_flight(result.journal).steps
    ramp = takeoff_schedule(prof, cfg.equilibrium_pwm, cfg.control_hz)
    up = st["phase"] == 0
    steps = st["step"][up]
    assert len(steps) >= len(ramp) - 2 and steps.max() < len(ramp)  # a miss may skip a step
    want = pd_command(st["state"][up].astype(np.float64), ramp[steps], 300.0, 20.0, 10.0, 8000.0)
    np.testing.assert_allclose(st["pwm_raw"][up], want, atol=0.05)
    assert np.abs(st["pwm_raw"][up] - ramp[steps]).max() > 20.0  # the feedback acted
    np.testing.assert_array_equal(st["pwm_sent"][up], quantize(st["pwm_raw"][up]))


def test_explore_flights_send_the_pd_plus_the_flights_offset_in_the_box(sim, tmp_path):
    """``RandomActions`` of an ``explore`` profile with gains and a collective offset, flown in
    real time over cflib: every controller step's command lies in ``c +- sigma`` of
    :func:`~mbrl_jax.hardware.pd.explore_centre` on that step's logged state and the flight's
    offset (the simulated flights' rule), on the 256 grid, and the PD acted."""
    cfg = make_cfg(sim, tmp_path, max_flight_s=0.6)
    prof = ExploreProfile(sigma=1000.0, kp=150.0, kd=15.0, kd_yaw=10.0, collective=2000.0)
    ctrl = RandomActions(cfg.equilibrium_pwm, 5000.0, np.random.default_rng(4), profile=prof)
    cfg, result = _fly(sim, tmp_path, ctrl, max_flight_s=0.6)
    assert result.reason is StopReason.COMPLETED, result.message
    assert 0 < abs(ctrl.offset) <= 2000.0  # drawn at the flight's reset
    st = flightlog.read_flight(result.journal).steps
    ctl = st["phase"] == 1
    assert ctl.sum() >= 20
    p_eq = np.asarray(cfg.equilibrium_pwm, np.float64)
    c = explore_centre(st["state"][ctl].astype(np.float64), p_eq, np.array([ctrl.offset]),
                       explore_gains(prof))  # fmt: skip
    k = st["pwm_raw"][ctl] / 256.0
    np.testing.assert_array_equal(k, np.round(k))
    assert np.all(k >= np.ceil((c - 1000.0) / 256.0)) and np.all(k <= np.floor((c + 1000.0) / 256))
    assert np.abs(c - (p_eq + ctrl.offset)).max() > 100.0  # the PD acted


@pytest.mark.parametrize(
    "mode, reason",
    [
        ("exception", StopReason.EXCEPTION),
        ("nan", StopReason.NAN_ACTION),
        ("range", StopReason.ACTION_RANGE),
    ],
)
def test_host_faults_stop_the_motors_within_one_period_of_the_fault(sim, tmp_path, mode, reason):
    # measured on the robot's side: from the moment the planner misbehaved (host clock) to the
    # first zero PWMs the simulated Crazyflie applied (its record, same CLOCK_MONOTONIC)
    ctrl = FaultyController(mode, at=20)
    _, result = _fly(sim, tmp_path, ctrl)
    assert result.reason is reason, result.message
    assert reason.name in result.message
    t_zero, cause = first_zero(sim.rows_settled(ctrl.t_inject), ctrl.t_inject)
    # the host's STOP packet, latched by the C core (or, where a loaded machine stalled the host
    # loop for 100 ms, the watchdog got there first)
    assert cause in ("stop-latch", "watchdog"), cause
    assert t_zero - ctrl.t_inject < PERIOD + SLACK, (t_zero, ctrl.t_inject)


def test_slow_planner_stops_on_missed_deadlines(sim, tmp_path):
    # by design: max_missed_deadlines periods overrun, then the stop within one period
    ctrl = FaultyController("slow", at=20, slow_s=3 * PERIOD)
    _, result = _fly(sim, tmp_path, ctrl, max_missed_deadlines=3)
    assert result.reason is StopReason.MISSED_DEADLINES, result.message
    t_zero, _ = first_zero(sim.rows_settled(ctrl.t_inject), ctrl.t_inject)
    assert t_zero - ctrl.t_inject < 3 * PERIOD + PERIOD + SLACK, (t_zero, ctrl.t_inject)


@pytest.mark.parametrize(
    "faults, reason",
    [
        ({"stuckMotor": 1, "stuckPwm": 0, "stuckAt": 350}, StopReason.ANGLE_LIMIT),
        ({"vbatDropAt": 500, "vbatLowMv": 3000}, StopReason.LOW_BATTERY),
        ({"freezeAt": 500}, StopReason.FROZEN_STATE),
    ],
)
def test_robot_faults_stop_within_one_period_of_detection(sim, tmp_path, faults, reason):
    # no bound from the injection by design (the body must tilt 40 deg; the battery and
    # freeze checks debounce over samples): from the host's detection, one control period
    _, result = _fly(sim, tmp_path, faults=faults, max_flight_s=3.0)
    assert result.reason is reason, result.message
    t_zero, _ = first_zero(sim.rows_settled(result.t_trigger), result.t_trigger)
    assert t_zero - result.t_trigger < PERIOD + SLACK, (t_zero, result.t_trigger)


def test_log_stop_stops_the_motors_within_the_link_timeout_of_the_fault(sim, tmp_path):
    # the robot's log stream stops (commands still arrive): the host sees no new sample for
    # link_timeout_s (0.3 s in these fixtures: a loaded CI machine stalls the stream for 0.1 s
    # at times; the benchmark flies the 0.1 s default), checks at its next step, and stops
    cfg, result = _fly(sim, tmp_path, faults={"logStopAt": 500})
    assert result.reason is StopReason.STALE_STATE, result.message
    rows = sim.rows()
    t_inject = injected_at(rows, "log_stop", after=result.t_stop - result.duration_s)
    t_zero, cause = first_zero(rows, t_inject)
    assert cause in ("stop-latch", "watchdog"), cause  # as above
    bound = cfg.link_timeout_s + PERIOD + SLACK
    assert t_zero - t_inject < bound, (t_zero - t_inject, bound)


def _fly_link_drop(sim, tmp_path):
    """A flight whose link goes silent both ways 500 ms after takeoff, for 1.5 s: the result,
    and fault -> first zero PWMs on the robot (s) with the record's cause of that zero."""
    cfg, result = _fly(sim, tmp_path, faults={"linkDropAt": 500, "linkDropFor": 1500})
    rows = sim.rows()
    t_inject = injected_at(rows, "link_drop", after=result.t_stop - result.duration_s)
    t_zero, cause = first_zero(rows, t_inject)
    time.sleep(max(0.0, t_inject + 1.5 - time.monotonic()) + 0.1)  # let the drop window pass
    return cfg, result, t_zero - t_inject, cause


def test_link_drop_stops_the_motors_by_the_firmware_watchdog(sim, tmp_path):
    # the host's stop cannot arrive; the app's C watchdog stops the motors 100 ms after the last
    # command it received, which is before the drop
    cfg, result, latency, cause = _fly_link_drop(sim, tmp_path)
    assert result.reason is StopReason.STALE_STATE, result.message
    assert cause == "watchdog", cause
    assert latency < (packets.APP_WATCHDOG_MS + 1) / 1e3 + SLACK, latency
    last_cmd = flightlog.read_flight(result.journal).steps["t_send"][-1]
    assert result.t_trigger - last_cmd < cfg.link_timeout_s + 2 * PERIOD


def test_the_link_drop_test_catches_a_core_without_its_watchdog(tmp_path):
    # the same flight against the app's C core with its watchdog condition cut out: the motors
    # run on through the drop, so the bound above is violated (the test can fail)
    if fw_core.compiler() is None:
        pytest.skip("no C compiler")
    src = tmp_path / "src"
    shutil.copytree(fw_core.SRC_DIR, src)
    core_c = (src / "mbrl_core.c").read_text()
    cut = "(uint32_t)(now_ms - core->last_ms) > core->wd_ms"
    assert cut in core_c, "mbrl_core.c changed: update this mutation"
    (src / "mbrl_core.c").write_text(core_c.replace(cut, "((void)now_ms, 0)"))
    lib = fw_core.build(str(src), str(tmp_path / "lib"))
    server = SimServer(str(tmp_path / "sim"), env={fw_core.ENV_LIB: lib})
    try:
        assert server.runs_c_core and lib in server.core_note, server.core_note
        _, result, latency, cause = _fly_link_drop(server, tmp_path)
    finally:
        server.stop()
    assert result.reason is StopReason.STALE_STATE, result.message
    assert latency > (packets.APP_WATCHDOG_MS + 1) / 1e3 + SLACK, (latency, cause)


def test_link_loss_when_the_crazyflie_vanishes(tmp_path):
    server = SimServer(str(tmp_path / "sim"))
    try:
        cfg = make_cfg(server, tmp_path, max_flight_s=5.0)
        link = open_link(cfg)
        # cflib's link-statistics ping thread deadlocked the error path of a send when the link
        # went (the loop hung for good, once in CI under load): the link stops it at connect
        assert not [t for t in threading.enumerate() if t.name == "ping_thread" and t.is_alive()]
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
