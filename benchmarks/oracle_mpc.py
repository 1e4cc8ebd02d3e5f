"""Oracle MPC: the project's random shooter scored by the TRUE simulator instead of a learned model.

A diagnostic of the central claim "the learned MPC hovers": if the same planner (the random
shooter's candidate sampling, horizon and cost) cannot hover when every candidate is rolled
through the simulator itself, the failure is the planner/cost/actuation, not the model.

Every closed-loop step clones each flight's true :class:`sim.fast_env.EnvState` (a pytree: body
state, motor lag, command queue, observation pipe, sensor filters and its noise key) and rolls
each of the N candidates of the project's planner (``--planner``: the random shooter's constant
PWMs over the horizon by default, or CEM/MPPI sequences) through
``env.step`` for T steps (``vmap`` over candidates and flights, ``lax.scan`` over the horizon).
The cost is the project's (:func:`mbrl_jax.planning.costs.make_cost`) on what a model would
predict, the simulated observations (``--score obs``: the delayed, noisy, quantised log block and
the height sensor) or on the true state (``--score true``: body rates, Euler angles and the
noise-free slant range). A candidate whose simulated flight ends (angle limit, crash, room)
before the horizon adds ``--done-penalty`` per remaining step: the frozen state of a landed
body would otherwise look like a level hover.

Flights start on the floor with the project's takeoff (``sim.episode.TakeoffProfile`` of the
planner's ``p_eq``), as :func:`mbrl_jax.experiment.flights.fly` flies them; the table reads the
true state of the sim (airborne time, reasons, RMS pitch & roll and height while airborne).

    python -m benchmarks.oracle_mpc --flights 5 --num-samples 400 --horizon 12
    python -m benchmarks.oracle_mpc --cost hover_height --sim obs_latency_s=0 cmd_delay_s=0
    python -m benchmarks.oracle_mpc --cost hover_height --planner mppi --num-samples 300 \
        --rate-weight 0.1 --flights 3     # the configuration that reached the 10 s cap
    python -m benchmarks.oracle_mpc --cost hover_height --planner mppi --num-samples 300 \
        --rate-weight 0.1 --height-weight 5000 --vz-weight 500 --lookahead 0 0.4   # per value

Prints one JSON line per configuration, then a short table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.experiment.flights import FlightPolicy, Trajectory, fly
from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.planning.config import PLANNER_CONFIGS, CostConfig
from mbrl_jax.planning.costs import make_cost
from mbrl_jax.planning.registry import make_planner
from sim import constants
from sim import dynamics as dyn
from sim.config import SimConfig
from sim.episode import TakeoffProfile, episode_steps, rest_height, takeoff_schedule
from sim.fast_env import EnvState, make_env
from sim.flow import flow_counts
from sim.sensors import DEG, log_euler
from sim.zranger import slant_range


def state_vector(s: EnvState, score: str, cfg: SimConfig, flow: bool = False) -> jax.Array:
    """``[..., 10]`` the cost's input for env state ``s``: the 9 logged dims and the height
    (``[..., 12]`` with ``flow``: then the optical flow ``flow_x``, ``flow_y``).

    ``obs``: what the log block delivers and the sensors read; ``true``: body rates (deg/s),
    Euler angles (deg, in the log's signs: :func:`sim.sensors.log_euler`, pitch positive nose
    up), the noise-free slant range (m) and flow (counts) of the true state.
    """
    if score == "obs":
        extra = [s.zrange[..., None]] + [s.flow] * flow
        return jnp.concatenate([s.obs, *extra], axis=-1)
    rpy = log_euler(s.quat.reshape(-1, 4)).reshape(s.quat.shape[:-1] + (3,))
    r22 = jax.vmap(lambda q: dyn.quat_to_mat(q)[2, 2])(s.quat.reshape(-1, 4))
    r22 = r22.reshape(s.quat.shape[:-1])
    h = slant_range(s.pos[..., 2], r22, cfg)
    zeros = jnp.zeros(s.pos.shape[:-1] + (3,))
    out = jnp.concatenate([s.omega * DEG, rpy, zeros, h[..., None]], axis=-1)
    if not flow:
        return out
    q, v, w = (x.reshape(-1, x.shape[-1]) for x in (s.quat, s.vel, s.omega))
    counts = partial(flow_counts, cfg=dataclasses.replace(cfg, flow_noise_px=0.0))
    f = jax.vmap(counts)(s.pos.reshape(-1, 3)[:, 2], v, q, w, jnp.zeros((q.shape[0], 2)))
    return jnp.concatenate([out, f.reshape(s.quat.shape[:-1] + (2,))], axis=-1)


def make_oracle_score(env, horizon: int, cost, score: str, done_penalty: float,
                      vel_weight: float = 0.0, acc_weight: float = 0.0,
                      flow: bool = False):  # fmt: skip
    """``score(state, actions [N, T | 1, A], key) -> [N]``: each candidate's cost when rolled
    through ``env.step`` from ONE world's true ``state`` (a ``[N, 1, A]`` block is constant).

    ``vel_weight``: a diagnostic term no logged state allows, ``w |v_xy|²`` (m/s) of the true
    horizontal velocity: how the oracle does when the cost can see drift. ``acc_weight``:
    ``w (ax² + ay²)`` of the scored state's body-frame specific force (m/s², logged: rotor drag
    makes it a drift signal). ``flow``: the scored state carries the optical flow (a cost
    with ``flow_weight`` reads it).
    """

    def roll(s0: EnvState, seq):
        def body(c, t):
            s, prev_x, acc = c
            pwm = seq[jnp.minimum(t, seq.shape[0] - 1)]
            s2 = env.step(s, pwm)
            x = state_vector(s2, score, env.cfg, flow)
            ended = s2.done & (s2.reason != constants.TIME_CAP)
            stage = cost.stage(x, pwm) + vel_weight * jnp.sum(s2.vel[:2] ** 2)
            stage = stage + acc_weight * jnp.sum(x[6:8] ** 2)
            if cost.transition is not None:
                stage = stage + cost.transition(prev_x, x)
            return (s2, x, acc + stage + done_penalty * ended), None

        x0 = state_vector(s0, score, env.cfg, flow)
        init = (s0, x0, jnp.zeros(()))
        (s, x, acc), _ = jax.lax.scan(body, init, jnp.arange(horizon))
        return acc + cost.terminal(x)

    def score_fn(s: EnvState, actions, key):
        del key  # the sim's noise is the world's own (its key and step count)
        costs = jax.vmap(roll, in_axes=(None, 0))(s, actions)
        return jnp.nan_to_num(costs, nan=jnp.inf)

    return score_fn


def fly_oracle(env, planner, takeoff, key, num_flights: int, max_steps: int, chunk: int = 25):
    """Flies ``num_flights`` flights (takeoff, then ``planner`` over the oracle score) until all
    are done, with the project's flight runner (:func:`mbrl_jax.experiment.flights.fly`: the
    planner observes each flight's whole env state); a :class:`Trajectory` (step-major)."""
    v_plan = jax.vmap(planner.plan)

    def step(ps, s, key):
        ps, res = v_plan(ps, s, jax.random.split(key, num_flights))
        return ps, res.action

    policy = FlightPolicy(step=step, record=lambda ps, s, pwm: ps, observe=lambda s: s)
    ps = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_flights,) + x.shape), planner.init())
    return fly(env, policy, ps, key, num_flights, max_steps, takeoff, chunk=chunk)


def summarize(traj: Trajectory, cfg: SimConfig, target_height: float) -> dict:
    """Airborne time, reasons and the true attitude and height while airborne."""
    air = np.asarray(traj.airborne)
    quat = np.asarray(traj.quat)  # pose after step t; airborne flag of obs_t: close enough
    rpy = np.asarray(jax.vmap(dyn.euler_from_quat)(jnp.asarray(quat.reshape(-1, 4))))
    rpy = rpy.reshape(quat.shape[:-1] + (3,)) * DEG
    roll, pitch = rpy[..., 0][air], rpy[..., 1][air]
    h = np.asarray(traj.height)[air]
    xy = np.linalg.norm(np.asarray(traj.pos)[..., :2], axis=-1)[air]
    z_sensor = h + rest_height(cfg) + cfg.leg_z + cfg.leg_radius  # level-body slant range
    ft = np.asarray(traj.flight_time)
    reasons = [constants.REASONS[int(r)] for r in np.asarray(traj.reason)]
    counts = {r: reasons.count(r) for r in sorted(set(reasons))}
    return dict(
        flight_s=[round(float(x), 2) for x in ft],
        mean_flight_s=float(ft.mean()),
        at_cap=float(np.mean(np.asarray(traj.reason) == constants.TIME_CAP)),
        reasons=counts,
        rms_pitch_deg=float(np.sqrt(np.mean(pitch**2))) if pitch.size else float("nan"),
        rms_roll_deg=float(np.sqrt(np.mean(roll**2))) if roll.size else float("nan"),
        mean_height_m=float(h.mean()) if h.size else float("nan"),
        max_xy_m=float(xy.max()) if xy.size else float("nan"),
        mean_abs_h_err_m=float(np.abs(z_sensor - target_height).mean()) if h.size else float("nan"),
    )


def parse_sim(overrides: list[str]) -> SimConfig:
    """``SimConfig`` with ``name=value`` overrides (numbers, bools, ``a,b,c`` tuples)."""
    cfg = SimConfig()
    kw = {}
    for o in overrides:
        name, _, val = o.partition("=")
        if not hasattr(cfg, name):
            raise SystemExit(f"--sim {o}: SimConfig has no field {name!r}")
        old = getattr(cfg, name)
        if isinstance(old, bool):
            kw[name] = val.lower() in ("1", "true")
        elif isinstance(old, tuple | list):
            kw[name] = type(old)(float(v) for v in val.split(","))
        else:
            kw[name] = type(old)(val)
    return dataclasses.replace(cfg, **kw)


def run_one(args, n: int, horizon: int, hz: float, cost_name: str, lookahead: float) -> dict:
    sim_cfg = parse_sim(args.sim)
    env = make_env(sim_cfg, hz)
    sigma = {} if args.sigma is None else {"sigma": args.sigma}
    pc = PLANNER_CONFIGS[args.planner](num_samples=n, horizon=horizon, **sigma)
    p_eq = np.asarray(pc.p_eq, np.float32)
    cost_cfg = CostConfig(name=cost_name, control_hz=hz, target_height=args.target_height,
                          rate_weight=args.rate_weight, height_weight=args.height_weight,
                          vz_weight=args.vz_weight, flow_weight=args.flow_weight,
                          height_lookahead_s=lookahead)  # fmt: skip
    flow = bool(args.flow_weight)
    channels = ("zrange", "flow_x", "flow_y") if flow else ("zrange",)
    cost = make_cost(cost_cfg, DynamicsSpec(extra_channels=channels, state_dim=9 + len(channels)))
    planner = make_planner(
        pc,
        make_oracle_score(
            env,
            horizon,
            cost,
            args.score,
            args.done_penalty,
            args.vel_weight,
            args.acc_weight,
            flow,
        ),
    )
    takeoff = takeoff_schedule(TakeoffProfile(), p_eq, hz)
    max_steps = min(episode_steps(sim_cfg, hz), int(math.ceil(args.max_s * hz)))
    chunk = max(1, int(round(0.5 * hz)))
    t0 = time.perf_counter()
    traj = fly_oracle(env, planner, takeoff, jax.random.PRNGKey(args.seed), args.flights,
                      max_steps, chunk)  # fmt: skip
    wall = time.perf_counter() - t0
    row = dict(bench="oracle_mpc", planner=args.planner, N=n, T=horizon, hz=hz)
    row.update(cost=cost_name, score=args.score, sigma=pc.sigma, rate_weight=args.rate_weight)
    row.update(
        height_weight=args.height_weight, vz_weight=args.vz_weight, vel_weight=args.vel_weight
    )
    row.update(lookahead_s=lookahead)
    row.update(sim=args.sim, flights=args.flights, device=jax.devices()[0].device_kind)
    row.update(acc_weight=args.acc_weight, flow_weight=args.flow_weight, wall_s=round(wall, 1))
    row.update(summarize(traj, sim_cfg, args.target_height))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=int, default=5)
    ap.add_argument("--num-samples", type=int, nargs="+", default=[400])
    ap.add_argument("--horizon", type=int, nargs="+", default=[12])
    ap.add_argument("--hz", type=float, nargs="+", default=[50.0])
    ap.add_argument("--cost", nargs="+", default=["hover"], choices=["hover", "hover_height"])
    ap.add_argument("--score", default="obs", choices=["obs", "true"])
    ap.add_argument("--planner", default="random_shooter", choices=sorted(PLANNER_CONFIGS))
    ap.add_argument("--sigma", type=float, default=None, help="default: the planner's")
    ap.add_argument("--rate-weight", type=float, default=1.0)
    ap.add_argument("--vel-weight", type=float, default=0.0, help="true |v_xy|^2 (diagnostic)")
    ap.add_argument("--acc-weight", type=float, default=0.0, help="logged ax^2 + ay^2")
    ap.add_argument("--flow-weight", type=float, default=0.0, help="flow drift, per (m/s)^2")
    ap.add_argument("--height-weight", type=float, default=CostConfig.height_weight)
    ap.add_argument("--vz-weight", type=float, default=CostConfig.vz_weight)
    ap.add_argument("--target-height", type=float, default=0.5)
    ap.add_argument("--lookahead", type=float, nargs="+", default=[0.0],
                    help="cost.height_lookahead_s (s), one run per value")  # fmt: skip
    ap.add_argument("--done-penalty", type=float, default=1e5)
    ap.add_argument("--max-s", type=float, default=11.0, help="cap on simulated seconds")
    ap.add_argument("--sim", nargs="*", default=[], help="SimConfig overrides name=value")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = []
    for cost_name in args.cost:
        for hz in args.hz:
            for horizon in args.horizon:
                for n in args.num_samples:
                    for la in args.lookahead:
                        row = run_one(args, n, horizon, hz, cost_name, la)
                        print(json.dumps(row), flush=True)
                        rows.append(row)
    head = ("planner", "sigma", "w_rate", "w_h", "tau", "cost", "Hz", "T", "N", "mean s", "cap",
            "pitch", "roll", "h m", "|h-h*|", "xy max", "reasons")  # fmt: skip
    print("\n" + " | ".join(head))
    for r in rows:
        cells = (r["planner"], f"{r['sigma']:.0f}", f"{r['rate_weight']:g}",
                 f"{r['height_weight']:g}", f"{r['lookahead_s']:g}", r["cost"],
                 f"{r['hz']:.0f}", r["T"], r["N"], f"{r['mean_flight_s']:.2f}",
                 f"{r['at_cap']:.0%}", f"{r['rms_pitch_deg']:.1f}", f"{r['rms_roll_deg']:.1f}",
                 f"{r['mean_height_m']:.2f}", f"{r['mean_abs_h_err_m']:.2f}",
                 f"{r['max_xy_m']:.2f}", r["reasons"])  # fmt: skip
        print(" | ".join(str(c) for c in cells))


if __name__ == "__main__":
    main()
