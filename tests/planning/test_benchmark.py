"""The throughput benchmark runs and prints well-formed JSON lines (tiny workload; no timing)."""

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import xla_flags

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_benchmark_emits_json_lines(capsys):
    try:
        from benchmarks import mpc_throughput
    except ImportError as err:  # pragma: no cover
        pytest.skip(f"benchmark not importable: {err}")
    args = ["--quick", "--workload", "40,3,2", "--impls", "jax,jax_naive", "--reps", "2"]
    args += ["--cpu-devices", "1"]  # in-process: must not give the test process 2 CPU devices
    mpc_throughput.main(args)
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if ln.startswith("{")]
    rows = [ln for ln in lines if "impl" in ln]
    assert {r["impl"] for r in rows} == {"jax", "jax_naive"}
    keys = {"impl", "device", "N", "T", "E", "plans_per_s", "p50_ms", "p99_ms", "flops", "tflops"}
    for r in rows:
        assert keys <= set(r) and (r["N"], r["T"], r["E"]) == (40, 3, 2)
        assert r["plans_per_s"] > 0 and r["p99_ms"] >= r["p50_ms"] > 0
    bf16 = [r for r in rows if r["precision"] == "bfloat16"]
    assert bf16 and "rel_cost_err" in bf16[0]


def test_torch_baselines_match_our_costs_and_headline_is_same_precision(capsys):
    """PyTorch eager at fp32 and bf16 on the CPU: costs checked against ours (cross-check and each
    plan's returned cost), and a headline per precision against PyTorch at that precision."""
    pytest.importorskip("torch")
    from benchmarks import mpc_throughput

    args = ["--quick", "--workload", "40,3,2", "--impls", "jax,torch_eager", "--reps", "2"]
    args += ["--cpu-devices", "1", "--precisions", "float32,bfloat16"]
    mpc_throughput.main(args)
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if ln.startswith("{")]
    torch_rows = {r["precision"]: r for r in lines if r.get("impl") == "torch_eager"}
    assert set(torch_rows) == {"float32", "bfloat16"}
    for prec, r in torch_rows.items():
        assert r["plan_cost_rel_diff"] <= mpc_throughput.COST_TOL[prec]
    [check] = [ln for ln in lines if "cross_check" in ln]
    assert check["ok"] and set(check["cross_check"]) == {
        "torch_eager:float32",
        "torch_eager:bfloat16",
    }
    heads = [ln for ln in lines if ln.get("headline") is True]
    assert {h["precision"] for h in heads} == {"float32", "bfloat16"}
    for h in heads:  # against the PyTorch line of the same precision, nothing else
        assert h["torch_p50_ms"] == torch_rows[h["precision"]]["p50_ms"]
    others = [ln for ln in lines if ln.get("headline") is False]
    assert others and all(o["torch_precision"] != o["precision"] for o in others)


def test_a_baseline_with_other_costs_fails_the_check():
    """The plan check raises when a baseline's returned cost is not ours for its action."""
    pytest.importorskip("torch")
    import numpy as np

    from benchmarks import mpc_throughput as M

    case = M.Case(n=32, t=2, e=2)
    planner, states, past, _, problem = M.torch_planner(case, "torch_eager", "cpu", "float32")
    action, cost = planner.plan(states, past)
    assert M.plan_cost_check(case, (action, cost), problem, "float32")["plan_cost_rel_diff"] < 1e-4
    with pytest.raises(AssertionError, match="plan cost"):
        M.plan_cost_check(case, (action, cost * 1.01), problem, "float32")
    with pytest.raises(ValueError, match="needs a CUDA device"):
        M.torch_planner(case, "torch_graph", "cpu", "bfloat16")
    assert np.isfinite(float(cost))


def test_benchmark_cli_splits_plans_over_one_virtual_device_per_core():
    """The CLI (fresh process) makes 2 CPU devices: ``jax`` splits each plan, ``jax_1dev`` not."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    env["XLA_FLAGS"] = xla_flags()  # no inherited device count: --cpu-devices sets it
    cmd = [sys.executable, "-m", "benchmarks.mpc_throughput", "--quick"]
    cmd += ["--workload", "41,3,2", "--impls", "jax,jax_1dev", "--reps", "2"]
    cmd += ["--precisions", "float32", "--cpu-devices", "2"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    rows = [json.loads(ln) for ln in p.stdout.splitlines() if ln.startswith('{"impl"')]
    assert {r["impl"]: r["devices"] for r in rows} == {"jax": 2, "jax_1dev": 1}
    assert "jax_1dev" in p.stdout.split("\n\n")[-1]  # the closing table lists both


def test_plan_profile_summarises_a_trace(capsys):
    """``plan_profile.py --quick``: a real profiler trace of 3 plans, per-op rows, a summary."""
    from benchmarks import plan_profile

    out = plan_profile.main(["--quick", "--devices", "1", "--cpu-devices", "1"])
    sm = out["summary"]
    assert sm["wall_ms_per_plan"] > 0 and sm["wall_ms_min"] <= sm["wall_ms_per_plan"]
    assert sm["device_busy_ms_per_plan"] is None  # a CPU has no device track
    assert out["rows"] and all(r["per_plan"] > 0 for r in out["rows"])
    assert any("fusion" in r["op"] for r in out["rows"])  # XLA thunks, not Python frames
    printed = capsys.readouterr().out
    assert json.loads(printed.splitlines()[0])["summary"] == sm


def test_union_of_intervals():
    from benchmarks.plan_profile import union_us

    assert union_us([(0, 10), (5, 15), (20, 30), (21, 22)]) == 25
    assert union_us([]) == 0


def test_fused_tune_shape_grammar():
    """``rows x warps x stages x split x loop [x act]``: the act defaults to the exp form."""
    from benchmarks.fused_variants import Shape, parse_shape
    from mbrl_jax.planning.fused import Tile

    sh = parse_shape("64x4x1x2xbloopxtanh2")
    assert sh == Shape(Tile(64, 4, 1, 2, "tanh2"), "bloop") and str(sh) == "64x4x1x2xbloopxtanh2"
    assert parse_shape("128x8x1x2xcat").tile.act == "exp"
    with pytest.raises(ValueError, match="rows x warps"):
        parse_shape("64x4x1")
    with pytest.raises(ValueError, match="unknown loop"):
        parse_shape("64x4x1x2xspin")


def test_idle_split_from_annotations():
    """``host_gaps``: per call, launch = call start to first kernel, between = gaps between its
    kernels, tail = last kernel's end to the call's end (ms per call)."""
    from benchmarks.plan_profile import ANNOTATION, host_gaps

    calls = [{"name": ANNOTATION, "ts": 0, "dur": 100}, {"name": ANNOTATION, "ts": 200, "dur": 50}]
    dev = [{"name": "k", "ts": a, "dur": d} for a, d in ((10, 20), (40, 30), (220, 10))]
    got = host_gaps(calls + dev, dev)
    # call 1: launch 10, between 10 (30..40), tail 30; call 2: launch 20, between 0, tail 20
    assert got == {"launch": 0.015, "between": 0.005, "tail": 0.025, "annotated": 0.075}
    assert host_gaps(calls, []) is None


def test_dispatch_floor_times_jax_and_torch_and_fits_the_per_kernel_slope(capsys):
    from benchmarks import dispatch_floor

    dispatch_floor.main(["--ks", "1", "4", "--reps", "5"])
    out = capsys.readouterr().out
    lines = [json.loads(ln) for ln in out.splitlines() if ln.startswith("{")]
    cases = {ln["case"]: ln for ln in lines if "case" in ln and "error" not in ln}
    want = {"jax_op", "jax_op_nocopy", "jax_1", "jax_4", "jax_4_donated", "torch_op", "torch_4"}
    assert want <= set(cases), sorted(cases)
    for c in cases.values():
        assert c["p99_ms"] >= c["p50_ms"] >= c["min_ms"] > 0
    slope = next(ln["per_kernel_us"] for ln in lines if "per_kernel_us" in ln)
    assert {"jax", "torch"} <= set(slope)  # fitted over k = 1 .. 4 on both sides
    with pytest.raises(SystemExit):
        dispatch_floor.main(["--ks", "0"])
