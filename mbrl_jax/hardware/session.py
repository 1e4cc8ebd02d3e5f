"""A session of hardware flights: open the link once, fly F flights, journal and export each.

:func:`run_flights` is what ``scripts/fly.py`` calls: it opens a :class:`~.link.CrazyflieLink`,
runs a :class:`~.safety.Guardian` around all flights (SIGINT/SIGTERM and a stuck loop stop the
motors at once), resets the simulated robot between flights where ``cfg.reset_param`` names a
parameter (a human does it for a real one: ``between_flights``), writes one journal per flight
(``flight_XXXX.mbrlog``) and its dataset export (``flight_XXXX.npz``), and stops the session on a
fault that is not a normal end of a learning flight (only the angle limit is one). A controller
whose model observes extra channels (:mod:`.channels`: the height ``zrange``, the velocity
estimate ``vel_x`` / ``vel_y`` / ``vel_z``) is flown with them; one the link cannot deliver
stops the session with one line before arming (a link it opens) or before the first command (a
link it is given).

:class:`RadioCollector` is the learning loop's collector on a robot
(:mod:`mbrl_jax.experiment.collectors`): a rollout's flights flown by :func:`run_flights`, read
back from their journals.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable

import numpy as np

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.channels import controller_channels, missing_channel, resting_observation
from mbrl_jax.hardware.config import HardwareConfig, validate
from mbrl_jax.hardware.link import CrazyflieLink, LinkError
from mbrl_jax.hardware.loop import Controller, FlightResult, fly
from mbrl_jax.hardware.pd import explore_cap
from mbrl_jax.hardware.safety import Guardian, StopReason
from sim import packets
from sim.episode import TakeoffProfile

logger = logging.getLogger(__name__)

# stop reasons that end a flight but not the session (the paper's learning flights end so)
FLIGHT_ENDINGS = (
    StopReason.COMPLETED,
    StopReason.CONTROLLER_DONE,
    StopReason.ANGLE_LIMIT,
    StopReason.NO_LIFTOFF,
    StopReason.LANDED,
)


def height_line(link: CrazyflieLink, cfg: HardwareConfig) -> str:
    """One line saying whether the height channel is on, and so which liftoff detector flies."""
    if link.height_on:
        return (
            f"height channel ON: {link.height_deck} found, range.zrange logged every "
            f"{packets.HEIGHT_PERIOD_MS} ms; liftoff and landing from the height reading"
        )
    why = "hardware.height_sensor=off" if cfg.height_sensor == "off" else "no height deck found"
    return (
        f"height channel OFF ({why}): IMU only, liftoff from the accelerometer, "
        "no landing detection"
    )


def velocity_line(link: CrazyflieLink) -> str:
    """One line saying that the velocity channels are logged (the link is opened for them)."""
    return (
        f"velocity channels ON: kalman.statePX/PY/PZ logged every {packets.VELOCITY_PERIOD_MS} "
        f"ms ({', '.join(link.decks)}, {packets.ESTIMATOR_PARAM} = {link.estimator}), "
        "turned into the heading frame"
    )


def open_link(cfg: HardwareConfig, verbose: bool = True, channels=()) -> CrazyflieLink:
    """Opens the link ``cfg`` names (TOC cache, arming, log blocks; a required height deck that
    is missing raises :class:`~.link.LinkError` before arming, and so does a deck or setting
    that the extra ``channels`` a controller observes need) and prints :func:`height_line`
    (and :func:`velocity_line` when the velocity block is logged)."""
    logging.getLogger("cflib.crazyflie.toccache").setLevel(logging.ERROR)
    link = CrazyflieLink(
        cfg.uri,
        cfg.command_mode,
        cfg.arm,
        cfg.connect_timeout_s,
        cfg.toc_cache_dir,
        cfg.height_sensor,
        tuple(channels),
    )
    link.open()
    if verbose:
        print(height_line(link, cfg), flush=True)
        if link.velocity_on:
            print(velocity_line(link), flush=True)
    return link


def _reset_robot(link: CrazyflieLink, cfg: HardwareConfig) -> None:
    if cfg.reset_param:
        link.set_param(cfg.reset_param, 1)
        time.sleep(0.1)  # the write is applied in order; let fresh samples of the reset body in


def warm_up(controller: Controller, rounds: int = 3) -> None:
    """Runs ``reset`` + ``rounds`` x (``record``, ``act``) on a level resting state, then
    ``reset``: jitted controllers compile here, not inside a flight's deadlines. Several rounds,
    because a jitted call can compile again on its second call (arguments that were fresh
    arrays the first time are jit outputs the second; seen with the MPC: ~3 s on this CPU).
    The state has the controller's extra channels (:func:`~.channels.resting_observation`)."""
    obs = resting_observation(controller_channels(controller))
    controller.reset()
    record = getattr(controller, "record", None)
    for _ in range(rounds):
        if record is not None:
            record(obs, np.full(4, 30000.0, np.float32))
        controller.act(obs)
    controller.reset()


def run_flights(
    cfg: HardwareConfig,
    controller: Controller,
    n_flights: int,
    link: CrazyflieLink | None = None,
    between_flights: Callable[[int], None] | None = None,
    verbose: bool = True,
    takeoff: TakeoffProfile | None = None,
    journal_fields: dict | None = None,
) -> list[FlightResult]:
    """Flies ``n_flights`` flights (fewer if a fault ends the session) and journals each.

    Args:
      cfg: hardware config (validated here).
      controller: anything with ``reset()`` / ``act(obs[9 + C]) -> pwm[4]`` (``C`` extra
        channels named by its ``channels``, :mod:`.channels`).
      link: an open link to reuse (closed by the caller), else one is opened and closed here.
      between_flights: called with the next flight id before each flight (e.g. wait for Enter).
      takeoff: the takeoff profile, its ramp and attitude feedback (default
        :class:`sim.episode.TakeoffProfile`).
      journal_fields: more JSON-able fields for every journal's header (the learning loop's
        ``learn_rollout``).

    Returns:
      One :class:`~.loop.FlightResult` per flown flight; the last one says why a session ended.

    Raises:
      LinkError: the link cannot be opened, or does not deliver a channel the controller
        observes (one line; before arming, or before any command on a given link).
    """
    validate(cfg)
    channels = controller_channels(controller)
    own = link is None
    if not own:
        msg = missing_channel(channels, link.height_on, link.height_sensor, link.uri,
                              velocity_on=link.velocity_on)  # fmt: skip
        if msg:
            raise LinkError(msg)
    link = open_link(cfg, verbose, channels) if own else link
    results: list[FlightResult] = []
    watchdog = cfg.max_missed_deadlines / cfg.control_hz
    try:
        warm_up(controller)
        with Guardian(lambda stop: link.stop(fault=True, estop=cfg.estop_on_fault), watchdog) as g:
            for _ in range(n_flights):
                fid = flightlog.next_flight_id(cfg.log_dir)
                if between_flights is not None:
                    between_flights(fid)
                _reset_robot(link, cfg)
                result = _fly_journaled(link, controller, cfg, g, fid, takeoff, journal_fields,
                                        verbose)  # fmt: skip
                results.append(result)
                if result.reason not in FLIGHT_ENDINGS or g.signal_received is not None:
                    break
    finally:
        if own:
            link.close()
    return results


def _fly_journaled(
    link: CrazyflieLink,
    controller: Controller,
    cfg: HardwareConfig,
    guardian: Guardian,
    fid: int,
    takeoff: TakeoffProfile | None,
    journal_fields: dict | None,
    verbose: bool,
) -> FlightResult:
    """Flies flight ``fid`` (:func:`~.loop.fly`) into its journal, closes and exports it, and
    prints its line (``verbose``)."""
    writer = flightlog.FlightLogWriter(
        flightlog.journal_path(cfg.log_dir, fid),
        _journal_header(link, cfg, fid, journal_fields),
        cfg.flush_interval_s,
    )
    bad_before = link.bad_samples
    try:
        result = fly(link, controller, cfg, writer, guardian, fid, takeoff)
    finally:
        writer.close()
    flightlog.export_npz(writer.path)
    if verbose:
        print(_result_line(result, link.bad_samples - bad_before), flush=True)
    return result


def _journal_header(
    link: CrazyflieLink, cfg: HardwareConfig, fid: int, journal_fields: dict | None
) -> dict:
    """The JSON header of flight ``fid``'s journal."""
    return dict(
        flight_id=fid,
        uri=cfg.uri,
        command_mode=cfg.command_mode,
        control_hz=cfg.control_hz,
        t_wall=time.time(),
        equilibrium_pwm=list(cfg.equilibrium_pwm),
        height_deck=link.height_deck if link.height_on else "",
        velocity_on=link.velocity_on,
        link_timeout_s=cfg.link_timeout_s,  # the channels' hold (.channels.Hold)
        **(journal_fields or {}),
    )


def _result_line(result: FlightResult, bad: int) -> str:
    """One line of a flown flight: airborne time, timing, ``bad`` log samples dropped, why."""
    s = result.stats
    return (
        f"flight {result.flight_id}: {result.airborne_s:.2f} s airborne "
        f"({result.duration_s:.2f} s in all), {s.n_steps} steps, "
        f"latency p50 {s.latency_p50_ms:.1f} ms p99 {s.latency_p99_ms:.1f} ms, "
        f"missed {s.missed}, paired {s.paired_frac:.0%}"
        + (f", {bad} bad log samples dropped" if bad else "")
        + f" -- {result.message}"
    )


class RadioStopped(RuntimeError):
    """A learning rollout's flights ended the session (a safety stop other than a normal end of
    a flight, or a signal): the motors are stopped; ``result`` is the last flight's."""

    def __init__(self, result: FlightResult | None, message: str):
        super().__init__(message)
        self.result = result


class RadioCollector:
    """The learning loop's flights on a Crazyflie (:mod:`mbrl_jax.experiment.collectors`).

    A rollout's flights are flown one after the other over ``link`` by :func:`run_flights` (the
    safety of every flight is :func:`~.loop.fly`'s), each journaled in ``hardware.log_dir`` with
    ``learn_rollout`` in its header; the rollout's rows are its journals' pairs
    (:func:`~.flightlog.flight_to_dataset`), read back as any flight log is. Rollout 0 flies
    ``fly.initial_flights`` random-action flights
    (:class:`~.pd.RandomActions` of the ``explore`` profile around ``hardware.equilibrium_pwm``,
    seeded from the rollout's key, ended after ``explore.max_s`` airborne when it is set);
    rollout ``r`` flies ``experiment.flights_per_rollout`` flights of the
    MPC (``planner``, ``cost``) on the loop's model.

    With ``reuse`` (a resumed run), journals of the rollout being collected that are already in
    the log (``learn_rollout`` equal, flight id at or above ``first_flight_id``: flown before the
    run was stopped, never committed) count as its flights and only the rest are flown.
    A flight that ends the session raises :class:`RadioStopped` (nothing of the rollout is
    committed; its journals are reused on resume).

    Flight ids are the journals' (:func:`~.flightlog.next_flight_id`), above every committed one.
    """

    reason_names = tuple(r.name for r in StopReason)

    def __init__(self, cfg, model, link: CrazyflieLink, reuse: bool = False, verbose: bool = True):
        self.cfg, self.model, self.link = cfg, model, link
        self.hw = cfg.hardware
        self.reuse, self.verbose = reuse, verbose
        self.mpc = None

    def _controller(self, model, key) -> Controller:
        import jax

        from mbrl_jax.hardware.pd import RandomActions

        hw = self.hw
        if model is None:
            seed = np.asarray(jax.random.key_data(key)).astype(np.uint32)
            return RandomActions(hw.equilibrium_pwm, hw.sigma, np.random.default_rng(seed),
                                 profile=self.cfg.explore)  # fmt: skip
        params, norm = model
        if self.mpc is None:
            from mbrl_jax.planning.controller import MPCController

            c = self.cfg
            self.mpc = MPCController(self.model, params, norm, c.planner, c.cost, c.seed)
        else:
            self.mpc.set_params(params, norm)
        return self.mpc

    def logged(self, rollout: int, first_flight_id: int) -> list[str]:
        """Journals of ``rollout`` from ``first_flight_id`` on that ended with a stop event."""
        out = []
        for path in flightlog.journals(self.hw.log_dir):
            fl = flightlog.read_flight(path)
            h = fl.header
            if h.get("learn_rollout") != rollout or int(h["flight_id"]) < first_flight_id:
                continue
            if fl.stop is None:  # the process died mid-flight: no reason, no airborne time
                print(f"rollout {rollout}: {path} has no stop record, not reused", flush=True)
                continue
            out.append(path)
        return out

    def collect(self, model, key, rollout, first_flight_id, progress=None):
        exp = self.cfg.experiment
        n = self.cfg.fly.initial_flights if model is None else exp.flights_per_rollout
        paths = self.logged(rollout, first_flight_id)[:n] if self.reuse else []
        if paths and self.verbose:
            print(f"rollout {rollout}: {len(paths)} logged flight(s) reused", flush=True)
        if len(paths) < n:
            hw = self.hw
            if model is None:  # explore.max_s: the random flights' cap
                cap = explore_cap(self.cfg.explore, hw.max_flight_s)
                hw = dataclasses.replace(hw, max_flight_s=cap)
            results = run_flights(
                hw, self._controller(model, key), n - len(paths), self.link,
                verbose=self.verbose, takeoff=self.cfg.takeoff,
                journal_fields={"learn_rollout": rollout},
            )  # fmt: skip
            last = results[-1] if results else None
            if last is None or last.reason not in FLIGHT_ENDINGS or len(results) < n - len(paths):
                msg = last.message if last is not None else "no flight"
                raise RadioStopped(last, f"rollout {rollout}: {msg}")
            paths += [r.journal for r in results]
        return _collected([flightlog.read_flight(p) for p in paths], rollout, self)


def _collected(flights: list, rollout: int, rc: RadioCollector):
    """The :class:`~mbrl_jax.experiment.collectors.Collected` of a rollout's journals.

    Flight time is airborne time (from the detected liftoff, :mod:`.airborne`); RMS pitch & roll
    over the controller phase of all flights; points are the paired dataset rows."""
    from mbrl_jax.experiment.collectors import Collected  # JAX, only for a learning run

    parts, records, angles = [], [], []
    for fl in flights:
        ds = flightlog.flight_to_dataset(fl)
        parts.append(ds)
        stop = fl.stop
        records.append(
            {
                "flight_id": int(fl.header["flight_id"]),
                "rollout": rollout,
                "time_s": float(stop["airborne_s"]),
                "reason": stop["reason"],
                "points": len(ds),
            }
        )
        if len(fl.steps["step"]):
            angles.append(fl.steps["state"][fl.steps["phase"] == 1][:, [4, 3]])
    return Collected(
        dataset=ds_lib.concatenate(parts),
        flights=records,
        times_s=np.array([f["time_s"] for f in records]),
        reasons=np.array([rc.reason_names.index(f["reason"]) for f in records]),
        reason_names=rc.reason_names,
        pitch_roll_deg=np.concatenate(angles) if angles else np.zeros((0, 2)),
        heights_m=None,
        time_cap_s=float(rc.hw.max_flight_s),
    )


def results_json(results: list[FlightResult]) -> str:
    return json.dumps(
        [
            dict(
                flight=r.flight_id,
                reason=r.reason.name,
                message=r.message,
                duration_s=r.duration_s,
                **r.stats._asdict(),
            )
            for r in results
        ],
        indent=1,
    )
