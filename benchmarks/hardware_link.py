"""Hardware-link benchmark: the one-minute 100 Hz soak and the link figures, through real cflib.

Starts the simulated Crazyflie (``sim/udp_crazyflie.py``, C physics) on a free loopback port
(:class:`~mbrl_jax.hardware.sim_server.SimServer`), flies ``--seconds`` of attitude-PD hover at
``--hz`` with ``scripts/fly.py``'s loop, then measures echo round trips, packets/s and loss
(:mod:`benchmarks.linkstats`), optionally with the simulated link's loss/latency faults.
Prints one JSON line and a Markdown table row set to paste under "Hardware link" in
``benchmarks/RESULTS.md``::

    python -m benchmarks.hardware_link --seconds 60 --hz 100
    python -m benchmarks.hardware_link --seconds 10 --loss-permille 20 --latency-ms 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

from benchmarks import linkstats
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.session import run_flights
from mbrl_jax.hardware.sim_server import SimServer, hardware_config, open_link, set_faults


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hz", type=float, default=100.0)
    ap.add_argument("--packets", type=int, default=1000)
    ap.add_argument("--loss-permille", type=int, default=0)
    ap.add_argument("--latency-ms", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server = SimServer(os.path.join(tmp, "sim"), max_seconds=args.seconds + 300)
        try:
            cfg = hardware_config(
                server,
                tmp,
                control_hz=args.hz,
                max_flight_s=args.seconds,
                link_timeout_s=0.3,
                max_missed_deadlines=50,
            )
            link = open_link(cfg)
            try:
                set_faults(link, loss=args.loss_permille, latencyMs=args.latency_ms)
                (res,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link)
                fig = linkstats.measure(link, args.packets)
            finally:
                link.close()
        finally:
            server.stop()
    s = res.stats
    total = s.n_steps + s.missed
    out = dict(
        seconds=args.seconds,
        hz=args.hz,
        loss_permille=args.loss_permille,
        latency_ms=args.latency_ms,
        reason=res.reason.name,
        steps=total,
        missed=s.missed,
        missed_frac=s.missed / total,
        latency_p50_ms=s.latency_p50_ms,
        latency_p99_ms=s.latency_p99_ms,
        jitter_ms=s.jitter_ms,
        paired_frac=s.paired_frac,
        **fig._asdict(),
        host=platform.node(),
        cpus=os.cpu_count(),
        load=os.getloadavg()[0],
        when=time.strftime("%Y-%m-%d %H:%M"),
    )
    print(json.dumps(out))
    qa = linkstats.BITCRAZE_QA
    print(
        f"| {args.seconds:.0f} s @ {args.hz:.0f} Hz, loss {args.loss_permille}‰, "
        f"+{args.latency_ms} ms | missed {s.missed}/{total} ({s.missed / total:.2%}) | "
        f"step latency p50/p99 {s.latency_p50_ms:.2f}/{s.latency_p99_ms:.2f} ms | "
        f"paired {s.paired_frac:.1%} | RTT p50/p95 {fig.rtt_p50_ms:.2f}/{fig.rtt_p95_ms:.2f} ms "
        f"(QA < {qa['rtt_p95_ms']:.0f}) | {fig.pps_4:.0f} pkt/s 4 B (QA > {qa['pps_4']:.0f}), "
        f"{fig.pps_28:.0f} pkt/s 28 B (QA > {qa['pps_28']:.0f}) | loss {fig.loss_4:.1%}/"
        f"{fig.loss_28:.1%} of {fig.n} (QA 0) |"
    )


if __name__ == "__main__":
    main()
