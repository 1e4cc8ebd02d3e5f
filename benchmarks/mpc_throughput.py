"""MPC planning throughput: the project's planners against PyTorch and mbrl-lib, same process.

Workload W (issue 2): one random-shooter plan, N=5000 candidates, T=12, E=5 members of
52→250→250→18, every candidate through every member (propagation ``mean``), hover cost, argmin:
``2·(52·250 + 250·250 + 250·18)·E·N·T`` = 48 GFLOP per plan.

Prints one JSON line per (implementation, configuration) with ``impl, device, N, T, E, B,
planner, propagation, precision, plans_per_s, p50_ms, p99_ms, flops, tflops`` (achieved, from
p50), and a closing table. Baselines run in the same process on the same device:

* ``jax``: the project's planner (:mod:`mbrl_jax.planning`), per precision (``--precisions``);
  lower precisions also report ``rel_cost_err``, the fp32 cost of the action they chose relative
  to the fp32 plan's cost on the same candidates (must be ≤ 1e-3: ``precision_ok``);
* ``jax_1dev``: the same planner on one device (``jax`` splits each plan's candidates over all
  local devices, ``PlannerConfig.devices=0``; on a CPU ``--cpu-devices`` virtual ones, one per
  core by default; on one GPU the two are the same, so it runs on CPUs only);
* ``jax_pallas``: the project's planner with the fused Pallas rollout (GPU only);
* ``jax_naive``: a straightforward JAX version (einsum per layer, ``lax.scan``, concatenated
  history), the reference point the project must beat;
* ``torch_eager`` / ``torch_graph`` (CUDA graph of the whole plan, CUDA only) /
  ``torch_compile`` (``--compile-mode``, ``max-autotune`` by default): PyTorch
  (:mod:`benchmarks.torch_baselines`), each at every precision of the run
  (``--torch-precisions``; tf32 on CUDA only). Their costs are asserted against ours (each
  plan's returned cost, and the eager rollout on 256 shared candidates); a failed check ends the
  run with status 1;
* ``mbrl_lib``: mbrl-lib's ``GaussianMLP`` in a horizon loop, where ``mbrl`` is installed (fp32).

Every plan is timed with its action on the host. ``jax`` and ``jax_pallas`` plan on the rollout's
prepared model, as :class:`~mbrl_jax.planning.controller.MPCController` does (``--raw-params``:
fold the model in every plan). The closing ``HEADLINE`` lines compare our fastest plan with the
fastest PyTorch plan at the same precision only.

Usage::

    python -m benchmarks.mpc_throughput --quick          # W only, few reps (< 1 min on 2 CPUs)
    python -m benchmarks.mpc_throughput                  # W, all implementations
    python -m benchmarks.mpc_throughput --matrix         # + the issue-6 matrix (one axis at a time)
    python -m benchmarks.mpc_throughput --matrix full    # + the full product (long)

Numbers are printed, never asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # leave GPU memory for torch
import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import device_name, emit, timeit
from benchmarks.workload import Case, make_problem
from mbrl_jax.experiment.sharding import use_cpu_devices
from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.models.ensemble import member_weights
from mbrl_jax.planning.base import batch_planner
from mbrl_jax.planning.config import (
    PLANNER_CONFIGS,
    CostConfig,
    RandomShooterConfig,
)
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.random_shooter import sample_candidates
from mbrl_jax.planning.registry import make_model_planner
from mbrl_jax.planning.rollout import ModelProblem, make_rollout
from sim.pwm import grid_bounds


def model_flops(case: Case, spec: DynamicsSpec, iterations: int = 1) -> float:
    """Nominal FLOPs of one plan: 2·Σ(in·out) per row and step; rows = particles·N·B."""
    dims = [spec.in_dim, *spec.hidden, 2 * spec.state_dim]
    per_row = 2 * sum(a * b for a, b in itertools.pairwise(dims))
    rows = (case.e if case.propagation == "mean" else 1) * case.n * case.b
    return float(per_row * rows * case.t * iterations)


def record(impl, case, precision, ms, flops, device, **extra):
    p50 = float(np.percentile(ms, 50))
    line = {
        "impl": impl,
        "device": device,
        "N": case.n,
        "T": case.t,
        "E": case.e,
        "B": case.b,
        "planner": case.planner,
        "propagation": case.propagation,
        "precision": precision,
        "plans_per_s": round(1e3 * case.b / float(np.mean(ms)), 2),
        "p50_ms": round(p50, 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "reps": len(ms),
        "flops": flops,
        "tflops": round(flops / (p50 * 1e-3) / 1e12, 4),
        **extra,
    }
    return emit(line, OUT_FILE[0])


OUT_FILE = [None]  # --out: JSON lines are appended as they are measured
PREPARED = [True]  # --raw-params: fold the model inside every plan instead
T_START = time.perf_counter()


def planner_cfg(case: Case, precision: str, backend: str = "xla", devices: int = 1):
    cls = PLANNER_CONFIGS[case.planner]
    cfg = cls(num_samples=case.n, horizon=case.t, propagation=case.propagation)
    cfg = dataclasses.replace(cfg, precision=precision, backend=backend, devices=devices)
    if case.propagation == "ts1":
        cfg = dataclasses.replace(cfg, num_particles=1)
    if case.planner == "cem":
        cfg = dataclasses.replace(cfg, num_elites=max(1, case.n // 10))
    return cfg


def bench_jax(case, precision, reps, device, backend="xla", budget_s=1e9, check=None, devices=0):
    """The project's planner; ``check``: (fp32 rollout, fp32 plan cost) for the precision check;
    ``devices``: :attr:`PlannerConfig.devices` (0: each plan split over all local devices)."""
    spec = DynamicsSpec(num_members=case.e)
    model, params, norm, states, past = make_problem(spec)
    cfg = planner_cfg(case, precision, backend, devices)
    planner, rollout = make_model_planner(model, cfg, CostConfig())
    problem = ModelProblem(params, norm, states, past)
    if PREPARED[0]:  # the model-only work once, as MPCController does (not in every plan)
        params = jax.jit(rollout.prepare)(params, norm)
        problem = problem._replace(params=params)
    if case.b > 1:
        planner = batch_planner(planner)
        bs = lambda x: jnp.broadcast_to(x, (case.b, *x.shape))
        problem = ModelProblem(params, norm, bs(states), bs(past))
        state0 = planner.init(case.b)
        keys = [jax.random.split(jax.random.key(i), case.b) for i in range(reps + 4)]
    else:
        state0 = planner.init()
        keys = [jax.random.key(i) for i in range(reps + 4)]
    plan = jax.jit(planner.plan, donate_argnums=(0,) if device.startswith("gpu") else ())
    box = {"s": state0, "i": 0}

    def call():
        box["s"], res = plan(box["s"], problem, keys[box["i"] % len(keys)])
        box["i"] += 1
        np.asarray(res.action)  # the action on the host, as a control step needs it
        return res

    t0 = time.perf_counter()
    call()
    compile_s = time.perf_counter() - t0
    ms = timeit(call, reps, warmup=1, budget_s=budget_s)
    iters = getattr(cfg, "iterations", 1)
    n_dev = devices or jax.local_device_count()
    extra = {"compile_s": round(compile_s, 2), "backend": backend, "devices": n_dev}
    extra["timing"] = "action on host"
    extra["model_prepared"] = PREPARED[0]
    if check is not None and case.b == 1 and case.planner == "random_shooter":
        extra.update(precision_check(cfg, planner, problem, check))
    impl = "jax_pallas" if backend == "pallas" else ("jax_1dev" if devices == 1 else "jax")
    return record(impl, case, precision, ms, model_flops(case, spec, iters), device, **extra)


def precision_check(cfg, planner, problem, ref_rollout):
    """Relative fp32 cost gap of this precision's chosen candidate vs the fp32 argmin."""
    key = jax.random.key(123)
    k_sample, k_roll = jax.random.split(key)
    cand = sample_candidates(k_sample, cfg)
    ref = np.asarray(jax.jit(ref_rollout.score)(problem, cand[:, None], k_roll))
    _, res = jax.jit(planner.plan)(planner.init(), problem, key)
    mine = np.asarray(jax.jit(ref_rollout.score)(problem, res.action[None, None], k_roll))[0]
    err = abs(float(mine) - float(ref.min())) / max(abs(float(ref.min())), 1e-12)
    return {"rel_cost_err": float(f"{err:.3g}"), "precision_ok": bool(err <= 1e-3)}


def bench_jax_naive(case, reps, device, budget_s=1e9):
    spec = DynamicsSpec(num_members=case.e)
    _, params, norm, states, past = make_problem(spec)
    cfg = RandomShooterConfig(num_samples=case.n, horizon=case.t)
    plan = jax.jit(make_naive_plan(spec, cfg, CostConfig()))
    keys = [jax.random.key(i) for i in range(reps + 4)]
    box = {"i": 0}

    def call():
        out = plan(params, norm, states, past, keys[box["i"] % len(keys)])
        box["i"] += 1
        np.asarray(out[0])

    ms = timeit(call, reps, budget_s=budget_s)
    return record("jax_naive", case, "default", ms, model_flops(case, spec), device)


TORCH_IMPLS = ("torch_eager", "torch_graph", "torch_compile", "mbrl_lib")
# how far a baseline's costs may sit from the project's fp32 costs of the same candidates, by the
# baseline's precision (relative, max over candidates; bf16 rounds every activation to 2^-8)
COST_TOL = {"float32": 1e-4, "tf32": 2e-2, "bfloat16": 5e-2}
CHOICE_TOL = 1e-3  # the fp32 cost of a baseline's argmin vs the fp32 optimum (as ours)


def torch_precisions(kind: str, precisions, gpu: bool) -> list[str]:
    """The precisions a PyTorch baseline runs at on this device (of the run's list)."""
    if kind == "mbrl_lib":
        return ["float32"] if "float32" in precisions else []
    return [p for p in precisions if gpu or p != "tf32"]


def torch_planner(case, kind, device, precision="float32", compile_mode="max-autotune"):
    from benchmarks import torch_baselines as tb

    spec = DynamicsSpec(num_members=case.e)
    _, params, norm, states, past = make_problem(spec)
    layers = [(np.asarray(w), np.asarray(b)) for w, b in member_weights(params)]
    norm_np = {k: np.asarray(v) for k, v in norm._asdict().items()}
    cfg = RandomShooterConfig(num_samples=case.n, horizon=case.t)
    cw = np.zeros(spec.state_dim, np.float32)
    cost_cfg = CostConfig()
    cw[:3], cw[3:5] = cost_cfg.rate_weight, cost_cfg.angle_weight
    dev = "cuda" if device.startswith("gpu") else "cpu"
    cls = tb.MbrlLibPlanner if kind == "mbrl_lib" else tb.TorchPlanner
    kw = {}
    if kind != "mbrl_lib":
        mode = kind.removeprefix("torch_")
        kw = {"precision": precision, "mode": mode, "compile_mode": compile_mode}
    planner = cls(
        layers,
        norm_np,
        spec.delta_mask,
        cw,
        spec.history,
        case.n,
        case.t,
        cfg.p_eq,
        cfg.sigma,
        *grid_bounds(cfg.pwm_min, cfg.pwm_max),
        device=dev,
        **kw,
    )
    import torch

    to = lambda a: torch.as_tensor(np.array(a, np.float32), device=dev)
    return planner, to(states), to(past), dev, (params, norm, states, past, spec)


def bench_torch(case, kind, precision, reps, device, budget_s=1e9, compile_mode="max-autotune"):
    """One PyTorch baseline at one precision; its returned cost is checked against ours."""
    import torch

    planner, states, past, dev, problem = torch_planner(case, kind, device, precision, compile_mode)
    gen = torch.Generator(device=dev).manual_seed(0)

    def call():
        a, c = planner.plan(states, past, gen)
        return a.cpu(), c.cpu()  # the action on the host (a sync), as a control step needs

    t0 = time.perf_counter()
    call()
    compile_s = time.perf_counter() - t0
    ms = timeit(call, reps, warmup=2, budget_s=budget_s)
    check = plan_cost_check(case, call(), problem, precision)
    spec = DynamicsSpec(num_members=case.e)
    extra = {"compile_s": round(compile_s, 2), "timing": "action on host", **check}
    if kind == "torch_compile":
        extra["compile_mode"] = compile_mode
    return record(kind, case, precision, ms, model_flops(case, spec), device, **extra)


def _ref_score(case, problem, cand):
    """The project's fp32 XLA costs ``[n]`` of raw candidates ``[n, A]`` (the reference)."""
    params, norm, states, past, spec = problem
    ro = make_rollout(spec, make_cost(CostConfig()), case.t, backend="xla", chunk=0)
    prob = ModelProblem(params, norm, jnp.asarray(states), jnp.asarray(past))
    return np.asarray(jax.jit(ro.score)(prob, jnp.asarray(cand)[:, None], jax.random.key(0)))


def plan_cost_check(case, result, problem, precision):
    """A baseline plan's returned cost against the project's fp32 cost of its returned action;
    raises ``AssertionError`` beyond :data:`COST_TOL` (so a wrong baseline is never timed)."""
    action, cost = (np.asarray(x, np.float32) for x in result)
    ref = float(_ref_score(case, problem, action[None])[0])
    err = abs(float(cost) - ref) / max(abs(ref), 1e-6)
    if not err <= COST_TOL[precision]:
        raise AssertionError(f"plan cost {float(cost):.6g} vs ours {ref:.6g}: rel {err:.3g}")
    return {"plan_cost_rel_diff": float(f"{err:.3g}")}


def cross_check(case, kinds, device, precisions):
    """Costs of identical candidates (up to 256) under every eager baseline and precision agree
    with the project's fp32 costs within :data:`COST_TOL`, and each baseline's argmin is within
    :data:`CHOICE_TOL` of the fp32 optimum. Prints the differences; raises if any is off."""
    spec = DynamicsSpec(num_members=case.e)
    _, params, norm, states, past = make_problem(spec)
    cfg = RandomShooterConfig(num_samples=min(case.n, 256), horizon=case.t)
    cand = np.asarray(sample_candidates(jax.random.key(7), cfg))
    problem = (params, norm, states, past, spec)
    ref = _ref_score(case, problem, cand)
    out, bad = {}, []
    for kind in kinds:
        for prec in precisions.get(kind, []):
            planner, *_ = torch_planner(case, "torch_eager" if kind != "mbrl_lib" else kind,
                                        device, prec)  # fmt: skip
            got = planner.score(cand, np.asarray(states), np.asarray(past))
            rel = float(np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1e-6)))
            choice = abs(float(ref[np.argmin(got)]) - float(ref.min())) / abs(float(ref.min()))
            out[f"{kind}:{prec}"] = {"max_rel_diff": float(f"{rel:.3g}"),
                                     "choice_rel_err": float(f"{choice:.3g}")}  # fmt: skip
            if not (rel <= COST_TOL[prec] and choice <= CHOICE_TOL):
                bad.append(f"{kind}:{prec}")
    print(json.dumps({"cross_check": out, "ok": not bad, "device": device}), flush=True)
    if bad:
        raise AssertionError(f"baseline costs differ from ours: {bad} ({out})")
    return out


def floors(device):
    """The two floors of W on this device: matmul rate (one hidden layer's shape) and copy rate."""
    rows, f = 25000, 256
    out = {"device": device}
    for name, dt, prec in (
        ("fp32", jnp.float32, jax.lax.Precision.HIGHEST),
        ("tf32", jnp.float32, jax.lax.Precision.DEFAULT),
        ("bf16", jnp.bfloat16, jax.lax.Precision.DEFAULT),
    ):
        x = jax.random.normal(jax.random.key(0), (rows, f)).astype(dt)
        w = jax.random.normal(jax.random.key(1), (f, f)).astype(dt)
        mm = jax.jit(
            lambda x, w, p=prec, dt=dt: jnp.dot(x, w, precision=p, preferred_element_type=dt)
        )
        ms = timeit(lambda mm=mm, x=x, w=w: jax.block_until_ready(mm(x, w)), 50, budget_s=5.0)
        out[f"matmul_{name}_tflops"] = round(2 * rows * f * f / (np.median(ms) * 1e-3) / 1e12, 3)
    x = jax.random.normal(jax.random.key(0), (64 * 1024 * 1024,))
    cp = jax.jit(lambda x: x * 1.0001)
    ms = timeit(lambda: jax.block_until_ready(cp(x)), 20, budget_s=5.0)
    out["copy_gb_s"] = round(2 * x.size * 4 / (np.median(ms) * 1e-3) / 1e9, 1)
    w_flops = model_flops(Case(), DynamicsSpec())
    out["W_matmul_floor_ms"] = {
        k[7:11]: round(w_flops / (v * 1e12) * 1e3, 4) for k, v in out.items() if "tflops" in k
    }
    print(json.dumps({"floors": out}), flush=True)
    return out


TUNE_TIMEOUT_S = 75.0


def tune(device, precisions, shapes_arg=None):
    """Fused-kernel launch shapes on W (:mod:`benchmarks.fused_tune`, one process per shape);
    the fastest that passes the 1e-3 choice check is used for the rest of this run
    (:func:`benchmarks.fused_variants.use_tile`)."""
    from benchmarks import fused_tune
    from benchmarks.fused_variants import use_tile

    best = None
    for prec in (p for p in precisions if p != "float32"):
        shapes = shapes_arg.split(",") if shapes_arg else fused_tune.GRID
        for ln in fused_tune.sweep(shapes, prec, timeout_s=TUNE_TIMEOUT_S):
            if "p50_ms" in ln and ln["choice_rel_err"] <= 1e-3:
                if best is None or fused_tune.rank(ln) < fused_tune.rank(best):
                    best = ln
    if best:
        tile = str(use_tile(best["shape"]))
        print(json.dumps({"tune_best": tile, "precision": best["precision"],
                          "p50_ms": best["p50_ms"], "device": device}), flush=True)  # fmt: skip


def have(module: str) -> bool:
    try:
        __import__(module)
        return True
    except Exception:
        return False


def matrix_cases(mode: str) -> list[Case]:
    axes = {
        "n": (1000, 5000, 20000),
        "t": (1, 6, 9, 12),
        "e": (1, 5),
        "propagation": ("mean", "ts1"),
        "planner": ("random_shooter", "cem", "mppi"),
        "b": (1, 10, 64),
    }
    if mode == "full":
        keys = list(axes)
        return [Case(**dict(zip(keys, v, strict=True))) for v in itertools.product(*axes.values())]
    cases = []
    for k, vals in axes.items():  # one axis at a time around W
        for v in vals:
            c = dataclasses.replace(Case(), **{k: v})
            if c not in cases and not c.is_w:
                cases.append(c)
    return cases


def print_table(lines):
    cols = ["impl", "precision", "devices", "N", "T", "E", "B", "planner", "propagation"]
    cols += ["plans_per_s"]
    cols += ["p50_ms", "p99_ms", "tflops"]
    rows = [[str(ln.get(c, "")) for c in cols] for ln in lines]
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    fmt = " | ".join(f"{{:{w}}}" for w in widths)
    print("\n" + (lines[0]["device"] if lines else ""))
    print(fmt.format(*cols))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(fmt.format(*r))
    for h in headlines(lines):
        print(h["text"])


def headlines(lines) -> list[dict]:
    """Ratios on W of the project's fastest plan at each precision to the fastest PyTorch plan
    at the same precision (the headline), plus the precision-mismatched ratios (never a
    headline). Each is printed as a JSON line too."""
    w = [ln for ln in lines if ln.get("is_w")]  # the main workload's lines
    torch_ = [ln for ln in w if ln["impl"] in TORCH_IMPLS]
    out = []
    for prec in dict.fromkeys(ln["precision"] for ln in w):
        mine = [ln for ln in w if ln["impl"] in ("jax", "jax_pallas") and ln["precision"] == prec]
        if not mine:
            continue
        best = min(mine, key=lambda ln: ln["p50_ms"])
        same = [ln for ln in torch_ if ln["precision"] == prec]
        if same:
            ref = min(same, key=lambda ln: ln["p50_ms"])
            r = ref["p50_ms"] / best["p50_ms"]
            text = (
                f"HEADLINE W {prec}: {best['impl']} {best['p50_ms']:.3f} ms is {r:.2f}x the "
                f"fastest PyTorch at {prec}, {ref['impl']} {ref['p50_ms']:.3f} ms (p50)"
            )
            out.append(
                {
                    "headline": True,
                    "precision": prec,
                    "ours": best["impl"],
                    "ours_p50_ms": best["p50_ms"],
                    "torch": ref["impl"],
                    "torch_p50_ms": ref["p50_ms"],
                    "ratio": round(r, 3),
                    "text": text,
                }
            )
        for ln in torch_ + [x for x in w if x["impl"] == "jax_naive"]:
            if ln["precision"] == prec:
                continue
            r = ln["p50_ms"] / best["p50_ms"]
            text = (
                f"(not a headline: precisions differ) W: {best['impl']} ({prec}) is "
                f"{r:.2f}x {ln['impl']} ({ln['precision']})"
            )
            out.append(
                {
                    "headline": False,
                    "precision": prec,
                    "ours": best["impl"],
                    "torch": ln["impl"],
                    "torch_precision": ln["precision"],
                    "ratio": round(r, 3),
                    "text": text,
                }
            )
    for h in out:
        print(json.dumps({k: v for k, v in h.items() if k != "text"}), flush=True)
    return out


def make_naive_plan(spec: DynamicsSpec, cfg: RandomShooterConfig, cost_cfg: CostConfig):
    """The straightforward JAX plan: einsum per layer, ``lax.scan``, concatenated history."""
    cost = make_cost(cost_cfg)
    delta = jnp.asarray(spec.delta_mask)
    s, h = spec.state_dim, spec.history

    def plan(params, norm, states, past, key):
        cand = sample_candidates(key, cfg)
        layers = member_weights(params)
        e, n = spec.num_members, cand.shape[0]
        scale = lambda a: 2.0 * (a - norm.action_low) / (norm.action_high - norm.action_low) - 1
        s_n = (states - norm.state_mean) / norm.state_std
        s_hist = jnp.broadcast_to(s_n, (e, n, *states.shape))
        a_n = scale(cand)
        a_hist = jnp.concatenate([a_n[:, None], jnp.broadcast_to(scale(past), (n, h - 1, 4))], 1)

        def step(carry, _):
            s_hist, a_hist, c = carry
            a_flat = jnp.broadcast_to(a_hist.reshape(n, -1), (e, n, 4 * h))
            x = jnp.concatenate([s_hist.reshape(e, n, -1), a_flat], -1)
            for w, b in layers[:-1]:
                x = jax.nn.swish(jnp.einsum("end,edh->enh", x, w) + b[:, None])
            w, b = layers[-1]
            y = (jnp.einsum("end,edh->enh", x, w) + b[:, None])[..., :s]
            y = y * norm.target_std + norm.target_mean
            cur = s_hist[:, :, 0, :s] * norm.state_std[:s] + norm.state_mean[:s]
            nxt = jnp.where(delta, cur + y, y)
            c = c + cost.stage(nxt, cand)
            nxt_n = (nxt - norm.state_mean[:s]) / norm.state_std[:s]
            nxt_n = jnp.concatenate([nxt_n, s_hist[:, :, 0, s:]], -1)
            s_hist = jnp.concatenate([nxt_n[:, :, None], s_hist[:, :, :-1]], 2)
            a_hist = jnp.concatenate([a_n[:, None], a_hist[:, :-1]], 1)
            return (s_hist, a_hist, c), None

        c0 = jnp.zeros((e, n))
        (_, _, c), _ = jax.lax.scan(step, (s_hist, a_hist, c0), None, length=cfg.horizon)
        c = c.mean(0)
        i = jnp.argmin(c)
        return cand[i], c[i]

    return plan


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="W only, few reps, no torch.compile")
    ap.add_argument("--matrix", nargs="?", const="oaat", choices=["oaat", "full"], default=None)
    all_impls = "jax,jax_1dev,jax_pallas,jax_naive,torch_eager,torch_graph,torch_compile,mbrl_lib"
    ap.add_argument("--impls", default=all_impls)
    ap.add_argument("--precisions", default=None, help="comma list; default by device")
    ap.add_argument("--reps", type=int, default=None)
    ap.add_argument("--budget-s", type=float, default=None, help="max timing seconds per case")
    ap.add_argument("--out", default=None, help="also append the JSON lines to this file")
    ap.add_argument("--floors", action="store_true", help="measure matmul and copy rates first")
    ap.add_argument("--tune", action="store_true", help="sweep the fused kernel's launch shape")
    ap.add_argument("--tune-shapes", default=None, help="e.g. 64x4x1x2xfori (see fused_tune)")
    ap.add_argument("--tile", default=None, help="fused kernel shape for this run (fused_tune)")
    ap.add_argument("--deadline-s", type=float, default=1e9, help="skip matrix cases after this")
    ap.add_argument("--workload", default="5000,12,5", help="N,T,E of the main workload (W)")
    ap.add_argument("--compile-mode", default="max-autotune", help="torch.compile mode")
    ap.add_argument(
        "--raw-params", action="store_true", help="plan on raw params (model folded every plan)"
    )
    ap.add_argument(
        "--torch-precisions", default=None, help="PyTorch baselines' precisions (default: all)"
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="virtual CPU devices (one per core; the planner splits a plan over them)",
    )
    args = ap.parse_args(argv)
    try:
        use_cpu_devices(args.cpu_devices)  # before any JAX work; no effect on a GPU's devices
    except RuntimeError as e:  # JAX already started (called in-process): every line says devices
        print(json.dumps({"cpu_devices": len(jax.devices("cpu")), "why": str(e)[:200]}))

    device = device_name()
    gpu = not device.startswith("cpu")
    impls = args.impls.split(",")
    if args.quick:
        impls = [i for i in impls if i != "torch_compile"]
    if not gpu:
        impls = [i for i in impls if i not in ("jax_pallas", "torch_graph")]
    if gpu or jax.local_device_count() == 1:
        impls = [i for i in impls if i != "jax_1dev"]  # the same as ``jax`` there
    if not have("torch"):
        impls = [i for i in impls if i not in TORCH_IMPLS]
    if not have("mbrl.models"):
        impls = [i for i in impls if i != "mbrl_lib"]
    default_prec = "float32,tf32,bfloat16" if gpu else "float32,bfloat16"
    precisions = (args.precisions or default_prec).split(",")
    torch_precs = (args.torch_precisions or args.precisions or default_prec).split(",")
    reps = args.reps or (4 if args.quick else (200 if gpu else 15))
    budget = args.budget_s or (4.0 if args.quick else (20.0 if gpu else 60.0))
    head = {"device": device, "jax": jax.__version__, "impls": impls}
    head["loadavg_1m"] = round(os.getloadavg()[0], 2)  # other work on the machine skews timings
    print(json.dumps(head), flush=True)

    OUT_FILE[0] = args.out
    PREPARED[0] = not args.raw_params
    if args.tile:  # e.g. the best of ``fused_tune.py --breakdown`` earlier in the same session
        from benchmarks.fused_variants import use_tile

        print(json.dumps({"tile": str(use_tile(args.tile))}), flush=True)
    if args.floors:
        guarded(floors, device)
    if args.tune and gpu:
        guarded(tune, device, precisions, args.tune_shapes)
    lines = []
    n_w, t_w, e_w = (int(v) for v in args.workload.split(","))
    w = Case(n=n_w, t=t_w, e=e_w)
    spec_w = DynamicsSpec(num_members=w.e)
    ref_rollout = make_rollout(spec_w, make_cost(CostConfig()), w.t, backend="xla")
    torch_reps = reps if gpu else max(2 if args.quick else 3, reps // 4)
    for impl in impls:
        if impl in ("jax", "jax_1dev", "jax_pallas"):
            backend = "pallas" if impl == "jax_pallas" else "xla"
            n_dev = 1 if impl == "jax_1dev" else 0
            for prec in precisions:
                if backend == "pallas" and prec == "float32":
                    continue  # the kernel runs tf32 or bf16 matmuls
                check = None if prec == "float32" else ref_rollout
                args_ = (w, prec, reps, device, backend, budget, check, n_dev)
                add(lines, bench_jax, *args_, is_w=True)
        elif impl == "jax_naive":
            add(lines, bench_jax_naive, w, reps, device, budget, is_w=True)
        else:
            for prec in torch_precisions(impl, torch_precs, gpu):
                args_ = (w, impl, prec, torch_reps, device, budget, args.compile_mode)
                add(lines, bench_torch, *args_, is_w=True)
    # the eager rollout at each precision scores like ours (graph and compile run the same ops;
    # their plans' costs are checked in bench_torch)
    kinds = {k: torch_precisions(k, torch_precs, gpu) for k in ("torch_eager", "mbrl_lib")
             if any(i in impls for i in (TORCH_IMPLS if k == "torch_eager" else (k,)))}  # fmt: skip
    if kinds and guarded(cross_check, w, kinds, device, kinds) is None:
        FAILED.append("cross_check")

    if args.matrix:
        prec = "bfloat16" if "bfloat16" in precisions else precisions[0]
        for case in matrix_cases(args.matrix):
            if time.perf_counter() - T_START > args.deadline_s:
                print(json.dumps({"skipped": dataclasses.asdict(case), "why": "deadline"}))
                continue
            backend = "auto" if gpu else "xla"
            add(lines, bench_jax, case, prec, reps, device, backend, budget)
            simple = case.planner == "random_shooter" and case.propagation == "mean" and case.b == 1
            if simple and "torch_eager" in impls:
                add(lines, bench_torch, case, "torch_eager", "float32", torch_reps, device, budget)
    print_table(lines)
    if FAILED:  # a baseline whose costs disagree with ours, or a step that raised
        print(json.dumps({"failed_steps": FAILED}), flush=True)
        sys.exit(1)


FAILED: list[str] = []  # steps that raised; the run ends with status 1 if any did


def guarded(fn, *args):
    """Runs one benchmark step; a failure is printed and the run goes on (exit status 1)."""
    try:
        return fn(*args)
    except Exception as ex:  # noqa: BLE001 - report and continue with the other impls
        import traceback

        traceback.print_exc()
        print(json.dumps({"failed": fn.__name__, "error": repr(ex)[:500]}), flush=True)
        FAILED.append(fn.__name__)
        return None


def add(lines, fn, *args, is_w=False):
    line = guarded(fn, *args)
    if line is not None:
        line["is_w"] = is_w
        lines.append(line)


if __name__ == "__main__":
    main()
