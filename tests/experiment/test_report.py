"""The appendix table's height-hold column: computed, printed, saved, and absent in old files."""

from __future__ import annotations

import csv

import numpy as np

from mbrl_jax.experiment import report


def _row(errors):
    return report.summarize_flights(
        1, np.array([1.0, 0.5]), np.array([1, 1]), ("running", "angle_limit"),
        np.zeros((4, 2)), 40, 100, 10.0, 2.5,
        heights_m=[np.array([0.1, 0.2]), np.array([0.3])], height_errors_m=errors,
    )  # fmt: skip


def test_height_error_column_round_trips_and_old_files_read_nan(tmp_path):
    row = _row([np.array([0.1, 0.3]), np.array([0.2])])
    assert abs(row.height_err_m - 0.2) < 1e-12  # over the airborne steps of all flights
    assert "|h-h*|" in report.format_header() and "20.0cm" in report.format_row(row)
    path = str(tmp_path / "rollouts.csv")
    report.write_csv(path, [row, _row(None)])
    back = report.read_csv(path)
    assert back[0] == row and np.isnan(back[1].height_err_m)  # no target: NaN, printed "-"
    # a rollouts.csv written before the column existed still reads
    with open(path, newline="") as f:
        recs = list(csv.DictReader(f))
    cols = [c for c in report.COLUMNS if c != "height_err_m"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(recs)
    old = report.read_csv(path)
    assert np.isnan(old[0].height_err_m) and old[0].mean_time_ms == row.mean_time_ms


def test_flights_at_the_cap_count_despite_float32_times():
    names = ("running", "angle_limit", "time_cap")
    t = np.array([10.0, np.float32(9.999999046325684), 9.98, 4.0], np.float32)  # as flown
    reasons = np.array([2, 2, 1, 1])
    row = report.summarize_flights(0, t, reasons, names, np.zeros((4, 2)), 4, 0, 10.0)
    assert row.frac_at_cap == 0.5  # the two the sim ended at the cap; 9.98 s is 20 ms short
    # without a time_cap reason the 1 ms slack alone decides
    row = report.summarize_flights(0, t, np.ones(4, int), names[:2], np.zeros((4, 2)), 4, 0, 10.0)
    assert row.frac_at_cap == 0.5
