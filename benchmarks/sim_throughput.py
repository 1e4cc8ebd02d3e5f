"""Physics and control steps per second of every sim backend over batch sizes (JSON lines + table).

    python benchmarks/sim_throughput.py --quick            # CPU, under a minute
    python benchmarks/sim_throughput.py --batches 1,256,4096,65536,131072 --backends fast,mjx

Backends: ``fast`` (pure-JAX env, full sensor model on), ``mjx`` (full ``mjx.step`` per substep),
``c`` (MuJoCo C engine, B=1: physics only and with sensors), ``crazyflow`` (the peer, run in its
own venv ``--crazyflow-python`` through a subprocess, since it needs another jax; skipped with a
note if that interpreter is missing). Every line: ``backend, B, physics_steps_per_s,
control_steps_per_s, device, physics_hz, control_hz``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

CRAZYFLOW_SNIPPET = r"""
import json, sys, time
import jax, jax.numpy as jnp
from crazyflow.sim import Sim
B, steps = int(sys.argv[1]), int(sys.argv[2])
sim = Sim(n_worlds=B, n_drones=1, freq=500, attitude_freq=500, state_freq=100, control="attitude")
sim.reset()
cmd = jnp.zeros((B, 1, 4)).at[..., 3].set(0.3)
sim.attitude_control(cmd)
sim.step(steps)  # compile for this step count first
jax.block_until_ready(sim.data.states.pos)
t0 = time.perf_counter()
sim.step(steps)
jax.block_until_ready(sim.data.states.pos)
dt = time.perf_counter() - t0
print(json.dumps({"backend": "crazyflow", "B": B, "physics_steps_per_s": B * steps / dt,
                  "device": str(jax.devices()[0].platform), "jax": jax.__version__}))
"""


def _emit(rows, row):
    rows.append(row)
    print(json.dumps(row), flush=True)


def bench_jax_env(backend: str, batches, control_hz: int, steps: int, rows):
    import jax
    import jax.numpy as jnp

    from sim.config import SimConfig
    from sim.fast_env import hover_pwm, make_env

    cfg = SimConfig(max_time_s=1e6)
    if backend == "fast":
        env = make_env(cfg, control_hz)
    else:
        from sim.mjx_env import make_mjx_env

        env = make_mjx_env(cfg, control_hz)
    u = jnp.asarray(hover_pwm(cfg))
    device = jax.devices()[0].device_kind
    for b in batches:
        s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), b))
        s0 = s0.replace(pos=s0.pos.at[:, 2].set(1.5), airborne=jnp.ones(b, bool))

        @jax.jit
        def run(s, b=b):
            def body(s, _):
                return jax.vmap(env.step)(s, jnp.broadcast_to(u, (b, 4))), None

            return jax.lax.scan(body, s, None, length=steps)[0]

        jax.block_until_ready(run(s0))
        t0 = time.perf_counter()
        jax.block_until_ready(run(s0))
        dt = time.perf_counter() - t0
        ctrl = b * steps / dt
        _emit(rows, {"backend": backend, "B": b, "physics_steps_per_s": ctrl * env.n_substeps,
                     "control_steps_per_s": ctrl, "device": device,
                     "physics_hz": cfg.physics_hz, "control_hz": control_hz})  # fmt: skip


def bench_c(control_hz: int, seconds: float, rows):
    import platform

    from sim.c_env import CrazyflieC
    from sim.config import SimConfig
    from sim.fast_env import hover_pwm

    cfg = SimConfig(max_time_s=1e6, thrust_scale_std=0.0)
    cf = CrazyflieC(cfg, seed=0)
    u = hover_pwm(cfg)
    for sensors in (False, True):
        cf.reset()
        cf.set_body([0.0, 0.0, 1.5], [1.0, 0.0, 0.0, 0.0], thrust=cfg.mass * cfg.gravity / 4)
        cf.set_pwm(u)
        cf.advance(0.1, sensors)
        cf.observe()
        n = int(seconds * control_hz)
        t0 = time.perf_counter()
        for _ in range(n):
            cf.set_pwm(u)
            cf.advance(1.0 / control_hz, sensors)
            cf.observe()
        dt = time.perf_counter() - t0
        sub = cfg.physics_hz // control_hz
        name = "c" if sensors else "c_physics_only"
        _emit(rows, {"backend": name, "B": 1, "physics_steps_per_s": n * sub / dt,
                     "control_steps_per_s": n / dt, "device": platform.processor() or "cpu",
                     "physics_hz": cfg.physics_hz, "control_hz": control_hz})  # fmt: skip
    # the engine alone in one long call (what a real-time loop needs at most)
    cf.reset()
    cf.set_body([0.0, 0.0, 2.5], [1.0, 0.0, 0.0, 0.0], thrust=cfg.mass * cfg.gravity / 4)
    cf.set_pwm(u)
    t0 = time.perf_counter()
    cf.advance(1.0, sensors=False)
    dt = time.perf_counter() - t0
    _emit(rows, {"backend": "c_mj_step", "B": 1, "physics_steps_per_s": cfg.physics_hz / dt,
                 "control_steps_per_s": None, "device": platform.processor() or "cpu",
                 "physics_hz": cfg.physics_hz, "control_hz": None})  # fmt: skip


def bench_crazyflow(python: str, batches, steps: int, rows):
    if not os.path.exists(python):
        print(f"# crazyflow skipped: {python} not found (python -m venv /tmp/cfvenv && "
              "/tmp/cfvenv/bin/pip install crazyflow)", flush=True)  # fmt: skip
        return
    for b in batches:
        try:
            out = subprocess.run([python, "-c", CRAZYFLOW_SNIPPET, str(b), str(steps)],
                                 capture_output=True, text=True, timeout=300)  # fmt: skip
        except subprocess.TimeoutExpired:
            print(f"# crazyflow B={b}: timed out", flush=True)
            continue
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
        if out.returncode or not lines:
            print(f"# crazyflow B={b} failed: {out.stderr.strip().splitlines()[-1:]}", flush=True)
            continue
        row = json.loads(lines[-1])
        row.update(physics_hz=500, control_hz=None, control_steps_per_s=None)
        _emit(rows, row)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, < 1 min on a 2-core CPU")
    ap.add_argument("--batches", default="1,256,4096")
    ap.add_argument("--mjx-batches", default="1,64")
    ap.add_argument("--backends", default="fast,mjx,c,crazyflow")
    ap.add_argument("--control-hz", type=int, default=50)
    ap.add_argument("--steps", type=int, default=50, help="control steps per timed run")
    ap.add_argument("--crazyflow-python", default="/tmp/cfvenv/bin/python")
    ap.add_argument("--out", default=None, help="also write the JSON lines here")
    a = ap.parse_args(argv)
    batches = [int(b) for b in a.batches.split(",")]
    mjx_batches = [int(b) for b in a.mjx_batches.split(",")]
    steps = a.steps
    if a.quick:
        batches, mjx_batches, steps = [1, 256, 4096], [8], 10
    rows: list[dict] = []
    backends = a.backends.split(",")
    if "fast" in backends:
        bench_jax_env("fast", batches, a.control_hz, steps, rows)
    if "mjx" in backends:
        bench_jax_env("mjx", mjx_batches, a.control_hz, max(steps // 4, 2), rows)
    if "c" in backends:
        bench_c(a.control_hz, 0.5 if a.quick else 2.0, rows)
    if "crazyflow" in backends:
        bench_crazyflow(a.crazyflow_python, batches, 200 if a.quick else 1000, rows)
    if a.out:
        with open(a.out, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
    print(f"\n{'backend':<16}{'B':>8}{'physics steps/s':>18}{'control steps/s':>18}  device")
    for r in rows:
        c = r.get("control_steps_per_s")
        print(f"{r['backend']:<16}{r['B']:>8}{r['physics_steps_per_s']:>18.3g}"
              f"{(f'{c:.3g}' if c else '-'):>18}  {r['device']}")  # fmt: skip


if __name__ == "__main__":
    main()
