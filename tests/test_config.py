"""Tests of :mod:`mbrl_jax.config`: composing, freezing and writing back the project's config."""

from __future__ import annotations

import dataclasses

import pytest
from omegaconf import OmegaConf

from mbrl_jax.config import compose, freeze, to_yaml


@pytest.mark.parametrize("experiment", ["learn_hover", "tiny", "paper", "hover_height"])
def test_to_yaml_of_a_frozen_config_equals_the_composed_one(experiment):
    # dict fields (train.prune_params, a dict of dicts) freeze to tuples of pairs and must come
    # back as mappings, lists as lists: the run directory's config.yaml is what a reader trusts
    composed = compose([f"experiment={experiment}"])
    text = to_yaml(freeze(composed))
    assert OmegaConf.to_container(OmegaConf.create(text)) == OmegaConf.to_container(
        composed, resolve=True
    )
    assert "prune_params:\n" in text and "max_jump: 8.0" in text


def test_hover_height_preset_plans_with_mppi_on_more_random_data():
    """``experiment=hover_height`` plans with MPPI on a first model of 1600 random-action points
    (benchmarks/RESULTS.md, "What the learned model lacks"); the paper's planner and data stay a
    pair of overrides away, and the main job and the GPU preset keep the paper's planner."""
    cfg = freeze(compose(["experiment=hover_height"]))
    assert (cfg.planner.name, cfg.planner.num_samples, cfg.experiment.initial_points) == (
        "mppi", 400, 1600,
    )  # fmt: skip
    assert cfg.model.extra_channels == ("zrange",) and cfg.cost.name == "hover_height"
    assert cfg.planner.offset_rate == 0.2  # the MPC's offset estimate: this preset only
    old = ["experiment=hover_height", "planner=random_shooter", "experiment.initial_points=394"]
    old = freeze(compose(old))
    assert (old.planner.name, old.planner.num_samples, old.experiment.initial_points) == (
        "random_shooter", 400, 394,
    )  # fmt: skip
    main = freeze(compose([]))
    assert (main.planner.name, main.experiment.initial_points, main.cost.name) == (
        "random_shooter", 394, "hover",
    )  # fmt: skip
    paper = freeze(compose(["experiment=hover_height_paper"]))
    assert (paper.planner.name, paper.planner.num_samples) == ("random_shooter", 5000)
    assert main.planner.offset_rate == paper.planner.offset_rate == 0.0


def test_frozen_config_refuses_writes_and_hashes():
    cfg = freeze(compose(["experiment=tiny"]))
    with pytest.raises(dataclasses.FrozenInstanceError, match="frozen"):
        cfg.seed = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.planner.num_samples = 1
    assert hash(cfg) == hash(freeze(compose(["experiment=tiny"])))
    assert isinstance(cfg.train.prune_params, tuple)
