"""100 Hz on loopback: a hover soak and the link figures, reported (not asserted tightly: CI is
shared). ``MBRL_SOAK_S`` sets the soak length (10 s here; ``benchmarks/hardware_link.py`` runs
the one-minute version and writes benchmarks/RESULTS.md)."""

import os

from mbrl_jax.hardware import linkstats
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.session import run_flights
from tests.hardware.conftest import make_cfg, open_link, set_faults


def test_100hz_soak_and_link_figures(sim, tmp_path):
    seconds = float(os.environ.get("MBRL_SOAK_S", "10"))
    cfg = make_cfg(sim, tmp_path, control_hz=100.0, max_flight_s=seconds, max_missed_deadlines=20)
    link = open_link(cfg)
    try:
        set_faults(link)
        (result,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link)
        fig = linkstats.measure(link, 1000)
    finally:
        link.close()
    s = result.stats
    total = s.n_steps + s.missed
    print(
        f"\n100 Hz soak {seconds:.0f} s: {result.reason.name}, missed {s.missed}/{total} "
        f"({s.missed / total:.2%}), latency p50 {s.latency_p50_ms:.2f} ms p99 "
        f"{s.latency_p99_ms:.2f} ms, jitter {s.jitter_ms:.2f} ms, paired {s.paired_frac:.1%}"
    )
    print(
        f"link: rtt p50 {fig.rtt_p50_ms:.2f} ms p95 {fig.rtt_p95_ms:.2f} ms, "
        f"{fig.pps_4:.0f} pkt/s (4 B), {fig.pps_28:.0f} pkt/s (28 B), "
        f"loss {fig.loss_4:.2%} / {fig.loss_28:.2%} of {fig.n}"
    )
    assert s.missed / total < 0.2
    assert fig.loss_4 <= 0.01 and fig.loss_28 <= 0.01
