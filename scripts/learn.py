"""Learn to hover in simulation, rollout by rollout (Lambert et al. 2019 sec. VI).

    python scripts/learn.py                        # the CPU default (minutes)
    python scripts/learn.py experiment=paper       # the paper's sizes (a GPU)
    python scripts/learn.py -m control=25hz,50hz   # a sweep (hydra multirun)
    python scripts/learn.py resume=true            # continue the newest run of this experiment
    python scripts/learn.py resume_dir=outputs/learn_hover/<date>   # continue that run

The run directory is hydra's (``outputs/<experiment>/<date>``); see
:mod:`mbrl_jax.experiment.learn_hover` for what it holds.

A resumed run keeps the config it was started with (:func:`resumed_config`): its overrides
(``overrides.yaml`` in the run directory) are composed again and its
``config.yaml`` laid over them, so ``resume_dir=...`` alone continues ``experiment=paper``. Only
how it reports may change (:data:`RUNTIME_KEYS`); an override that would change what it
computes is refused, naming the key (``experiment.num_rollouts`` may grow: a run extended).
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

# what a resumed run may change: how it reports, and how many rollouts it runs (rollout r's
# randomness is fold_in(seed, r): the rollouts done are what a longer run would have done)
RUNTIME_KEYS = ("resume", "resume_dir", "progress", "experiment.plots", "experiment.num_rollouts")


# the overrides a run was started with, written into its folder at the start (hydra's own copy,
# .hydra/overrides.yaml, is rewritten by a resume whose hydra.run.dir is the run folder)
OVERRIDES_FILE = "overrides.yaml"


def _flat(node, prefix: str = "") -> dict:
    """``{dotted key: value}`` of a resolved config (lists kept whole)."""
    out = {}
    for k, v in node.items():
        key = f"{prefix}{k}"
        out.update(_flat(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def _split(overrides) -> tuple[list[str], list[str]]:
    """``(run-time, the others)`` of hydra overrides ``key=value``, by :data:`RUNTIME_KEYS`."""
    keys = [o.split("=", 1)[0].lstrip("+~") for o in overrides]
    runtime = [o for o, k in zip(overrides, keys, strict=True) if k in RUNTIME_KEYS]
    return runtime, [o for o, k in zip(overrides, keys, strict=True) if k not in RUNTIME_KEYS]


def resumed_config(dcfg: DictConfig, run_dir: str, task: list[str]) -> DictConfig:
    """The config of the run in ``run_dir``, to continue it.

    Its saved overrides are composed again (so each group, the planner's type included, is the
    one it ran with), the run-time keys of this command's ``task`` overrides (:data:`RUNTIME_KEYS`)
    are added, and the run's ``config.yaml`` is laid over the result (its values win where the
    presets changed since). Raises ``SystemExit`` (one line) when ``task`` holds an override that
    would change the run's config, or the run directory has no ``config.yaml``.
    """
    from hydra import compose

    path = os.path.join(run_dir, "config.yaml")
    if not os.path.exists(path):
        raise SystemExit(f"error: {run_dir}: no config.yaml, cannot resume it")
    saved_yaml = OmegaConf.load(path)
    runtime, semantic = _split(task)
    saved_ov = semantic  # a run folder made without learn.py: this command's overrides
    for name in (OVERRIDES_FILE, os.path.join(".hydra", "overrides.yaml")):  # ours, then hydra's
        if os.path.exists(os.path.join(run_dir, name)):
            saved_ov = _split(list(OmegaConf.load(os.path.join(run_dir, name))))[1]
            break
    cfg = compose(config_name="config", overrides=saved_ov + runtime)
    try:
        cfg = OmegaConf.merge(cfg, {k: v for k, v in saved_yaml.items() if k not in RUNTIME_KEYS})
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(runtime), {"resume_dir": run_dir})
    except Exception as e:  # a key the schema no longer has, a value of the wrong type
        raise SystemExit(f"error: {path} does not fit today's config schema: {e}") from None
    if semantic:  # this command asked for something: it must be what the run already is
        mine = _flat(OmegaConf.to_container(dcfg, resolve=True))
        run = _flat(OmegaConf.to_container(cfg, resolve=True))
        diff = [
            f"{k} (run: {run.get(k)!r}, here: {mine.get(k)!r})"
            for k in sorted(set(mine) | set(run))
            if k not in RUNTIME_KEYS and mine.get(k) != run.get(k)
        ]
        if diff:
            raise SystemExit(
                f"error: resuming {run_dir}: this command's config differs from the run's at "
                f"{'; '.join(diff[:4])}{' ...' if len(diff) > 4 else ''}. A resumed run keeps "
                "its config: drop those overrides (resume_dir alone continues it)"
            )
    return cfg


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
    out = HydraConfig.get().runtime.output_dir
    if dcfg.resume or dcfg.resume_dir:
        run_dir = dcfg.resume_dir or latest_run(dcfg.experiment.name, out)
        dcfg = resumed_config(dcfg, run_dir, list(HydraConfig.get().overrides.task))
    try:
        cfg = freeze(dcfg)
    except ConfigError as e:  # a value out of range: one line, before any work
        raise SystemExit(f"config error: {e}") from None
    from mbrl_jax.experiment.learn_hover import Experiment, StopOnSignal

    stop = StopOnSignal.install()  # SIGTERM too (Slurm preemption): save, then exit
    resume = bool(cfg.resume_dir)
    run_dir = cfg.resume_dir or out
    try:
        exp = Experiment(cfg, run_dir, OmegaConf.to_yaml(dcfg, resolve=True), resume=resume)
    except RuntimeError as e:
        raise SystemExit(f"error: {e}") from None
    if not resume:
        task = _split(list(HydraConfig.get().overrides.task))[1]
        OmegaConf.save(OmegaConf.create(task), os.path.join(run_dir, OVERRIDES_FILE))
    try:
        exp.run(progress=cfg.progress, stop_requested=stop.requested)
    except KeyboardInterrupt:
        sys.exit(130)
    print(f"results in {run_dir}")


if __name__ == "__main__":
    main()
