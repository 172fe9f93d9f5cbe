"""The plane parameterisation is a command-line choice among the registered plane types, in any position, and
flags of the method's own type select it implicitly."""

import pytest

from darenerf_plugin.launch import build_config
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig


def test_hexplane_on_dtcwt_coefficients_and_darenerf_on_dense_planes(dynamic_scene):
    cfg = build_config("hexplane", ["--data", str(dynamic_scene), "model.field.planes:dare",
                                    "--model.field.planes.levels", "2", "--max-steps", "7"])
    assert cfg.model.field.planes == DarePlaneConfig(levels=2) and cfg.max_steps == 7
    cfg = build_config("darenerf", ["--data", str(dynamic_scene), "--max-steps", "5", "model.field.planes:dense",
                                    "--seed", "3"])
    assert type(cfg.model.field.planes) is DensePlaneConfig and (cfg.max_steps, cfg.seed) == (5, 3)


def test_flags_of_the_methods_own_plane_type_need_no_subcommand(dynamic_scene):
    cfg = build_config("darenerf-s", ["--data", str(dynamic_scene), "--model.field.planes.mask-weight", "1e-9"])
    preset = build_config("darenerf-s", ["--data", str(dynamic_scene)]).model.field.planes
    assert cfg.model.field.planes == DarePlaneConfig(**{**preset.__dict__, "mask_weight": 1e-9})
    assert preset.masks  # the method's preset values stay the defaults of its subcommand


def test_unknown_plane_type_or_foreign_flag_is_a_usage_error(dynamic_scene, capsys):
    for extra in (["model.field.planes:wavelets"], ["model.field.planes:dense", "--model.field.planes.levels", "2"]):
        with pytest.raises(SystemExit) as exc:
            build_config("darenerf", ["--data", str(dynamic_scene), *extra])
        assert exc.value.code == 2
    assert "model.field.planes:dare" in capsys.readouterr().err
