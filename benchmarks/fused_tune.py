"""Launch-shape sweep of the fused Pallas rollout on workload W, each shape in its own process.

    python -m benchmarks.fused_tune                       # the default grid (GPU)
    python -m benchmarks.fused_tune --shapes 64x4x1x2xfori,128x8x1x2xfori --precision bfloat16

A shape is ``rows x warps x stages x split x loop [x act]`` (the loops and the grammar:
:mod:`benchmarks.fused_variants`; ``bloop`` is the library's kernel). Triton may reject a shape
(shared memory) or take minutes to compile an unrolled one, so every shape runs in a child
process with a timeout; one failure costs only its own line. Each line: the shape,
``p50_ms``/``p99_ms`` of one W score (5000 candidates x 5 members x 12 steps) as the host sees
it, ``dev_ms`` its device time (see :func:`device_ms`; shapes are ranked by it), ``max_rel_err``
of the costs against the fp32 XLA rollout, ``choice_rel_err`` (the fp32 cost of the kernel's
argmin relative to the fp32 optimum: the issue's 1e-3 precision check), and ``b10_p50_ms``: the
same score ``vmap``-ed over 10 states, as the batched flights call it. Numbers are printed,
never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from benchmarks.common import table, timeit
from benchmarks.fused_variants import make_variant_score

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SELF = [sys.executable, "-m", "benchmarks.fused_tune"]  # each shape in a child process
SMOKE = os.environ.get("FUSED_TUNE_SMOKE") == "1"
GRID = [  # offline shared memory, registers and spills (fused_inspect.py): RESULTS.md notes v5-v14
    "64x4x1x2xbloop",
    "64x4x1x2xbloopxtanh",  # swish on one MUFU op (v14), never timed on a GPU yet
    "64x4x1x2xbloopxtanh2",
    "64x4x1x4xbloop",
    "128x8x1x2xbloop",
    "64x4x1x4xnloop",
    "128x8x2x4xnloop",
    "32x4x1x4xnloop",
    "64x4x1x2xstream",
    "64x4x1x4xcat",  # never timed on a GPU yet (ptxas: 768 B spills, 131,072 B shared)
    "64x4x1x2xcat",
]  # the resident-weight ``fori``/``unroll`` shapes did not compile within 45 s on an H100


def workload():
    """``(spec, cost, problem, candidates [N, 1, 4], horizon)`` of W (as mpc_throughput's).

    ``FUSED_TUNE_SMOKE=1`` shrinks it to N=128 for a CPU check of this script (interpret mode).
    """
    import jax

    from benchmarks.workload import Case, make_problem
    from mbrl_jax.models.dynamics import DynamicsSpec
    from mbrl_jax.planning.config import CostConfig, RandomShooterConfig
    from mbrl_jax.planning.costs import make_cost
    from mbrl_jax.planning.random_shooter import sample_candidates
    from mbrl_jax.planning.rollout import ModelProblem

    case = Case(n=128) if SMOKE else Case()
    spec = DynamicsSpec(num_members=case.e)
    _, params, norm, states, past = make_problem(spec)
    cand = sample_candidates(jax.random.key(3), RandomShooterConfig(num_samples=case.n))[:, None]
    problem = ModelProblem(params, norm, states, past)
    return spec, make_cost(CostConfig()), problem, cand, case.t


def times_ms(fn, reps=100, budget_s=3.0):
    """:func:`benchmarks.common.timeit` with this sweep's defaults (2 warm-up calls, ≥ 10 timed)."""
    return timeit(fn, reps, warmup=2, budget_s=budget_s, min_reps=10)


def reference(path: str) -> None:
    """Writes the fp32 XLA costs of W and the XLA score's timing to ``path`` (npz)."""
    import jax
    import numpy as np

    from mbrl_jax.planning.rollout import make_rollout

    spec, cost, problem, cand, t = workload()
    fn = jax.jit(make_rollout(spec, cost, t, backend="xla").score)
    ref = np.asarray(fn(problem, cand, jax.random.key(0)))
    ms = times_ms(lambda: jax.block_until_ready(fn(problem, cand, jax.random.key(0))))
    np.savez(path, ref=ref, p50=np.median(ms))


def one(shape: str, precision: str, ref_path: str) -> dict:
    """Times one launch shape; the JSON line of the module docstring."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    spec, cost, problem, cand, t = workload()
    ref = np.load(ref_path)["ref"]
    score = make_variant_score(spec, cost, t, precision, shape, interpret=SMOKE)
    fn = jax.jit(score)
    t0 = time.perf_counter()
    got = np.asarray(fn(problem, cand, jax.random.key(0)))
    line = {"shape": shape, "precision": precision, "compile_s": round(time.perf_counter() - t0, 1)}
    ms = times_ms(lambda: jax.block_until_ready(fn(problem, cand, jax.random.key(0))))
    line.update(
        p50_ms=round(float(np.median(ms)), 4), p99_ms=round(float(np.quantile(ms, 0.99)), 4)
    )
    key = jax.random.key(0)
    line["dev_ms"] = round(device_ms(lambda p, c: score(p, c, key), (problem, cand)), 4)
    line["max_rel_err"] = float(f"{np.max(np.abs(got - ref) / np.abs(ref)):.3g}")
    line["choice_rel_err"] = float(f"{abs(ref[np.argmin(got)] - ref.min()) / abs(ref.min()):.3g}")
    # as the batched flights call it: vmap over 10 states (Pallas adds a grid axis)
    b = 10
    stack = lambda x: jnp.broadcast_to(x, (b, *x.shape))
    bprob = problem._replace(states=stack(problem.states), past_actions=stack(problem.past_actions))
    bfn = jax.jit(jax.vmap(score, in_axes=(type(problem)(None, None, 0, 0), None, None)))
    try:
        bgot = np.asarray(bfn(bprob, cand, jax.random.key(0)))
        ms = times_ms(lambda: jax.block_until_ready(bfn(bprob, cand, jax.random.key(0))), 50)
        line["b10_p50_ms"] = round(float(np.median(ms)), 4)
        line["b10_max_rel_err"] = float(f"{np.max(np.abs(bgot[3] - ref) / np.abs(ref)):.3g}")
    except Exception as ex:  # noqa: BLE001 - report it in the line
        line["b10_error"] = repr(ex)[:300]
    line["device"] = jax.devices()[0].device_kind
    return line


def device_ms(fn, args, reps=20):
    """Device time of one ``fn(*args)`` call: ``reps`` chained calls inside one jit, so host
    dispatch and argument handling (paid once) drop out. Each call adds ``0 * previous`` to
    every float input, which XLA cannot fold away (NaN semantics), so nothing is hoisted out of
    the loop; those adds are small fused XLA ops, so this is a slight overestimate."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    def chained(args):
        def body(_, acc):
            bump = lambda x: (
                x + (0.0 * acc).astype(x.dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
            )
            out = fn(*jax.tree_util.tree_map(bump, args))
            return sum(jnp.sum(o).astype(jnp.float32) for o in jax.tree_util.tree_leaves(out))

        return jax.lax.fori_loop(0, reps, body, jnp.float32(0))

    run = jax.jit(chained)
    ms = times_ms(lambda: jax.block_until_ready(run(args)), 30)
    return float(np.median(ms)) / reps


def breakdown(shape: str, precision: str) -> None:
    """Where the time of one W score goes (device times, host overhead excluded): the whole
    score, its XLA part (``score.prepare`` of :func:`benchmarks.fused_variants.make_variant_score`),
    and the score at T=1, so ``(T12 - T1) / 11`` is one in-kernel model step for all rows.
    Prints one JSON line."""
    import jax
    import numpy as np

    spec, cost, problem, cand, t = workload()
    key = jax.random.key(0)
    line = {"shape": shape, "precision": precision, "breakdown": True}
    score = make_variant_score(spec, cost, t, precision, shape, interpret=SMOKE)
    fn = jax.jit(score)
    jax.block_until_ready(fn(problem, cand, key))
    host = times_ms(lambda: jax.block_until_ready(fn(problem, cand, key)))
    line["score_host_ms"] = round(float(np.median(host)), 4)
    line["score_dev_ms"] = round(device_ms(lambda p, c: score(p, c, key), (problem, cand)), 4)
    line["prepare_dev_ms"] = round(device_ms(score.prepare, (problem, cand)), 4)
    one = make_variant_score(spec, cost, 1, precision, shape, interpret=SMOKE)
    line["score_t1_dev_ms"] = round(device_ms(lambda p, c: one(p, c, key), (problem, cand)), 4)
    line["step_dev_ms"] = round((line["score_dev_ms"] - line["score_t1_dev_ms"]) / (t - 1), 4)
    line["device"] = jax.devices()[0].device_kind
    print(json.dumps(line), flush=True)


def rank(line: dict) -> float:
    """Device time where measured: host-timed p50 of the same shape varied 0.74-1.28 ms between
    runs on one H100 (dispatch and argument handling), the device time does not."""
    return line.get("dev_ms", line["p50_ms"])


def sweep(shapes, precision: str, timeout_s: float, ref_path: str | None = None) -> list[dict]:
    """Runs every shape in a child process; returns the lines (errors included)."""
    own = ref_path is None
    if own:
        ref_path = os.path.join(tempfile.mkdtemp(), "ref.npz")
        subprocess.run([*SELF, "--reference", ref_path], check=True, cwd=ROOT)
    import numpy as np

    xla = float(np.load(ref_path)["p50"])
    print(json.dumps({"shape": "xla_fp32_score", "p50_ms": round(xla, 4)}), flush=True)
    lines = []
    for sh in shapes:
        cmd = [*SELF, "--one", sh, "--precision", precision, "--ref", ref_path]
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
            found = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            if found:
                line = json.loads(found[-1])
            else:
                err = [ln for ln in out.stderr.splitlines() if "Error" in ln or "error" in ln]
                line = {"shape": sh, "precision": precision, "error": (err or ["?"])[-1][:300]}
        except subprocess.TimeoutExpired:
            line = {"shape": sh, "precision": precision, "error": f"timeout {timeout_s:.0f} s"}
        print(json.dumps(line), flush=True)
        lines.append(line)
    ok = [ln for ln in lines if "p50_ms" in ln and ln["choice_rel_err"] <= 1e-3]
    cols = [("shape", "shape", "<21"), ("dev_ms", "dev ms", ">9.3f"),
            ("p50_ms", "p50 ms", ">9.3f"), ("p99_ms", "p99 ms", ">9.3f"),
            ("b10_p50_ms", "B=10 ms", ">9.3f"), ("max_rel_err", "max err", ">10.2g"),
            ("choice_rel_err", "choice", ">9.2g")]  # fmt: skip
    print("\n" + table([ln for ln in lines if "p50_ms" in ln], cols))
    for ln in lines:
        if "p50_ms" not in ln:
            print(f"{ln['shape']:<21}  {ln['error'][:70]}")
    if ok:
        best = min(ok, key=rank)
        print(json.dumps({"best": best["shape"], "p50_ms": best["p50_ms"], "xla_p50_ms": xla}))
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shapes", default=",".join(GRID))
    ap.add_argument("--precision", default="bfloat16")
    ap.add_argument("--timeout-s", type=float, default=120.0, help="per shape (compile included)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--ref", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--reference", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--breakdown", action="store_true", help="device-time split of each shape")
    a = ap.parse_args(argv)
    if a.breakdown:
        for sh in a.shapes.split(","):  # one failing shape (compile, lowering) costs its line
            try:
                breakdown(sh, a.precision)
            except Exception as ex:  # noqa: BLE001 - reported, the sweep goes on
                print(json.dumps({"shape": sh, "breakdown": True, "error": repr(ex)[:300]}))
        return None
    if a.reference:
        return reference(a.reference)
    if a.one:
        return print(json.dumps(one(a.one, a.precision, a.ref)), flush=True)
    sweep(a.shapes.split(","), a.precision, a.timeout_s, a.ref)


if __name__ == "__main__":
    main()
