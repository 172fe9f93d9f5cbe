"""The pixel sampler is a command-line choice among the registered samplers, like the plane parameterisation: a
video run can train with uniform pixels, and flags of the preset's own sampler select it implicitly."""

import pytest

from darenerf_plugin.data.importance import HierarchicalSamplerConfig
from darenerf_plugin.data.samplers import UniformPixelSamplerConfig
from darenerf_plugin.launch import build_config
from tests.data_parsers.test_plenoptic import clip, rig_rows, write_video


@pytest.fixture
def tiny_video(tmp_path):
    import numpy as np

    root = tmp_path / "video"
    root.mkdir()
    for k in range(3):
        write_video(root / f"cam0{k}.mp4", clip(k))
    np.save(root / "poses_bounds.npy", rig_rows(3))
    return root


def test_video_preset_is_hierarchical_and_uniform_is_one_subcommand_away(tiny_video, tmp_path):
    common = ["--data", str(tiny_video), "--dataparser.cache-root", str(tmp_path / "cache"), "--preset", "quick"]
    preset = build_config("hexplane", common).datamanager.sampler
    assert type(preset) is HierarchicalSamplerConfig
    cfg = build_config("darenerf", [*common, "datamanager.sampler:uniform", "--max-steps", "9"])
    assert type(cfg.datamanager.sampler) is UniformPixelSamplerConfig and cfg.max_steps == 9
    cfg = build_config("hexplane", [*common, "--datamanager.sampler.ist-alpha", "0.1"])
    assert cfg.datamanager.sampler == HierarchicalSamplerConfig(**{**preset.__dict__, "ist_alpha": 0.1})


def test_hierarchical_flags_on_a_uniform_preset_are_a_usage_error(dynamic_scene, capsys):
    assert type(build_config("hexplane", ["--data", str(dynamic_scene)]).datamanager.sampler) \
        is UniformPixelSamplerConfig
    with pytest.raises(SystemExit) as exc:
        build_config("hexplane", ["--data", str(dynamic_scene), "--datamanager.sampler.ist-alpha", "0.1"])
    assert exc.value.code == 2
    assert "datamanager.sampler:hierarchical" in capsys.readouterr().err
