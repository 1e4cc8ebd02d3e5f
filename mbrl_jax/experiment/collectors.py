"""Where the learning loop's flights come from: one interface, the simulator and the radio.

The loop of :mod:`mbrl_jax.experiment.learn_hover` asks a collector for each rollout's flights::

    collected = collector.collect(model, key, rollout, first_flight_id, progress)

``model`` is ``None`` for rollout 0 (the paper's random-action flights) and otherwise the
``(params, normalizer)`` of the model the loop trained after the previous rollout, which the
collector's MPC plans with. The answer is a :class:`Collected`: the new dataset rows (the
project's :class:`~mbrl_jax.data.dataset.TransitionDataset`, flight ids above every committed
one), one record per flight for ``flights.csv``, and the per-flight numbers of the appendix
table's row. Rows are data the trainer reads as it reads any flight log; how a collector gets
them is its own business:

* :class:`SimCollector` flies a rollout's ``experiment.flights_per_rollout`` flights at once on
  the batched simulator (:func:`mbrl_jax.experiment.flights.fly`), rollout 0 until
  ``experiment.initial_points`` rows exist (:func:`~mbrl_jax.experiment.flights.collect_random`);
  its randomness is ``key``'s only.
* :class:`mbrl_jax.hardware.session.RadioCollector` flies them one after the other on a
  Crazyflie over cflib, journaling each flight as ``scripts/fly.py`` always has.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import jax
import numpy as np

from mbrl_jax.data import dataset as ds_lib
from mbrl_jax.experiment.flights import (
    Trajectory,
    airborne_heights,
    collect_random,
    flown_pitch_roll,
    fly,
    mpc_flight_policy,
    trajectory_to_dataset,
)
from mbrl_jax.hardware.pd import explore_cap
from mbrl_jax.models.dynamics import Normalizer
from mbrl_jax.planning.base import p_eq_array
from mbrl_jax.planning.controller import make_policy
from sim import constants as sim_constants
from sim.episode import episode_steps, takeoff_gains, takeoff_schedule
from sim.fast_env import make_env

# (flights done, steps flown of the current batch): a progress bar's hook
Progress = Callable[[int, int], None]


class Collected(NamedTuple):
    """One rollout's flights, as the learning loop stores and tabulates them.

    Attributes:
      dataset: the new rows (``N`` transitions), flight-major.
      flights: per flight ``{flight_id, rollout, time_s, reason, points}`` (``points``: its rows
        in ``dataset``), the lines of ``flights.csv``.
      times_s: ``[F]`` airborne seconds per flight. reasons: ``[F]`` int, index into
        ``reason_names``, why each flight ended.
      pitch_roll_deg: ``[m, 2]`` logged (pitch, roll) of the steps the table's RMS angle covers.
      heights_m: per flight the true heights above rest of its airborne steps (``None``: the
        collector does not know the true height, as on a robot).
      time_cap_s: the airborne-time cap a flight ends at.
    """

    dataset: ds_lib.TransitionDataset
    flights: list[dict]
    times_s: np.ndarray
    reasons: np.ndarray
    reason_names: tuple[str, ...]
    pitch_roll_deg: np.ndarray
    heights_m: list[np.ndarray] | None
    time_cap_s: float


class Collector(Protocol):
    """What the learning loop flies with (see the module docstring)."""

    def collect(
        self,
        model: tuple[Any, Normalizer] | None,
        key: jax.Array,
        rollout: int,
        first_flight_id: int,
        progress: Progress | None = None,
    ) -> Collected: ...


def identity_normalizer(spec) -> Normalizer:
    """Unit statistics: a placeholder for building the policy before any model is trained."""
    s_in, a, s = spec.in_state_dim, spec.action_dim, spec.state_dim
    z, o = np.zeros, np.ones
    return Normalizer(z(s_in, np.float32), o(s_in, np.float32), z(a, np.float32),
                      o(a, np.float32), z(s, np.float32), o(s, np.float32))  # fmt: skip


def _flight_records(traj: Trajectory, rollout: int, offset: int) -> list[dict]:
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


class SimCollector:
    """The batched simulator of a config (``cfg.sim`` at ``cfg.control.hz``) and the MPC of its
    planner and cost on ``model``'s dynamics, built once; each rollout passes its params in."""

    def __init__(self, cfg: Any, model):
        self.cfg = cfg
        hz = float(cfg.control.hz)
        self.env = make_env(cfg.sim, hz)
        self.max_steps = episode_steps(cfg.sim, hz)
        self.p_eq = np.asarray(p_eq_array(cfg.planner))
        # the vehicle's equilibrium PWMs, not the simulator's true hover: as on a real robot
        self.takeoff = takeoff_schedule(cfg.takeoff, self.p_eq, hz)
        self.takeoff_gains = takeoff_gains(cfg.takeoff)  # None: the ramp flown open loop
        params0 = model.init(jax.random.key(0))
        self.mpc = make_policy(model, params0, identity_normalizer(model.spec),
                               cfg.planner, cfg.cost)  # fmt: skip
        self.mpc_policy = mpc_flight_policy(self.mpc, tuple(model.spec.extra_channels))
        # the random-action flights (cfg.explore): their own airborne cap, explore.max_s
        cap = explore_cap(cfg.explore, float(cfg.sim.max_time_s))
        if cap < float(cfg.sim.max_time_s):
            sim_r = dataclasses.replace(cfg.sim, max_time_s=cap)
            self.env_random, self.max_steps_random = make_env(sim_r, hz), episode_steps(sim_r, hz)
        else:
            self.env_random, self.max_steps_random = self.env, self.max_steps

    def collect(self, model, key, rollout, first_flight_id, progress=None) -> Collected:
        exp, num = self.cfg.experiment, self.cfg.experiment.flights_per_rollout
        if model is None:
            ds, trajs = collect_random(
                self.env_random, key, exp.initial_points, self.p_eq, takeoff=self.takeoff,
                num_flights=num, max_steps=self.max_steps_random, chunk=exp.chunk_steps,
                progress=progress, flight_id_offset=first_flight_id,
                takeoff_gains=self.takeoff_gains, explore=self.cfg.explore,
            )  # fmt: skip
            flights = [
                f
                for i, t in enumerate(trajs)
                for f in _flight_records(t, rollout, first_flight_id + i * num)
            ]
            # the cut drops the last flights' rows: the flight table lists what the data holds
            ids, counts = np.unique(ds.flight_ids, return_counts=True)
            kept = dict(zip(ids.tolist(), counts.tolist(), strict=True))
            flights = [
                dict(f, points=kept[f["flight_id"]]) for f in flights if f["flight_id"] in kept
            ]
        else:
            params, norm = model
            ps = self.mpc.init(num, params, norm)
            traj = fly(
                self.env, self.mpc_policy, ps, key, num, self.max_steps, self.takeoff,
                chunk=exp.chunk_steps, progress=progress, takeoff_gains=self.takeoff_gains,
            )  # fmt: skip
            ds, flights, trajs = (
                trajectory_to_dataset(traj, first_flight_id),
                _flight_records(traj, rollout, first_flight_id),
                [traj],
            )
        return Collected(
            dataset=ds,
            flights=flights,
            times_s=np.concatenate([t.flight_time for t in trajs]),
            reasons=np.concatenate([t.reason for t in trajs]),
            reason_names=sim_constants.REASONS,
            pitch_roll_deg=np.concatenate([flown_pitch_roll(t) for t in trajs]),
            heights_m=[h for t in trajs for h in airborne_heights(t)],
            # rollout 0's flights end at their own cap (explore.max_s) when it is shorter
            time_cap_s=float((self.env_random if model is None else self.env).cfg.max_time_s),
        )
