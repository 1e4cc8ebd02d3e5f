"""``benchmarks/train_throughput.py`` runs and reports well-formed lines (tiny sizes; no timing).

The benchmark runs once per module; the torch parity check is its own test and is reported as
skipped (``pytest.importorskip``) where torch is not installed, never passed silently.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json

import pytest


@pytest.fixture(scope="module")
def run():
    """``(returned lines, printed JSON lines)`` of one quick run."""
    from benchmarks import train_throughput

    # --quick's sizes, except what the command line gives (3 epochs, not its 4)
    args = ["--quick", "--rows", "640", "--members", "2", "--hidden", "32", "32", "--epochs", "3"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        lines = train_throughput.main(args)
    printed = [json.loads(ln) for ln in out.getvalue().splitlines() if ln.startswith("{")]
    return lines, printed


def test_quick_run_reports_the_jax_training(run):
    lines, printed = run
    jax_line = lines[0]
    assert jax_line["impl"] == "jax" and (jax_line["E"], jax_line["rows"]) == (2, 640)
    assert jax_line["epochs"] == 3 and jax_line["seconds"] > 0 and "device" in jax_line
    assert jax_line["steps_per_s"] > 0 and jax_line["final_loss"] == jax_line["final_loss"]
    if importlib.util.find_spec("torch") is None:  # the benchmark says so in its output
        assert {"impl": "torch", "skipped": "torch not installed"} in printed


def test_torch_trains_alike(run):
    pytest.importorskip("torch", reason="torch not installed: the parity check cannot run")
    lines, _ = run
    jax_line = lines[0]
    torch_line = next(ln for ln in lines if ln["impl"] == "torch")
    # same data, bootstrap indices, initial weights and optimiser: the same training, so the
    # final losses agree to float rounding and minibatch-order effects (0.4% at these sizes)
    a, b = jax_line["final_loss"], torch_line["final_loss"]
    assert abs(a - b) < 0.02 * max(1.0, abs(a)), (a, b)
