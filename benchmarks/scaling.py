"""Scaling of batched simulated flights with MPC over the GPUs of one host (issue 7).

    python -m benchmarks.scaling          # B=1024 flights, N=1000, E=5 on 1, 2, 4, 8 devices
    python -m benchmarks.scaling --quick          # small, for a CPU
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m benchmarks.scaling --quick

For each device count k (1, 2, 4, 8 up to what the host has) it flies B flights at once with the
batched sim and batched planner sharded over the first k devices
(:mod:`mbrl_jax.experiment.sharding`), and reports flight steps per second (one flight step = one
plan + one control step of the sim) and efficiency relative to one device:
``eff(k) = rate(k) / (k * rate(1))``. JSON lines with device names, then a table.
"""

from __future__ import annotations

import argparse
import json

import jax

from benchmarks.batched_flights import build, measure

FULL = dict(flights=1024, samples=1000, members=5, hidden=250, horizon=12, steps=50, chunk=25)
QUICK = dict(flights=16, samples=64, members=2, hidden=32, horizon=6, steps=20, chunk=10)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--flights", type=int, help="flights B (default 1024)")
    ap.add_argument("--samples", type=int, help="candidates N (default 1000)")
    ap.add_argument("--members", type=int, help="ensemble members E (default 5)")
    ap.add_argument("--hidden", type=int, help="hidden width (default 250)")
    ap.add_argument("--horizon", type=int, help="horizon T (default 12)")
    ap.add_argument("--steps", type=int, help="control steps timed (default 50)")
    ap.add_argument("--chunk", type=int, help="steps per jitted chunk (default 25)")
    a = ap.parse_args(argv)
    # --quick picks small sizes; a size given on the command line still wins
    for name, value in (QUICK if a.quick else FULL).items():
        if getattr(a, name) is None:
            setattr(a, name, value)
    devices = jax.devices()
    counts = [k for k in (1, 2, 4, 8) if k <= len(devices) and a.flights % k == 0]
    env, policy, params, norm = build(a.samples, a.members, a.hidden, a.horizon)
    measure_rate = lambda devs: (
        a.flights
        * a.steps
        / measure(env, policy, params, norm, a.flights, a.steps, a.chunk, repeats=2, devices=devs)[
            0
        ]
    )
    rows, base = [], None
    for k in counts:
        rate = measure_rate(devices[:k])
        base = rate if base is None else base
        row = {
            "bench": "scaling", "device": devices[0].device_kind, "num_devices": k,
            "B": a.flights, "N": a.samples, "E": a.members, "hidden": a.hidden, "T": a.horizon,
            "flight_steps_per_s": rate, "plans_per_s": rate, "efficiency": rate / (k * base),
        }  # fmt: skip
        print(json.dumps(row), flush=True)
        rows.append(row)
    print(f"\n{'device':>22} {'k':>2} {'B':>6} {'N':>5} {'flight steps/s':>15} {'efficiency':>10}")
    for r in rows:
        print(f"{r['device']:>22} {r['num_devices']:>2} {r['B']:>6} {r['N']:>5} "
              f"{r['flight_steps_per_s']:>15.0f} {r['efficiency']:>10.0%}")  # fmt: skip


if __name__ == "__main__":
    main()
