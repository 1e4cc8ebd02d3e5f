"""The link's height channel and its handling of log samples that do not decode, through real
cflib against a simulated Crazyflie that carries a Z-ranger v2 deck (``--deck zranger2``); its
velocity channels with a Flow v2 deck (the same server, ``sim.deck`` switched for one test).

The deck-less cases (``required`` stops before arming, ``auto`` flies IMU-only and says so) fly
``scripts/fly.py`` in ``test_fly_script.py``, against the deck-less ``sim`` fixture.
"""

from __future__ import annotations

import logging
import math
import re
import time

import numpy as np

from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import height_line, run_flights
from sim import packets
from sim.config import SimConfig
from tests.hardware.conftest import fitted_deck, make_cfg, open_link, set_faults, zero_since

LEG_Z = SimConfig().leg_z  # the sensor sits this far below the COM (m, negative)


class HopAndLand:
    """Attitude PD for ``climb`` steps after the takeoff ramp, then 85% of its thrust: the body
    rises ~0.5 m and comes back down on its legs within ~1.6 s of liftoff."""

    def __init__(self, equilibrium_pwm, climb: int = 15):
        self.pd, self.climb = AttitudePD(equilibrium_pwm), climb

    def reset(self) -> None:
        self.pd.reset()
        self.n = 0

    def act(self, obs):
        self.n += 1
        pwm = self.pd.act(obs)
        return pwm if self.n <= self.climb else 0.85 * pwm


def _float_log(link, name: str, names, out: list):
    """Starts a 10 ms log block of the float variables ``names`` on ``link``; each sample is
    appended to ``out`` as ``(host time, *values)``."""
    from cflib.crazyflie.log import LogConfig

    lc = LogConfig(name, 10)
    for n in names:
        lc.add_variable(n, "float")
    link.cf.log.add_config(lc)
    lc.data_received_cb.add_callback(
        lambda ts, d, _: out.append((time.monotonic(), *(d[n] for n in names)))
    )
    lc.start()
    return lc


def _true_height_log(link, out: list):
    """Logs the simulated body's true COM height (sim-only ``stateEstimate.z``) every 10 ms, with
    the Kalman filter's ``kalman.statePZ`` and the sim's own climb-rate estimate ``sim.velZ``."""
    return _float_log(link, "truth", ("stateEstimate.z", "kalman.statePZ", "sim.velZ"), out)


def test_a_height_deck_is_logged_close_to_the_true_height_and_lands_the_flight(deck_sim, tmp_path):
    cfg = make_cfg(deck_sim, tmp_path, max_flight_s=3.0, height_sensor="required")
    link = open_link(cfg)
    truth: list = []
    try:
        assert link.height_on and link.height_deck == "deck.bcZRanger2"
        assert height_line(link, cfg).startswith("height channel ON: deck.bcZRanger2 found")
        set_faults(link)
        lc = _true_height_log(link, truth)
        (result,) = run_flights(cfg, HopAndLand(cfg.equilibrium_pwm), 1, link=link)
        lc.stop()
    finally:
        link.close()
    # the height detector ended the flight on the landing, well before the 3 s cap
    assert result.reason is StopReason.LANDED, result.message
    assert 0.5 < result.airborne_s < 2.5, result.airborne_s
    fl = flightlog.read_flight(result.journal)
    st = fl.steps
    assert fl.stop["height_on"] is True and fl.header["height_deck"] == "deck.bcZRanger2"
    z = st["zrange"]
    assert np.isfinite(z).all(), "a reading missing from a step"
    # against the truth: the sensor's slant range at a small tilt is COM height + leg_z, seen
    # through its 40 Hz sample-and-hold and the ranging window (tens of ms); the best lag in
    # 0..100 ms (about 50 here) leaves the noise (3 mm + 1%) and the hold
    tz = np.asarray(truth)
    assert tz[:, 1].max() - tz[:, 1].min() > 0.2, "the body did not climb"
    errs = {
        lag: np.median(np.abs(z - (np.interp(st["t_state"] - lag, tz[:, 0], tz[:, 1]) + LEG_Z)))
        for lag in np.arange(0.0, 0.101, 0.005)
    }
    lag, err = min(errs.items(), key=lambda kv: kv[1])
    assert err < 0.01, f"median |zrange - true| {err * 1e3:.1f} mm at the best lag {lag:.3f} s"
    assert lag <= 0.075, lag
    print(f"zrange vs truth: median |err| {err * 1e3:.1f} mm at lag {lag * 1e3:.0f} ms")
    # up, and down: the landing reading (in the stop message; that step is not flown) is back
    # within the detector's 1 cm of the first one
    landed_mm = float(re.search(r"range.zrange (\d+) mm", result.message).group(1))
    assert z.max() > 0.2 and landed_mm < 1e3 * z[0] + 10.0, (z.max(), landed_mm, z[0])
    # and into the dataset built from the flight, in metres
    ds = flightlog.load_flights(cfg.log_dir)
    assert len(ds) > 0 and np.isfinite(ds.zrange).all() and ds.zrange.max() > 0.2
    # a Z-ranger alone: the complementary filter runs, the Kalman state stays zero while the
    # body climbs (a link would refuse a velocity model here: test_channels.py)
    assert np.abs(tz[:, 3]).max() > 0.3 and not tz[:, 2].any()


def test_a_height_above_the_ceiling_stops_the_motors(deck_sim, tmp_path):
    """``hardware.max_height_m``: the hop that climbs ~0.5 m (and lands, above) stops as a
    ``HEIGHT_LIMIT`` fault at a 0.25 m ceiling, its motors zero within a period of the reading
    that crossed it; the last flown step is below the ceiling."""
    cfg = make_cfg(deck_sim, tmp_path, max_flight_s=3.0, height_sensor="required",
                   max_height_m=0.25)  # fmt: skip
    link = open_link(cfg)
    try:
        set_faults(link)
        (result,) = run_flights(cfg, HopAndLand(cfg.equilibrium_pwm), 1, link=link)
    finally:
        link.close()
    assert result.reason is StopReason.HEIGHT_LIMIT, result.message
    mm = float(re.search(r"range.zrange (\d+) mm > 0.25 m", result.message).group(1))
    assert mm > 250.0, result.message
    z = flightlog.read_flight(result.journal).steps["zrange"]
    assert 0.1 < np.nanmax(z) <= 0.25, np.nanmax(z)  # it climbed, and flew nothing above it
    t_zero = zero_since(deck_sim.rows_settled(result.t_trigger), result.t_trigger)
    assert t_zero - result.t_trigger < 1 / 50.0 + 0.015, (t_zero, result.t_trigger)


def test_a_log_sample_that_does_not_decode_is_dropped_and_counted(deck_sim, tmp_path, caplog):
    """A NaN in one log sample (the simulated Crazyflie's ``sim.nanAt`` fault, 0.3 s after
    takeoff) travels UDP -> cflib -> the link's callback: it is dropped there and counted, the
    flight goes on, and cflib's receive thread never sees an exception. ``height_sensor=off``
    with a deck fitted: no height block, zrange NaN in the journal."""
    cfg = make_cfg(deck_sim, tmp_path, max_flight_s=1.0, height_sensor="off")
    link = open_link(cfg)
    try:
        assert not link.height_on
        set_faults(link, nanAt=300)
        with caplog.at_level(logging.WARNING):
            (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link)
        bad, last = link.bad_samples, link.last_bad_sample
    finally:
        link.close()
    assert result.reason is StopReason.COMPLETED, result.message
    assert bad == 1 and "'gyro.x' is nan" in last, (bad, last)
    assert not [r for r in caplog.records if "Exception while doing callback" in r.getMessage()]
    fl = flightlog.read_flight(result.journal)
    assert fl.stop["bad_samples"] == 1 and fl.stop["height_on"] is False
    assert np.all(np.isnan(fl.steps["zrange"])) and math.isfinite(fl.steps["state"].sum())


DRIFT = ("zrange", "vel_x", "vel_y", "vel_z")  # experiment=hover_drift's extra channels
VEL = ("vel_x", "vel_y", "vel_z")


class DriftPD:
    """The attitude PD, observing hover_drift's channels after the 9 logged dims; keeps them."""

    channels = DRIFT

    def __init__(self, equilibrium_pwm):
        self.pd, self.seen = AttitudePD(equilibrium_pwm), []

    def reset(self) -> None:
        self.pd.reset()
        self.seen = []

    def act(self, obs):
        self.seen.append(np.array(obs))
        return self.pd.act(obs[:9])


def _estimate_log(link, out: list):
    """Logs the sim's own heading-frame estimate (sim-only ``sim.velX/Y/Z``) and the body-frame
    ``kalman.statePX/PY/PZ`` it serves, of one sample, every 10 ms."""
    names = ["sim.velX", "sim.velY", "sim.velZ", *(v.name for v in packets.VELOCITY_BLOCK[:3])]
    return _float_log(link, "estimate", names, out)


def test_a_flow_deck_delivers_the_sims_velocity_estimate_in_the_heading_frame(deck_sim, tmp_path):
    """With a Flow v2 deck the Kalman filter runs and the link logs kalman.statePX/PY/PZ: a flight
    of a controller observing [zrange, vel_x, vel_y, vel_z] is handed finite velocities at every
    step that follow the sim's estimate. The sim's ``freezeAt`` fault (0.6 s after takeoff) then
    makes every log block serve one sample, so the link's reading and the sim's own
    heading-frame estimate of that sample compare value for value: the body -> heading round
    trip (sim: inverse with the sample's angles, float32 on the wire; host: forward) is exact
    to float precision, and the body-frame values differ from it (the conversion did work)."""
    cfg = make_cfg(deck_sim, tmp_path, max_flight_s=2.0, height_sensor="required")
    est: list = []
    with fitted_deck(deck_sim, tmp_path / "deck", "flow2"):
        link = open_link(cfg, channels=DRIFT)
        try:
            assert link.velocity_on and link.height_on and link.height_deck == "deck.bcFlow2"
            assert link.decks == ("deck.bcFlow2",) and link.estimator == 2
            set_faults(link, freezeAt=600)
            lc = _estimate_log(link, est)
            ctrl = DriftPD(cfg.equilibrium_pwm)
            (result,) = run_flights(cfg, ctrl, 1, link=link, verbose=False)
            time.sleep(0.1)
            frozen, _ = link.newest()
            lc.stop()
            set_faults(link)
        finally:
            link.close()
    # the frozen samples stopped the flight, and the motors with it
    assert result.reason is StopReason.FROZEN_STATE, result.message
    assert zero_since(deck_sim.rows(), result.t_trigger) - result.t_trigger < 0.1
    fl = flightlog.read_flight(result.journal)
    st = fl.steps
    vel = np.stack([st[c] for c in VEL], -1)
    assert fl.stop["velocity_on"] is True and np.isfinite(vel).all() and len(vel) > 20
    seen = np.stack(ctrl.seen)
    assert seen.shape[1] == 13 and np.isfinite(seen).all()
    flown = st["phase"] == 1  # the takeoff ramp's steps are journaled, not handed to act()
    np.testing.assert_array_equal(seen[:, 10:], vel[flown])
    np.testing.assert_array_equal(seen[:, 9], st["zrange"][flown])
    # the stream: the journaled estimate follows the sim's, a 10 ms block behind at most
    e = np.asarray(est)
    live = st["t_state"] < e[-1, 0] - 0.05
    for i in range(3):
        errs = [
            np.median(
                np.abs(vel[live, i] - np.interp(st["t_state"][live] - lag, e[:, 0], e[:, 1 + i]))
            )  # fmt: skip
            for lag in np.arange(0.0, 0.041, 0.005)
        ]
        assert min(errs) < 0.01, (VEL[i], errs)  # ~1 mm/s at the best lag, 10 ms
    assert np.abs(vel[:, 2]).max() > 0.1, "the body did not climb"
    # one sample, value for value: the link's reading is the sim's estimate of it
    heading, body = e[-1, 1:4], e[-1, 4:7]
    got = np.array([frozen.vel_x, frozen.vel_y, frozen.vel_z])
    np.testing.assert_allclose(got, heading, rtol=0, atol=1e-6)
    assert np.abs(heading).max() > 0.05 and np.abs(body - heading).max() > 1e-3, (heading, body)
