"""Imports the authors' logged flights (dynamicslearn ``cf.csv`` format) into the project's
``.npz`` transition dataset, and reports what the pruning rules would remove from it.

Usage::

    python scripts/import_flights.py benchmarks/data/crazyflie_real_flights_train.csv real.npz
    python scripts/import_flights.py IN.csv OUT.npz --explain          # + the pruning report
    python scripts/import_flights.py IN.csv --explain --paper-rules    # report only, paper rules

The written file trains like any other (``mbrl_jax.data.dataset.load``, then ``fit``).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mbrl_jax.data import dataset as D  # noqa: E402
from mbrl_jax.data import prune as P  # noqa: E402
from mbrl_jax.data.dynamicslearn import import_csv  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="dynamicslearn cf.csv -> mbrl_jax .npz")
    p.add_argument("csv", help="input CSV in the authors' layout")
    p.add_argument("out", nargs="?", default=None, help="output .npz (omit to only report)")
    p.add_argument("--hz", type=float, default=25.0, help="the log's control rate (25)")
    p.add_argument("--explain", action="store_true", help="print what each pruning rule removes")
    p.add_argument("--paper-rules", action="store_true", help="explain the authors' thresholds")
    p.add_argument("--history", type=int, default=4, help="H for the inputs-lost count")
    args = p.parse_args(argv)
    try:
        ds, report = import_csv(args.csv, control_hz=args.hz)
    except (D.DatasetFormatError, ValueError) as e:
        print(f"import_flights: {e}", file=sys.stderr)
        return 2
    print(report.format())
    if args.out:
        D.save(args.out, ds)
        print(f"wrote {args.out}: {len(ds)} rows, {ds.num_flights} flights")
    if args.explain:
        rules = P.PAPER_RULES if args.paper_rules else P.DEFAULT_RULES
        print(f"\npruning ({'paper' if args.paper_rules else 'default'} rules at {args.hz:g} Hz):")
        for name, params in rules.items():
            print(f"  {name}: {params}")
        rep = P.explain(ds, rules, history=args.history, control_hz=args.hz)
        print(P.format_explain(rep, len(ds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
