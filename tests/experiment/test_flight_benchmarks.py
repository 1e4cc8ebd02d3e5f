"""``benchmarks/batched_flights.py`` and ``benchmarks/scaling.py`` run (tiny sizes; no timing)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tests.conftest import xla_flags

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _run(script, *args, devices=1):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env["XLA_FLAGS"] = xla_flags(f"--xla_force_host_platform_device_count={devices}")
    cmd = [sys.executable, "-m", f"benchmarks.{script}", *args]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    rows = [json.loads(ln) for ln in p.stdout.splitlines() if ln.startswith("{")]
    return rows, p.stdout


def test_batched_flights_quick_reports_each_batch_size():
    rows, out = _run("batched_flights", "--quick", "--flights", "2", "3", "--steps", "20")
    assert [r["B"] for r in rows] == [2, 3]
    for r in rows:
        assert (r["N"], r["E"], r["T"]) == (200, 2, 12) and r["device"]
        assert r["ms_per_step"] > 0 and r["flight_steps_per_s"] > 0
    assert "steps/s" in out.split("\n\n")[-1]


def test_scaling_quick_runs_sharded_over_two_devices():
    rows, out = _run("scaling", "--quick", devices=2)
    assert [r["num_devices"] for r in rows] == [1, 2]
    assert rows[0]["efficiency"] == 1.0 and rows[1]["efficiency"] > 0
    assert all(r["flight_steps_per_s"] > 0 and r["B"] == 16 for r in rows)
    assert "efficiency" in out.split("\n\n")[-1]
