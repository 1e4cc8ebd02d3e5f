"""Which target predicts the height channel better: a change of state (``delta``) or the absolute
next reading (``absolute``)? Model-quality numbers only (no timing).

Data: a run's ``dataset.npz`` with the height channel (``zrange``), e.g. of
``python scripts/learn.py experiment=hover_height``. Flights are split by flight id (every
``--test-every``-th flight held out); for each target type the CPU default's model (the run's
``model``/``train`` config, ``extra_channels=[zrange]``) is trained on the rest with the same key,
and scored on the held-out flights: one-step RMSE of the height and open-loop RMSE after 1, 6
and ``--horizon`` steps under the logged actions (:func:`mbrl_jax.experiment.evaluation.
multistep_rmse`). Prints JSON lines and a table.

Usage::

    python -m benchmarks.height_target outputs/hover_height/<date>/dataset.npz
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import config as C
from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.data.history import stack_history
from mbrl_jax.experiment.evaluation import multistep_rmse
from mbrl_jax.models.dynamics import make_dynamics
from mbrl_jax.training import dynamics_spec, fit
from mbrl_jax.training.config import ModelConfig


def score(target: str, train, test, cfg, horizon: int, seed: int) -> dict:
    mcfg = dict(
        num_members=cfg.model.num_members, hidden=list(cfg.model.hidden),
        extra_channels=["zrange"], extra_target=target,
    )  # fmt: skip
    spec = dynamics_spec(ModelConfig(**mcfg))
    model = make_dynamics(spec)
    tcfg = cfg.train
    import dataclasses

    tcfg = dataclasses.replace(tcfg, progress=False)
    res = fit(model, train, tcfg, jax.random.key(seed))
    st = stack_history(test, spec.history, spec.extra_channels)
    mean, _ = jax.jit(model.predict)(
        res.params, res.normalizer, jnp.asarray(st.states), jnp.asarray(st.actions)
    )
    k = spec.channel_index("zrange")
    one = float(np.sqrt(np.mean((np.asarray(mean).mean(0)[:, k] - st.next_states[:, k]) ** 2)))
    multi = multistep_rmse(model, res.params, res.normalizer, test, horizon)[:, k]
    return {
        "target": target, "seed": seed, "train_rows": len(train), "test_rows": len(st.rows),
        "one_step_rmse_mm": 1000 * one, "open_loop_rmse_mm_1": 1000 * float(multi[0]),
        "open_loop_rmse_mm_6": 1000 * float(multi[min(5, horizon - 1)]),
        f"open_loop_rmse_mm_{horizon}": 1000 * float(multi[-1]),
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--test-every", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=12)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--overrides", nargs="*", default=["experiment=hover_height"])
    args = ap.parse_args()
    cfg = C.freeze(C.compose(args.overrides))
    ds = ds_lib.load(args.dataset)
    ids = np.unique(ds.flight_ids)
    held = np.isin(ds.flight_ids, ids[:: args.test_every])
    train, test = ds.select(~held), ds.select(held)
    rows = []
    for seed in args.seeds:
        for target in ("delta", "absolute"):
            r = score(target, train, test, cfg, args.horizon, seed)
            print(json.dumps(r), flush=True)
            rows.append(r)
    h = args.horizon
    print(
        f"\n{'target':>9} {'seed':>4} {'1-step mm':>9} {'open 1':>7} {'open 6':>7} {f'open {h}':>7}"
    )
    for r in rows:
        print(
            f"{r['target']:>9} {r['seed']:>4} {r['one_step_rmse_mm']:>9.1f} "
            f"{r['open_loop_rmse_mm_1']:>7.1f} {r['open_loop_rmse_mm_6']:>7.1f} "
            f"{r[f'open_loop_rmse_mm_{h}']:>7.1f}"
        )


if __name__ == "__main__":
    main()
