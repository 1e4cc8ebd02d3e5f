"""Offline resource report of the fused Pallas kernel for an H100 (sm_90), no GPU needed.

    python -m venv /tmp/tvenv && /tmp/tvenv/bin/pip install triton     # once
    python -m benchmarks.fused_inspect --shapes bfloat16:64x4x1x2xstream,bfloat16:64x4x1x1xfori

For each ``precision:shape`` (shapes as in :mod:`benchmarks.fused_tune`) this lowers workload W's
fused rollout for CUDA on the CPU (Pallas' Triton lowering runs in Python), writes the Triton IR
to ``--out-dir``, and compiles it for sm_90 with a pip ``triton`` (in ``--triton-python``, its own
interpreter, since it needs no jax). Each line: ``shared`` bytes per program (the H100 allows
232,448), the number of ``wgmma`` instructions in the PTX (0 means the matmuls missed Hopper's
tensor-core path), and ``registers`` / ``spill_store_bytes`` per thread from the ptxas that pip
Triton ships (``ld.local`` in the PTX does not show spills: ptxas allocates the registers).
Use it to reject launch shapes before spending device time; jaxlib's bundled Triton is another
version and has asked for more shared memory than this one reports (365,568 vs 180,224 bytes
for ``64x4x1x1xunroll``), so treat the numbers as lower bounds. Compiling one shape takes 1-4
minutes on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from mbrl_jax.planning.rollout import BATCHED_PROBLEM_AXES

COMPILE = r"""
import json, sys, triton
from triton.backends.compiler import GPUTarget
path, warps, stages = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
k = triton.compile(path, target=GPUTarget("cuda", 90, 32),
                   options=dict(num_warps=warps, num_stages=stages))
ptx = k.asm.get("ptx", "")
line = {"shared": k.metadata.shared, "wgmma": ptx.count("wgmma.mma_async"),
        "ld_local": ptx.count("ld.local"), "triton": triton.__version__}
# multi-function-unit work of the activations (static instruction counts in the PTX)
for op in ("ex2.approx", "rcp.", "div.", "tanh.approx"):
    line["ptx_" + op.strip(".").replace(".", "_")] = ptx.count(op)
# registers and spills are decided by ptxas (PTX has virtual registers): the newest ptxas that
# pip Triton ships reads its PTX version
import os, re, subprocess, tempfile
bindir = os.path.join(os.path.dirname(triton.__file__), "backends", "nvidia", "bin")
for name in ("ptxas-blackwell", "ptxas"):
    exe = os.path.join(bindir, name)
    if not os.path.exists(exe):
        continue
    with tempfile.NamedTemporaryFile("w", suffix=".ptx", delete=False) as f:
        f.write(ptx)
    out = subprocess.run([exe, "-arch=sm_90a", "-v", f.name, "-o", os.devnull],
                         capture_output=True, text=True).stderr
    regs = re.findall(r"Used (\d+) registers", out)
    if regs:
        line["registers"] = int(regs[-1])
        sp = re.findall(r"(\d+) bytes spill stores", out)
        line["spill_store_bytes"] = int(sp[-1]) if sp else 0
        break
print(json.dumps(line))
"""


def dump_ttir(precision: str, shape: str, path: str, batch: int = 0) -> None:
    """Writes the Triton IR of W's fused rollout at ``shape`` to ``path`` (CUDA cross-lowering);
    ``batch`` > 0: the score ``vmap``-ed over that many states, as the batched flights call it."""
    import jax
    from jax._src.pallas.triton import pallas_call_registration as reg

    from benchmarks.fused_tune import workload
    from benchmarks.fused_variants import make_variant_score
    from mbrl_jax.planning import fused

    captured, orig = [], reg.lowering.lower_jaxpr_to_triton_module

    def hook(*args, **kwargs):
        out = orig(*args, **kwargs)
        captured.append(out.module.operation.get_asm(enable_debug_info=False))
        return out

    reg.lowering.lower_jaxpr_to_triton_module = hook
    try:
        spec, cost, problem, cand, t = workload()
        score = make_variant_score(spec, cost, t, precision, shape)
        key = jax.random.key(0)  # eager arrays outside the abstract-device context
        if batch:
            problem, cand, key = batched_workload(problem, cand, batch)
            score = jax.vmap(score, in_axes=(BATCHED_PROBLEM_AXES, 0, 0))
        with fused.cuda_target():  # an H100's compute capability, with no GPU here
            lowered = jax.jit(score).trace(problem, cand, key).lower(lowering_platforms=("cuda",))
    finally:
        reg.lowering.lower_jaxpr_to_triton_module = orig
    if not captured:
        raise RuntimeError("no Triton module was lowered (is this jax's Pallas Triton path?)")
    with open(path, "w") as f:
        f.write(captured[-1])
    return lowered


def batched_workload(problem, cand, batch: int):
    """W's problem, candidates and keys for ``batch`` states (distinct histories, shared model)."""
    import jax
    import jax.numpy as jnp

    shift = jnp.arange(batch, dtype=jnp.float32)[:, None, None]
    problem = problem._replace(
        states=problem.states[None] * (1 + 0.01 * shift),
        past_actions=problem.past_actions[None] + 256.0 * shift,
    )
    cand = jnp.broadcast_to(cand, (batch, *cand.shape))
    return problem, cand, jax.random.split(jax.random.key(0), batch)


def triton_calls(lowered) -> int:
    """Triton kernel launches in a lowered (CUDA) computation's StableHLO."""
    return lowered.as_text().count("__gpu$xla.gpu.triton")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shapes", default="bfloat16:64x4x1x2xstream")
    ap.add_argument("--triton-python", default="/tmp/tvenv/bin/python")
    ap.add_argument("--out-dir", default="/tmp/fused_ttir")
    ap.add_argument("--timeout-s", type=float, default=600.0)
    ap.add_argument("--batch", type=int, default=0, help="vmap the score over B states")
    ap.add_argument("--lower-only", action="store_true", help="Triton IR only, no compile")
    a = ap.parse_args(argv)
    if not a.lower_only and not os.path.exists(a.triton_python):
        sys.exit(f"no interpreter at {a.triton_python}: create it (see the module docstring)")
    os.makedirs(a.out_dir, exist_ok=True)
    env = dict(os.environ, TRITON_DEFAULT_FP_FUSION="1")
    for item in a.shapes.split(","):
        precision, shape = item.split(":")
        path = os.path.join(a.out_dir, f"{precision}_{shape}_b{a.batch}.ttir")
        lowered = dump_ttir(precision, shape, path, a.batch)
        _, warps, stages, *_ = shape.split("x")
        line = {"precision": precision, "shape": shape, "batch": a.batch, "ttir": path}
        line["triton_calls"] = triton_calls(lowered)
        if a.lower_only:
            print(json.dumps(line), flush=True)
            continue
        try:
            out = subprocess.run(
                [a.triton_python, "-c", COMPILE, path, warps, stages],
                capture_output=True, text=True, timeout=a.timeout_s, env=env,
            )  # fmt: skip
            found = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
            line.update(json.loads(found[-1]) if found else {"error": out.stderr[-300:]})
        except subprocess.TimeoutExpired:
            line["error"] = f"compile timeout {a.timeout_s:.0f} s"
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
