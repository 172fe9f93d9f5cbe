"""Configs round-trip through plain JSON (component types by registered name); bad files give ConfigError."""

import dataclasses
import json

import pytest

from darenerf_plugin import registry
from darenerf_plugin.configs import serialize
from darenerf_plugin.data.scene import default_scene_info
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError


@pytest.mark.parametrize("method", registry.names(registry.METHOD_GROUP))
@pytest.mark.parametrize("preset", ["quick", "paper"])
def test_every_method_config_round_trips(method, preset):
    spec = registry.method(method)
    kind = spec.scene_kinds[0]
    cfg = spec.make_config(preset, default_scene_info(kind))
    d = serialize.to_dict(cfg)
    text = json.dumps(d)
    back = serialize.from_dict(TrainConfig, json.loads(text))
    assert back == cfg
    assert "pickle" not in text


def test_component_types_are_registered_names():
    cfg = registry.method("tensorf").make_config("quick", default_scene_info("static"))
    d = serialize.to_dict(cfg)
    assert d["model"]["_type"] == "models/radiance"
    assert d["model"]["field"]["planes"]["_type"] == "planes/dense"


def test_unknown_component_and_bad_values_are_config_errors():
    cfg = registry.method("tensorf").make_config("quick", default_scene_info("static"))
    d = serialize.to_dict(cfg)
    d["model"]["field"]["planes"]["_type"] = "planes/os.system"
    with pytest.raises(ConfigError, match="unknown component"):
        serialize.from_dict(TrainConfig, d)
    d = serialize.to_dict(cfg)
    d["max_steps"] = "many"
    with pytest.raises(ConfigError, match="max_steps"):
        serialize.from_dict(TrainConfig, d)
    d = serialize.to_dict(cfg)
    d["model"]["bogus"] = 1
    with pytest.raises(ConfigError, match="bogus"):
        serialize.from_dict(TrainConfig, d)


def test_corrupt_file(tmp_path):
    (tmp_path / "config.json").write_text("{ not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        serialize.load_json(TrainConfig, tmp_path / "config.json")


def test_an_unregistered_component_class_is_refused_when_the_config_is_written(tmp_path):
    """A subclass config that no entry point registers could only be rebuilt as its base class: refused at once,
    naming the field, instead of evaluating a different model later."""
    import dataclasses

    from darenerf_plugin.planes.dense import DensePlaneConfig

    @dataclasses.dataclass
    class UnregisteredPlanes(DensePlaneConfig):
        """Not in any entry-point group."""

    cfg = registry.method("tensorf").make_config("quick", default_scene_info("static"))
    cfg.model.field.planes = UnregisteredPlanes()
    with pytest.raises(ConfigError, match=r"config\.model\.field\.planes: .*UnregisteredPlanes is not registered"):
        serialize.save_json(cfg, tmp_path / "config.json")
    assert not (tmp_path / "config.json").exists()


def test_a_saved_config_without_a_field_whose_default_changed_keeps_the_value_it_trained_with():
    """Runs written before world_far_scale existed trained with the box at the far bound (1); rebuilt today they
    must not take the new default 1.1, or evaluation would see another box than training did."""
    from darenerf_plugin.data_parsers.llff import LLFFDataParserConfig
    from darenerf_plugin.data_parsers.plenoptic import PlenopticDataParserConfig

    for cls in (PlenopticDataParserConfig, LLFFDataParserConfig):
        assert cls(data="scene").world_far_scale == 1.1
        d = serialize.to_dict(cls(data="scene", world_far_scale=1.3))
        assert "SAVED_BEFORE_DEFAULTS" not in d and serialize.from_dict(cls, d).world_far_scale == 1.3
        del d["world_far_scale"]
        assert serialize.from_dict(cls, d).world_far_scale == 1.0
    # a whole saved run config, as darenerf-eval and --resume read it
    cfg = registry.method("darenerf").make_config("quick", default_scene_info("dynamic"))
    cfg = dataclasses.replace(cfg, dataparser=PlenopticDataParserConfig(data="scene"))
    d = json.loads(json.dumps(serialize.to_dict(cfg)))
    assert serialize.from_dict(TrainConfig, d).dataparser.world_far_scale == 1.1
    del d["dataparser"]["world_far_scale"]
    assert serialize.from_dict(TrainConfig, d).dataparser.world_far_scale == 1.0


def test_a_saved_sampler_config_without_the_wide_rig_rule_keeps_the_stages_on_every_rig():
    """Runs written before the rig-spacing rule trained every rig with the stage fractions: rebuilt today (resume,
    evaluation) they keep them rather than switch a wide rig to IST mid-run."""
    from darenerf_plugin.data.importance import HierarchicalSamplerConfig

    assert HierarchicalSamplerConfig().wide_rig_degrees == 13.0
    d = serialize.to_dict(HierarchicalSamplerConfig(wide_rig_degrees=20.0))
    assert serialize.from_dict(HierarchicalSamplerConfig, d).wide_rig_degrees == 20.0
    del d["wide_rig_degrees"]
    assert serialize.from_dict(HierarchicalSamplerConfig, d).wide_rig_degrees is None
