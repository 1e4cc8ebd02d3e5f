"""Fly a Crazyflie (or the simulated one over UDP) from a script.

Fly F flights with a checkpointed model (MPC), or a plain controller, or run the paper's learning
loop on the robot (random-action flights, then: retrain on all flights so far, fly a rollout of
F flights, print the appendix-table row, repeat)::

    python -m sim.udp_crazyflie --port 19850 &                # the simulated Crazyflie
    python scripts/fly.py hardware=sim_udp controller=pd flights=2
    python scripts/fly.py hardware=crazyflie checkpoint=outputs/learn_hover/<date> flights=10
    python scripts/fly.py hardware=sim_udp learn=true rollouts=3 flights=5

Every flight is journaled in ``hardware.log_dir`` (``flight_XXXX.mbrlog`` + ``.npz``, the
dataset format ``scripts/learn.py`` reads). Exit status: 0 when the last flight ended normally
(airborne time up, the angle limit, a landing, or no liftoff), 1 on any other safety stop or a
link that cannot be opened (a required height deck missing included; message printed), 2 on a
config error (every group is range-checked before any work: :func:`validate_fly`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sys
import time
from typing import Any

import hydra
import numpy as np
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mbrl_jax.config as config_lib  # noqa: E402 - also registers the config groups' schemas
from mbrl_jax.hardware import flightlog, session  # noqa: E402
from mbrl_jax.hardware.config import HardwareConfig, validate  # noqa: E402
from mbrl_jax.hardware.pd import AttitudePD, HoverController, RandomActions  # noqa: E402
from mbrl_jax.planning.config import CostConfig, RandomShooterConfig  # noqa: E402
from mbrl_jax.training.checkpoint import CheckpointError, CheckpointManager  # noqa: E402
from mbrl_jax.training.config import ModelConfig, TrainConfig  # noqa: E402
from sim.episode import TakeoffProfile, validate_takeoff  # noqa: E402

CONTROLLERS = ("auto", "mpc", "pd", "hover", "random")


@dataclasses.dataclass
class FlyConfig:
    """``scripts/fly.py``'s config; ``hardware`` comes from the ``conf/hardware/`` group.

    Attributes:
      flights: F, flights to fly (per rollout with ``learn``).
      controller: ``auto`` (``mpc`` if a checkpoint is given, else ``pd``), ``mpc`` (needs
        ``checkpoint``), ``pd`` (attitude PD), ``hover`` (constant equilibrium PWMs) or ``random``
        (uniform PWMs in ``equilibrium +- sigma``, the paper's initial data).
      checkpoint: an orbax checkpoint directory of ``mbrl_jax.training.checkpoint`` (its newest
        step is flown), or a directory holding one as ``checkpoints/``: a ``scripts/learn.py``
        run directory or the ``hardware.log_dir`` of a ``learn=true`` run.
      learn: run the learning loop on the robot instead.
      rollouts: R, rollouts of the learning loop.
      initial_flights: random-action flights before the first model.
      planner / cost / model / train: MPC and retraining settings (the planner's action box is
        centred on ``hardware.equilibrium_pwm`` with half-width ``hardware.sigma``).
      takeoff: the open-loop takeoff, as fractions of ``hardware.equilibrium_pwm``: the same
        :class:`sim.episode.TakeoffProfile` (and defaults) as the simulated flights.
    """

    defaults: list[Any] = dataclasses.field(
        default_factory=lambda: ["_self_", {"hardware": "crazyflie"}]
    )
    hardware: HardwareConfig = MISSING
    flights: int = 10
    controller: str = "auto"
    checkpoint: str = ""
    learn: bool = False
    rollouts: int = 12
    initial_flights: int = 5
    planner: RandomShooterConfig = dataclasses.field(default_factory=RandomShooterConfig)
    cost: CostConfig = dataclasses.field(default_factory=CostConfig)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    takeoff: TakeoffProfile = dataclasses.field(default_factory=TakeoffProfile)
    seed: int = 0


ConfigStore.instance().store(name="fly", node=FlyConfig)


def validate_fly(cfg: FlyConfig) -> FlyConfig:
    """Every group of fly.py's config with :mod:`mbrl_jax.config`'s validators, and its own
    fields; raises :class:`~mbrl_jax.config.ConfigError` naming the first bad field."""
    config_lib.validate_model_train(cfg.model, cfg.train)
    config_lib.validate_planner(cfg.planner)
    config_lib.validate_cost(cfg.cost, cfg.model)
    try:
        validate(cfg.hardware)
        validate_takeoff(cfg.takeoff)
    except ValueError as e:
        raise config_lib.ConfigError(str(e)) from None

    def need(ok: bool, name: str, value, what: str) -> None:
        if not ok:
            raise config_lib.ConfigError(f"{name}={value!r}: must be {what}")

    need(cfg.controller in CONTROLLERS, "controller", cfg.controller, f"in {CONTROLLERS}")
    need(cfg.flights >= 1, "flights", cfg.flights, ">= 1")
    need(cfg.rollouts >= 0, "rollouts", cfg.rollouts, ">= 0")
    need(cfg.initial_flights >= 1, "initial_flights", cfg.initial_flights, ">= 1")
    need(cfg.seed >= 0, "seed", cfg.seed, ">= 0")
    return cfg


def planner_for(cfg: FlyConfig) -> RandomShooterConfig:
    """The planner config with its action box taken from the hardware config (a new object)."""
    hw = cfg.hardware
    return dataclasses.replace(cfg.planner, p_eq=tuple(hw.equilibrium_pwm), sigma=hw.sigma)


def checkpoint_dir(path: str) -> str:
    """``checkpoint=`` as given, or its ``checkpoints/`` (a run directory or a log_dir)."""
    sub = os.path.join(path, "checkpoints")
    return sub if os.path.isdir(sub) else path


def mpc_from_checkpoint(cfg: FlyConfig):
    from mbrl_jax.planning.controller import MPCController

    path = checkpoint_dir(cfg.checkpoint)
    with CheckpointManager(path, create=False) as mngr:
        ck = mngr.restore()
    print(f"model: {path} step {ck.step} (rollout {ck.rollout})", flush=True)
    return MPCController(ck.model(), ck.params, ck.normalizer, planner_for(cfg), cfg.cost, cfg.seed)


def make_controller(cfg: FlyConfig):
    hw = cfg.hardware
    kind = cfg.controller
    if kind == "auto":
        kind = "mpc" if cfg.checkpoint else "pd"
        print(f"fly.py: controller={kind}" + ("" if cfg.checkpoint else " (no checkpoint given)"))
    if kind == "pd":
        return AttitudePD(hw.equilibrium_pwm)
    if kind == "hover":
        return HoverController(hw.equilibrium_pwm)
    if kind == "random":
        return RandomActions(hw.equilibrium_pwm, hw.sigma, np.random.default_rng(cfg.seed))
    if not cfg.checkpoint:
        raise ValueError("controller=mpc needs checkpoint=<dir> (or controller=pd|hover|random)")
    return mpc_from_checkpoint(cfg)


def learn(cfg: FlyConfig) -> list:
    """The paper's loop on the robot; prints the appendix table of :mod:`mbrl_jax.experiment`.

    Each retrained model is checkpointed in ``<hardware.log_dir>/checkpoints/<rollout>``."""
    import jax

    from mbrl_jax.data.history import ordered_channels
    from mbrl_jax.experiment import report
    from mbrl_jax.models.dynamics import make_dynamics
    from mbrl_jax.planning.controller import MPCController
    from mbrl_jax.training.config import dynamics_spec
    from mbrl_jax.training.fit import fit

    hw = cfg.hardware
    # the model's extra channels: a height model and no deck stop here, before arming
    link = session.open_link(hw, channels=ordered_channels(cfg.model.extra_channels))
    ckpt = CheckpointManager(os.path.join(hw.log_dir, "checkpoints"))
    rows, results = [], []
    try:
        rng = np.random.default_rng(cfg.seed)
        t = time.monotonic()
        results = session.run_flights(
            hw, RandomActions(hw.equilibrium_pwm, hw.sigma, rng), cfg.initial_flights, link,
            takeoff=cfg.takeoff,
        )  # fmt: skip
        rows.append(session.rollout_row(0, results, 0, hw, time.monotonic() - t))
        model, ctrl, key = make_dynamics(dynamics_spec(cfg.model)), None, jax.random.key(cfg.seed)
        for r in range(1, cfg.rollouts + 1):
            if not results or results[-1].reason not in session.FLIGHT_ENDINGS:
                break
            t = time.monotonic()
            data = flightlog.load_flights(hw.log_dir)
            key, k = jax.random.split(key)
            fitted = fit(model, data, cfg.train, k)
            gaps = {c: n for c, n in fitted.prune_removed.items() if c.startswith("no_")}
            if gaps:  # e.g. steps before the height sensor's first reading
                print(f"fly.py: rollout {r}: rows the model skips as gaps: {gaps}", flush=True)
            ckpt.save_result(r, fitted, cfg.train, rollout=r)
            if ctrl is None:
                ctrl = MPCController(
                    model, fitted.params, fitted.normalizer, planner_for(cfg), cfg.cost, cfg.seed
                )
            else:
                ctrl.set_params(fitted.params, fitted.normalizer)
            results = session.run_flights(hw, ctrl, cfg.flights, link, takeoff=cfg.takeoff)
            rows.append(session.rollout_row(r, results, len(data), hw, time.monotonic() - t))
            print(report.format_header())
            for row in rows:
                print(report.format_row(row), flush=True)
    finally:
        link.close()
        ckpt.close()
    print(f"fly.py: models in {ckpt.directory} (fly them with checkpoint=<that dir>)")
    return results


@hydra.main(config_path="../conf", config_name="fly", version_base=None)
def main(dcfg) -> None:
    cfg: FlyConfig = OmegaConf.to_object(dcfg)
    for noisy in ("cflib", "absl", "jax"):  # orbax logs every file at INFO, jax its backends
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        validate_fly(cfg)
        controller = None if cfg.learn else make_controller(cfg)
    except (ValueError, OSError, CheckpointError) as e:
        print(f"fly.py: config error: {e}", file=sys.stderr, flush=True)
        sys.exit(2)
    print(
        f"fly.py: {cfg.hardware.uri} mode={cfg.hardware.command_mode} "
        f"{cfg.hardware.control_hz:g} Hz, height_sensor={cfg.hardware.height_sensor}, "
        f"logs in {cfg.hardware.log_dir}",
        flush=True,
    )
    try:
        if cfg.learn:
            results = learn(cfg)
        else:
            results = session.run_flights(
                cfg.hardware, controller, cfg.flights, takeoff=cfg.takeoff
            )
    except Exception as e:  # noqa: BLE001 - the link (motors stopped) is closed by now
        print(f"fly.py: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        sys.exit(1)
    last = results[-1] if results else None
    if last is None or last.reason not in session.FLIGHT_ENDINGS:
        print(
            f"fly.py: stopped: {last.message if last else 'no flight'}", file=sys.stderr, flush=True
        )
        sys.exit(1)
    print(f"fly.py: {len(results)} flight(s) done, motors off", flush=True)


if __name__ == "__main__":
    main()
