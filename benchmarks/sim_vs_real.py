"""One-step statistics of the simulated Crazyflie next to the real one (random actions, 25 Hz).

Real: every flight of the authors' log (``benchmarks/data/``). The file holds no flight of
random actions only: in each of its 128 flights the rows without an MPC objective (``-1``) are
the 3-12 steps of the open-loop takeoff ramp, and the MPC flies the rest. Sim: random-action flights
of the simulated Crazyflie at 25 Hz through its public API (``sim.fast_env.make_env``,
``mbrl_jax.experiment.flights.collect_random``: takeoff ramp, then per-step uniform PWMs on the
256 grid, ``planner.sigma`` around the hover PWM), with ``conf/sim/crazyflie.yaml`` and any
``--sim-set FIELD=VALUE`` overrides (nothing in ``sim/`` is edited).

Per state dim (Euler angles as one-step deltas, rates and accelerations absolute, as the model
predicts them), for each source: ``std`` of the target, ``lag1`` autocorrelation of the logged
signal within flights, ``persist`` and ``ridge`` NRMSE (ridge on the model's 52 inputs, scored
out of fold over 4 by-flight folds), ``ridge_rmse`` the ridge residual in raw units, and the
ratio sim/real of that residual (``ratio``; the calibration target is 0.67-1.5).

Usage::

    python -m benchmarks.sim_vs_real
    python -m benchmarks.sim_vs_real --sim-set accel_vibration=1.2 gyro_vibration_dps=3.0
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np
from omegaconf import OmegaConf

from benchmarks.real_data import DATA, _parse_value, fit_ridge
from mbrl_jax.data.dataset import STATE_NAMES, YAW, TransitionDataset
from mbrl_jax.data.dynamicslearn import import_csv
from mbrl_jax.data.history import stack_history
from mbrl_jax.models.dynamics import DynamicsSpec, raw_targets

HZ = 25.0


def real_flights(path: str = DATA) -> TransitionDataset:
    return import_csv(path)[0]


def sim_random_flights(sets: list[str], num_points: int, seed: int) -> TransitionDataset:
    from mbrl_jax.config import compose
    from mbrl_jax.experiment.flights import collect_random
    from sim.config import SimConfig
    from sim.fast_env import make_env

    cfg = compose(["control=25hz"])
    fields = OmegaConf.to_container(cfg.sim, resolve=True)
    for s in sets:
        k, _, v = s.partition("=")
        if k not in fields:
            raise SystemExit(f"--sim-set {s!r}: SimConfig has no field '{k}'")
        fields[k] = _parse_value(v)
    env = make_env(SimConfig(**fields), HZ)
    ds, _ = collect_random(env, jax.random.key(seed), num_points, sigma=float(cfg.planner.sigma))
    return ds


def statistics(ds: TransitionDataset, spec: DynamicsSpec, seed: int = 0) -> dict[str, np.ndarray]:
    """Per-dim ``std``, ``lag1``, ``persist``, ``ridge`` (NRMSE) and ``ridge_rmse`` of ``ds``."""
    st = stack_history(ds, spec.history)
    flights = ds.flight_ids[st.rows]
    s0 = st.states[:, 0]
    t = np.array(raw_targets(spec, s0, st.next_states))
    t[:, YAW] = (t[:, YAW] + 180.0) % 360.0 - 180.0
    std = t.std(0)
    persist_t = np.asarray(raw_targets(spec, s0, s0))
    persist = np.sqrt(((persist_t - t) ** 2).mean(0)) / std
    pred = np.zeros_like(t)
    ids = np.random.default_rng(seed).permutation(np.unique(flights))
    for fold in np.array_split(ids, 4):
        va = np.isin(flights, fold)
        tr = type(st)(*(np.asarray(f)[~va] for f in st))
        predict, _ = fit_ridge(spec, tr, flights[~va], seed)
        nxt = predict(st.states[va], st.actions[va])
        pred[va] = np.array(raw_targets(spec, s0[va], nxt))
    err = pred - t
    err[:, YAW] = (err[:, YAW] + 180.0) % 360.0 - 180.0
    ridge_rmse = np.sqrt((err**2).mean(0))
    a, b = ds.states, ds.next_states  # lag-1 of the logged signal, pairs inside a flight
    lag1 = np.array([np.corrcoef(a[:, i], b[:, i])[0, 1] for i in range(9)])
    return {
        "std": std,
        "lag1": lag1,
        "persist": persist,
        "ridge": ridge_rmse / std,
        "ridge_rmse": ridge_rmse,
        "rows": len(st.rows),
        "flights": ds.num_flights,
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sim-set", nargs="*", default=[], help="SimConfig FIELD=VALUE overrides")
    p.add_argument("--points", type=int, default=3000, help="simulated transitions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="append the JSON line to this file")
    args = p.parse_args(argv)
    spec = DynamicsSpec()
    real = statistics(real_flights(), spec, args.seed)
    sim = statistics(sim_random_flights(args.sim_set, args.points, args.seed), spec, args.seed)
    ratio = sim["ridge_rmse"] / real["ridge_rmse"]
    line = {"sim_set": args.sim_set, "device": jax.devices()[0].device_kind}
    for src, st in (("real", real), ("sim", sim)):
        line[src] = {
            k: ({n: round(float(x), 4) for n, x in zip(STATE_NAMES, v, strict=True)}
                if isinstance(v, np.ndarray) else v)
            for k, v in st.items()
        }  # fmt: skip
    line["ratio"] = {n: round(float(x), 3) for n, x in zip(STATE_NAMES, ratio, strict=True)}
    print(json.dumps(line))
    if args.out:
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")
    print(
        f"\n25 Hz: real (MPC) {real['flights']} flights / {real['rows']} inputs, sim (random "
        f"actions) {sim['flights']} / {sim['rows']}; overrides {args.sim_set or 'none'}"
    )
    print(f"{'dim':<6}" + "".join(f"{h:>9}" for h in
          ("std r", "std s", "lag1 r", "lag1 s", "pers r", "pers s", "ridge r", "ridge s",
           "res r", "res s", "ratio")))  # fmt: skip
    for i, n in enumerate(STATE_NAMES):
        vals = [real["std"][i], sim["std"][i], real["lag1"][i], sim["lag1"][i],
                real["persist"][i], sim["persist"][i], real["ridge"][i], sim["ridge"][i],
                real["ridge_rmse"][i], sim["ridge_rmse"][i], ratio[i]]  # fmt: skip
        flag = "" if 0.67 <= ratio[i] <= 1.5 else "  <- outside 0.67-1.5"
        print(f"{n:<6}" + "".join(f"{v:9.3f}" for v in vals) + flag)
    return line


if __name__ == "__main__":
    main()
