"""Fault -> motors at zero, measured on the robot's side, per fault kind, against its design bound.

Flies the simulated Crazyflie (``sim/udp_crazyflie.py``: C physics, the app's C core) through
real cflib, ``--flights`` flights per fault kind and control rate, and measures for each flight
the time from the fault to the first zero PWMs the simulated Crazyflie applied (its record, on
the system-wide ``CLOCK_MONOTONIC``):

=============  ===========================================  ======================================
kind           injected (and timed) by                      bound by design
=============  ===========================================  ======================================
``exception``  the host: the planner raises                 one control period
``nan``        the host: the planner returns a NaN PWM      one control period
``log_stop``   the simulated Crazyflie: log stream stops    ``link_timeout_s`` + one period
``link_drop``  the simulated Crazyflie: silent both ways    the firmware watchdog (``mbrl.wdMs``)
                                                            + its 1 ms tick
=============  ===========================================  ======================================

(The last command the robot received is older than the fault, so the watchdog's cut comes at
most ``wdMs`` + 1 ms after it: the core stamps commands in whole ms ticks. The simulated
Crazyflie decides the motors every <= 2 ms, the firmware every 1 ms.)

``--command-latency N`` also times N single commands from the host's send to the robot applying
them, for the app packet and for the stock firmware's ``motorPowerSet`` parameter writes (one
CRTP packet a command vs four). Prints one JSON line per row and a Markdown table::

    python -m benchmarks.safety_latency                       # 50 flights x 4 kinds x 50, 100 Hz
    python -m benchmarks.safety_latency --flights 10 --hz 50 --command-latency 500
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time

import numpy as np

from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.safety import StopReason
from mbrl_jax.hardware.session import run_flights
from mbrl_jax.hardware.sim_server import (
    FaultyController,
    SimServer,
    first_zero,
    hardware_config,
    injected_at,
    open_link,
    set_faults,
)
from sim import packets

KINDS = ("exception", "nan", "log_stop", "link_drop")
EXPECTED = {
    "exception": StopReason.EXCEPTION,
    "nan": StopReason.NAN_ACTION,
    "log_stop": StopReason.STALE_STATE,
    "link_drop": StopReason.STALE_STATE,
}
FAULT_AT_MS = 400  # robot-side faults: ms after takeoff
DROP_FOR_MS = 400


@dataclasses.dataclass
class Row:
    kind: str
    hz: float
    bound_ms: float
    lat_ms: list[float]
    causes: dict[str, int]
    wrong_reason: int = 0
    other_stops: dict[str, int] = dataclasses.field(default_factory=dict)

    def summary(self) -> dict:
        lat = np.asarray(self.lat_ms) if self.lat_ms else np.full(1, np.nan)
        return dict(
            kind=self.kind,
            hz=self.hz,
            n=len(self.lat_ms),
            bound_ms=round(self.bound_ms, 1),
            p50_ms=round(float(np.percentile(lat, 50)), 2),
            p99_ms=round(float(np.percentile(lat, 99)), 2),
            max_ms=round(float(lat.max()), 2),
            over_bound=int((lat > self.bound_ms).sum()),
            wrong_reason=self.wrong_reason,
            other_stops=self.other_stops,
            zero_by=self.causes,
        )


def fly_kind(server: SimServer, link, cfg, kind: str, n: int) -> Row:
    period = 1.0 / cfg.control_hz
    bound = {
        "exception": period,
        "nan": period,
        "log_stop": cfg.link_timeout_s + period,
        "link_drop": (packets.APP_WATCHDOG_MS + 1) / 1e3,  # + the 1 ms tick of the stamp
    }[kind]
    row = Row(kind, cfg.control_hz, bound * 1e3, [], {})
    # faults count from takeoff: put the body back first, or the new fault is due at once
    link.set_param("sim.reset", 1)
    time.sleep(0.1)
    if kind in ("log_stop", "link_drop"):
        name = {"log_stop": "logStopAt", "link_drop": "linkDropAt"}[kind]
        set_faults(link, **{name: FAULT_AT_MS, "linkDropFor": DROP_FOR_MS})
    else:
        set_faults(link)
    for _ in range(n):
        if kind in ("exception", "nan"):
            ctrl = FaultyController(kind, at=10, equilibrium_pwm=cfg.equilibrium_pwm)
        else:
            ctrl = AttitudePD(cfg.equilibrium_pwm)
        (res,) = run_flights(cfg, ctrl, 1, link=link, verbose=False)
        rows = server.rows()
        if kind in ("exception", "nan"):
            t_inject = ctrl.t_inject
        else:
            try:
                t_inject = injected_at(rows, kind, after=res.t_stop - res.duration_s)
            except AssertionError:
                t_inject = None
        if t_inject is not None:
            rows = server.rows_settled(t_inject)
        if res.reason is not EXPECTED[kind] or t_inject is None:
            row.wrong_reason += 1
            why = f"{res.reason.name}: {res.message}"[:80]
            row.other_stops[why] = row.other_stops.get(why, 0) + 1
        else:
            t_zero, cause = first_zero(rows, t_inject)
            row.lat_ms.append((t_zero - t_inject) * 1e3)
            row.causes[cause] = row.causes.get(cause, 0) + 1
        if kind == "link_drop":
            # the drop comes FAULT_AT_MS after takeoff even when the flight ended before it:
            # wait it out, or the next flight's reset (a param write) is lost in it
            t_takeoff = res.t_stop - res.duration_s
            t_end = (FAULT_AT_MS + DROP_FOR_MS) / 1e3 + 0.1 + t_takeoff
            time.sleep(max(0.0, t_end - time.monotonic()))
    return row


def command_latency(server: SimServer, cfg, n: int) -> dict:
    """Host send -> robot applied, for ``n`` alternating commands (the 256-step grid)."""
    link = open_link(cfg)
    sends = []
    try:
        link.set_param("sim.reset", 1)  # clears an earlier flight's emergency-stop lock
        time.sleep(0.1)
        set_faults(link)
        link.begin_flight()
        base = np.asarray(cfg.equilibrium_pwm) * 0.5
        for i in range(n):
            pwm = np.round((base + 256 * (i % 2) * np.arange(1, 5)) / 256) * 256
            t = time.monotonic()
            link.send_pwm(pwm, i + 1)
            sends.append((t, tuple(int(x) for x in pwm)))
            time.sleep(1.0 / cfg.control_hz)
        link.stop()
    finally:
        link.close()
    time.sleep(0.2)
    rows = server.rows()
    lat = []
    for (t, pwm), (t_next, _) in zip(sends, sends[1:] + [(np.inf, None)], strict=True):
        hit = [r[0] for r in rows if t <= r[0] < t_next + 0.1 and r[1] == pwm]
        if hit:
            lat.append((hit[0] - t) * 1e3)
    lat = np.asarray(lat) if lat else np.full(1, np.nan)
    return dict(
        mode=cfg.command_mode,
        packets_per_command=1 if cfg.command_mode == "app" else 4,
        n=n,
        applied=len(lat),
        p50_ms=round(float(np.percentile(lat, 50)), 3),
        p99_ms=round(float(np.percentile(lat, 99)), 3),
        max_ms=round(float(lat.max()), 3),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=50)
    ap.add_argument("--hz", default="50,100")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--command-latency", type=int, default=0, help="commands per mode (0: off)")
    args = ap.parse_args()
    device = f"cpu: {platform.processor() or platform.machine()} x{os.cpu_count()}"
    out = []
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        server = SimServer(os.path.join(tmp, "sim"), max_seconds=7200)
        try:
            print(server.core_note, flush=True)
            for hz in (float(h) for h in args.hz.split(",")):
                os.makedirs(os.path.join(tmp, f"run{hz:g}", "toc"), exist_ok=True)
                cfg = hardware_config(
                    server,
                    os.path.join(tmp, f"run{hz:g}"),
                    control_hz=hz,
                    max_flight_s=2.0,
                    link_timeout_s=0.1,
                    max_missed_deadlines=5,
                )
                link = open_link(cfg)
                try:
                    for kind in args.kinds.split(","):
                        s = fly_kind(server, link, cfg, kind, args.flights).summary()
                        s.update(device=device, benchmark="safety_latency")
                        print(json.dumps(s), flush=True)
                        out.append(s)
                finally:
                    link.close()
            if args.command_latency:
                cfg = hardware_config(server, os.path.join(tmp, "cmd"), control_hz=100.0)
                out.append(command_latency(server, cfg, args.command_latency))
        finally:
            server.stop()
        if args.command_latency:
            stock = SimServer(os.path.join(tmp, "stock"), "--no-app", max_seconds=600)
            try:
                cfg = hardware_config(
                    stock,
                    os.path.join(tmp, "cmd_stock"),
                    control_hz=100.0,
                    command_mode="motor_power_param",
                )
                out.append(command_latency(stock, cfg, args.command_latency))
            finally:
                stock.stop()
        for r in out[-2:] if args.command_latency else []:
            r.update(device=device, benchmark="command_latency")
            print(json.dumps(r), flush=True)
    print(f"\n{time.monotonic() - t0:.0f} s on {device}\n")
    print(
        "| kind | Hz | flights | bound (ms) | p50 | p99 | max | over bound | other stop | zero by |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in out:
        if r.get("benchmark") == "safety_latency":
            print(
                f"| {r['kind']} | {r['hz']:g} | {r['n']} | {r['bound_ms']} | {r['p50_ms']} | "
                f"{r['p99_ms']} | {r['max_ms']} | {r['over_bound']} | {r['wrong_reason']} | "
                f"{', '.join(f'{k} {v}' for k, v in r['zero_by'].items())} |"
            )
    if args.command_latency:
        print("\n| command path | packets/command | applied | p50 (ms) | p99 | max |")
        print("|---|---|---|---|---|---|")
        for r in out[-2:]:
            print(
                f"| {r['mode']} | {r['packets_per_command']} | {r['applied']}/{r['n']} | "
                f"{r['p50_ms']} | {r['p99_ms']} | {r['max_ms']} |"
            )


if __name__ == "__main__":
    main()
