"""How well the onboard velocity estimate (:mod:`sim.velocity`) tracks the true velocity.

Flies PD random-action flights from the floor with the default takeoff on a sim config (the
fast batched env) and compares, on airborne rows, the estimate ``vel_est`` (heading frame:
forward, left, up) with the true velocity over each step (the true pose's difference, turned
into its heading frame); also the climb rate that the height sensor's steps
give (``hover_height``'s vertical-rate term without ``vel_z``). Model-free; no timing.

    python -m benchmarks.velocity_estimate --flights 32 --gain 0.1

Prints one JSON line per axis and a short table.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from mbrl_jax.experiment.flights import fly, pd_random_flight_policy
from sim.config import SimConfig
from sim.episode import TakeoffProfile, takeoff_schedule
from sim.fast_env import make_env
from sim.pwm import hover_pwm
from sim.velocity import heading


def heading_velocity(pos, quat, hz: float) -> np.ndarray:
    """``[T-1, B, 3]`` the true velocity over each step in the heading frame of its end pose."""
    vw = (pos[1:] - pos[:-1]) * hz
    psi = heading(np.moveaxis(quat[1:], -1, 0), np)
    c, s = np.cos(psi), np.sin(psi)
    return np.stack(
        [c * vw[..., 0] + s * vw[..., 1], -s * vw[..., 0] + c * vw[..., 1], vw[..., 2]], -1
    )


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=32)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--hz", type=float, default=50.0)
    ap.add_argument("--sigma", type=float, default=2000.0, help="PWM spread around the PD")
    ap.add_argument("--gain", type=float, default=SimConfig().vel_est_gain)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cfg = SimConfig(vel_est_gain=args.gain)
    env = make_env(cfg, args.hz)
    p_eq = hover_pwm(cfg)
    takeoff = takeoff_schedule(TakeoffProfile(), p_eq, args.hz)
    tr = fly(env, pd_random_flight_policy(p_eq, args.sigma), None, jax.random.key(args.seed),
             args.flights, args.steps, takeoff)  # fmt: skip
    truth = heading_velocity(tr.pos, tr.quat, args.hz)[:-1]  # over step t: ends at obs_{t+1}
    est = tr.vel_est[2:]  # the estimate read at obs_{t+1}
    rows = tr.valid[2:] & tr.airborne[2:]
    zsteps = np.diff(tr.zrange, axis=0)[1:] * args.hz
    out = []
    for i, axis in enumerate(("forward", "left", "up")):
        e, t = est[rows][:, i], truth[rows][:, i]
        r = {"bench": "velocity_estimate", "axis": axis, "rows": int(rows.sum()),
             "true_std": float(t.std()), "rmse": float(np.sqrt(np.mean((e - t) ** 2))),
             "corr": float(np.corrcoef(e, t)[0, 1]), "gain": args.gain}  # fmt: skip
        if axis == "up":
            r["height_steps_rmse"] = float(np.sqrt(np.mean((zsteps[rows] - t) ** 2)))
        out.append(r)
        print(json.dumps(r))
    print(f"{'axis':>8} {'rows':>6} {'true std':>9} {'rmse':>7} {'corr':>6}  (m/s)")
    for r in out:
        print(
            f"{r['axis']:>8} {r['rows']:>6} {r['true_std']:9.3f} {r['rmse']:7.3f} {r['corr']:6.3f}"
        )
    print(f"climb rate from the height's steps: rmse {out[2]['height_steps_rmse']:.3f} m/s")
    return out


if __name__ == "__main__":
    main()
