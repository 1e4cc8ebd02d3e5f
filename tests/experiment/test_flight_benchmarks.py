"""``benchmarks/batched_flights.py``, ``benchmarks/scaling.py`` and ``benchmarks/robustness.py``'s
takeoff part run (tiny sizes; no timing)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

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


def test_robustness_takeoff_with_attitude_feedback_hands_over_less_tilted():
    # the weak motor tips the open-loop takeoff (hand-over tilt p50 ~20 deg over 256 flights);
    # the attitude PD's torques added to the profile at least halve it and the body rates
    from benchmarks import robustness

    args = ["--quick", "--variants", "weak_m2"]
    (open_loop,) = robustness.main(args)
    (fed_back,) = robustness.main([*args, "--takeoff-pd", "300,20"])
    assert open_loop["takeoff_pd"] is None and fed_back["takeoff_pd"] == (300.0, 20.0)
    assert open_loop["flights"] == fed_back["flights"] == 32
    assert open_loop["tilt_deg_p50_p95"][0] > 12.0, open_loop
    assert fed_back["tilt_deg_p50_p95"][0] < 0.5 * open_loop["tilt_deg_p50_p95"][0], fed_back
    rate_ol, rate_fb = (
        open_loop["roll_pitch_rate_dps_p50_p95"],
        fed_back["roll_pitch_rate_dps_p50_p95"],
    )
    assert rate_fb[0] < 0.5 * rate_ol[0], (rate_ol, rate_fb)
    assert abs(fed_back["airborne_at_handover"] - open_loop["airborne_at_handover"]) <= 0.15
    # the takeoff part flies the --experiment config's takeoff: hover_drift's has these gains
    (preset,) = robustness.main([*args, "--experiment", "hover_drift"])
    assert open_loop["takeoff_gains"] is None and preset["takeoff_pd"] is None
    assert preset["takeoff_gains"] == fed_back["takeoff_gains"] == (300.0, 20.0, 10.0, 8000.0)
    assert preset["tilt_deg_p50_p95"] == fed_back["tilt_deg_p50_p95"]


@pytest.mark.parametrize(
    "extra",
    [
        ["--takeoff-pd", "300"],
        ["--takeoff-pd", "a,b"],
        ["--takeoff-pd", "-1,2"],
    ],  # fmt: skip
)
def test_robustness_refuses_a_bad_takeoff_pd(extra, capsys):
    from benchmarks import robustness

    with pytest.raises(SystemExit) as e:
        robustness.main(["--quick", "--variants", "nominal", *extra])
    assert e.value.code == 2
    assert "--takeoff-pd" in capsys.readouterr().err
