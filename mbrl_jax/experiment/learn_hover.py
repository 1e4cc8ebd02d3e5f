"""The paper's experiment in simulation: learn to hover from scratch, rollout by rollout.

Lambert et al. 2019 sec. VI: an initial model is trained on random-action data; then each rollout
flies F flights from the ground (250 ms open-loop ramp, then MPC on the learned model), logs every
transition, and the model is retrained on all data. Here the F flights of a rollout fly at once
(batched simulator and batched planner).

Everything a run produces lives in its run directory:

* ``dataset.npz`` every transition so far (rewritten atomically after each rollout);
* ``flights.csv`` one line per flight: flight id, rollout, time, termination reason;
* ``rollouts.csv`` the paper's appendix table, one row per finished rollout;
* ``checkpoints/<r>`` the orbax checkpoint of the model trained after rollout r;
* ``progress.json`` the last finished rollout (written last: it commits a rollout);
* the figures of :mod:`mbrl_jax.experiment.plots`.

Randomness of rollout r comes only from ``fold_in(key(seed), r)``, and a resumed run restores the
exact parameters and data of the last finished rollout, so ``resume`` continues bit-identically.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from tqdm.auto import tqdm

from mbrl_jax.config import to_yaml
from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.experiment import plots
from mbrl_jax.experiment.evaluation import flight_predictions
from mbrl_jax.experiment.flights import (
    airborne_heights,
    collect_random,
    flown_pitch_roll,
    fly,
    mpc_flight_policy,
    trajectory_to_dataset,
)
from mbrl_jax.experiment.report import (
    RolloutRow,
    format_header,
    format_row,
    read_csv,
    summarize_flights,
    write_csv,
)
from mbrl_jax.models.dynamics import Normalizer, make_dynamics
from mbrl_jax.planning.base import p_eq_array
from mbrl_jax.planning.controller import make_policy
from mbrl_jax.training import dynamics_spec, fit
from mbrl_jax.training.checkpoint import CheckpointManager
from mbrl_jax.training.config import as_train_config
from sim import constants as sim_constants
from sim.episode import episode_steps, takeoff_schedule
from sim.fast_env import make_env
from sim.zranger import zrange_at_rest

HEIGHT_COSTS = ("hover_height",)  # costs holding cost.target_height: the table reports |h - h*|


class RunState(NamedTuple):
    """What a run has finished: the state resume restores."""

    rollout: int  # last finished rollout (-1: none)
    dataset: ds_lib.TransitionDataset
    flights: list[dict]
    rows: list[RolloutRow]


def _paths(run_dir: str) -> dict[str, str]:
    return {
        "dataset": os.path.join(run_dir, "dataset.npz"),
        "flights": os.path.join(run_dir, "flights.csv"),
        "rollouts": os.path.join(run_dir, "rollouts.csv"),
        "progress": os.path.join(run_dir, "progress.json"),
        "checkpoints": os.path.join(run_dir, "checkpoints"),
        "config": os.path.join(run_dir, "config.yaml"),
    }


def _write_flights(path: str, flights: list[dict]) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=("flight_id", "rollout", "time_s", "reason", "points"))
        w.writeheader()
        w.writerows(flights)
    os.replace(tmp, path)


def _read_flights(path: str) -> list[dict]:
    with open(path, newline="") as f:
        return [
            {
                "flight_id": int(r["flight_id"]),
                "rollout": int(r["rollout"]),
                "time_s": float(r["time_s"]),
                "reason": r["reason"],
                "points": int(r["points"]),
            }
            for r in csv.DictReader(f)
        ]


def load_state(run_dir: str) -> RunState:
    """The finished part of a run (``rollout == -1`` for a new or empty directory)."""
    p = _paths(run_dir)
    if not os.path.exists(p["progress"]):
        return RunState(-1, ds_lib.empty_dataset(), [], [])
    with open(p["progress"]) as f:
        prog = json.load(f)
    r = int(prog["rollout"])
    rows = [row for row in read_csv(p["rollouts"]) if row.rollout <= r]
    flights = [fl for fl in _read_flights(p["flights"]) if fl["rollout"] <= r]
    ds = ds_lib.load(p["dataset"])
    if len(ds) != prog["points"] or ds.fingerprint() != prog["fingerprint"]:
        raise RuntimeError(
            f"{run_dir}: dataset.npz does not match progress.json (points {len(ds)} vs "
            f"{prog['points']}); the run directory was modified, cannot resume it"
        )
    return RunState(r, ds, flights, rows)


def _commit(run_dir: str, state: RunState) -> None:
    """Writes a finished rollout: data and tables first, ``progress.json`` last (the commit)."""
    p = _paths(run_dir)
    ds_lib.save(p["dataset"], state.dataset)
    _write_flights(p["flights"], state.flights)
    write_csv(p["rollouts"], state.rows)
    tmp = p["progress"] + ".tmp"
    with open(tmp, "w") as f:
        json.dump(
            {
                "rollout": state.rollout,
                "points": len(state.dataset),
                "fingerprint": state.dataset.fingerprint(),
            },
            f,
        )
    os.replace(tmp, p["progress"])


def _flight_records(traj, rollout: int, offset: int) -> list[dict]:
    names = sim_constants.REASONS
    return [
        {
            "flight_id": offset + i,
            "rollout": rollout,
            "time_s": float(traj.flight_time[i]),
            "reason": names[int(traj.reason[i])],
            "points": int(traj.num_steps[i]),
        }
        for i in range(len(traj.reason))
    ]


def identity_normalizer(spec) -> Normalizer:
    """Unit statistics: a placeholder for building the policy before any model is trained."""
    s_in, a, s = spec.in_state_dim, spec.action_dim, spec.state_dim
    z, o = np.zeros, np.ones
    return Normalizer(z(s_in, np.float32), o(s_in, np.float32), z(a, np.float32),
                      o(a, np.float32), z(s, np.float32), o(s, np.float32))  # fmt: skip


class Experiment:
    """Builds the simulator, model, policy and trainer of a config once; runs rollouts."""

    def __init__(
        self, cfg: Any, run_dir: str, config_text: str | None = None, resume: bool = False
    ):
        self.cfg = cfg
        self.run_dir = os.path.abspath(run_dir)
        self.paths = _paths(self.run_dir)
        self.resume = resume
        if not resume and os.path.exists(self.paths["progress"]):
            raise RuntimeError(
                f"{self.run_dir} holds a run already; pass resume=true to continue it"
            )
        if resume and not os.path.exists(self.paths["progress"]):
            raise RuntimeError(f"{self.run_dir}: nothing to resume (no finished rollout there)")
        os.makedirs(self.run_dir, exist_ok=True)
        self.config_text = config_text if config_text is not None else to_yaml(cfg)
        self.hz = float(cfg.control.hz)
        self.env = make_env(cfg.sim, self.hz)
        self.max_steps = episode_steps(cfg.sim, self.hz)
        self.model = make_dynamics(dynamics_spec(cfg.model))
        self.channels = tuple(self.model.spec.extra_channels)
        self.p_eq = np.asarray(p_eq_array(cfg.planner))
        # the vehicle's equilibrium PWMs, not the simulator's true hover: as on a real robot
        self.takeoff = takeoff_schedule(cfg.takeoff, self.p_eq, self.hz)
        # the policy is built once; each rollout passes its trained params and normaliser in
        params0 = self.model.init(jax.random.key(0))
        self.mpc = make_policy(self.model, params0, identity_normalizer(self.model.spec),
                               cfg.planner, cfg.cost)  # fmt: skip
        self.mpc_policy = mpc_flight_policy(self.mpc, self.channels)
        self.ckpt = CheckpointManager(
            self.paths["checkpoints"], max_to_keep=cfg.experiment.keep_checkpoints
        )
        if not resume:
            with open(self.paths["config"], "w") as f:
                f.write(self.config_text)

    # -- pieces ------------------------------------------------------------------------------

    def rollout_key(self, r: int) -> jax.Array:
        return jax.random.fold_in(jax.random.key(self.cfg.seed), r)

    def _progress(self, num_flights: int, bar):
        def progress(done, steps):
            if bar is not None:
                bar.set_postfix_str(f"flights done {done}/{num_flights}, t={steps / self.hz:.1f}s")

        return progress

    def train(self, dataset, r: int, prev=None, progress: bool = True):
        """Fits the model on all data so far; warm-starts from ``prev`` params if configured.

        ``progress=False`` (the run's ``progress=false``) also hides the epochs' bar."""
        k = jax.random.fold_in(self.rollout_key(r), 1)
        init = None if (prev is None or self.cfg.experiment.retrain_from_scratch) else prev
        tcfg = self.cfg.train
        if not progress:  # a new config object, the frozen one stays as it is
            tcfg = dataclasses.replace(as_train_config(tcfg), progress=False)
        return fit(self.model, dataset, tcfg, k, init_params=init)

    def initial_rollout(self, bar=None):
        """Rollout 0: random-action flights until ``initial_points`` transitions are logged."""
        exp, num = self.cfg.experiment, self.cfg.experiment.flights_per_rollout
        ds, trajs = collect_random(
            self.env, self.rollout_key(0), exp.initial_points, self.p_eq,
            float(self.cfg.planner.sigma), self.takeoff, num, self.max_steps,
            chunk=exp.chunk_steps, progress=self._progress(num, bar),
        )  # fmt: skip
        flights = [f for i, t in enumerate(trajs) for f in _flight_records(t, 0, i * num)]
        # the cut drops the last flights' rows: the flight table lists what the data holds
        ids, counts = np.unique(ds.flight_ids, return_counts=True)
        kept = dict(zip(ids.tolist(), counts.tolist(), strict=True))
        flights = [dict(f, points=kept[f["flight_id"]]) for f in flights if f["flight_id"] in kept]
        return ds, flights, trajs

    def mpc_rollout(self, r: int, params, norm, offset: int, bar=None):
        num = self.cfg.experiment.flights_per_rollout
        ps = self.mpc.init(num, params, norm)
        traj = fly(
            self.env, self.mpc_policy, ps, self.rollout_key(r), num, self.max_steps, self.takeoff,
            chunk=self.cfg.experiment.chunk_steps, progress=self._progress(num, bar),
        )  # fmt: skip
        return trajectory_to_dataset(traj, offset), _flight_records(traj, r, offset), [traj]

    def height_errors(self, heights: list[np.ndarray]) -> list[np.ndarray] | None:
        """Per flight ``|true height - cost.target_height|`` (m) of the airborne steps, for a
        cost with a target height (``None`` otherwise). The target is a height sensor reading, so
        the true height compared is the noise-free reading of a level body: height above rest
        plus the reading at rest."""
        if self.cfg.cost.name not in HEIGHT_COSTS:
            return None
        at_rest = zrange_at_rest(self.cfg.sim)
        return [np.abs(h + at_rest - float(self.cfg.cost.target_height)) for h in heights]

    # -- the loop ----------------------------------------------------------------------------

    def run(
        self, progress: bool = True, stop_requested: Callable[[], bool] = lambda: False
    ) -> list[RolloutRow]:
        """Runs the remaining rollouts; returns the table's rows.

        ``stop_requested`` is polled before each rollout and before each training: when it
        returns True the run raises ``KeyboardInterrupt`` there (rollouts so far are committed).
        A signal handler's ``KeyboardInterrupt`` alone is not enough: Python drops an exception
        raised while a weakref callback or ``__del__`` runs ("Exception ignored in ..."), and
        JAX runs many, so a Ctrl-C can vanish.
        """

        def check():
            if stop_requested():
                raise KeyboardInterrupt("stop requested")

        exp = self.cfg.experiment
        fresh = RunState(-1, ds_lib.empty_dataset(), [], [])
        state = load_state(self.run_dir) if self.resume else fresh
        params = norm = None
        if state.rollout >= 0:
            ck = self.ckpt.restore(state.rollout, spec=self.model.spec)
            if ck.fingerprint != state.dataset.fingerprint():
                raise RuntimeError(
                    f"checkpoint {state.rollout} was trained on other data than dataset.npz"
                )
            params, norm = ck.params, ck.normalizer
            print(f"resuming {self.run_dir} after rollout {state.rollout}")
        if exp.note:
            print(f"[{exp.name}] {exp.note}")
        print(format_header())
        for row in state.rows:
            print(format_row(row))

        bar = tqdm(
            total=exp.num_rollouts + 1, initial=state.rollout + 1, desc="rollouts",
            disable=not progress, leave=True,
        )  # fmt: skip
        try:
            for r in range(state.rollout + 1, exp.num_rollouts + 1):
                check()
                t0 = time.perf_counter()
                bar.set_description(f"rollout {r}/{exp.num_rollouts}")
                trained_points = len(state.dataset)
                if r == 0:
                    new, flights, trajs = self.initial_rollout(bar)
                else:
                    offset = 1 + max((f["flight_id"] for f in state.flights), default=-1)
                    new, flights, trajs = self.mpc_rollout(r, params, norm, offset, bar)
                dataset = ds_lib.concatenate([state.dataset, new])
                check()
                bar.set_postfix_str(f"training on {len(dataset)} points")
                result = self.train(dataset, r, params, progress)
                params, norm = result.params, result.normalizer
                self.ckpt.save_result(r, result, self.cfg.train, config=self.config_text, rollout=r)
                times = np.concatenate([t.flight_time for t in trajs])
                reasons = np.concatenate([t.reason for t in trajs])
                pr = np.concatenate([flown_pitch_roll(t) for t in trajs])
                heights = [h for t in trajs for h in airborne_heights(t)]
                row = summarize_flights(
                    r, times, reasons, sim_constants.REASONS, pr, len(new), trained_points,
                    self.cfg.sim.max_time_s, time.perf_counter() - t0,
                    heights_m=heights, height_errors_m=self.height_errors(heights),
                )  # fmt: skip
                state = RunState(r, dataset, state.flights + flights, state.rows + [row])
                _commit(self.run_dir, state)
                (tqdm.write if progress else print)(format_row(row))
                if exp.plots:
                    self._plot_safely(state, params, norm)
                bar.update(1)
        except KeyboardInterrupt:
            bar.close()
            print(
                f"\ninterrupted: rollouts 0..{state.rollout} are saved in {self.run_dir}; continue "
                f"with: python scripts/learn.py resume=true resume_dir={self.run_dir}"
            )
            raise
        bar.close()
        self.ckpt.close()
        return state.rows

    def _plot_safely(self, state: RunState, params, norm) -> None:
        """A figure never turns a finished rollout into a failed run: errors become a warning."""
        try:
            self.plot(state, params, norm)
        except Exception as e:  # noqa: BLE001 - any plotting failure is reported, not raised
            print(
                f"warning: figures of rollout {state.rollout} not written: {type(e).__name__}: {e}"
            )

    def plot(self, state: RunState, params, norm) -> None:
        d = self.run_dir
        plots.learning_curve(
            state.rows, os.path.join(d, "learning_curve.png"), self.cfg.sim.max_time_s
        )
        fr = {f["flight_id"]: f["rollout"] for f in state.flights}
        plots.pitch_rollouts(state.dataset, fr, self.hz, os.path.join(d, "pitch_rollouts.png"))
        plots.time_vs_points(
            state.rows, os.path.join(d, "time_vs_points.png"), self.cfg.control.name
        )
        present = set(np.unique(state.dataset.flight_ids).tolist())
        last = [
            f for f in state.flights if f["rollout"] == state.rollout and f["flight_id"] in present
        ]
        longest = max(last, key=lambda f: f["points"]) if last else None
        if longest is not None and longest["points"] > self.model.spec.history + 1:
            truth, one, multi = flight_predictions(
                self.model, params, norm, state.dataset, longest["flight_id"],
                self.cfg.experiment.eval_multistep,
            )  # fmt: skip
            spec = self.model.spec
            pred = spec.predicted_channels  # e.g. the height: one more panel
            plots.predictions(
                truth, one, multi, self.hz, os.path.join(d, "predictions.png"),
                dims=(*plots.DEFAULT_DIMS, *(spec.channel_index(c) for c in pred)),
                names=(*ds_lib.STATE_NAMES, *pred),
            )  # fmt: skip
