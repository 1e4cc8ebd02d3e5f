"""A simulated Crazyflie that answers cflib's ``udp://`` driver on loopback, as firmware would.

Run ``python -m sim.udp_crazyflie --port 19850`` and connect any cflib program to
``udp://127.0.0.1:19850``. This module is the command line; what the server answers on each
CRTP port, how the emulated firmware decides the motors, and the record file are described in
:mod:`sim.udp_server` (the server, :class:`~sim.udp_server.SimCrazyflie`) and
:mod:`sim.udp_firmware` (the firmware's rules and the faults). ``--physics module:Class`` picks
the simulated body (default ``sim.c_env:CrazyflieC``), built by :func:`make_physics`. Every change
of the applied PWMs is appended to ``--record`` as ``t_monotonic,m1,m2,m3,m4,cause``. The app's
packet handling, STOP latch and watchdog are ``firmware/mbrl_app/src/mbrl_core.c`` itself, built
for the host on first use (:mod:`sim.fw_core`; ``MBRL_CORE_LIB`` loads another build); the
server prints which core it runs (``firmware core: C (...)`` or ``PYTHON FALLBACK (why)``).

Fault injection (times in seconds after *takeoff*: the first non-zero applied PWM since the
last ``sim.reset`` or connection):
``--loss`` (drop streaming packets both ways: app, commander and echo in; log data and echo out),
``--latency-ms`` (one-way delay on the same), ``--link-drop-at/--link-drop-for`` (answer
nothing), ``--log-stop-at`` (log data stops, commands still apply), ``--freeze-sensor-at``
(log values stop changing), ``--stuck-motor I --stuck-pwm P --stuck-at T``, ``--vbat-drop-at T
--vbat-low V``, ``--nan-sample-at T`` (one log sample carries a NaN). The same faults can be
set at run time through sim-only parameters (:data:`sim.udp_firmware.FAULT_PARAMS`: ``sim.loss``
per mille, ``sim.latencyMs``, ``sim.linkDropAt`` ms, ...; 65535 = never), and ``sim.reset = 1``
puts the body back on the floor (faults are kept). The process exits by itself after
``--max-seconds``, or ``--idle-exit`` seconds without traffic.
``--deck zranger2|flow2`` fits a height deck: ``range.zrange`` then reads the body's height
sensor (param ``sim.deck`` 0/1/2 changes it at run time, for the next connection); ``flow2``
also runs the Kalman filter, whose ``kalman.statePX/PY/PZ`` then carry the body's onboard velocity
estimate (:mod:`sim.velocity`) in the body frame (zero with the other decks, as on a Crazyflie).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import sys

from sim.udp_firmware import DECKS, Faults
from sim.udp_server import Physics, SimCrazyflie

__all__ = ["main", "make_physics"]


def make_physics(spec: str, seed: int) -> Physics:
    """``module:Class`` (default the C backend) built as ``Class(sim_cfg, seed)``.

    Radio effects of the sim config are switched off (this server adds its own), as are its
    episode ends (angle, crash, room, time): like a real robot, the body is simulated until the
    process ends, and the host's safety layer decides when a flight stops.
    """
    module, _, cls = spec.partition(":")
    physics_cls = getattr(importlib.import_module(module), cls)
    from sim.config import SimConfig

    fields = {f.name for f in dataclasses.fields(SimConfig)}
    overrides = dict(
        obs_latency_s=0.0,
        cmd_delay_s=0.0,
        obs_drop_prob=0.0,
        cmd_drop_prob=0.0,
        max_angle_deg=180.0,
        max_time_s=1e9,
        liftoff_height=1e9,  # never "crashed": a fallen body keeps lying on the floor, simulated
        liftoff_window_s=1e9,  # nor "no_liftoff"
        room_size=[1000.0, 1000.0, 1000.0],
    )
    cfg = SimConfig(**{k: v for k, v in overrides.items() if k in fields})
    physics = physics_cls(cfg, seed)
    if hasattr(physics, "warmup"):  # compile now: a compile mid-flight stalls the radio loop
        physics.warmup()
    return physics


def main(argv: list[str] | None = None) -> None:
    """Parses the command line (``argv``, default ``sys.argv``), serves, and exits 0."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=19850, help="UDP port on 127.0.0.1 (0: any free)")
    ap.add_argument("--port-file", default="", help="write the bound port here once listening")
    ap.add_argument("--record", default="", help="append applied-PWM changes to this CSV file")
    ap.add_argument("--physics", default="sim.c_env:CrazyflieC", help="module:Class of the body")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--needs-arming", action="store_true", help="platform must be armed (CF 2.1 BL)"
    )
    ap.add_argument("--no-app", action="store_true", help="stock firmware: no mbrl app")
    ap.add_argument(
        "--deck",
        choices=tuple(DECKS),
        default="none",
        help="height deck: sets deck.bcZRanger2 / deck.bcFlow2, range.zrange reads the sensor",
    )
    ap.add_argument("--idle-exit", type=float, default=30.0)
    ap.add_argument("--max-seconds", type=float, default=600.0)
    for f in dataclasses.fields(Faults):
        ap.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default)
    args = ap.parse_args(argv)
    faults = Faults(**{f.name: getattr(args, f.name) for f in dataclasses.fields(Faults)})
    server = SimCrazyflie(
        make_physics(args.physics, args.seed),
        args.port,
        args.record or None,
        faults,
        args.needs_arming,
        not args.no_app,
        args.seed,
        args.idle_exit,
        args.max_seconds,
        DECKS[args.deck],
    )
    if args.port_file:
        tmp = args.port_file + ".tmp"
        with open(tmp, "w") as fh:
            fh.write(str(server.port))
        os.replace(tmp, args.port_file)
    print(f"sim.udp_crazyflie listening on udp://127.0.0.1:{server.port}", flush=True)
    if not args.no_app:
        print(server.fw.core_note, flush=True)
    server.serve()
    sys.exit(0)


if __name__ == "__main__":
    main()
