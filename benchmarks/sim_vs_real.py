"""One-step statistics of the simulated Crazyflie next to the real one (25 Hz).

Real: every flight of the authors' log (``benchmarks/data/``). The file holds no flight of
random actions only: in each of its 128 flights the rows without an MPC objective (``-1``) are
the 3-12 steps of the open-loop takeoff ramp, and the MPC flies the rest. Sim: flights of the
simulated Crazyflie at 25 Hz through its public API (``sim.fast_env.make_env``,
``mbrl_jax.experiment.flights.collect_random``: takeoff ramp, then per-step uniform PWMs on the
256 grid, ``planner.sigma`` around the hover PWM (``--controller random``, open loop) or around
the command of an attitude PD that holds roll, pitch and yaw rate (``--controller pd``, closed
loop like the real flights), with ``conf/sim/<--sim>.yaml`` and any ``--sim-set FIELD=VALUE``
overrides (nothing in ``sim/`` is edited). Sim rows that meet the floor, a wall or the ceiling
are left out (:func:`collision_rows`: the real log holds no impact), and yaw is unwrapped within
flights (:func:`unwrap_yaw`).

Per state dim (Euler angles as one-step deltas, rates and accelerations absolute, as the model
predicts them), for each source: ``std`` of the target, ``lag1`` autocorrelation of the logged
signal within flights, ``persist`` and ``ridge`` NRMSE (ridge on the model's 52 inputs, scored
out of fold over 4 by-flight folds), ``ridge_rmse`` the ridge residual in raw units, and the
ratio sim/real of that residual (``ratio``; the calibration target is 0.67-1.5). Each ``--seed``
seeds the sim flights and both sources' folds; with several, a summary of the ratios follows.

Usage::

    python -m benchmarks.sim_vs_real --seed 0 1 2 --controller pd
    python -m benchmarks.sim_vs_real --sim calibrated --seed 0 1 2 --controller pd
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


CONTROLLERS = ("random", "pd")
PD_GAINS = (50.0, 8.0, 10.0)  # kp PWM/deg, kd PWM/(deg/s), kd_yaw PWM/(deg/s): stable at 25 Hz


def sim_config(sets: list[str], sim: str = "crazyflie"):
    """``(SimConfig, composed config)`` of ``control=25hz sim=<sim>`` (a ``conf/sim/`` file)
    with ``FIELD=VALUE`` overrides."""
    from mbrl_jax.config import compose
    from sim.config import SimConfig

    cfg = compose(["control=25hz", f"sim={sim}"])
    fields = OmegaConf.to_container(cfg.sim, resolve=True)
    for s in sets:
        k, _, v = s.partition("=")
        if k not in fields:
            raise SystemExit(f"--sim-set {s!r}: SimConfig has no field '{k}'")
        fields[k] = _parse_value(v)
    return SimConfig(**fields), cfg


def sim_random_flights(
    sets: list[str], num_points: int, seed: int, controller: str = "random",
    gains: tuple[float, ...] = PD_GAINS, sigma: float | None = None, sim: str = "crazyflie",
) -> TransitionDataset:  # fmt: skip
    """``num_points`` simulated transitions at 25 Hz (takeoff ramp, then the controller).

    ``controller``: ``random`` (uniform PWMs in ``p_eq ± sigma``, open loop, the paper's initial
    data) or ``pd`` (the same perturbations around :class:`mbrl_jax.hardware.pd.AttitudePD` with
    ``gains = (kp, kd, kd_yaw)``: closed loop on roll, pitch and yaw rate, as the real flights'
    MPC is). ``sigma``: default ``planner.sigma``. ``sim``: the ``conf/sim/`` file.
    """
    from mbrl_jax.experiment import flights
    from sim.fast_env import make_env
    from sim.pwm import hover_pwm

    sim_cfg, cfg = sim_config(sets, sim)
    env = make_env(sim_cfg, HZ)
    sigma = float(cfg.planner.sigma) if sigma is None else float(sigma)
    p_eq = hover_pwm(sim_cfg)
    if controller == "random":
        policy = flights.random_flight_policy(p_eq, sigma)
    elif controller == "pd":
        policy = flights.pd_random_flight_policy(p_eq, sigma, *gains)
    else:
        raise SystemExit(f"controller {controller!r}: expected one of {CONTROLLERS}")
    key = jax.random.key(seed)
    ds, trajs = flights.collect_random(env, key, num_points, p_eq=p_eq, policy=policy)
    return ds.select(~collision_rows(ds, trajs, sim_cfg))


def collision_rows(
    ds: TransitionDataset, trajs: list, cfg, num_flights: int = 16, margin: float = 0.02
) -> np.ndarray:
    """``[n]`` bool: the rows of ``ds`` that meet the floor, a wall or the ceiling.

    After liftoff, from the first step that ends with a leg within ``margin`` (m) of the floor
    (:func:`sim.dynamics.leg_heights`; the episode rule checks contact only at the end of a
    step, and prefers the angle limit, so a flight that tips over on the floor may end on
    either) to the flight's end, and the last row of a flight that left the room. Their next
    states hold the impact (tens of m/s^2, yaw rates past 1000 deg/s); the real log holds none
    (the authors cut them: its largest |acceleration| is 14 m/s^2), so they are left out.

    Args:
      ds: :func:`mbrl_jax.experiment.flights.collect_random`'s rows, batch ``i`` holding flight
        ids ``i * num_flights + b``.
      trajs: its trajectories (``pos [T, B, 3]``, ``quat [T, B, 4]``: the pose after step t).
      cfg: the flights' ``SimConfig``.
    """
    from sim.constants import LEFT_ROOM
    from sim.dynamics import leg_heights, make_params, quat_to_mat

    params = make_params(cfg)
    cut = {}
    for i, t in enumerate(trajs):
        legs = leg_heights(np.asarray(t.pos), quat_to_mat(np.asarray(t.quat)), params)
        low = np.min(np.stack([np.asarray(z) for z in legs]), axis=0)  # [T, B] lowest leg
        touch = np.asarray(t.airborne) & (low < cfg.leg_radius + margin)
        touch = np.logical_or.accumulate(touch, axis=0)
        for b in range(touch.shape[1]):
            n = int(t.num_steps[b])
            first = np.flatnonzero(touch[:n, b])
            start = int(first[0]) if len(first) else n
            if int(t.reason[b]) == LEFT_ROOM:
                start = min(start, n - 1)
            cut[i * num_flights + b] = start
    fid, st = np.asarray(ds.flight_ids), np.asarray(ds.steps)
    return np.array([int(k) >= cut.get(int(f), 1 << 30) for f, k in zip(fid, st, strict=True)])


def unwrap_yaw(ds: TransitionDataset) -> TransitionDataset:
    """``ds`` with yaw continuous within each flight (``[n]`` rows, flight-major, no gaps inside
    a flight): the logged yaw wraps at +-180 deg, which puts a 360 deg jump into the history
    inputs of a flight that turns past it (simulated closed-loop flights do; the real ones, yaw
    -31..111 deg, never do)."""
    states, nxt = np.array(ds.states), np.array(ds.next_states)
    fid = np.asarray(ds.flight_ids)
    for f in np.unique(fid):
        i = np.flatnonzero(fid == f)
        y = np.unwrap(states[i, YAW], period=360.0)
        nxt[i, YAW] = y + (nxt[i, YAW] - states[i, YAW] + 180.0) % 360.0 - 180.0
        states[i, YAW] = y
    return ds._replace(states=states, next_states=nxt)


def statistics(ds: TransitionDataset, spec: DynamicsSpec, seed: int = 0) -> dict[str, np.ndarray]:
    """Per-dim ``std``, ``lag1``, ``persist``, ``ridge`` (NRMSE) and ``ridge_rmse`` of ``ds``
    (its yaw unwrapped within flights first, :func:`unwrap_yaw`)."""
    ds = unwrap_yaw(ds)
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


def _rounded(st: dict) -> dict:
    return {
        k: ({n: round(float(x), 4) for n, x in zip(STATE_NAMES, v, strict=True)}
            if isinstance(v, np.ndarray) else v)
        for k, v in st.items()
    }  # fmt: skip


def print_table(real: dict, sim: dict, ratio: np.ndarray, title: str) -> None:
    print(f"\n{title}")
    print(f"{'dim':<6}" + "".join(f"{h:>9}" for h in
          ("std r", "std s", "lag1 r", "lag1 s", "pers r", "pers s", "ridge r", "ridge s",
           "res r", "res s", "ratio")))  # fmt: skip
    for i, n in enumerate(STATE_NAMES):
        vals = [real["std"][i], sim["std"][i], real["lag1"][i], sim["lag1"][i],
                real["persist"][i], sim["persist"][i], real["ridge"][i], sim["ridge"][i],
                real["ridge_rmse"][i], sim["ridge_rmse"][i], ratio[i]]  # fmt: skip
        flag = "" if 0.67 <= ratio[i] <= 1.5 else "  <- outside 0.67-1.5"
        print(f"{n:<6}" + "".join(f"{v:9.3f}" for v in vals) + flag)


def main(argv=None) -> list[dict]:
    """Runs the comparison for every ``--seed``; returns one JSON line (dict) per seed."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sim-set", nargs="*", default=[], help="SimConfig FIELD=VALUE overrides")
    p.add_argument("--sim", default="crazyflie", help="conf/sim/ file (e.g. calibrated)")
    p.add_argument("--points", type=int, default=3000, help="simulated transitions")
    p.add_argument("--seed", type=int, nargs="+", default=[0],
                   help="sim flight seeds (each also seeds the ridge folds)")  # fmt: skip
    p.add_argument("--controller", choices=CONTROLLERS, default="random",
                   help="sim flights: open-loop random PWMs, or random PWMs around an attitude "
                        "PD (closed loop, like the real MPC flights)")  # fmt: skip
    p.add_argument("--pd-gains", type=float, nargs=3, default=list(PD_GAINS),
                   metavar=("KP", "KD", "KD_YAW"),
                   help="the PD's gains (--controller pd)")  # fmt: skip
    p.add_argument("--sigma", type=float, default=None,
                   help="random PWM half-width (default planner.sigma)")  # fmt: skip
    p.add_argument("--out", default=None, help="append the JSON lines to this file")
    args = p.parse_args(argv)
    spec = DynamicsSpec()
    lines, ratios, real_ds = [], [], real_flights()
    for seed in args.seed:
        real = statistics(real_ds, spec, seed)  # the seed picks the ridge folds
        sim_ds = sim_random_flights(args.sim_set, args.points, seed, args.controller,
                                    tuple(args.pd_gains), args.sigma, args.sim)  # fmt: skip
        sim = statistics(sim_ds, spec, seed)
        ratio = sim["ridge_rmse"] / real["ridge_rmse"]
        ratios.append(ratio)
        line = {"sim_file": args.sim, "sim_set": args.sim_set, "seed": seed,
                "controller": args.controller, "device": jax.devices()[0].device_kind}  # fmt: skip
        if args.controller == "pd":
            line["pd_gains"] = list(args.pd_gains)
        line["real"], line["sim"] = _rounded(real), _rounded(sim)
        line["ratio"] = {n: round(float(x), 3) for n, x in zip(STATE_NAMES, ratio, strict=True)}
        lines.append(line)
        print(json.dumps(line))
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(line) + "\n")
        print_table(real, sim, ratio,
                    f"25 Hz, seed {seed}: real (MPC) {real['flights']} flights / {real['rows']} "
                    f"inputs, sim ({args.controller}) {sim['flights']} / {sim['rows']}; "
                    f"sim={args.sim}, overrides {args.sim_set or 'none'}")  # fmt: skip
    if len(ratios) > 1:
        r = np.array(ratios)
        print(f"\nratio over seeds {args.seed}: mean (min-max)")
        for i, n in enumerate(STATE_NAMES):
            lo, hi = r[:, i].min(), r[:, i].max()
            flag = "" if 0.67 <= lo and hi <= 1.5 else "  <- outside 0.67-1.5"
            print(f"{n:<6}{r[:, i].mean():7.2f} ({lo:.2f}-{hi:.2f}){flag}")
    return lines


if __name__ == "__main__":
    main()
