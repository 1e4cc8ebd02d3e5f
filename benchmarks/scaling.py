"""Scaling of batched simulated flights with MPC over the GPUs of one host (issue 7).

    python benchmarks/scaling.py          # B=1024 flights, N=1000, E=5 on 1, 2, 4, 8 devices
    python benchmarks/scaling.py --quick          # small, for a CPU
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/scaling.py --quick

For each device count k (1, 2, 4, 8 up to what the host has) it flies B flights at once with the
batched sim and batched planner sharded over the first k devices
(:mod:`mbrl_jax.experiment.sharding`), and reports flight steps per second (one flight step = one
plan + one control step of the sim) and efficiency relative to one device:
``eff(k) = rate(k) / (k * rate(1))``. JSON lines with device names, then a table.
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


def build(samples, members, hidden, horizon, hz=50.0):
    cfg = SimConfig(max_time_s=1e6, max_angle_deg=1e6, room_size=[1e6, 1e6, 1e6])
    env = make_env(cfg, hz)
    model = make_dynamics(DynamicsSpec(num_members=members, hidden=(hidden, hidden)))
    params = model.init(jax.random.key(0))
    o = np.ones
    norm = Normalizer(o(9) * 0, o(9) * 10, o(4) * 30000, o(4) * 42000, o(9) * 0, o(9))
    policy = make_policy(
        model, params, norm, RandomShooterConfig(num_samples=samples, horizon=horizon)
    )
    return env, policy, params, norm


def measure(env, policy, params, norm, flights, devices, steps, chunk, repeats=2):
    fp = mpc_flight_policy(policy)
    ramp = np.zeros((0, 4), np.float32)
    fly(env, fp, policy.init(flights, params, norm), jax.random.key(1), flights, chunk, ramp,
        chunk=chunk, devices=devices)  # fmt: skip
    best = float("inf")
    for r in range(repeats):
        ps = policy.init(flights, params, norm)
        t0 = time.perf_counter()
        fly(env, fp, ps, jax.random.key(2 + r), flights, steps, ramp, chunk=chunk, devices=devices)
        best = min(best, time.perf_counter() - t0)
    return flights * steps / best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--flights", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--members", type=int, default=5)
    ap.add_argument("--hidden", type=int, default=250)
    ap.add_argument("--horizon", type=int, default=12)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--chunk", type=int, default=25)
    a = ap.parse_args(argv)
    if a.quick:
        a.flights, a.samples, a.members, a.hidden, a.horizon, a.steps, a.chunk = (
            16,
            64,
            2,
            32,
            6,
            20,
            10,
        )
    devices = jax.devices()
    counts = [k for k in (1, 2, 4, 8) if k <= len(devices) and a.flights % k == 0]
    env, policy, params, norm = build(a.samples, a.members, a.hidden, a.horizon)
    rows, base = [], None
    for k in counts:
        rate = measure(env, policy, params, norm, a.flights, devices[:k], a.steps, a.chunk)
        base = rate if base is None else base
        row = {
            "bench": "scaling", "device": devices[0].device_kind, "num_devices": k,
            "B": a.flights, "N": a.samples, "E": a.members, "hidden": a.hidden, "T": a.horizon,
            "flight_steps_per_s": rate, "plans_per_s": rate, "efficiency": rate / (k * base),
        }  # fmt: skip
        print(json.dumps(row), flush=True)
        rows.append(row)
    print(f"\n{'device':>22} {'k':>2} {'B':>6} {'N':>5} {'flight steps/s':>15} {'efficiency':>10}")
    for r in rows:
        print(f"{r['device']:>22} {r['num_devices']:>2} {r['B']:>6} {r['N']:>5} "
              f"{r['flight_steps_per_s']:>15.0f} {r['efficiency']:>10.0%}")  # fmt: skip


if __name__ == "__main__":
    main()
