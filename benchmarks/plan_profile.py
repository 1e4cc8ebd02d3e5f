"""Where a plan's time goes: a ``jax.profiler`` trace of K plans, summarised per op and device.

Answers the question ``fused_tune.py --breakdown`` leaves open (about 0.3 ms of each 0.8 ms
fused-kernel plan on an H100 is not GPU work): it traces K back-to-back plans of the project's
planner and prints

* one JSON line ``{"summary": ...}``: wall time per plan (host clock around each blocking call),
  device busy time per plan (union of the kernel intervals on every ``/device:*`` track of the
  trace), the idle rest, and kernels per plan;
* one JSON line per op (kernel or XLA:CPU thunk) with its time and count per plan, and a table.

On a CPU there is no device track; the op rows are the XLA:CPU thunks (time summed over the
threads that ran them, so with two devices it can exceed the wall time).

Usage::

    python -m benchmarks.plan_profile                                    # W, bf16, xla
    python -m benchmarks.plan_profile --backend pallas --precision bfloat16   # on a GPU
    python -m benchmarks.plan_profile --quick                            # tiny, seconds
    python -m benchmarks.plan_profile --backend pallas --mode step      # MPCController.act

``--mode step`` times the controller's control step (one dispatch: host observation in, PWMs
back on the host); ``--prepared`` plans on the rollout's prepared model (no model folding in
the plan). ``idle_ms_split`` says where the idle time sits (launch / between kernels / tail).

Numbers are printed, never asserted.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import tempfile
import time

import jax
import numpy as np

from benchmarks.common import timeit
from mbrl_jax.experiment.sharding import use_cpu_devices

HOST_WRAPPERS = ("ThunkExecutor", "PjitFunction", "TaskDispatcher", "SlinkyThreadPool")


def load_trace(directory: str) -> tuple[list[dict], dict]:
    """The complete (``ph == "X"``) events of the newest trace under ``directory`` and
    ``{pid: process name}``."""
    files = sorted(glob.glob(os.path.join(directory, "**", "*.trace.json.gz"), recursive=True))
    if not files:
        raise FileNotFoundError(f"no *.trace.json.gz under {directory}")
    with gzip.open(files[-1]) as f:
        ev = json.load(f)
    ev = ev["traceEvents"] if isinstance(ev, dict) else ev
    names = {e["pid"]: e["args"]["name"] for e in ev if e.get("ph") == "M"
             and e.get("name") == "process_name"}  # fmt: skip
    return [e for e in ev if e.get("ph") == "X" and "dur" in e], names


def union_us(intervals: list[tuple[float, float]]) -> float:
    """Total length of the union of ``[start, end)`` intervals (microseconds)."""
    total, end = 0.0, -float("inf")
    for a, b in sorted(intervals):
        if b <= end:
            continue
        total += b - max(a, end)
        end = b
    return total


def host_gaps(events: list[dict], dev: list[dict]) -> dict | None:
    """Where a plan's idle time sits, from the ``plan`` annotations around each call: ``launch``
    (call start to its first kernel), ``between`` (gaps between its kernels) and ``tail`` (its
    last kernel's end to the call's return: the sync and the copy to the host); ms per plan."""
    calls = sorted((e for e in events if e["name"] == ANNOTATION), key=lambda e: e["ts"])
    if not calls or not dev:
        return None
    ks = sorted((e["ts"], e["ts"] + e["dur"]) for e in dev)
    out = collections.defaultdict(float)
    for c in calls:
        a, b = c["ts"], c["ts"] + c["dur"]
        mine = [k for k in ks if a <= k[0] < b]
        if not mine:
            continue
        busy = union_us(mine)
        out["launch"] += mine[0][0] - a
        out["between"] += max(k[1] for k in mine) - mine[0][0] - busy
        out["tail"] += b - max(k[1] for k in mine)
        out["annotated"] += b - a
    return {k: round(v / 1e3 / len(calls), 4) for k, v in out.items()}


ANNOTATION = "plan"  # jax.profiler.TraceAnnotation around each timed call


def summarise(events: list[dict], names: dict, plans: int, wall_ms: list[float]) -> dict:
    """Per-plan wall/busy/idle times and the per-op table (see the module docstring)."""
    device_pids = {p for p, n in names.items() if str(n).startswith("/device:")}
    dev = [e for e in events if e["pid"] in device_pids]
    ops = collections.defaultdict(lambda: [0.0, 0])
    if dev:  # a GPU: kernels (and memcpys) on the device tracks
        for e in dev:
            ops[e["name"]][0] += e["dur"]
            ops[e["name"]][1] += 1
    else:  # a CPU: XLA thunks, minus Python frames and the executor's own wrappers
        for e in events:
            n = e["name"]
            if n.startswith("$") or n.startswith(HOST_WRAPPERS) or n.startswith("while"):
                continue
            if "fusion" in n or n.startswith(("copy", "dot", "custom", "concatenate", "slice")):
                ops[n][0] += e["dur"]
                ops[n][1] += 1
    busy = union_us([(e["ts"], e["ts"] + e["dur"]) for e in dev]) / 1e3 / plans if dev else None
    wall = sum(wall_ms) / len(wall_ms)
    rows = sorted(
        ({"op": k, "ms_per_plan": v[0] / 1e3 / plans, "per_plan": v[1] / plans}
         for k, v in ops.items()),
        key=lambda r: -r["ms_per_plan"],
    )  # fmt: skip
    summary = {
        "wall_ms_per_plan": round(wall, 4),
        "wall_ms_min": round(min(wall_ms), 4),
        "device_busy_ms_per_plan": None if busy is None else round(busy, 4),
        "idle_ms_per_plan": None if busy is None else round(wall - busy, 4),
        "kernels_per_plan": round(sum(r["per_plan"] for r in rows), 1) if dev else None,
        "ops": len(rows),
        "idle_ms_split": host_gaps(events, dev),
    }
    return {"summary": summary, "rows": rows}


def build(args):
    """``call(i)``: one blocking plan of the benchmark's W (with ``args``' overrides), the
    action on the host. ``--mode plan``: the planner's jitted ``plan`` on raw params (the model
    folded in every plan) or, with ``--prepared``, on the rollout's prepared model; ``--mode
    step``: :class:`~mbrl_jax.planning.controller.MPCController`'s ``act``, one dispatch a
    control step (host observation in, history update, plan, PWMs back on the host)."""
    import numpy as np

    from benchmarks import mpc_throughput as M
    from mbrl_jax.models.dynamics import DynamicsSpec
    from mbrl_jax.planning.config import CostConfig
    from mbrl_jax.planning.controller import MPCController
    from mbrl_jax.planning.registry import make_model_planner
    from mbrl_jax.planning.rollout import ModelProblem

    n, t, e = (int(v) for v in args.workload.split(","))
    case = M.Case(n=n, t=t, e=e)
    model, params, norm, states, past = M.make_problem(DynamicsSpec(num_members=e))
    cfg = M.planner_cfg(case, args.precision, args.backend, args.devices)
    if args.mode == "step":
        host = {"auto": None, "on": True, "off": False}[args.host_action]
        ctrl = MPCController(model, params, norm, cfg, CostConfig(), host_action=host)
        obs = np.asarray(states[0])
        for k in range(1, len(states)):  # a full history before the timed steps
            ctrl.record(np.asarray(states[-k]), np.asarray(past[-k]))
        return lambda i: ctrl.act(obs)
    planner, rollout = make_model_planner(model, cfg, CostConfig())
    problem = ModelProblem(params, norm, states, past)
    if args.prepared:
        problem = problem._replace(params=jax.jit(rollout.prepare)(params, norm))
    plan = jax.jit(planner.plan)
    box = {"s": planner.init()}
    keys = [jax.random.key(100 + i) for i in range(64)]  # made before: not a plan's cost

    def call(i):
        box["s"], res = plan(box["s"], problem, keys[i % len(keys)])
        return np.asarray(res.action)

    return call


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workload", help="N,T,E (default 5000,12,5; 64,3,2 with --quick)")
    ap.add_argument("--precision", default="bfloat16")
    ap.add_argument("--backend", default="xla", choices=["xla", "pallas", "auto"])
    ap.add_argument("--devices", type=int, default=0, help="PlannerConfig.devices (0: all)")
    ap.add_argument("--cpu-devices", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--plans", type=int, help="traced plans (default 20; 3 with --quick)")
    ap.add_argument("--top", type=int, default=25, help="op rows in the table")
    ap.add_argument("--trace-dir", default=None, help="keep the trace here (default: temp)")
    ap.add_argument("--quick", action="store_true", help="tiny workload, 3 plans")
    ap.add_argument("--tile", default=None, help="fused kernel shape (see fused_tune)")
    ap.add_argument("--mode", default="plan", choices=["plan", "step"], help="see build()")
    ap.add_argument("--prepared", action="store_true", help="plan on the prepared model")
    ap.add_argument(
        "--host-action",
        default="auto",
        choices=["auto", "on", "off"],
        help="--mode step: the PWMs written into pinned host memory (auto: on a GPU)",
    )
    a = ap.parse_args(argv)
    # --quick picks a tiny workload; a value given on the command line still wins
    a.workload = a.workload or ("64,3,2" if a.quick else "5000,12,5")
    a.plans = a.plans if a.plans is not None else (3 if a.quick else 20)
    if a.plans < 1:
        ap.error("--plans must be >= 1")
    if a.tile:
        from benchmarks.fused_variants import use_tile

        use_tile(a.tile)
    try:
        use_cpu_devices(a.cpu_devices)
    except RuntimeError:
        pass  # JAX already running in this process (a test): keep its devices
    call = build(a)
    for i in range(3):  # compile and warm
        call(i)
    n = iter(range(3, 1 << 30))  # the same calls, untimed by the profiler
    untraced = timeit(lambda: call(next(n)), 200, warmup=0, budget_s=3.0)
    d = a.trace_dir or tempfile.mkdtemp(prefix="plan_profile_")
    wall = []
    with jax.profiler.trace(d, create_perfetto_trace=True):
        for i in range(a.plans):
            t0 = time.perf_counter()
            with jax.profiler.TraceAnnotation(ANNOTATION):
                call(i)
            wall.append((time.perf_counter() - t0) * 1e3)
    events, names = load_trace(d)
    out = summarise(events, names, a.plans, wall)
    dev = jax.devices()[0]
    head = {"device": f"{dev.platform}: {dev.device_kind}", "workload": a.workload,
            "precision": a.precision, "backend": a.backend, "plans": a.plans,
            "mode": a.mode, "prepared": a.prepared or a.mode == "step",
            "devices": a.devices or jax.local_device_count()}  # fmt: skip
    head["untraced_p50_ms"] = round(float(np.median(untraced)), 4)
    head["untraced_p99_ms"] = round(float(np.percentile(untraced, 99)), 4)
    if a.mode == "step":
        head["host_action"] = a.host_action
    print(json.dumps({**head, "summary": out["summary"]}), flush=True)
    for r in out["rows"]:
        print(json.dumps({"op": r["op"][:120], "ms_per_plan": round(r["ms_per_plan"], 5),
                          "per_plan": r["per_plan"]}))  # fmt: skip
    sm = out["summary"]
    print(f"\n{head['device']}  W={a.workload} {a.precision} {a.backend}: "
          f"{sm['wall_ms_per_plan']:.3f} ms a plan (wall), device busy "
          f"{sm['device_busy_ms_per_plan']}, idle {sm['idle_ms_per_plan']}; untraced p50 "
          f"{head['untraced_p50_ms']} ms, p99 {head['untraced_p99_ms']}")  # fmt: skip
    print(f"{'ms/plan':>9} {'n/plan':>7}  op")
    for r in out["rows"][: a.top]:
        print(f"{r['ms_per_plan']:9.4f} {r['per_plan']:7.1f}  {r['op'][:100]}")
    if not a.trace_dir:
        print(f"# trace in {d}")
    return out


if __name__ == "__main__":
    main()
