"""Tests of :mod:`mbrl_jax.config`: composing, freezing and writing back the project's config."""

from __future__ import annotations

import dataclasses

import pytest
from omegaconf import OmegaConf

from mbrl_jax.config import compose, freeze, to_yaml


@pytest.mark.parametrize("experiment", ["learn_hover", "tiny", "paper"])
def test_to_yaml_of_a_frozen_config_equals_the_composed_one(experiment):
    # dict fields (train.prune_params, a dict of dicts) freeze to tuples of pairs and must come
    # back as mappings, lists as lists: the run directory's config.yaml is what a reader trusts
    composed = compose([f"experiment={experiment}"])
    text = to_yaml(freeze(composed))
    assert OmegaConf.to_container(OmegaConf.create(text)) == OmegaConf.to_container(
        composed, resolve=True
    )
    assert "prune_params:\n" in text and "max_jump: 8.0" in text


def test_frozen_config_refuses_writes_and_hashes():
    cfg = freeze(compose(["experiment=tiny"]))
    with pytest.raises(dataclasses.FrozenInstanceError, match="frozen"):
        cfg.seed = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.planner.num_samples = 1
    assert hash(cfg) == hash(freeze(compose(["experiment=tiny"])))
    assert isinstance(cfg.train.prune_params, tuple)
