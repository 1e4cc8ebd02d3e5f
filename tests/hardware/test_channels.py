"""The controller's observation on hardware (:mod:`mbrl_jax.hardware.channels`): a model with
extra channels flies the simulated Crazyflie through real cflib with the height deck
(``--deck zranger2``), and is refused before arming without one; a model observing the
velocity estimate is refused, naming the deck or setting, without a Flow v2 deck (its flights
with one are ``test_link.py``'s and ``test_fly_script.py``'s); the hold rule of a reading that is
invalid for a step; the wait for the first readings before a flight's first step."""

from __future__ import annotations

import math
import time

import jax
import numpy as np
import pytest

from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.channels import (
    Observer,
    controller_channels,
    missing_channel,
    missing_readings,
    velocity_support,
)
from mbrl_jax.hardware.link import CrazyflieLink, LinkError
from mbrl_jax.hardware.pd import AttitudePD, RandomActions
from mbrl_jax.hardware.safety import SafetyStop, StopReason
from mbrl_jax.hardware.session import FLIGHT_ENDINGS, run_flights
from sim.packets import StateSample
from tests.hardware.conftest import make_cfg, open_link, set_faults

CHANNELS = ["vbat", "zrange"]  # named out of state-vector order on purpose: zrange comes first
TINY = dict(num_members=2, hidden=[32, 32])


def _sample(zrange=math.nan, vbat=3.9, k=0, vel=(math.nan,) * 3):
    state = np.arange(9, dtype=np.float32) + k
    return StateSample(state, vbat, -1, np.zeros(4, np.float32), 0, 0.0, zrange, *vel)


# ---- the hold rule, on decoded samples --------------------------------------------------------
def test_the_nine_dim_observation_is_the_logged_state():
    obs = Observer(())(_sample(zrange=0.5), 0.0)
    np.testing.assert_array_equal(obs, np.arange(9, dtype=np.float32))


def test_channels_follow_the_state_in_state_vector_order_and_hold_through_a_dropout():
    ob = Observer(("zrange", "vbat"), max_hold_s=0.1)
    np.testing.assert_allclose(ob(_sample(0.42, 3.8), 0.0)[9:], [0.42, 3.8], rtol=1e-6)
    held = ob(_sample(math.nan, 3.7, k=1), 0.08)  # a stale height: the last one, 80 ms old
    np.testing.assert_array_equal(held[:9], np.arange(9, dtype=np.float32) + 1)
    np.testing.assert_allclose(held[9:], [0.42, 3.7], rtol=1e-6)
    with pytest.raises(SafetyStop, match=r"range.zrange: none for 0.12 s") as e:
        ob(_sample(math.nan, 3.7), 0.12)  # past the hold: the flight stops
    assert e.value.reason is StopReason.STALE_STATE


def test_the_velocity_channels_hold_and_go_stale_as_the_height_does():
    ob = Observer(("zrange", "vel_x", "vel_y", "vel_z"), max_hold_s=0.1)
    first = ob(_sample(0.4, vel=(0.1, -0.2, 0.3)), 0.0)
    np.testing.assert_allclose(first[9:], [0.4, 0.1, -0.2, 0.3], rtol=1e-6)
    held = ob(_sample(0.41, vel=(math.nan,) * 3), 0.06)  # a stale velocity block: held
    np.testing.assert_allclose(held[9:], [0.41, 0.1, -0.2, 0.3], rtol=1e-6)
    with pytest.raises(SafetyStop, match=r"kalman.statePX: none for 0.11 s") as e:
        ob(_sample(0.42), 0.11)
    assert e.value.reason is StopReason.STALE_STATE and "vel_x" in str(e.value)
    vel = ("vel_x", "vel_y", "vel_z")
    assert missing_readings(_sample(vel=(0.0, math.nan, 1.0)), vel) == ("kalman.statePY",)


def test_a_channel_with_no_reading_yet_stops_the_flight():
    with pytest.raises(SafetyStop, match="pm.vbat: none yet in this flight"):
        Observer(("vbat",))(_sample(vbat=math.nan), 5.0)


def test_missing_readings_names_the_log_variables_without_a_valid_reading():
    both = ("zrange", "vbat")
    assert missing_readings(_sample(0.42, 3.8), both) == ()
    assert missing_readings(_sample(math.nan, math.nan), both) == ("range.zrange", "pm.vbat")
    assert missing_readings(_sample(0.42, math.nan), both) == ("pm.vbat",)
    assert missing_readings(None, ("vbat",)) == ("pm.vbat",) and missing_readings(None, ()) == ()


def test_missing_channel_names_the_fix():
    assert missing_channel(("vbat",), False, "auto", "u") is None  # pm.vbat: every link has it
    assert missing_channel(("zrange",), True, "auto", "u") is None
    off = missing_channel(("zrange",), False, "off", "udp://x")
    assert off.startswith("udp://x: the model observes the height") and "height_sensor=off" in off
    assert "attach one" in missing_channel(("zrange",), False, "auto", "udp://x", "d = 0")
    # the optical flow is simulated (sim/flow.py) but not logged by the link: refused, named
    flow = missing_channel(("zrange", "flow_x", "flow_y"), True, "auto", "udp://x")
    assert flow.startswith("udp://x: the model observes the optical flow (flow_x, flow_y")
    assert "motion.deltaX" in flow and "without flow_x and flow_y" in flow
    # the onboard velocity estimate (sim/velocity.py): delivered where the link logs it
    drift = ("zrange", "vel_x", "vel_y", "vel_z")
    assert missing_channel(drift, True, "auto", "u", velocity_on=True) is None
    assert missing_channel(drift, True, "auto", "u") is None  # not known yet: checked later
    why = velocity_support(drift, ("deck.bcZRanger2",), 1, True, "d = 1")
    vel = missing_channel(drift, True, "auto", "udp://x", velocity_on=False, velocity_why=why)
    assert vel.startswith(
        "udp://x: the model observes the velocity estimate (vel_x, vel_y, vel_z in its "
        "extra_channels), but vel_x and vel_y need a Flow v2 deck (d = 1)"
    )
    assert "\n" not in vel and "fly a model without vel_x and vel_y" in vel
    plain = missing_channel(("vel_z",), True, "auto", "udp://x", velocity_on=False)
    assert "this link does not log it" in plain and "(vel_z in its" in plain


def test_velocity_support_names_the_deck_or_setting_that_is_missing():
    """The firmware's Kalman velocity is true only with the filter running, the optical flow for
    x/y and a height sensor for z; each missing piece is named with its fix."""
    flow, z2 = ("deck.bcFlow2",), ("deck.bcZRanger2",)
    drift, vz = ("zrange", "vel_x", "vel_y", "vel_z"), ("vel_z",)
    assert velocity_support(drift, flow, 2, True) == ""
    assert velocity_support(drift, flow, None, True) == ""  # no estimator param: not checked
    assert velocity_support(("zrange", "vbat"), (), 1, False) == ""  # no velocity channel
    assert velocity_support(vz, z2, 2, True) == ""  # the Kalman filter forced on, a Z-ranger
    no_flow = velocity_support(("vel_y",), z2, 2, True)
    assert no_flow.startswith("vel_y needs a Flow v2 deck (deck.bcFlow2 = 0): without the opti")
    none = velocity_support(vz, (), 1, True)
    assert none.startswith("vel_z needs a Z-ranger v2 or Flow v2 deck (deck.bcZRanger2 = 0, deck")
    complementary = velocity_support(vz, z2, 1, True)
    assert "(stabilizer.estimator = 1;" in complementary and "set stabilizer.estimator=2" in (
        complementary
    )
    assert "log TOC has no kalman.statePX" in velocity_support(drift, flow, 2, False)


# ---- the first readings of a flight -----------------------------------------------------------
class HeightPD:
    """The attitude PD, observing the height and the battery after the 9 logged dims (nothing to
    compile: a flight starts as soon as the link is open); keeps what it is handed."""

    channels = ("zrange", "vbat")

    def __init__(self, equilibrium_pwm):
        self.pd, self.seen = AttitudePD(equilibrium_pwm), []

    def reset(self):
        self.pd.reset()
        self.seen = []

    def act(self, obs):
        self.seen.append(np.array(obs))
        return self.pd.act(obs[:9])


def _reset_body(cfg):
    link = open_link(cfg)
    try:
        link.set_param("sim.reset", 1)
        time.sleep(0.1)
    finally:
        link.close()


@pytest.mark.parametrize("mode", ["app", "motor_power_param"])
def test_a_flight_right_after_the_link_opens_waits_for_the_first_height_and_battery(
    deck_sim, tmp_path, mode
):
    """A link just opened has no height yet (the deck's log block sends its first ~10 ms
    later) and, in ``motor_power_param`` mode, no battery (its own 100 ms block): a flight
    started at once (no reset between, a controller with nothing to compile) waits for both
    before its first deadline instead of stopping there (``STALE_STATE``, "none yet in this
    flight"). (These come before the slow tests: the module's deck_sim exits after 30 s idle.)
    """
    cfg = make_cfg(deck_sim, tmp_path, command_mode=mode, reset_param="", max_flight_s=0.5)
    _reset_body(cfg)
    ctrl = HeightPD(cfg.equilibrium_pwm)
    (result,) = run_flights(cfg, ctrl, 1, verbose=False)  # opens its own link
    assert result.reason in FLIGHT_ENDINGS, result.message
    fl = flightlog.read_flight(result.journal)
    (first,) = [e for e in fl.events if e["event"] == "first_readings"]
    assert set(first["missing"]) <= {"range.zrange", "pm.vbat"}
    assert 0 <= first["waited_s"] < cfg.first_reading_s
    if mode == "motor_power_param":  # the battery's first sample comes ~100 ms after the open
        assert "pm.vbat" in first["missing"] and first["waited_s"] > 0.02, first
    assert np.isfinite(fl.steps["zrange"][0]) and np.isfinite(fl.steps["vbat"][0])
    seen = np.stack(ctrl.seen)
    assert len(seen) > 5 and np.isfinite(seen[:, 9:]).all()


def test_a_height_that_never_comes_stops_the_flight_before_any_command(deck_sim, tmp_path):
    """The deck's log block stopped on the robot (cflib's stop of that block): the link keeps its
    height channel but its samples carry no height; the flight waits ``first_reading_s``, then
    stops with one line naming the variable, before any command."""
    cfg = make_cfg(deck_sim, tmp_path, first_reading_s=0.3)
    link = open_link(cfg)
    try:
        (block,) = [
            lc
            for lc in link.cf.log.log_blocks
            if any(v.name == "range.zrange" for v in lc.variables)
        ]
        block.stop()
        time.sleep(0.3)  # the last height is now stale (> 0.1 s): samples carry NaN
        assert link.height_on and math.isnan(link.newest()[0].zrange)
        t0 = time.monotonic()
        (result,) = run_flights(cfg, HeightPD(cfg.equilibrium_pwm), 1, link=link, verbose=False)
    finally:
        link.close()
    assert result.reason is StopReason.STALE_STATE, result.message
    assert "range.zrange: no valid reading 0.3 s after the flight's start, before any command" in (
        result.message
    )
    assert "pm.vbat" not in result.message and "\n" not in result.message
    fl = flightlog.read_flight(result.journal)
    assert len(fl.steps["step"]) == 0 and fl.stop["reason"] == "STALE_STATE"
    assert not [r for r in deck_sim.rows() if r[0] >= t0 and any(r[1])], "motors were commanded"


# ---- flights through cflib --------------------------------------------------------------------
class Recorded:
    """A controller as the loop sees it, with every observation it was handed kept in order
    (``record`` for the takeoff steps, ``act`` after them)."""

    def __init__(self, inner):
        self.inner, self.channels, self.seen = inner, inner.channels, []

    def reset(self):
        self.inner.reset()
        self.seen = []

    def record(self, obs, pwm):
        self.seen.append(np.array(obs))
        self.inner.record(obs, pwm)

    def act(self, obs):
        self.seen.append(np.array(obs))
        return self.inner.act(obs)


def _mpc(model_cfg, data, cfg):
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.planning.config import CostConfig, RandomShooterConfig
    from mbrl_jax.planning.controller import MPCController
    from mbrl_jax.training.config import TrainConfig, dynamics_spec
    from mbrl_jax.training.fit import fit

    model = make_dynamics(dynamics_spec(model_cfg))
    fitted = fit(model, data, TrainConfig(epochs=3, progress=False), jax.random.key(0))
    planner = RandomShooterConfig(
        num_samples=128, horizon=5, p_eq=cfg.equilibrium_pwm, sigma=cfg.sigma
    )
    return MPCController(model, fitted.params, fitted.normalizer, planner, CostConfig())


def test_a_height_model_flies_with_the_height_and_battery_it_was_trained_on(deck_sim, tmp_path):
    """Random flights with the deck -> a model with ``extra_channels=[vbat, zrange]`` trained on
    them -> an MPC flight: the controller is handed ``[9 logged dims, zrange m, vbat V]`` of
    every step, the readings the journal holds for that step."""
    from mbrl_jax.training.config import ModelConfig

    cfg = make_cfg(deck_sim, tmp_path, max_flight_s=1.0, sigma=3000.0)
    link = open_link(cfg)
    try:
        assert link.height_on
        set_faults(link)
        rand = RandomActions(cfg.equilibrium_pwm, cfg.sigma, np.random.default_rng(0))
        random_flights = run_flights(cfg, rand, 4, link=link, verbose=False)
        data = flightlog.load_flights(cfg.log_dir)  # rows without a height: gaps for the model
        inner = _mpc(ModelConfig(extra_channels=CHANNELS, **TINY), data, cfg)
        ctrl = Recorded(inner)
        assert controller_channels(ctrl) == ("zrange", "vbat")
        (result,) = run_flights(cfg, ctrl, 1, link=link, verbose=False)
    finally:
        link.close()
    assert all(r.reason in FLIGHT_ENDINGS for r in random_flights)
    # a step now and then has no valid reading (stale by the link's 0.1 s, e.g. right after
    # the robot's reset); the controller is handed the held one there
    assert np.isfinite(data.zrange).mean() > 0.9 and len(data) > 20
    assert result.reason in FLIGHT_ENDINGS, result.message
    st = flightlog.read_flight(result.journal).steps
    n = len(st["step"])
    assert (st["phase"] == 1).sum() >= 1  # the MPC flew after the takeoff ramp
    seen = np.stack(ctrl.seen)
    assert seen.shape[1] == 11 and len(seen) >= n  # an act() whose PWMs stopped it: no step
    np.testing.assert_array_equal(seen[:n, :9], st["state"])
    z = st["zrange"]
    assert np.isfinite(seen[:, 9]).all() and np.isfinite(z).sum() > 0.9 * n
    np.testing.assert_allclose(seen[:n, 9][np.isfinite(z)], z[np.isfinite(z)], atol=1e-6)
    np.testing.assert_allclose(seen[:n, 10], st["vbat"], rtol=1e-6)
    assert 3.0 < seen[0, 10] < 4.3 and 0.0 <= seen[0, 9] < 0.02  # volts; metres, on its legs
    assert result.airborne_s > 0 and seen[:, 9].max() > 0.05  # and the height as it flew
    # the flight's dataset rows hold what the controller was handed at their steps
    rows = flightlog.flight_to_dataset(flightlog.read_flight(result.journal))
    at = np.searchsorted(st["step"], rows.steps)
    np.testing.assert_array_equal(rows.zrange, seen[at, 9])
    np.testing.assert_array_equal(rows.vbat, seen[at, 10])
    assert inner.trace_count == 1  # compiled in the warm-up, at the width of the model


class DriftPD(HeightPD):
    """The attitude PD observing experiment=hover_drift's channels."""

    channels = ("zrange", "vel_x", "vel_y", "vel_z")


class ClimbPD(HeightPD):
    channels = ("vel_z",)


def _refused(server, cfg, ctrl, **kw) -> str:
    """The one-line LinkError with which a session refuses ``ctrl``, no motor commanded."""
    t0 = time.monotonic()
    with pytest.raises(LinkError) as e:
        run_flights(cfg, ctrl, 1, verbose=False, **kw)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{server.uri}: the model observes the velocity")
    assert not [r for r in server.rows() if r[0] >= t0 and any(r[1])], "motors were commanded"
    assert not flightlog.journals(cfg.log_dir)  # no flight was started
    return msg


def test_a_velocity_model_on_a_z_ranger_is_refused_before_arming(deck_sim, tmp_path):
    """A Z-ranger v2 only (the complementary filter runs, no optical flow): hover_drift's
    channels are refused naming the Flow v2 deck, vel_z alone naming the estimator; on a link
    opened for other channels, before any command. (Right after a deck_sim test: it exits after
    30 s idle.)"""
    cfg = make_cfg(deck_sim, tmp_path)
    drift = _refused(deck_sim, cfg, DriftPD(cfg.equilibrium_pwm))
    assert "(vel_x, vel_y, vel_z in its extra_channels), but vel_x and vel_y need a Flow v2 " in (
        drift
    )
    assert "(deck.bcZRanger2 = 1, deck.bcFlow2 = 0)" in drift and "without vel_x and vel_y" in drift
    climb = _refused(deck_sim, cfg, ClimbPD(cfg.equilibrium_pwm))
    assert "(stabilizer.estimator = 1;" in climb and "set stabilizer.estimator=2" in climb
    link = open_link(cfg)  # for the 9 logged dims: no velocity block
    try:
        assert link.height_on and not link.velocity_on
        given = _refused(deck_sim, cfg, DriftPD(cfg.equilibrium_pwm), link=link)
        assert "this link does not log it" in given
    finally:
        link.close()


def test_a_height_model_without_a_deck_is_refused_before_arming(sim, tmp_path):
    """The deck-less simulated Crazyflie: the session stops with one line naming the fix, on a
    link it opens (before arming) and on one it is given (before any command); with
    ``height_sensor=off`` before connecting at all."""
    from mbrl_jax.experiment.collectors import identity_normalizer
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.planning.config import RandomShooterConfig
    from mbrl_jax.planning.controller import MPCController
    from mbrl_jax.training.config import ModelConfig, dynamics_spec

    cfg = make_cfg(sim, tmp_path, max_flight_s=1.0)
    # an untrained height model: it is refused before it would fly
    model = make_dynamics(dynamics_spec(ModelConfig(extra_channels=["zrange"], **TINY)))
    planner = RandomShooterConfig(num_samples=16, horizon=3, p_eq=cfg.equilibrium_pwm)
    ctrl = MPCController(
        model, model.init(jax.random.key(0)), identity_normalizer(model.spec), planner
    )
    t0 = time.monotonic()
    with pytest.raises(LinkError) as own:
        run_flights(cfg, ctrl, 1, verbose=False)
    msg = str(own.value)
    assert "\n" not in msg and msg.startswith(f"{sim.uri}: the model observes the height")
    assert "deck.bcZRanger2 = 0" in msg and "attach one, or fly a model without zrange" in msg
    link = open_link(cfg)
    try:
        assert not link.height_on
        with pytest.raises(LinkError, match="no Z-ranger v2 or Flow v2 deck"):
            run_flights(cfg, ctrl, 1, link=link, verbose=False)
    finally:
        link.close()
    assert not [r for r in sim.rows() if r[0] >= t0 and any(r[1])], "motors were commanded"
    assert not flightlog.journals(cfg.log_dir)  # no flight was started
    t1 = time.monotonic()
    off = CrazyflieLink("udp://127.0.0.1:9", height_sensor="off", channels=("zrange",))
    with pytest.raises(LinkError, match="hardware.height_sensor=off: set it to auto or required"):
        off.open()
    assert time.monotonic() - t1 < 1.0  # refused before connecting (nothing answers there)


def test_a_velocity_model_without_a_deck_is_refused_naming_the_decks(sim, tmp_path):
    cfg = make_cfg(sim, tmp_path)
    drift = _refused(sim, cfg, DriftPD(cfg.equilibrium_pwm))
    assert "vel_x and vel_y need a Flow v2 deck (deck.bcZRanger2 = 0, deck.bcFlow2 = 0)" in drift
    climb = _refused(sim, cfg, ClimbPD(cfg.equilibrium_pwm))
    assert "vel_z needs a Z-ranger v2 or Flow v2 deck (deck.bcZRanger2 = 0, deck.bcFlow2 = 0)" in (
        climb
    )
