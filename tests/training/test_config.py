"""Model and train configs: paper defaults, the one accepted form, validation, the yaml files."""

import dataclasses

import pytest
from omegaconf import OmegaConf

from mbrl_jax.data.prune import DEFAULT_RULES
from mbrl_jax.models.dynamics import DynamicsSpec
from mbrl_jax.training.config import (
    ModelConfig,
    TrainConfig,
    dynamics_spec,
    prune_rules,
    train_config_from_dict,
    train_hyper,
    validate_train_config,
)


def test_paper_defaults():
    t = TrainConfig()
    assert (t.lr, t.batch_size, t.epochs) == (5e-4, 32, 60)
    assert t.prune == tuple(DEFAULT_RULES) and t.normalizer == "recompute"
    spec = dynamics_spec(ModelConfig())
    assert spec == DynamicsSpec()
    assert spec.in_dim == 52 and spec.hidden == (250, 250) and spec.delta_dims == (3, 4, 5)


def test_the_schema_objects_are_the_only_form_and_freeze_keeps_their_meaning():
    import mbrl_jax.config as central

    custom = TrainConfig(lr=1e-3, prune=("pwm_range",), prune_params={"pwm_range": {"low": 1.0}})
    frozen = central.freeze(custom)
    assert frozen == custom and validate_train_config(frozen) is frozen
    assert prune_rules(frozen) == prune_rules(custom) == {"pwm_range": {"low": 1.0}}
    assert train_hyper(frozen) == train_hyper(custom) and hash(frozen) == hash(custom)
    with pytest.raises(TypeError):  # the frozen mapping refuses writes
        frozen.prune_params["pwm_range"]["low"] = 2.0
    # a checkpoint's JSON comes back as the same immutable config
    assert train_config_from_dict(dataclasses.asdict(custom)) == frozen
    m = ModelConfig(num_members=3, hidden=(64,), extra_channels=("vbat",))
    for form in (m, central.freeze(m)):
        spec = dynamics_spec(form)
        assert spec.hidden == (64,) and spec.extra_channels == ("vbat",) and spec.in_dim == 56
    hash(dynamics_spec(m))  # static under jit
    for other in (OmegaConf.structured(custom), dataclasses.asdict(custom)):
        with pytest.raises(TypeError, match="expected a TrainConfig .*freeze"):
            train_hyper(other)
    with pytest.raises(TypeError, match="expected a ModelConfig"):
        dynamics_spec(OmegaConf.structured(m))


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"epochs": 0}, "epochs"),
        ({"val_fraction": 1.0}, "val_fraction"),
        ({"bucket_rows": 48}, "bucket_rows"),
        ({"normalizer": "sometimes"}, "normalizer"),
        ({"prune": ["euler_jump"]}, "prune"),
    ],
)
def test_invalid_train_values_name_the_field(kw, field):
    with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
        validate_train_config(TrainConfig(**kw))


def test_unknown_keys_and_bad_model_values():
    with pytest.raises(ValueError, match="unknown keys \\['lrate'\\]"):
        train_config_from_dict({"lrate": 1e-3})
    with pytest.raises(ValueError, match="delta_dims"):
        dynamics_spec(ModelConfig(delta_dims=(9,)))
    with pytest.raises(ValueError, match="extra_channels: unknown channel 'temp'"):
        dynamics_spec(ModelConfig(extra_channels=("temp",)))
    with pytest.raises(ValueError, match="hidden"):
        dynamics_spec(ModelConfig(hidden=()))


@pytest.mark.parametrize(
    "name, members, hidden", [("pe", 5, (250, 250)), ("pe_small", 3, (128, 128))]
)
def test_model_yaml_files(name, members, hidden):
    from hydra import compose, initialize_config_dir

    import mbrl_jax.config as central

    with initialize_config_dir(config_dir=central.CONF_DIR, version_base=None):
        cfg = compose(config_name=f"model/{name}")
    assert OmegaConf.get_type(cfg.model) is ModelConfig  # extends the schema
    spec = dynamics_spec(central.freeze(OmegaConf.to_object(cfg.model)))
    assert spec.num_members == members and spec.hidden == hidden
    assert spec.history == 4 and spec.delta_dims == (3, 4, 5) and spec.in_dim == 52
    with initialize_config_dir(config_dir=central.CONF_DIR, version_base=None):
        with pytest.raises(Exception, match="hidden"):
            compose(config_name=f"model/{name}", overrides=["model.hidden=wide"])
