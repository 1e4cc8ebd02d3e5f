"""benchmarks/sim_throughput.py runs and writes the documented JSON lines (tiny sizes)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest

CFVENV = "/tmp/cfvenv/bin/python"


def _bench():
    path = os.path.join(os.path.dirname(__file__), "..", "..", "benchmarks", "sim_throughput.py")
    spec = importlib.util.spec_from_file_location("sim_throughput", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fast_rows_and_missing_peer(tmp_path, capsys):
    out = tmp_path / "rows.jsonl"
    args = ["--backends", "fast,crazyflow", "--batches", "1,3", "--steps", "2", "--reps", "1",
            "--min-seconds", "0", "--crazyflow-python", str(tmp_path / "no_python"),
            "--out", str(out)]  # fmt: skip
    rows = _bench().main(args)
    assert [(r["backend"], r["B"]) for r in rows] == [("fast", 1), ("fast", 3)]
    for r in rows:
        assert r["physics_steps_per_s"] > 0 and r["device"] and r["physics_hz"] == 500
        assert r["physics_steps_per_s"] == pytest.approx(10 * r["control_steps_per_s"])
    assert [json.loads(ln)["B"] for ln in out.read_text().splitlines()] == [1, 3]
    assert "crazyflow skipped" in capsys.readouterr().out


@pytest.mark.skipif(not os.path.exists(CFVENV), reason="crazyflow venv not installed")
def test_crazyflow_peer_rows():
    rows = _bench().main(
        ["--backends", "crazyflow", "--batches", "2", "--steps", "2", "--reps", "1"]
    )
    got = {r["backend"]: r for r in rows}
    assert set(got) == {"crazyflow", "crazyflow_per_call"}
    assert got["crazyflow"]["physics_steps_per_s"] > 0 and got["crazyflow"]["steps_per_call"] == 20
    assert abs(got["crazyflow"]["z_after"] - 1.5) < 0.05  # hovering at hover rotor speed


BROKEN_EGL = r"""
import importlib.abc, importlib.util, os, sys
class Broken(importlib.abc.MetaPathFinder):  # what a GPU box without a working EGL does
    def find_spec(self, name, path, target=None):
        if name == "mujoco.egl":
            raise AttributeError("'NoneType' object has no attribute 'eglQueryString'")
sys.meta_path.insert(0, Broken())
if sys.argv[1] == "bench":  # the benchmark defaults MUJOCO_GL before sim picks egl
    spec = importlib.util.spec_from_file_location("b", "benchmarks/sim_throughput.py")
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
import sim.mjx_env
print("ok", os.environ["MUJOCO_GL"])
"""


@pytest.mark.parametrize("entry", ["bench", "mjx_env"])
def test_headless_gpu_box_without_egl_imports(entry):
    root = os.path.join(os.path.dirname(__file__), "..", "..")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    env["PYTHONPATH"] = os.path.abspath(root)
    out = subprocess.run([sys.executable, "-c", BROKEN_EGL, entry], cwd=root, env=env,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == "disable"


def test_profile_line(capsys):
    args = ["--backends", "fast", "--batches", "3", "--steps", "2", "--reps", "1",
            "--min-seconds", "0", "--profile", "3"]  # fmt: skip
    rows = _bench().main(args)
    assert [(r["backend"], r["B"]) for r in rows] == [("fast", 3)]  # the profile is not a row
    prof = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if '"profile"' in ln]
    assert len(prof) == 1 and prof[0]["profile"] == "fast B=3"
    assert prof[0]["us_per_physics_step"] > 0
    assert prof[0]["device_busy_us_per_physics_step"] is None  # no device track on a CPU
    assert prof[0]["top"] and all(r["us"] >= 0 and r["n"] > 0 for r in prof[0]["top"])
    assert any("fusion" in r["op"] for r in prof[0]["top"])  # XLA:CPU thunks were read
