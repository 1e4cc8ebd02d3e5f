"""Prediction accuracy on real Crazyflie flights: the project's model against simple predictors.

Data: the authors' real 25 Hz flights of Lambert et al. 2019 (``benchmarks/data/``, imported
with :mod:`mbrl_jax.data.dynamicslearn`). A seeded split by flight (never by row) holds out a
quarter of the flights as the test set; every predictor is fitted on the other flights only
(the model's own validation split, also by flight, comes out of those) and scored on every row
of the test flights that has a full history (no pruning on the test side), in the same run:

* ``persistence``: ``s_{t+1} = s_t`` (over 12 steps: hold the current attitude);
* ``ridge``: ridge regression on the model's normalised 52 inputs to its targets (Euler angles
  as deltas, rates and accelerations absolute), the penalty chosen by 4-fold by-flight cross
  validation on the training flights;
* the project's model, one line per variant (``--variants``): ``default`` (the project's
  defaults, ``TrainConfig()`` and ``conf/model/pe.yaml``) and ``paper`` (the paper-faithful
  pruning and training of ``conf/train/paper.yaml``); ``--set train.X=v model.Y=v`` changes
  the default variant.

Metrics: one-step NRMSE per state dim (RMSE over the std of the target on the test rows) and
their mean; open loop over 12 steps with the logged PWMs, each predictor feeding back its own
predictions (the model: the ensemble mean), the RMSE of pitch and roll in degrees at step 12
(``ol12_pitch``, ``ol12_roll``) and averaged over steps 1..12 (``ol_mean_*``). The model's
training (``fit``) time is ``train_s``.

Prints one JSON line per predictor and a table; ``--figure`` writes logged vs predicted pitch and
roll on test flights. ``--quick`` trains a tiny ensemble for a few epochs (CI: checks the wiring,
not the accuracy).

Usage::

    python -m benchmarks.real_data                   # E=5 2x250, default vs paper (~1-2 min)
    python -m benchmarks.real_data --quick
    python -m benchmarks.real_data --set train.weight_decay=1e-4 --variants default
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from mbrl_jax.data.dataset import PITCH, ROLL, STATE_NAMES, TransitionDataset
from mbrl_jax.data.dynamicslearn import import_csv
from mbrl_jax.data.history import Stacked, future_rows, history_rows, stack_history
from mbrl_jax.models.dynamics import (
    DynamicsSpec,
    fit_normalizer,
    make_dynamics,
    next_from_target,
    normalize_input,
    raw_targets,
)
from mbrl_jax.schema import immutable
from mbrl_jax.training import TrainConfig, dynamics_spec, fit, validate_train_config
from mbrl_jax.training.config import ModelConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "benchmarks", "data", "crazyflie_real_flights_train.csv")
CONF = os.path.join(ROOT, "conf")
HORIZON = 12
RIDGE_ALPHAS = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)


def split_flights(ds: TransitionDataset, test_fraction: float, seed: int):
    """``(train, test)`` datasets: a seeded random ``test_fraction`` of the flights is test."""
    ids = np.unique(ds.flight_ids)
    perm = np.random.default_rng(seed).permutation(ids)
    n_test = max(1, int(round(test_fraction * ids.size)))
    is_test = np.isin(ds.flight_ids, perm[:n_test])
    return ds.select(~is_test), ds.select(is_test)


# -- predictors: f(state_hist [B, H, 9], action_hist [B, H, 4]) -> s_{t+1} [B, 9] -------------


def persistence(states, actions):
    return states[:, 0]


def fit_ridge(spec: DynamicsSpec, train: Stacked, flights: np.ndarray, seed: int):
    """Ridge regression on normalised inputs to normalised targets; alpha by by-flight CV."""
    norm = fit_normalizer(spec, train)

    def design(st: Stacked):
        x = np.asarray(normalize_input(norm, st.states, st.actions), np.float64)
        return np.concatenate([x, np.ones((x.shape[0], 1))], axis=1)

    def target(st: Stacked):
        t = np.asarray(raw_targets(spec, st.states[:, 0], st.next_states), np.float64)
        return (t - np.asarray(norm.target_mean)) / np.asarray(norm.target_std)

    def solve(x, y, alpha):
        reg = alpha * np.eye(x.shape[1])
        reg[-1, -1] = 0.0  # the bias is not penalised
        return np.linalg.solve(x.T @ x + reg, x.T @ y)

    x, y = design(train), target(train)
    ids = np.random.default_rng(seed).permutation(np.unique(flights))
    folds = np.array_split(ids, 4)
    cv = []
    for alpha in RIDGE_ALPHAS:
        err = 0.0
        for f in folds:
            va = np.isin(flights, f)
            w = solve(x[~va], y[~va], alpha)
            err += float(((x[va] @ w - y[va]) ** 2).sum())
        cv.append(err)
    alpha = RIDGE_ALPHAS[int(np.argmin(cv))]
    w = solve(x, y, alpha)

    def predict(states, actions):
        xs = np.asarray(normalize_input(norm, states, actions), np.float64)
        xs = np.concatenate([xs, np.ones((xs.shape[0], 1))], axis=1)
        t = (xs @ w) * np.asarray(norm.target_std) + np.asarray(norm.target_mean)
        return np.asarray(next_from_target(spec, states[:, 0], t.astype(np.float32)))

    return predict, alpha


def model_predictor(model, params, norm):
    @jax.jit
    def step(states, actions):
        mean, _ = model.predict(params, norm, states, actions)
        return mean.mean(0)

    return lambda s, a: np.asarray(step(jnp.asarray(s), jnp.asarray(a)))


# -- evaluation --------------------------------------------------------------------------------


def one_step_nrmse(pred_next: np.ndarray, test: Stacked, spec: DynamicsSpec) -> np.ndarray:
    """``[9]`` RMSE / std of the target (Euler angles as deltas, the rest absolute)."""
    s0 = test.states[:, 0, :9]
    t_true = np.asarray(raw_targets(spec, s0, test.next_states))
    t_pred = np.asarray(raw_targets(spec, s0, pred_next))
    rmse = np.sqrt(((t_pred - t_true) ** 2).mean(0))
    return rmse / np.maximum(t_true.std(0), 1e-9)


def open_loop(predict, ds: TransitionDataset, spec: DynamicsSpec, horizon: int = HORIZON):
    """Predicted ``[m, horizon, 9]`` and logged ``[m, horizon, 9]`` states ``t+1 .. t+horizon``
    from every test row with a full history and ``horizon`` logged steps after it."""
    lag = history_rows(ds, spec.history)
    fut = future_rows(ds, horizon)
    starts = np.flatnonzero(np.all(lag >= 0, axis=1) & np.all(fut >= 0, axis=1))
    s_hist = ds.states[lag[starts]].copy()  # [m, H, 9]
    a_hist = ds.actions[lag[starts]].copy()
    preds = []
    for k in range(horizon):
        nxt = predict(s_hist, a_hist).astype(np.float32)
        preds.append(nxt)
        s_hist = np.concatenate([nxt[:, None], s_hist[:, :-1]], axis=1)
        a_next = ds.actions[fut[starts, k]]
        a_hist = np.concatenate([a_next[:, None], a_hist[:, :-1]], axis=1)
    pred = np.stack(preds, axis=1)
    true = ds.states[fut[starts]]  # s_{t+k} is the state of row t+k
    return pred, true, starts


def evaluate(name: str, predict, test_ds: TransitionDataset, spec: DynamicsSpec, **extra):
    test = stack_history(test_ds, spec.history)
    nrmse = one_step_nrmse(predict(test.states, test.actions), test, spec)
    pred, true, starts = open_loop(predict, test_ds, spec)
    err = pred - true
    err[..., 5] = (err[..., 5] + 180.0) % 360.0 - 180.0
    rmse_k = np.sqrt((err**2).mean(0))  # [horizon, 9]
    line = {
        "predictor": name,
        "nrmse": {n: round(float(v), 4) for n, v in zip(STATE_NAMES, nrmse, strict=True)},
        "nrmse_mean": round(float(nrmse.mean()), 4),
        "ol12_pitch": round(float(rmse_k[-1, PITCH]), 2),
        "ol12_roll": round(float(rmse_k[-1, ROLL]), 2),
        "ol_mean_pitch": round(float(np.sqrt((err[..., PITCH] ** 2).mean())), 2),
        "ol_mean_roll": round(float(np.sqrt((err[..., ROLL] ** 2).mean())), 2),
        "test_rows": int(len(test.rows)),
        "ol_starts": int(len(starts)),
    }
    line.update(extra)
    return line, (pred, true, starts)


# -- configs -----------------------------------------------------------------------------------


def _parse_value(v: str):
    """A ``--set`` value: a number when it reads as one (``1e-4`` too), else YAML."""
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return yaml.safe_load(v)


def variant_configs(
    variants: list[str], sets: list[str], quick: bool
) -> dict[str, tuple[dict, dict]]:
    """``{variant: (model fields, train fields)}``: ``default`` from ``conf/model/pe.yaml`` (over
    :class:`ModelConfig`'s defaults) and
    ``TrainConfig()``, ``paper`` with ``conf/train/paper.yaml`` on top; ``--set`` edits
    ``default``; ``--quick`` shrinks both."""
    with open(os.path.join(CONF, "model", "pe.yaml")) as f:  # the YAML holds what differs
        model_base = dataclasses.asdict(ModelConfig())
        model_base.update({k: v for k, v in yaml.safe_load(f).items() if k != "defaults"})
    out = {}
    for v in variants:
        model, train = dict(model_base), {}
        if v == "paper":
            with open(os.path.join(CONF, "train", "paper.yaml")) as f:
                train = {k: x for k, x in yaml.safe_load(f).items() if k != "defaults"}
        elif v != "default":
            raise SystemExit(f"unknown variant '{v}': known default, paper")
        if v == "default":
            for s in sets:
                key, _, val = s.partition("=")
                group, _, field = key.partition(".")
                if group not in ("train", "model") or not field or not _:
                    raise SystemExit(
                        f"--set {s!r}: expected train.FIELD=VALUE or model.FIELD=VALUE"
                    )
                (train if group == "train" else model)[field] = _parse_value(val)
        if quick:
            model.update(num_members=2, hidden=[32, 32])
            train.update(epochs=3)
        train["progress"] = False
        out[v] = (model, train)
    return out


def plot(path: str, test_ds, spec, results: dict, flights: int = 3):
    """Logged vs one-step and 12-step-ahead predicted pitch/roll on the first test flights."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = np.unique(test_ds.flight_ids)[:flights]
    fig, axes = plt.subplots(2, len(ids), figsize=(5 * len(ids), 6), squeeze=False)
    for j, fid in enumerate(ids):
        for i, (dim, label) in enumerate(((PITCH, "pitch"), (ROLL, "roll"))):
            ax = axes[i, j]
            rows = np.flatnonzero(test_ds.flight_ids == fid)
            ax.plot(test_ds.steps[rows], test_ds.states[rows, dim], "k-", lw=1.5, label="logged")
            for name, (pred, _true, starts) in results.items():
                sel = np.isin(starts, rows)
                if not sel.any():
                    continue
                steps = test_ds.steps[starts[sel]] + HORIZON
                ax.plot(steps, pred[sel, -1, dim], ".", ms=4, label=f"{name} (12 steps ahead)")
            ax.set_title(f"test flight {fid}: {label}")
            ax.set_xlabel("control step (25 Hz)")
            ax.set_ylabel("deg")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=DATA)
    p.add_argument("--seed", type=int, default=0, help="the flight split's seed")
    p.add_argument("--train-seed", type=int, default=0)
    p.add_argument("--test-fraction", type=float, default=0.25)
    p.add_argument("--variants", nargs="+", default=["default", "paper"])
    p.add_argument("--set", nargs="*", default=[], help="train.FIELD=VALUE / model.FIELD=VALUE")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--figure", default=None, help="PNG path for logged vs predicted pitch/roll")
    p.add_argument("--out", default=None, help="append the JSON lines to this file")
    args = p.parse_args(argv)

    ds, report = import_csv(args.data)
    train_ds, test_ds = split_flights(ds, args.test_fraction, args.seed)
    common = {
        "split_seed": args.seed,
        "train_flights": train_ds.num_flights,
        "test_flights": test_ds.num_flights,
        "device": jax.devices()[0].device_kind,
    }
    spec0 = dynamics_spec(ModelConfig(**variant_configs(["default"], [], False)["default"][0]))
    lines, curves = [], {}
    line, curves["persistence"] = evaluate("persistence", persistence, test_ds, spec0, **common)
    lines.append(line)
    tr_stack = stack_history(train_ds, spec0.history)
    ridge, alpha = fit_ridge(spec0, tr_stack, train_ds.flight_ids[tr_stack.rows], args.seed)
    line, curves["ridge"] = evaluate("ridge", ridge, test_ds, spec0, alpha=alpha, **common)
    lines.append(line)

    for name, (mcfg, tcfg) in variant_configs(args.variants, args.set, args.quick).items():
        spec = dynamics_spec(immutable(ModelConfig(**mcfg)))
        if spec.extra_channels:
            raise SystemExit("model.extra_channels: this benchmark feeds states only (no vbat)")
        cfg = validate_train_config(immutable(TrainConfig(**tcfg)))
        model = make_dynamics(spec)
        t0 = time.perf_counter()
        r = fit(model, train_ds, cfg, jax.random.key(args.train_seed))
        train_s = time.perf_counter() - t0
        predict = model_predictor(model, r.params, r.normalizer)
        line, curves[name] = evaluate(
            f"model:{name}", predict, test_ds, spec, **common,
            train_s=round(train_s, 1), epochs_run=r.epochs_run, best_epoch=r.best_epoch,
            num_train=r.num_train, num_val=r.num_val, pruned=r.prune_removed,
            model={k: mcfg[k] for k in ("num_members", "hidden", "history")},
            train={k: v for k, v in tcfg.items() if k not in ("progress", "prune_params")},
        )  # fmt: skip
        lines.append(line)

    for line in lines:
        print(json.dumps(line), flush=True)
    if args.out:
        with open(args.out, "a") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")
    print(f"\n{report.rows} rows, {report.flights} flights ({common['test_flights']} test, seed "
          f"{args.seed}); one-step NRMSE; 12-step open-loop RMSE in deg")  # fmt: skip
    head = " ".join(f"{n:>5}" for n in STATE_NAMES)
    print(f"{'predictor':<16} {'mean':>6} {head} {'p12':>6} {'r12':>6}")
    for ln in lines:
        dims = " ".join(f"{ln['nrmse'][n]:5.2f}" for n in STATE_NAMES)
        print(
            f"{ln['predictor']:<16} {ln['nrmse_mean']:6.3f} {dims} "
            f"{ln['ol12_pitch']:6.2f} {ln['ol12_roll']:6.2f}"
        )
    if args.figure:
        plot(args.figure, test_ds, spec0, curves)
    return lines


if __name__ == "__main__":
    main()
