"""A session of hardware flights: open the link once, fly F flights, journal and export each.

:func:`run_flights` is what ``scripts/fly.py`` calls: it opens a :class:`~.link.CrazyflieLink`,
runs a :class:`~.safety.Guardian` around all flights (SIGINT/SIGTERM and a stuck loop stop the
motors at once), resets the simulated robot between flights where ``cfg.reset_param`` names a
parameter (a human does it for a real one: ``between_flights``), writes one journal per flight
(``flight_XXXX.mbrlog``) and its dataset export (``flight_XXXX.npz``), and stops the session on a
fault that is not a normal end of a learning flight (only the angle limit is one). A controller
whose model observes extra channels (:mod:`.channels`: the height ``zrange``) is flown with them;
one the link cannot deliver stops the session with one line before arming (a link it opens) or
before the first command (a link it is given).

:func:`rollout_row` gives a rollout's row of the paper's appendix table (as the sim experiment).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable

import numpy as np

from mbrl_jax.hardware import flightlog, packets
from mbrl_jax.hardware.channels import controller_channels, missing_channel, resting_observation
from mbrl_jax.hardware.config import HardwareConfig, validate
from mbrl_jax.hardware.link import CrazyflieLink, LinkError
from mbrl_jax.hardware.loop import Controller, FlightResult, fly
from mbrl_jax.hardware.safety import Guardian, StopReason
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


def open_link(cfg: HardwareConfig, verbose: bool = True, channels=()) -> CrazyflieLink:
    """Opens the link ``cfg`` names (TOC cache, arming, log blocks; a required height deck that
    is missing raises :class:`~.link.LinkError` before arming, and so does one that the extra
    ``channels`` a controller observes need) and prints :func:`height_line`."""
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
) -> list[FlightResult]:
    """Flies ``n_flights`` flights (fewer if a fault ends the session) and journals each.

    Args:
      cfg: hardware config (validated here).
      controller: anything with ``reset()`` / ``act(obs[9 + C]) -> pwm[4]`` (``C`` extra
        channels named by its ``channels``, :mod:`.channels`).
      link: an open link to reuse (closed by the caller), else one is opened and closed here.
      between_flights: called with the next flight id before each flight (e.g. wait for Enter).
      takeoff: the open-loop takeoff profile (default :class:`sim.episode.TakeoffProfile`).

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
        msg = missing_channel(channels, link.height_on, link.height_sensor, link.uri)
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
                header = dict(
                    flight_id=fid,
                    uri=cfg.uri,
                    command_mode=cfg.command_mode,
                    control_hz=cfg.control_hz,
                    t_wall=time.time(),
                    equilibrium_pwm=list(cfg.equilibrium_pwm),
                    height_deck=link.height_deck if link.height_on else "",
                    link_timeout_s=cfg.link_timeout_s,  # the channels' hold (.channels.Hold)
                )
                writer = flightlog.FlightLogWriter(
                    flightlog.journal_path(cfg.log_dir, fid), header, cfg.flush_interval_s
                )
                bad_before = link.bad_samples
                try:
                    result = fly(link, controller, cfg, writer, g, fid, takeoff)
                finally:
                    writer.close()
                flightlog.export_npz(writer.path)
                results.append(result)
                if verbose:
                    s = result.stats
                    bad = link.bad_samples - bad_before
                    print(
                        f"flight {fid}: {result.airborne_s:.2f} s airborne "
                        f"({result.duration_s:.2f} s in all), {s.n_steps} steps, "
                        f"latency p50 {s.latency_p50_ms:.1f} ms p99 {s.latency_p99_ms:.1f} ms, "
                        f"missed {s.missed}, paired {s.paired_frac:.0%}"
                        + (f", {bad} bad log samples dropped" if bad else "")
                        + f" -- {result.message}",
                        flush=True,
                    )
                if result.reason not in FLIGHT_ENDINGS or g.signal_received is not None:
                    break
    finally:
        if own:
            link.close()
    return results


def rollout_row(
    rollout: int,
    results: list[FlightResult],
    n_trained: int,
    cfg: HardwareConfig,
    wall_s: float = float("nan"),
):
    """The sim experiment's appendix-table row (:mod:`mbrl_jax.experiment.report`) of a rollout.

    Flight time is airborne time (from the detected liftoff, :mod:`.airborne`); RMS pitch & roll
    over the controller phase of all flights; collected points are the paired dataset rows.
    """
    from mbrl_jax.experiment import report

    names = tuple(r.name for r in StopReason)
    points, angles = 0, []
    for r in results:
        fl = flightlog.read_flight(r.journal)
        points += len(flightlog.flight_to_dataset(fl))
        if len(fl.steps["step"]):
            angles.append(fl.steps["state"][fl.steps["phase"] == 1][:, [4, 3]])
    return report.summarize_flights(
        rollout,
        np.array([r.airborne_s for r in results]),
        np.array([names.index(r.reason.name) for r in results]),
        names,
        np.concatenate(angles) if angles else np.zeros((0, 2)),
        points,
        n_trained,
        cfg.max_flight_s,
        wall_s,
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
