"""Fly a Crazyflie (or the simulated one over UDP) from a script.

Fly F flights with a checkpointed model (MPC), or a plain controller, or run the paper's learning
loop on the robot (``scripts/learn.py``'s loop, :func:`learn`: random-action flights, then per
rollout: retrain on all flights so far, fly F flights, print the appendix-table row; resumable
with ``resume=true``)::

    python -m sim.udp_crazyflie --port 19850 &                # the simulated Crazyflie
    python scripts/fly.py hardware=sim_udp fly.controller=pd fly.flights=2
    python scripts/fly.py hardware=crazyflie fly.checkpoint=outputs/learn_hover/<date> \\
        fly.flights=10
    python scripts/fly.py hardware=crazyflie fly.checkpoint=<dir> planner=mppi   # CEM/MPPI too
    python scripts/fly.py hardware=sim_udp fly.learn=true experiment.num_rollouts=3 \\
        experiment.flights_per_rollout=5            # add resume=true to continue the run

The config is the root config of ``scripts/learn.py`` (``conf/config.yaml``: groups vehicle, model,
planner, cost, sim, hardware, control, experiment; schemas in :mod:`mbrl_jax.config`) through
``conf/fly.yaml``, which defaults to ``experiment=paper`` and flies the vehicle named like the
``hardware`` link (``conf/vehicle/``; ``vehicle=<name>`` picks another): the planner's and cost's
action box is centred on its ``vehicle.equilibrium_pwm`` (planner sigma: ``vehicle.sigma``);
fly.py's own fields are the ``fly`` node (:class:`mbrl_jax.config.FlyConfig`); the control rate
is ``control.hz`` (``control=25hz``), which ``hardware.control_hz`` follows.

Every flight is journaled in ``hardware.log_dir`` (``flight_XXXX.mbrlog`` + ``.npz``, the
dataset format ``scripts/learn.py`` reads). Exit status: 0 when the last flight ended normally
(airborne time up, the angle limit, a landing, or no liftoff; ``learn=true``: every rollout
done), 130 when a signal stopped the learning loop between flights, 1 on any other safety stop or a
link that cannot be opened (a required height deck missing included, or a deck the model's
channels need: the height, the velocity estimate's Flow v2 deck; message printed), 2 on a
config error (every group is range-checked before any work: :func:`mbrl_jax.config.validate`).
"""

from __future__ import annotations

import logging
import os
import sys

import hydra
import numpy as np
from omegaconf import OmegaConf

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mbrl_jax.config import CONF_DIR, Config, freeze  # noqa: E402
from mbrl_jax.hardware import session  # noqa: E402
from mbrl_jax.hardware.pd import AttitudePD, HoverController, RandomActions  # noqa: E402
from mbrl_jax.training.checkpoint import CheckpointError, CheckpointManager  # noqa: E402


def checkpoint_dir(path: str) -> str:
    """``fly.checkpoint=`` as given, or its ``checkpoints/`` (a run directory or a log_dir)."""
    sub = os.path.join(path, "checkpoints")
    return sub if os.path.isdir(sub) else path


def planner_line(cfg: Config) -> str:
    """One line naming the MPC's planner, its sizes and its action box (as composed)."""
    p = cfg.planner
    return (
        f"planner: {p.name} N={p.num_samples} T={p.horizon} sigma={p.sigma:g} "
        f"p_eq={[round(x) for x in p.p_eq]}"
    )


def mpc_from_checkpoint(cfg: Config):
    from mbrl_jax.planning.controller import MPCController

    path = checkpoint_dir(cfg.fly.checkpoint)
    with CheckpointManager(path, create=False) as mngr:
        ck = mngr.restore()
    print(f"model: {path} step {ck.step} (rollout {ck.rollout})", flush=True)
    print(planner_line(cfg), flush=True)
    return MPCController(ck.model(), ck.params, ck.normalizer, cfg.planner, cfg.cost, cfg.seed)


def make_controller(cfg: Config):
    hw, checkpoint = cfg.hardware, cfg.fly.checkpoint
    kind = cfg.fly.controller
    if kind == "auto":
        kind = "mpc" if checkpoint else "pd"
        print(f"fly.py: controller={kind}" + ("" if checkpoint else " (no checkpoint given)"))
    if kind == "pd":
        return AttitudePD(hw.equilibrium_pwm)
    if kind == "hover":
        return HoverController(hw.equilibrium_pwm)
    if kind == "random":
        return RandomActions(
            hw.equilibrium_pwm, hw.sigma, np.random.default_rng(cfg.seed), profile=cfg.explore
        )
    if not checkpoint:
        raise ValueError(
            "fly.controller=mpc needs fly.checkpoint=<dir> (or fly.controller=pd|hover|random)"
        )
    return mpc_from_checkpoint(cfg)


def learn(cfg: Config, config_text: str | None = None) -> list:
    """The paper's loop on the robot: :class:`mbrl_jax.experiment.learn_hover.Experiment`, the
    loop of ``scripts/learn.py``, flying through :class:`~mbrl_jax.hardware.session.RadioCollector`.

    The run directory is ``hardware.log_dir``: next to the journals it holds the run's
    ``dataset.npz``, ``flights.csv``, ``rollouts.csv`` (the appendix table), ``progress.json``
    and ``checkpoints/<rollout>``; ``resume=true`` continues it after its last committed rollout,
    reusing the flights of the interrupted rollout that are already journaled. Returns the
    table's rows; a flight that ends the session raises :class:`~.session.RadioStopped`."""
    from mbrl_jax.data.history import ordered_channels
    from mbrl_jax.experiment.learn_hover import Experiment, StopOnSignal

    hw = cfg.hardware
    if cfg.resume_dir:
        raise ValueError(
            "fly.py resumes the run in hardware.log_dir: pass resume=true hardware.log_dir=<dir>"
        )

    def radio(model):
        # the model's extra channels: a height model and no deck stop here, before arming
        link = session.open_link(hw, channels=ordered_channels(cfg.model.extra_channels))
        return session.RadioCollector(cfg, model, link, reuse=cfg.resume)

    exp = Experiment(
        cfg, hw.log_dir, config_text, resume=cfg.resume, collector=radio,
        resume_command="python scripts/fly.py fly.learn=true resume=true "
        "hardware.log_dir={run_dir} (and this run's other overrides)",
    )  # fmt: skip
    # outside a flight a signal stops the loop at once (rollouts so far are committed); in a
    # flight the session's Guardian owns SIGINT/SIGTERM (motors stopped, session ended)
    stop = StopOnSignal.install()
    try:
        print(planner_line(cfg), flush=True)
        rows = exp.run(progress=cfg.progress, stop_requested=stop.requested)
    finally:
        exp.collector.link.close()
        exp.ckpt.close()
    print(f"fly.py: models in {exp.ckpt.directory} (fly them with fly.checkpoint=<that dir>)")
    return rows


@hydra.main(config_path=CONF_DIR, config_name="fly", version_base=None)
def main(dcfg) -> None:
    for noisy in ("cflib", "absl", "jax"):  # orbax logs every file at INFO, jax its backends
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        cfg: Config = freeze(dcfg)  # ranges of every group checked (ConfigError, a ValueError)
        controller = None if cfg.fly.learn else make_controller(cfg)
    except (ValueError, OSError, CheckpointError) as e:
        print(f"fly.py: config error: {e}", file=sys.stderr, flush=True)
        sys.exit(2)
    print(
        f"fly.py: {cfg.hardware.uri} mode={cfg.hardware.command_mode} "
        f"{cfg.hardware.control_hz:g} Hz, height_sensor={cfg.hardware.height_sensor}, "
        f"logs in {cfg.hardware.log_dir}",
        flush=True,
    )
    if cfg.fly.learn:
        try:
            rows = learn(cfg, OmegaConf.to_yaml(dcfg, resolve=True))
        except session.RadioStopped as e:
            print(f"fly.py: stopped: {e}", file=sys.stderr, flush=True)
            sys.exit(1)
        except KeyboardInterrupt:
            sys.exit(130)
        except Exception as e:  # noqa: BLE001 - the link (motors stopped) is closed by now
            print(f"fly.py: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
            sys.exit(1)
        print(f"fly.py: {len(rows)} rollout(s) done, motors off", flush=True)
        return
    try:
        results = session.run_flights(
            cfg.hardware, controller, cfg.fly.flights, takeoff=cfg.takeoff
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
