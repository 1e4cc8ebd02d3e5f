"""Throughput of simulated flights flown by the batched MPC: the work of one rollout.

    python -m benchmarks.batched_flights --quick
    python -m benchmarks.batched_flights --flights 10 --samples 5000 --members 5 --hidden 250

Flies B flights at once (batched sim + batched planner, :func:`mbrl_jax.experiment.flights.fly`)
with an untrained ensemble and the takeoff ramp disabled (every step plans), and reports control
steps per second of the whole batch and plans per second. Prints JSON lines and a closing table.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from mbrl_jax.experiment.flights import fly, mpc_flight_policy
from mbrl_jax.models.dynamics import DynamicsSpec, Normalizer, make_dynamics
from mbrl_jax.planning.config import RandomShooterConfig
from mbrl_jax.planning.controller import make_policy
from sim.config import SimConfig
from sim.fast_env import make_env


def build(samples, members, hidden, horizon, hz=50.0, backend="xla", precision="float32"):
    """An endless flight (no termination), an untrained ensemble and its batched MPC policy."""
    cfg = SimConfig(max_time_s=1e6, liftoff_window_s=1e6, max_angle_deg=1e6,
                    room_size=[1e6, 1e6, 1e6])  # fmt: skip
    env = make_env(cfg, hz)
    model = make_dynamics(DynamicsSpec(num_members=members, hidden=(hidden, hidden)))
    params = model.init(jax.random.key(0))
    one = np.ones
    norm = Normalizer(one(9) * 0, one(9) * 10, one(4) * 30000, one(4) * 42000, one(9) * 0, one(9))
    policy = make_policy(
        model,
        params,
        norm,
        RandomShooterConfig(
            num_samples=samples, horizon=horizon, backend=backend, precision=precision
        ),
    )
    return env, policy, params, norm


def measure(env, policy, params, norm, flights, steps, chunk, repeats=3, devices=None):
    """``(best seconds, compile seconds, last trajectory)`` of flying ``steps`` planned steps."""
    fp = mpc_flight_policy(policy)
    no_ramp = np.zeros((0, 4), np.float32)
    t0 = time.perf_counter()
    ps = policy.init(flights, params, norm)
    fly(env, fp, ps, jax.random.key(1), flights, chunk, no_ramp, chunk=chunk, devices=devices)
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        ps = policy.init(flights, params, norm)
        t0 = time.perf_counter()
        traj = fly(env, fp, ps, jax.random.key(2 + r), flights, steps, no_ramp, chunk=chunk,
                   devices=devices)  # fmt: skip
        times.append(time.perf_counter() - t0)
    return min(times), compile_s, traj


def run(flights, samples, members, hidden, horizon, steps, chunk, repeats=3, **planner):
    env, policy, params, norm = build(samples, members, hidden, horizon, **planner)
    best, compile_s, traj = measure(env, policy, params, norm, flights, steps, chunk, repeats)
    n = int(np.asarray(traj.valid).sum())
    return {
        "impl": "mbrl_jax.fly",
        "device": jax.devices()[0].device_kind,
        "B": flights,
        "N": samples,
        "E": members,
        "hidden": hidden,
        "T": horizon,
        **planner,
        "steps": steps,
        "control_steps_per_s": steps / best,
        "flight_steps_per_s": n / best,
        "plans_per_s": n / best,
        "ms_per_step": 1000 * best / steps,
        "compile_s": compile_s,
    }


FULL = dict(flights=[10], samples=5000, members=5, hidden=250, steps=100)
QUICK = dict(flights=[2, 4], samples=200, members=2, hidden=64, steps=50)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes, under a minute on a CPU")
    ap.add_argument("--flights", type=int, nargs="+", help="batch sizes B (default 10)")
    ap.add_argument("--samples", type=int, help="candidates N (default 5000)")
    ap.add_argument("--members", type=int, help="ensemble members E (default 5)")
    ap.add_argument("--hidden", type=int, help="hidden width (default 250)")
    ap.add_argument("--horizon", type=int, default=12)
    ap.add_argument("--steps", type=int, help="control steps timed (default 100)")
    ap.add_argument("--chunk", type=int, default=25)
    ap.add_argument("--backend", default="xla", help="planner rollout: xla, pallas or auto")
    ap.add_argument("--precision", default="float32", help="float32, tf32 or bfloat16")
    a = ap.parse_args(argv)
    # --quick picks small sizes; a size given on the command line still wins
    sizes = QUICK if a.quick else FULL
    for name, value in sizes.items():
        if getattr(a, name) is None:
            setattr(a, name, value)
    rows = []
    for b in a.flights:
        r = run(
            b,
            a.samples,
            a.members,
            a.hidden,
            a.horizon,
            a.steps,
            a.chunk,
            backend=a.backend,
            precision=a.precision,
        )
        print(json.dumps(r), flush=True)
        rows.append(r)
    print(f"\n{'device':>12} {'B':>5} {'N':>6} {'E':>2} {'T':>3} {'ms/step':>8} {'steps/s':>9}")
    for r in rows:
        print(f"{r['device']:>12} {r['B']:>5} {r['N']:>6} {r['E']:>2} {r['T']:>3} "
              f"{r['ms_per_step']:>8.2f} {r['flight_steps_per_s']:>15.0f}")  # fmt: skip


if __name__ == "__main__":
    main()
