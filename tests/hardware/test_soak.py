"""100 Hz on loopback: a short hover soak (CI smoke) and the link figures.

This is a smoke run, not the endurance figure: 10 s (``MBRL_SOAK_S``) on a CI machine of 2
shared cores, where other jobs steal the CPU for tens of milliseconds at a time. Its bound on
missed deadlines, 5%, is one such a loaded machine meets (1.5% measured at load average ~8,
3.1% at ~11); the <= 1% target is for ``benchmarks/endurance.py`` (10 minutes), reported in
``benchmarks/RESULTS.md``. What holds on any machine is asserted exactly: the flight runs to its
end, and every step the loop flew is a whole record of its journal (0 lost journal samples).
"""

import os

from benchmarks import linkstats
from benchmarks.endurance import journal_check
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.session import run_flights
from tests.hardware.conftest import make_cfg, open_link, set_faults

SMOKE_MISSED_BOUND = 0.05  # a loaded 2-core CI machine; the 1% target is benchmarks/endurance.py's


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
    journal = journal_check(result)
    print(
        f"\n100 Hz soak {seconds:.0f} s: {result.reason.name}, missed {s.missed}/{total} "
        f"({s.missed / total:.2%}), latency p50 {s.latency_p50_ms:.2f} ms p99 "
        f"{s.latency_p99_ms:.2f} ms, jitter {s.jitter_ms:.2f} ms, paired {s.paired_frac:.1%}, "
        f"journal {journal['journal_steps']} frames, lost {journal['lost_journal_samples']}"
    )
    print(
        f"link: rtt p50 {fig.rtt_p50_ms:.2f} ms p95 {fig.rtt_p95_ms:.2f} ms, "
        f"{fig.pps_4:.0f} pkt/s (4 B), {fig.pps_28:.0f} pkt/s (28 B), "
        f"loss {fig.loss_4:.2%} / {fig.loss_28:.2%} of {fig.n}"
    )
    assert result.reason.name == "COMPLETED", result.message
    assert total >= 0.95 * seconds * cfg.control_hz  # the periods of the whole flight
    assert s.missed / total <= SMOKE_MISSED_BOUND
    assert journal["lost_journal_samples"] == 0 and not journal["journal_truncated"], journal
    assert journal["journal_steps_increasing"] and journal["journal_stop_event"] == "COMPLETED"
    assert journal["journal_stop_steps"] == s.n_steps
    assert fig.loss_4 <= 0.01 and fig.loss_28 <= 0.01
