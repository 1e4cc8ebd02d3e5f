"""Why the learned MPC tips over: the model's error on the states the planner meets, and levers.

Model-quality and flight numbers only (no timing). Input: a run directory of ``scripts/learn.py``
(``dataset.npz``, ``flights.csv``, ``checkpoints/<r>``), e.g. of ``experiment=hover_height``.

``error`` (default): for each MPC rollout ``r >= 1`` the checkpoint the planner flew (trained
after rollout ``r - 1``) predicts the flights of rollout ``r`` open loop under the logged PWMs,
each ensemble member its own trajectory (the planner's ``mean`` propagation), from every step
with a full history: RMSE of roll, pitch, wx, wy and the height after 1 and ``--horizon`` steps,
by phase (``handover``: the first 5 closed-loop steps; ``mpc_1s``: the rest of the first second;
``random``: held-out random-action flights, flown here). Also: how much the model under- or
over-states the tilt after ``T`` steps (mean ``|pred| - |true|`` of pitch and roll), the members'
spread against their error, and the run's cost of the predicted windows against the realised
ones (an optimistic model predicts far less cost than the flight then pays).

``--levers NAME=OVERRIDES ...``: retrain on the data of rollouts ``0..r-1`` with each variant's
hydra overrides (``;``-separated, e.g. ``"ep300=train.epochs=300"``) and score it on rollout
``r``'s flights as above; with ``--fly F`` the variant (trained on all the run's data) also flies
``F`` MPC flights from the floor and the table reports their airborne time, read from the
simulator's true state. ``--refly R --fly F`` flies ``F`` flights with the run's checkpoint
``R`` as it is (``--overrides`` may change the sim, cost or planner): airborne time, the true
attitude, how far and fast the body drifted and each flight's mean true and logged tilt.

    python -m benchmarks.model_error /tmp/run --overrides experiment=hover_height
    python -m benchmarks.model_error /tmp/run --rollout 3 --fly 5 \
        --levers base= ep300=train.epochs=300 "big=model.hidden=[250,250]"
    python -m benchmarks.model_error /tmp/run --refly 5 --fly 5 --overrides \
        experiment=hover_height sim.thrust_scale_std=0

Prints one JSON line per (model, phase), then a short table.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import config as C
from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.data.history import next_state_channels, stack_history
from mbrl_jax.experiment.flights import (
    fly,
    mpc_flight_policy,
    random_flight_policy,
    trajectory_to_dataset,
)
from mbrl_jax.models.dynamics import make_dynamics
from mbrl_jax.planning.base import p_eq_array
from mbrl_jax.planning.controller import make_policy
from mbrl_jax.planning.costs import flow_speed, make_cost, trajectory_cost
from mbrl_jax.training import dynamics_spec, fit
from mbrl_jax.training.checkpoint import CheckpointManager
from sim import constants
from sim.episode import episode_steps, takeoff_gains, takeoff_schedule
from sim.fast_env import make_env

DIMS = {"roll": 3, "pitch": 4, "wx": 0, "wy": 1}


def _member_open_loop(model):
    """jit: ``(params, norm, s_hist [H,S'], a_hist [H,A], future [T-1,A]) -> [E, T, S]``."""
    e, s = model.spec.num_members, model.spec.state_dim

    def run(params, norm, sh, ah, fut):
        extra = sh[0, s:]
        sh = jnp.broadcast_to(sh, (e,) + sh.shape)
        ah = jnp.broadcast_to(ah, (e,) + ah.shape)

        def body(c, a_next):
            sh, ah = c
            mean, _ = model.predict(params, norm, sh, ah, per_member=True)  # [E, S]
            s_in = jnp.concatenate([mean, jnp.broadcast_to(extra, (e, extra.shape[0]))], -1)
            sh = jnp.concatenate([s_in[:, None], sh[:, :-1]], axis=1)
            ah = jnp.concatenate([jnp.broadcast_to(a_next, (e, 1, a_next.shape[0])), ah[:, :-1]], 1)
            return (sh, ah), mean

        pad = jnp.concatenate([fut, fut[-1:]], axis=0)
        _, traj = jax.lax.scan(body, (sh, ah), pad)
        return jnp.swapaxes(traj, 0, 1)  # [E, T, S]

    return jax.jit(run)


def windows(ds, spec, horizon: int, takeoff_steps: int):
    """Start rows (full history, ``horizon`` steps of the same flight ahead, closed loop)."""
    st = stack_history(ds, spec.history, spec.extra_channels)
    target = next_state_channels(ds, spec.predicted_channels)
    out = []
    for i, row in enumerate(st.rows):
        end = row + horizon
        if end > len(ds) or ds.steps[row] < takeoff_steps:
            continue
        fid = ds.flight_ids[row]
        if not (
            np.all(ds.flight_ids[row:end] == fid)
            and ds.steps[end - 1] - ds.steps[row] == horizon - 1
        ):
            continue
        if not np.all(np.isfinite(target[row:end])):
            continue
        out.append((i, row, int(ds.steps[row]) - takeoff_steps))
    return st, target, out


def flow_skill(pred, true, fk, hk, k_flow: float) -> dict:
    """The optical flow's errors (counts, both axes pooled) after 1 and ``T`` steps against the
    spread of the truth, and the same for the drift speed the cost reads from it,
    ``v = zrange (flow / k + rotation)`` (:func:`mbrl_jax.planning.costs.make_hover_height_cost`);
    ``pred`` ``[W, E, T, S]``, ``true`` ``[W, 1, T, S]``. A ratio near 1: no skill."""

    def speed(x):
        return np.stack(flow_speed(x, fk, hk, k_flow), axis=-1)

    f_err = pred[..., fk] - true[..., fk]
    v_err, v_true = speed(pred) - speed(true), speed(true)
    out = {}
    for t, tag in ((0, "1"), (-1, "T")):
        out[f"flow_rmse_{tag}"] = float(np.sqrt(np.mean(f_err[:, :, t] ** 2)))
        out[f"flow_true_std_{tag}"] = float(np.std(true[:, :, t][..., fk]))
        out[f"v_rmse_{tag}"] = float(np.sqrt(np.mean(v_err[:, :, t] ** 2)))
        out[f"v_true_std_{tag}"] = float(np.std(v_true[:, :, t]))
    return out


def score(model, params, norm, ds, cost, horizon, takeoff_steps, phases,
          k_flow: float = 4.883) -> dict[str, dict]:  # fmt: skip
    """Per phase: open-loop errors of each member's trajectory and the predicted/realised cost
    (and, for a model with the optical flow, :func:`flow_skill`; ``k_flow``: its counts a frame
    per rad/s, ``cost.flow_counts_per_rad``)."""
    spec = model.spec
    run = _member_open_loop(model)
    st, target, wins = windows(ds, spec, horizon, takeoff_steps)
    hk = spec.channel_index("zrange") if "zrange" in spec.predicted_channels else None
    fk = [spec.channel_index(c) for c in ("flow_x", "flow_y") if c in spec.predicted_channels]
    vk = [spec.channel_index(c) for c in ("vel_x", "vel_y") if c in spec.predicted_channels]
    acc: dict[str, list] = {p: [] for p in phases}
    for i, row, k in wins:
        phase = next((p for p, (lo, hi) in phases.items() if lo <= k < hi), None)
        if phase is None:
            continue
        pred = np.asarray(run(params, norm, jnp.asarray(st.states[i]), jnp.asarray(st.actions[i]),
                              jnp.asarray(ds.actions[row + 1 : row + horizon])))  # fmt: skip
        true = target[row : row + horizon]
        acts = ds.actions[row : row + horizon]
        s0 = st.states[i][0, : spec.state_dim]
        s0e = jnp.broadcast_to(s0, pred[:, 0].shape)
        c_pred = np.asarray(trajectory_cost(cost, jnp.asarray(pred), jnp.asarray(acts), s0e)).mean()
        c_true = float(trajectory_cost(cost, jnp.asarray(true), jnp.asarray(acts), jnp.asarray(s0)))
        acc[phase].append((pred, true, c_pred, c_true, hk))
    out = {}
    for phase, items in acc.items():
        if not items:
            continue
        pred = np.stack([x[0] for x in items])  # [W, E, T, S]
        true = np.stack([x[1] for x in items])[:, None]  # [W, 1, T, S]
        err = pred - true
        r = {"windows": len(items)}
        for name, d in DIMS.items():
            r[f"{name}_rmse_1"] = float(np.sqrt(np.mean(err[:, :, 0, d] ** 2)))
            r[f"{name}_rmse_T"] = float(np.sqrt(np.mean(err[:, :, -1, d] ** 2)))
        if hk is not None:
            r["h_rmse_T_mm"] = 1000 * float(np.sqrt(np.mean(err[:, :, -1, hk] ** 2)))
            r["h_bias_T_mm"] = 1000 * float(np.mean(err[:, :, -1, hk]))  # < 0: predicts lower
            climb = (true[:, :, -1, hk] - true[:, :, 0, hk]).mean() * 1000
            r["h_climb_T_mm"] = float(climb)  # the true height change over the window
        if len(fk) == 2 and hk is not None:  # the optical flow and the drift speed it gives
            r.update(flow_skill(pred, true, fk, hk, k_flow))
        if len(vk) == 2:  # the onboard velocity estimate (sim/velocity.py), m/s
            for t, tag in ((0, "1"), (-1, "T")):
                r[f"vel_rmse_{tag}"] = float(np.sqrt(np.mean(err[:, :, t][..., vk] ** 2)))
                r[f"vel_true_std_{tag}"] = float(np.std(true[:, :, t][..., vk]))
        tilt = lambda x: np.abs(x[..., -1, 3:5])  # noqa: E731
        r["tilt_bias_T"] = float(np.mean(tilt(pred) - tilt(true)))  # < 0: model understates tilt
        r["true_tilt_T"] = float(np.mean(tilt(true)))
        r["spread_pitch_T"] = float(np.mean(pred[:, :, -1, 4].std(axis=1)))
        cp = np.array([x[2] for x in items])
        ct = np.array([x[3] for x in items])
        r["cost_pred_median"] = float(np.median(cp))
        r["cost_true_median"] = float(np.median(ct))
        r["cost_true_over_pred"] = float(np.median(ct / np.maximum(cp, 1e-6)))
        out[phase] = r
    return out


def rollout_of(run_dir: str) -> dict[int, int]:
    with open(os.path.join(run_dir, "flights.csv"), newline="") as f:
        return {int(r["flight_id"]): int(r["rollout"]) for r in csv.DictReader(f)}


def random_flights(cfg, num: int, seed: int):
    hz = float(cfg.control.hz)
    env = make_env(cfg.sim, hz)
    p_eq = np.asarray(p_eq_array(cfg.planner))
    pol = random_flight_policy(p_eq, float(cfg.planner.sigma))
    takeoff = takeoff_schedule(cfg.takeoff, p_eq, hz)
    traj = fly(env, pol, None, jax.random.key(seed), num, episode_steps(cfg.sim, hz), takeoff,
               takeoff_gains=takeoff_gains(cfg.takeoff))  # fmt: skip
    return trajectory_to_dataset(traj, 10_000)


def fly_mpc(cfg, model, params, norm, num: int, seed: int) -> dict:
    """``num`` MPC flights from the floor with ``params``: airborne time, reasons, true attitude."""
    hz = float(cfg.control.hz)
    env = make_env(cfg.sim, hz)
    p_eq = np.asarray(p_eq_array(cfg.planner))
    pol = make_policy(model, params, norm, cfg.planner, cfg.cost)
    fp = mpc_flight_policy(pol, tuple(model.spec.extra_channels))
    traj = fly(env, fp, pol.init(num, params, norm), jax.random.key(seed), num,
               episode_steps(cfg.sim, hz), takeoff_schedule(cfg.takeoff, p_eq, hz),
               takeoff_gains=takeoff_gains(cfg.takeoff))  # fmt: skip
    air = np.asarray(traj.airborne)
    from sim import dynamics as dyn
    from sim.sensors import DEG

    q = np.asarray(traj.quat)
    rpy = np.asarray(jax.vmap(dyn.euler_from_quat)(jnp.asarray(q.reshape(-1, 4)))) * DEG
    rpy = rpy.reshape(q.shape[:-1] + (3,))
    rp_logged = rpy[..., :2] * constants.LOG_EULER_SIGNS[:2]  # the true (roll, pitch), logged signs
    h = np.asarray(traj.height)[air]
    reasons = [constants.REASONS[int(x)] for x in np.asarray(traj.reason)]
    return {
        "fly_s": [round(float(x), 2) for x in traj.flight_time],
        "fly_mean_s": float(np.mean(traj.flight_time)),
        "fly_at_cap": float(np.mean(np.asarray(traj.reason) == constants.TIME_CAP)),
        "fly_rms_pr_deg": float(np.sqrt(np.mean(rpy[..., :2][air] ** 2))) if h.size else None,
        "fly_mean_h_m": float(h.mean()) if h.size else None,
        "fly_max_xy_m": float(np.linalg.norm(np.asarray(traj.pos)[..., :2], axis=-1)[air].max())
        if h.size
        else None,
        "fly_max_h_m": float(h.max()) if h.size else None,
        # per flight, the time-mean of the true and of the logged roll and pitch while airborne
        # (both in the log's signs, pitch positive nose up): a mean tilt drifts the body away
        "fly_mean_true_rp_deg": [
            [round(float(x), 2) for x in rp_logged[air[:, b], b].mean(0)] for b in range(num)
        ],
        "fly_mean_logged_rp_deg": [
            [round(float(x), 2) for x in np.asarray(traj.obs)[air[:, b], b, 3:5].mean(0)]
            for b in range(num)
        ],
        "fly_max_v_xy_m_s": float(
            np.max(np.linalg.norm(np.diff(np.asarray(traj.pos)[..., :2], axis=0), axis=-1)[air[1:]])
            * hz
        )
        if h.size
        else None,
        "fly_reasons": {r: reasons.count(r) for r in sorted(set(reasons))},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--overrides", nargs="*", default=["experiment=hover_height"])
    ap.add_argument("--horizon", type=int, default=12)
    ap.add_argument("--rollout", type=int, nargs="*", default=None, help="default: every MPC one")
    ap.add_argument("--random-flights", type=int, default=20)
    ap.add_argument("--levers", nargs="*", default=None, help="NAME=overrides;overrides ...")
    ap.add_argument("--fly", type=int, default=0, help="MPC flights per lever (all the data)")
    ap.add_argument("--refly", type=int, default=None, help="fly --fly flights with checkpoint R")
    ap.add_argument("--fly-only", action="store_true", help="levers: skip the error scoring")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    base = C.freeze(C.compose(args.overrides))
    ds = ds_lib.load(os.path.join(args.run_dir, "dataset.npz"))
    ro = rollout_of(args.run_dir)
    r_of_row = np.array([ro.get(int(f), -1) for f in ds.flight_ids])
    hz = float(base.control.hz)
    k_to = int(takeoff_schedule(base.takeoff, np.asarray(p_eq_array(base.planner)), hz).shape[0])
    phases = {"handover": (0, 5), "mpc_1s": (5, int(hz)), "later": (int(hz), 10**9)}
    rand = (
        random_flights(base, args.random_flights, args.seed + 777) if args.refly is None else None
    )
    rollouts = args.rollout or sorted(set(r_of_row.tolist()) - {0, -1})
    rows = []

    def report(model_name, r, model, params, norm, cfg, extra=None):
        cost = make_cost(cfg.cost, model.spec)
        test = ds.select(r_of_row == r)
        k_flow = float(cfg.cost.flow_counts_per_rad)
        res = score(model, params, norm, test, cost, args.horizon, k_to, phases, k_flow)
        res.update(
            score(
                model, params, norm, rand, cost, args.horizon, k_to, {"random": (0, 10**9)}, k_flow
            )  # fmt: skip
        )
        for phase, m in res.items():
            row = dict(bench="model_error", model=model_name, rollout=r, phase=phase, **m)
            row.update(extra or {})
            print(json.dumps(row), flush=True)
            rows.append(row)

    if args.refly is not None:  # the run's own model, re-flown: the simulator's true state
        ck = CheckpointManager(os.path.join(args.run_dir, "checkpoints")).restore(args.refly)
        flown = fly_mpc(base, make_dynamics(ck.spec), ck.params, ck.normalizer, args.fly, args.seed)
        print(json.dumps(dict(bench="model_error_refly", checkpoint=args.refly, **flown)))
        return
    if args.levers is None:  # the checkpoints the planner flew
        mgr = CheckpointManager(os.path.join(args.run_dir, "checkpoints"))
        for r in rollouts:
            ck = mgr.restore(r - 1)
            model = make_dynamics(ck.spec)
            n_train = int(np.sum((r_of_row >= 0) & (r_of_row < r)))
            report(
                f"ckpt{r - 1}", r, model, ck.params, ck.normalizer, base, {"train_rows": n_train}
            )
    else:
        for lever in args.levers:
            name, _, ov = lever.partition("=")
            cfg = C.freeze(C.compose(args.overrides + [o for o in ov.split(";") if o]))
            model = make_dynamics(dynamics_spec(cfg.model))
            tcfg = dataclasses.replace(cfg.train, progress=False)
            flown = {"overrides": ov}
            if args.fly:
                full = fit(model, ds, tcfg, jax.random.key(args.seed))
                flown.update(fly_mpc(cfg, model, full.params, full.normalizer, args.fly,
                                     args.seed + 99), train_rows_fly=len(ds))  # fmt: skip
            if args.fly_only:
                print(json.dumps(dict(bench="model_error_fly", model=name, **flown)), flush=True)
                continue
            for r in rollouts:
                train = ds.select((r_of_row >= 0) & (r_of_row < r))
                res = fit(model, train, tcfg, jax.random.key(args.seed))
                extra = {"train_rows": len(train), "epochs_run": res.epochs_run,
                         "best_epoch": res.best_epoch, **flown}  # fmt: skip
                report(name, r, model, res.params, res.normalizer, cfg, extra)

    head = f"{'model':>10} {'R':>2} {'phase':>9} {'win':>4} {'pitch 1/T':>11} {'roll 1/T':>11} "
    head += f"{'wx T':>6} {'wy T':>6} {'h T mm':>6} {'tilt bias':>9} {'spread':>6} {'cost t/p':>8}"
    print("\n" + head + "  fly (s)")
    for r in rows:
        fl = f"  {r['fly_mean_s']:.2f} {r['fly_at_cap']:.0%}" if "fly_mean_s" in r else ""
        print(f"{r['model']:>10} {r['rollout']:>2} {r['phase']:>9} {r['windows']:>4} "
              f"{r['pitch_rmse_1']:>5.1f}/{r['pitch_rmse_T']:<5.1f} "
              f"{r['roll_rmse_1']:>5.1f}/{r['roll_rmse_T']:<5.1f} {r['wx_rmse_T']:>6.0f} "
              f"{r['wy_rmse_T']:>6.0f} {r.get('h_rmse_T_mm', float('nan')):>6.0f} "
              f"{r['tilt_bias_T']:>9.1f} {r['spread_pitch_T']:>6.1f} "
              f"{r['cost_true_over_pred']:>8.1f}{fl}")  # fmt: skip


if __name__ == "__main__":
    main()
