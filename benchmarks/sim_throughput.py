"""Physics and control steps per second of every sim backend over batch sizes (JSON lines + table).

    python -m benchmarks.sim_throughput --quick            # CPU, about a minute
    python -m benchmarks.sim_throughput --batches 1,256,4096 --backends fast,crazyflow
    python -m benchmarks.sim_throughput --batches 1024,16384,131072 --mjx-batches 1024,16384 \
        --crazyflow-python python3                         # one GPU

Backends: ``fast`` (pure-JAX env; every sensor and radio term on: IMU noise with growth, lpf2p
filters, Mahony estimator, fp16 log block, 8 ms observation latency, 4 ms command delay, 2%
observation and command drops, battery sag, rotor drag), ``mjx`` (full ``mjx.step`` per substep),
``c`` (MuJoCo C engine, B=1: physics only and with sensors), ``crazyflow`` (the peer, run by
``--crazyflow-python`` in a subprocess, since it needs another jax than 0.10.2; skipped with a note
if that interpreter or crazyflow is missing).

Every JAX backend is timed alike: many physics steps inside one jitted ``lax.scan``, called twice
before timing (compile, then crazyflow's recompile once its inputs are committed), then timed
calls, at least ``--reps`` and at least ``--min-seconds`` of them (a small batch gets many calls);
``physics_steps_per_s`` is from the fastest call, the median is kept too.
crazyflow runs its first-principles dynamics at 500 Hz with ``Control.rotor_vel`` (per-rotor
speed commands: the mode closest to our per-rotor PWMs), drone ``cf2x_L250`` (Crazyflie 2.x),
hovering at 1.5 m; ``crazyflow_per_call`` is its own benchmark's loop (``benchmark/main.py``:
one ``sim.step(1)`` per Python call, dispatch included). Every line: ``backend, B,
physics_steps_per_s, control_steps_per_s, device, physics_hz, control_hz``.
"""

from __future__ import annotations

import os

# The benchmark never renders. On a headless GPU box sim/__init__ would pick MUJOCO_GL=egl, and
# mujoco's import of a broken EGL raises AttributeError; "disable" skips the GL context import.
os.environ.setdefault("MUJOCO_GL", "disable")

import argparse
import json
import subprocess
import time

import numpy as np

# Runs in crazyflow's interpreter: argv = batches (comma-separated), steps per call, reps, calls,
# min seconds of timed calls (small batches get more calls, as ours do in _time_calls), start
# (air | floor), then the floor start's takeoff: ramp control steps, start and end fractions of
# the hover rotor speed, physics steps per control step.
CRAZYFLOW_SNIPPET = r"""
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from crazyflow.sim import Sim
from crazyflow.dynamics import load_params
from crazyflow.control.transform import motor_force2rotor_vel

batches = [int(b) for b in sys.argv[1].split(",")]
steps, reps, calls = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
min_s = float(sys.argv[5])
start, k_ramp, sub = sys.argv[6], int(sys.argv[7]), int(sys.argv[10])
f0, f1 = float(sys.argv[8]), float(sys.argv[9])
drone, platform = "cf2x_L250", jax.default_backend()
prm = load_params("first_principles", drone)
hover = float(motor_force2rotor_vel(np.asarray(prm["mass"] * 9.81 / 4), prm["rpm2thrust"]))
for b in batches:
    sim = Sim(n_worlds=b, n_drones=1, drone=drone, dynamics="first_principles",
              control="rotor_vel", freq=500, device=platform)
    sim.reset()
    cmd = jnp.full((b, 1, 4), hover)
    if start == "air":
        st = sim.data.states
        sim.data = sim.data.replace(states=st.replace(pos=st.pos.at[..., 2].set(1.5),
                                                      rotor_vel=jnp.full_like(st.rotor_vel, hover)))
        sim.rotor_vel_control(cmd)

        def call():
            sim.step(steps)
    else:  # from the floor: the takeoff ramp (rotor speed fractions of hover), then a climb
        # at 1.05 x hover rotor speed: crazyflow's rotors start at rest and lag, so neither the
        # 0.2 s ramp nor the hover speed after it lifts the body off the floor (measured: z
        # stays at -1 mm); with 1.05 x it leaves the floor within ~0.3 s of the call
        ramp = [jnp.full((b, 1, 4), hover * (f0 + (f1 - f0) * (k + 1) / k_ramp))
                for k in range(k_ramp)]
        climb = jnp.full((b, 1, 4), 1.05 * hover)

        def call():
            for c in ramp:
                sim.rotor_vel_control(c)
                sim.step(sub)
            sim.rotor_vel_control(climb)
            sim.step(steps - k_ramp * sub)
    for _ in range(2):  # compile; recompile once the data is committed to the device
        if start == "floor":
            sim.reset()
        call()
        jax.block_until_ready(sim.data)
    ts = []
    while len(ts) < reps or (sum(ts) < min_s and len(ts) < 200):
        if start == "floor":
            sim.reset()
            jax.block_until_ready(sim.data)
        t0 = time.perf_counter()
        call()
        jax.block_until_ready(sim.data)
        ts.append(time.perf_counter() - t0)
    z = float(jnp.mean(sim.data.states.pos[:, 0, 2]))
    airborne = float(jnp.mean(sim.data.states.pos[:, 0, 2] > 0.05))
    dev = jax.devices()[0].device_kind
    name = "crazyflow" if start == "air" else "crazyflow_floor"
    print(json.dumps({"backend": name, "B": b, "physics_steps_per_s": b * steps / min(ts),
                      "median_physics_steps_per_s": b * steps / float(np.median(ts)),
                      "device": dev, "jax": jax.__version__, "steps_per_call": steps,
                      "z_after": z, "airborne_frac": airborne, "start": start}), flush=True)
    if start == "floor":
        continue
    sim.rotor_vel_control(cmd)
    sim.step(1)
    jax.block_until_ready(sim.data)
    t0 = time.perf_counter()
    for _ in range(calls):  # crazyflow's benchmark/main.py loop: set the command, step once
        sim.rotor_vel_control(cmd)
        sim.step(1)
    jax.block_until_ready(sim.data)
    dt = time.perf_counter() - t0
    print(json.dumps({"backend": "crazyflow_per_call", "B": b,
                      "physics_steps_per_s": b * calls / dt, "device": dev,
                      "jax": jax.__version__, "steps_per_call": 1}), flush=True)
"""


def _emit(rows, row):
    rows.append(row)
    print(json.dumps(row), flush=True)


def _time_calls(fn, arg, reps: int, min_s: float) -> tuple[float, float]:
    """(fastest, median) seconds of calls of ``fn(arg)`` after two untimed calls.

    At least ``reps`` calls, more (up to 200) until ``min_s`` seconds are timed, so the best of a
    small batch is not one unlucky scheduling slice on a shared machine.
    """
    import jax

    for _ in range(2):
        jax.block_until_ready(fn(arg))
    ts = []
    while len(ts) < reps or (sum(ts) < min_s and len(ts) < 200):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        ts.append(time.perf_counter() - t0)
    return min(ts), float(np.median(ts))


def bench_jax_env(
    backend: str,
    batches,
    control_hz: int,
    steps: int,
    reps: int,
    min_s,
    rows,
    unroll=1,
    profile=(),
    start="air",
):
    """``steps`` control steps of ``B`` hovering worlds in one jitted scan, per batch size;
    ``unroll``: the fast env's substep-loop unroll (``True`` = all), row ``fast_unroll<u>``;
    ``profile``: batch sizes whose timed call is also traced (``_profile_call``);
    ``start``: ``air`` (every world forced airborne at 1.5 m, hover PWMs) or ``floor`` (worlds
    as reset, on the floor with the floor model on, the paper's takeoff ramp then hover PWMs:
    the work of flights as they fly), rows ``<backend>_floor``."""
    import jax
    import jax.numpy as jnp

    from sim.config import SimConfig
    from sim.episode import TakeoffProfile, takeoff_schedule
    from sim.fast_env import make_env
    from sim.pwm import hover_pwm

    # endless flights: no cap, and a world that has not lifted off keeps flying
    cfg = SimConfig(max_time_s=1e6, liftoff_window_s=1e6, cmd_drop_prob=0.02,
                    gyro_noise_growth=0.01)  # fmt: skip
    if backend == "fast":
        env = make_env(cfg, control_hz, unroll=unroll)
        if unroll is True or unroll > 1:
            backend = f"fast_unroll{'all' if unroll is True else unroll}"
    else:
        from sim.mjx_env import make_mjx_env

        env = make_mjx_env(cfg, control_hz)
    u = jnp.asarray(hover_pwm(cfg))
    ramp = (jnp.asarray(takeoff_schedule(TakeoffProfile(), hover_pwm(cfg), control_hz))
            if start == "floor" else u[None])  # fmt: skip
    k_ramp = int(ramp.shape[0]) if start == "floor" else 0
    if start == "floor":
        backend = f"{backend}_floor"
    device = jax.devices()[0].device_kind
    for b in batches:
        s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), b))
        if start == "air":
            s0 = s0.replace(pos=s0.pos.at[:, 2].set(1.5), airborne=jnp.ones(b, bool))

        @jax.jit
        def run(s, b=b):
            def body(carry, _):
                s, t = carry
                u_t = jnp.where(t < k_ramp, ramp[jnp.minimum(t, ramp.shape[0] - 1)], u)
                return (jax.vmap(env.step)(s, jnp.broadcast_to(u_t, (b, 4))), t + 1), None

            return jax.lax.scan(body, (s, jnp.int32(0)), None, length=steps)[0][0]

        best, median = _time_calls(run, s0, reps, min_s)
        n = b * steps * env.n_substeps
        if b in profile:
            _profile_call(run, s0, f"{backend} B={b}", steps * env.n_substeps)
        end = run(s0)
        _emit(rows, {"backend": backend, "B": b, "physics_steps_per_s": n / best,
                     "median_physics_steps_per_s": n / median,
                     "control_steps_per_s": b * steps / best, "device": device,
                     "physics_hz": cfg.physics_hz, "control_hz": control_hz,
                     "steps_per_call": steps * env.n_substeps, "start": start,
                     "airborne_frac": float(jnp.mean(end.airborne)),
                     "done_frac": float(jnp.mean(end.done)),
                     "z_after": float(jnp.mean(end.pos[:, 2]))})  # fmt: skip


def _profile_call(fn, arg, label: str, physics_steps: int, top: int = 15):
    """A ``jax.profiler`` trace of one call of ``fn(arg)``: device busy time and the kernels per
    physics step (``plan_profile.summarise``; on a CPU, XLA thunks), a JSON line and a table."""
    import tempfile

    import jax

    from benchmarks.plan_profile import load_trace, summarise

    d = tempfile.mkdtemp(prefix="sim_profile_")
    with jax.profiler.trace(d):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        wall = (time.perf_counter() - t0) * 1e3
    out = summarise(*load_trace(d), physics_steps, [wall])  # "per plan" = per physics step
    sm = out["summary"]
    row = {"profile": label, "us_per_physics_step": round(1e3 * wall / physics_steps, 3),
           "device_busy_us_per_physics_step": None if sm["device_busy_ms_per_plan"] is None
           else round(1e3 * sm["device_busy_ms_per_plan"], 3),
           "kernels_per_physics_step": sm["kernels_per_plan"],
           "top": [{"op": r["op"][:80], "us": round(1e3 * r["ms_per_plan"], 3),
                    "n": r["per_plan"]} for r in out["rows"][:top]]}  # fmt: skip
    print(json.dumps(row), flush=True)
    print(
        f"# {label}: {row['us_per_physics_step']} us a physics step (wall), device busy "
        f"{row['device_busy_us_per_physics_step']}, kernels {sm['kernels_per_plan']}"
    )
    for r in row["top"]:
        print(f"#  {r['us']:9.3f} us {r['n']:7.2f}x  {r['op']}")


def bench_c(control_hz: int, seconds: float, rows):
    import platform

    from sim.c_env import CrazyflieC
    from sim.config import SimConfig
    from sim.pwm import hover_pwm

    cfg = SimConfig(max_time_s=1e6, thrust_scale_std=0.0)
    cf = CrazyflieC(cfg, seed=0)
    cf.warmup()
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


def bench_crazyflow(
    python: str, batches, steps: int, reps: int, calls: int, min_s, rows, floor=None
):
    """The peer in its own interpreter, all batch sizes in one subprocess (one import).

    ``floor``: ``(ramp control steps, start fraction, end fraction, physics steps per control
    step)`` of the takeoff from the floor (rows ``crazyflow_floor``); ``None``: forced airborne.

    A failed subprocess is retried once for the batch sizes it did not report (on the H100 it
    once failed building its MuJoCo spec and ran cleanly minutes later; the issue wants both
    simulators from the same run).
    """
    todo = list(batches)
    for attempt in (1, 2):
        cmd = [python, "-c", CRAZYFLOW_SNIPPET, ",".join(map(str, todo)), str(steps), str(reps),
               str(calls), str(min_s), "floor" if floor else "air",
               *map(str, floor or (0, 1.0, 1.0, 1))]  # fmt: skip
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        except FileNotFoundError:
            print(f"# crazyflow skipped: {python} not found (python -m venv /tmp/cfvenv && "
                  "/tmp/cfvenv/bin/pip install crazyflow)", flush=True)  # fmt: skip
            return
        except subprocess.TimeoutExpired:
            print("# crazyflow: timed out", flush=True)
            return
        for ln in (ln for ln in out.stdout.splitlines() if ln.startswith("{")):
            row = json.loads(ln)
            row.update(
                physics_hz=500, control_hz=500, control_steps_per_s=row["physics_steps_per_s"]
            )
            row["attempt"] = attempt
            _emit(rows, row)
            if row["backend"].startswith("crazyflow") and "start" in row and row["B"] in todo:
                todo.remove(row["B"])
        if not out.returncode:
            return
        tail = "\n".join(out.stderr.strip().splitlines()[-25:])
        print(f"# crazyflow failed (rc {out.returncode}, attempt {attempt}):\n{tail}", flush=True)
        if not todo:
            return


FULL = dict(batches="1,256,4096", mjx_batches="1,64", steps=100, reps=5, min_seconds=1.0)
QUICK = dict(batches="1,256,4096", mjx_batches="8", steps=20, reps=3, min_seconds=0.3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, about 1 min on 2 cores")
    ap.add_argument("--batches", help="comma list of B (default 1,256,4096)")
    ap.add_argument("--mjx-batches", help="B of the full-mjx.step backend (default 1,64; 8 quick)")
    ap.add_argument("--backends", default="fast,mjx,c,crazyflow")
    ap.add_argument("--control-hz", type=int, default=50)
    ap.add_argument("--steps", type=int, help="control steps per timed call (100; 20 quick)")
    ap.add_argument("--reps", type=int, help="timed calls per batch size, at least (5; 3 quick)")
    ap.add_argument("--min-seconds", type=float, help="timed seconds per size, at least (1; 0.3)")
    ap.add_argument("--crazyflow-python", default="/tmp/cfvenv/bin/python")
    ap.add_argument("--out", default=None, help="also write the JSON lines here")
    ap.add_argument(
        "--unroll",
        default="1",
        help="comma list of the fast env's substep-loop unrolls to time (1, 5, all)",
    )
    ap.add_argument(
        "--start",
        default="air",
        choices=["air", "floor", "both"],
        help="air: worlds forced airborne; floor: from the floor with the takeoff ramp (as flown)",
    )
    ap.add_argument(
        "--profile",
        default="",
        help="comma list of batch sizes whose fast (unroll 1st) call is traced: kernels per step",
    )
    a = ap.parse_args(argv)
    # --quick picks small sizes; a value given on the command line still wins
    for name, value in (QUICK if a.quick else FULL).items():
        if getattr(a, name) is None:
            setattr(a, name, value)
    batches = [int(b) for b in a.batches.split(",")]
    profile = [int(b) for b in a.profile.split(",") if b]
    mjx_batches = [int(b) for b in a.mjx_batches.split(",")]
    steps, reps, min_s = a.steps, a.reps, a.min_seconds
    rows: list[dict] = []
    backends = a.backends.split(",")
    t_start = time.time()
    starts = ["air", "floor"] if a.start == "both" else [a.start]
    for start in starts:
        if "fast" in backends:
            for i, u in enumerate(a.unroll.split(",")):
                u = True if u == "all" else int(u)
                prof = profile if i == 0 else ()
                args_ = (a.control_hz, steps, reps, min_s, rows, u, prof, start)
                bench_jax_env("fast", batches, *args_)
        if "crazyflow" in backends:  # right after fast: the closest in time, same load
            cf_steps = steps * 500 // a.control_hz
            calls = 100 if a.quick else 500
            floor = None
            if start == "floor":
                from sim.episode import TakeoffProfile

                # crazyflow flies a linear ramp of rotor speed over the same steps, from the
                # profile's start to its peak fraction (the work, not the shape, is compared)
                tp = TakeoffProfile()
                k = int(round(tp.duration_s * a.control_hz))
                floor = (k, tp.start_frac, tp.peak_frac, 500 // a.control_hz)
            args_ = (cf_steps, reps, calls, min_s, rows, floor)
            bench_crazyflow(a.crazyflow_python, batches, *args_)
    if "mjx" in backends:
        bench_jax_env("mjx", mjx_batches, a.control_hz, max(steps // 10, 2), reps, 0.0, rows)
    if "c" in backends:
        bench_c(a.control_hz, 0.5 if a.quick else 2.0, rows)
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    for r in rows:
        r["load_avg"] = load
    if a.out:
        with open(a.out, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
    print(f"\n{'backend':<20}{'B':>8}{'physics steps/s':>18}{'control steps/s':>18}  device")
    for r in rows:
        c = r.get("control_steps_per_s")
        print(f"{r['backend']:<20}{r['B']:>8}{r['physics_steps_per_s']:>18.3g}"
              f"{(f'{c:.3g}' if c else '-'):>18}  {r['device']}")  # fmt: skip
    print(f"# {time.time() - t_start:.0f} s, load average {load}")
    return rows


if __name__ == "__main__":
    main()
