"""Learn to hover in simulation, rollout by rollout (Lambert et al. 2019 sec. VI).

    python scripts/learn.py                        # the CPU default (minutes)
    python scripts/learn.py experiment=paper       # the paper's sizes (a GPU)
    python scripts/learn.py -m control=25hz,50hz   # a sweep (hydra multirun)
    python scripts/learn.py resume=true            # continue the newest run of this experiment
    python scripts/learn.py resume_dir=outputs/learn_hover/<date>   # continue that run

The run directory is hydra's (``outputs/<experiment>/<date>``); see
:mod:`mbrl_jax.experiment.learn_hover` for what it holds.
"""

from __future__ import annotations

import glob
import logging
import os
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mbrl_jax.config import CONF_DIR, ConfigError, freeze  # noqa: E402


def latest_run(experiment_name: str, exclude: str) -> str:
    """Newest run directory of an experiment that has finished at least one rollout."""
    runs = [
        os.path.dirname(p)
        for p in glob.glob(os.path.join("outputs", experiment_name, "*", "progress.json"))
        if os.path.abspath(os.path.dirname(p)) != os.path.abspath(exclude)
    ]
    if not runs:
        raise SystemExit(f"resume=true: no finished rollout under outputs/{experiment_name}/")
    return max(runs, key=os.path.getmtime)


@hydra.main(config_path=CONF_DIR, config_name="config", version_base=None)
def main(dcfg: DictConfig) -> None:
    for noisy in ("absl", "jax"):  # orbax logs every file at INFO, jax its backend probing
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        cfg = freeze(dcfg)
    except ConfigError as e:  # a value out of range: one line, before any work
        raise SystemExit(f"config error: {e}") from None
    from mbrl_jax.experiment.learn_hover import Experiment, StopOnSignal

    stop = StopOnSignal.install()  # SIGTERM too (Slurm preemption): save, then exit
    out = HydraConfig.get().runtime.output_dir
    resume = bool(cfg.resume or cfg.resume_dir)
    run_dir = cfg.resume_dir or (latest_run(cfg.experiment.name, out) if cfg.resume else out)
    try:
        exp = Experiment(cfg, run_dir, OmegaConf.to_yaml(dcfg, resolve=True), resume=resume)
    except RuntimeError as e:
        raise SystemExit(f"error: {e}") from None
    try:
        exp.run(progress=cfg.progress, stop_requested=stop.requested)
    except KeyboardInterrupt:
        sys.exit(130)
    print(f"results in {run_dir}")


if __name__ == "__main__":
    main()
