"""Endurance: one long 100 Hz flight against the simulated Crazyflie on loopback, through cflib.

Starts the simulated Crazyflie (``sim/udp_crazyflie.py``, MuJoCo C physics in real time) on a
free loopback port, flies ``--seconds`` (default 600) of attitude-PD hover at ``--hz`` (default
100) with the host loop of ``scripts/fly.py`` (:func:`mbrl_jax.hardware.session.run_flights`:
journal, guardian, export), then checks the flight's journal against what the loop flew:

- missed deadlines: steps whose command left more than one period after its deadline, plus the
  periods skipped after an overrun, over all periods of the flight (target <= 1%);
- lost journal samples: steps the loop flew (``DeadlineStats.n_steps``) that are not whole
  frames of the journal, plus frames the reader had to skip (target 0); the journal must end in
  its ``stop`` event and its ``.npz`` export must load.

The link settings are the production defaults (``link_timeout_s`` 0.1 s, ``max_missed_deadlines``
5), not the loosened ones of the CI fixtures, so a stall of five periods ends the run early and
shows as a stop reason other than ``COMPLETED``; ``--loose`` uses ``benchmarks/hardware_link.py``'s
settings (0.3 s, 50) to measure the missed fraction over the whole length on a loaded machine.
The simulated 250 mAh cell runs flat after about 7 minutes of hover, so ``low_battery_v`` is
lowered to 2.5 V: this measures the host loop and the link, not the battery. Prints one JSON line
and a Markdown table row for ``benchmarks/RESULTS.md``::

    python -m benchmarks.endurance                 # 10 minutes at 100 Hz
    python -m benchmarks.endurance --seconds 120   # the 2-minute version
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import threading
import time

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.hardware import flightlog
from mbrl_jax.hardware.pd import AttitudePD
from mbrl_jax.hardware.session import run_flights
from mbrl_jax.hardware.sim_server import SimServer, hardware_config, open_link, set_faults


def journal_check(result) -> dict:
    """What the journal holds against what the loop flew (see the module docstring)."""
    fl = flightlog.read_flight(result.journal)
    steps = fl.steps["step"]
    n_flown = result.stats.n_steps
    stop = fl.stop or {}
    data = ds_lib.load(os.path.splitext(result.journal)[0] + ".npz")
    return dict(
        journal_steps=int(steps.size),
        lost_journal_samples=int(n_flown - steps.size) + int(fl.damaged),
        journal_truncated=bool(fl.truncated),
        journal_steps_increasing=bool(steps.size < 2 or (steps[1:] > steps[:-1]).all()),
        journal_stop_event=stop.get("reason", ""),
        journal_stop_steps=int(stop.get("steps", -1)),
        dataset_rows=len(data),
        journal_mb=os.path.getsize(result.journal) / 1e6,
    )


class LoadSampler:
    """Samples the 1-minute load average every ``every`` seconds on a daemon thread."""

    def __init__(self, every: float = 10.0):
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(every,), daemon=True)

    def _run(self, every: float) -> None:
        while not self._stop.wait(every):
            self.samples.append(os.getloadavg()[0])

    def __enter__(self) -> LoadSampler:
        self.samples.append(os.getloadavg()[0])
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.samples.append(os.getloadavg()[0])


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def run(seconds: float, hz: float, workdir: str, loose: bool = False) -> dict:
    """Flies one flight of ``seconds`` at ``hz`` and returns the figures (a JSON-able dict)."""
    server = SimServer(os.path.join(workdir, "sim"), max_seconds=seconds + 300)
    try:
        cfg = hardware_config(
            server,
            workdir,
            control_hz=hz,
            max_flight_s=seconds,
            link_timeout_s=0.3 if loose else 0.1,
            max_missed_deadlines=50 if loose else 5,
            low_battery_v=2.5,
        )
        link = open_link(cfg)
        try:
            set_faults(link)
            t0 = time.monotonic()
            with LoadSampler() as load:
                (res,) = run_flights(cfg, AttitudePD(cfg.equilibrium_pwm), 1, link=link)
            wall = time.monotonic() - t0
        finally:
            link.close()
    finally:
        server.stop()
    s = res.stats
    periods = s.n_steps + s.missed
    return dict(
        seconds=seconds,
        hz=hz,
        settings="loose (0.3 s, 50)" if loose else "production (0.1 s, 5)",
        reason=res.reason.name,
        message=res.message,
        flown_s=res.duration_s,
        wall_s=wall,
        periods=periods,
        steps=s.n_steps,
        missed=s.missed,
        missed_frac=s.missed / periods if periods else float("nan"),
        latency_p50_ms=s.latency_p50_ms,
        latency_p99_ms=s.latency_p99_ms,
        latency_max_ms=s.latency_max_ms,
        jitter_ms=s.jitter_ms,
        paired_frac=s.paired_frac,
        **journal_check(res),
        load_min=min(load.samples),
        load_max=max(load.samples),
        load_mean=sum(load.samples) / len(load.samples),
        cpu=cpu_model(),
        cpus=os.cpu_count(),
        when=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    )


def table_row(r: dict) -> str:
    ok = r["missed_frac"] <= 0.01 and r["lost_journal_samples"] == 0 and r["reason"] == "COMPLETED"
    return (
        f"| {r['seconds']:.0f} s @ {r['hz']:.0f} Hz, {r['settings']} | "
        f"{r['reason']} after {r['flown_s']:.1f} s | "
        f"{r['missed']}/{r['periods']} ({r['missed_frac']:.2%}) | "
        f"{r['latency_p50_ms']:.2f} / {r['latency_p99_ms']:.2f} / {r['latency_max_ms']:.1f} ms | "
        f"{r['lost_journal_samples']} of {r['steps']} ({r['journal_steps']} frames, "
        f"{r['journal_mb']:.1f} MB) | {r['paired_frac']:.1%} | "
        f"{r['load_min']:.1f}-{r['load_max']:.1f} | {'yes' if ok else 'NO'} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--hz", type=float, default=100.0)
    ap.add_argument("--loose", action="store_true", help="link timeout 0.3 s, 50 missed in a row")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = run(args.seconds, args.hz, tmp, args.loose)
    print(json.dumps(r))
    print(
        "| run | ended | missed deadlines | step latency p50/p99/max | lost journal samples | "
        "paired | load avg | meets <=1% and 0 lost |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print(table_row(r))


if __name__ == "__main__":
    main()
