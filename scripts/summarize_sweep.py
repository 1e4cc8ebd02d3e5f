"""Gathers the ``rollouts.csv`` of every run of a hydra sweep into one table and one figure.

    python scripts/summarize_sweep.py multirun/learn_hover/<date> [--out DIR]

Each run directory holds ``rollouts.csv`` and ``.hydra/overrides.yaml``; a run is labelled by its
overrides (e.g. ``control=25hz``). Writes ``summary.csv`` (every row of every run, with its label)
and ``time_vs_points.png`` (mean flight time against log trained points, one line per run), as the
paper's appendix figure does per control frequency.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

from mbrl_jax.experiment import plots
from mbrl_jax.experiment.report import COLUMNS, format_header, format_row, read_csv


def run_label(run_dir: str) -> str:
    path = os.path.join(run_dir, ".hydra", "overrides.yaml")
    if not os.path.exists(path):
        return os.path.basename(run_dir.rstrip("/"))
    import yaml

    with open(path) as f:
        overrides = yaml.safe_load(f) or []
    return ",".join(overrides) or os.path.basename(run_dir.rstrip("/"))


def find_runs(sweep_dir: str) -> list[str]:
    runs = []
    for root, _dirs, files in os.walk(sweep_dir):
        if "rollouts.csv" in files:
            runs.append(root)
    return sorted(runs)


def summarize(sweep_dir: str, out_dir: str | None = None) -> tuple[str, str]:
    """Writes ``summary.csv`` and ``time_vs_points.png`` into ``out_dir`` (default: the sweep)."""
    runs = find_runs(sweep_dir)
    if not runs:
        raise SystemExit(f"no rollouts.csv under {sweep_dir}: is it a sweep directory?")
    out_dir = out_dir or sweep_dir
    os.makedirs(out_dir, exist_ok=True)
    series = {}
    csv_path = os.path.join(out_dir, "summary.csv")
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=("run", *COLUMNS))
        w.writeheader()
        for run in runs:
            label = run_label(run)
            rows = read_csv(os.path.join(run, "rollouts.csv"))
            series[label] = rows
            print(f"\n== {label} ({run})")
            print(format_header())
            for r in rows:
                print(format_row(r))
                w.writerow({"run": label, **r.as_csv()})
    fig_path = plots.sweep_time_vs_points(series, os.path.join(out_dir, "time_vs_points.png"))
    print(f"\nwrote {csv_path} and {fig_path}")
    return csv_path, fig_path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("sweep_dir", help="a hydra multirun directory (or any folder of run dirs)")
    ap.add_argument("--out", default=None, help="where to write summary.csv and the figure")
    args = ap.parse_args(argv)
    summarize(args.sweep_dir, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
