"""The paper's experiment: learn to hover from scratch, rollout by rollout.

Lambert et al. 2019 sec. VI: an initial model is trained on random-action data; then each rollout
flies F flights from the ground (250 ms open-loop ramp, then MPC on the learned model), logs every
transition, and the model is retrained on all data. The flights come from a collector
(:mod:`mbrl_jax.experiment.collectors`): the batched simulator flies a rollout's F flights at
once (``scripts/learn.py``); the radio flies them one after the other on a Crazyflie
(``scripts/fly.py fly.learn=true``). The loop, its files and resume are the same for both.

Everything a run produces lives in its run directory:

* ``dataset.npz`` every transition so far (rewritten atomically after each rollout);
* ``flights.csv`` one line per flight: flight id, rollout, time, termination reason;
* ``rollouts.csv`` the paper's appendix table, one row per finished rollout;
* ``checkpoints/<r>`` the orbax checkpoint of the model trained after rollout r;
* ``progress.json`` the last finished rollout (written last: it commits a rollout);
* the figures of :mod:`mbrl_jax.experiment.plots`.

Randomness of rollout r comes only from ``fold_in(key(seed), r)``, and a resumed run restores the
exact parameters and data of the last finished rollout, so ``resume`` continues bit-identically
(in simulation; a robot's flights are the robot's).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from tqdm.auto import tqdm

from mbrl_jax.config import to_yaml
from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.experiment import plots
from mbrl_jax.experiment.collectors import Collected, Collector, SimCollector
from mbrl_jax.experiment.evaluation import flight_predictions
from mbrl_jax.experiment.report import (
    RolloutRow,
    format_header,
    format_row,
    read_csv,
    summarize_flights,
    write_csv,
)
from mbrl_jax.models.dynamics import make_dynamics
from mbrl_jax.training import dynamics_spec, fit
from mbrl_jax.training.checkpoint import CheckpointManager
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


class StopOnSignal:
    """SIGINT/SIGTERM handler (Ctrl-C, Slurm preemption) for :meth:`Experiment.run`: raises
    ``KeyboardInterrupt`` and remembers the signal, so the run also stops at its next check
    (``stop_requested=handler.requested``) if Python dropped the exception (one raised inside a
    weakref callback is printed as "Exception ignored" and lost)."""

    def __init__(self):
        self.signum: int | None = None

    @classmethod
    def install(cls) -> StopOnSignal:
        """A handler installed for SIGINT and SIGTERM (from the main thread)."""
        handler = cls()
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, handler)
        return handler

    def __call__(self, signum, frame):
        self.signum = signum
        raise KeyboardInterrupt(f"signal {signum}")

    def requested(self) -> bool:
        return self.signum is not None


class Experiment:
    """Builds the model, trainer and flight collector of a config once; runs rollouts.

    Args:
      cfg: the root config (:class:`mbrl_jax.config.Config`).
      run_dir: where the run's files live (see the module docstring).
      config_text: the YAML saved as ``config.yaml`` (default: ``cfg``'s).
      resume: continue the run in ``run_dir`` after its last committed rollout.
      collector: ``model -> Collector`` (:mod:`mbrl_jax.experiment.collectors`), the source of
        every rollout's flights; default the batched simulator (:class:`SimCollector`).
      resume_command: the command line printed on an interrupt to continue the run.
    """

    def __init__(
        self,
        cfg: Any,
        run_dir: str,
        config_text: str | None = None,
        resume: bool = False,
        collector: Callable[[Any], Collector] | None = None,
        resume_command: str = "python scripts/learn.py resume=true resume_dir={run_dir}",
    ):
        self.cfg = cfg
        self.run_dir = os.path.abspath(run_dir)
        self.paths = _paths(self.run_dir)
        self.resume = resume
        self.resume_command = resume_command.format(run_dir=self.run_dir)
        if not resume and os.path.exists(self.paths["progress"]):
            raise RuntimeError(
                f"{self.run_dir} holds a run already; pass resume=true to continue it"
            )
        if resume and not os.path.exists(self.paths["progress"]):
            raise RuntimeError(f"{self.run_dir}: nothing to resume (no finished rollout there)")
        os.makedirs(self.run_dir, exist_ok=True)
        self.config_text = config_text if config_text is not None else to_yaml(cfg)
        self.hz = float(cfg.control.hz)
        self.model = make_dynamics(dynamics_spec(cfg.model))
        self.ckpt = CheckpointManager(
            self.paths["checkpoints"], max_to_keep=cfg.experiment.keep_checkpoints
        )
        if not resume:
            with open(self.paths["config"], "w") as f:
                f.write(self.config_text)
        # built once and last (the radio's opens a link): the sim's batched MPC, the radio's
        # controller; each rollout passes its params in
        self.collector = (collector or (lambda m: SimCollector(cfg, m)))(self.model)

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
            tcfg = dataclasses.replace(tcfg, progress=False)
        return fit(self.model, dataset, tcfg, k, init_params=init)

    def collect(self, r: int, params, norm, offset: int, bar=None) -> Collected:
        """Rollout ``r``'s flights from the collector: random actions for ``r == 0``, else the
        MPC on ``(params, norm)``; flight ids from ``offset``."""
        model = None if r == 0 else (params, norm)
        num = self.cfg.experiment.flights_per_rollout
        return self.collector.collect(
            model, self.rollout_key(r), r, offset, self._progress(num, bar)
        )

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
                offset = 1 + max((f["flight_id"] for f in state.flights), default=-1)
                got = self.collect(r, params, norm, offset, bar)
                dataset = ds_lib.concatenate([state.dataset, got.dataset])
                check()
                bar.set_postfix_str(f"training on {len(dataset)} points")
                result = self.train(dataset, r, params, progress)
                params, norm = result.params, result.normalizer
                gaps = {c: n for c, n in result.prune_removed.items() if c.startswith("no_")}
                if gaps:  # e.g. a robot's steps before the height sensor's first reading
                    print(f"rollout {r}: rows the model skips as gaps: {gaps}", flush=True)
                self.ckpt.save_result(r, result, self.cfg.train, config=self.config_text, rollout=r)
                heights = got.heights_m
                errors = None if heights is None else self.height_errors(heights)
                row = summarize_flights(
                    r, got.times_s, got.reasons, got.reason_names, got.pitch_roll_deg,
                    len(got.dataset), trained_points, got.time_cap_s, time.perf_counter() - t0,
                    heights_m=heights, height_errors_m=errors,
                )  # fmt: skip
                state = RunState(r, dataset, state.flights + got.flights, state.rows + [row])
                _commit(self.run_dir, state)
                (tqdm.write if progress else print)(format_row(row))
                if exp.plots:
                    self._plot_safely(state, params, norm)
                bar.update(1)
        except BaseException as e:  # an interrupt, or a collector that could not finish
            bar.close()
            what = "interrupted" if isinstance(e, KeyboardInterrupt) else "stopped"
            print(
                f"\n{what}: rollouts 0..{state.rollout} are saved in {self.run_dir}; continue "
                f"with: {self.resume_command}",
                flush=True,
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
