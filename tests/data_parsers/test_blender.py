"""Blender / D-NeRF parser: counts, splits, times, intrinsics, the camera convention, downscaling."""

import json
import math

import numpy as np
import pytest
import torch

from darenerf_plugin.data_parsers.blender import BlenderDataParserConfig
from darenerf_plugin.errors import DataError
from darenerf_plugin.kernels.rays import pixel_rays


def parse(path, split="train", **kw):
    return BlenderDataParserConfig(data=path, **kw).setup().get_outputs(split)


def test_static_scene_counts_and_properties(static_scene):
    out = parse(static_scene)
    assert len(out.images) == 6 and out.images.hw == (16, 16)
    assert out.has_alpha and not out.forward_facing and not out.dynamic
    assert out.family == "blender" and out.cameras.times is None
    assert len(parse(static_scene, "test").images) == 2
    f = 0.5 * 16 / math.tan(0.5 * 0.69)
    torch.testing.assert_close(out.cameras.fx, torch.full((6,), f))
    torch.testing.assert_close(out.cameras.cx, torch.full((6,), 8.0))


def test_dynamic_scene_times(dynamic_scene):
    out = parse(dynamic_scene)
    assert out.family == "dnerf" and out.dynamic
    t = out.cameras.times
    assert float(t.min()) == 0.0 and float(t.max()) == 1.0 and out.num_times == 6


def test_known_point_projects_to_expected_pixel(static_scene):
    """A world point along the ray of pixel (col 3, row 11) is seen in that pixel: the convention is consistent."""
    out = parse(static_scene)
    cam = out.cameras[2]
    o, d = pixel_rays(cam.c2w, cam.fx, cam.fy, cam.cx, cam.cy, torch.tensor([3]), torch.tensor([11]))
    x = o + 3.7 * d  # a world point
    # project with the OpenCV pinhole model: camera axes from OpenGL (x right, y up, -z forward)
    w2c = torch.linalg.inv(torch.cat([cam.c2w[0], torch.tensor([[0.0, 0, 0, 1]])]))
    xc = w2c[:3, :3] @ x[0] + w2c[:3, 3]
    u = cam.fx[0] * xc[0] / -xc[2] + cam.cx[0]
    v = -cam.fy[0] * xc[1] / -xc[2] + cam.cy[0]
    torch.testing.assert_close(torch.stack([u, v]), torch.tensor([3.5, 11.5]), atol=1e-4, rtol=0)


def test_white_background_target_of_the_bundled_scene(bundled_scene):
    out = parse(bundled_scene)
    img = out.images.image(0)
    assert img.shape == (100, 100, 4) and img.dtype == np.uint8
    assert (img[..., 3] == 0).any(), "the bundled scene has transparent background pixels"
    assert len(out.images) == 50 and len(parse(bundled_scene, "test").images) == 20
    assert out.num_times == 50


def test_downscale_halves_size_and_focal(static_scene):
    full, half = parse(static_scene), parse(static_scene, downscale=2)
    assert half.images.hw == (8, 8)
    torch.testing.assert_close(half.cameras.fx, full.cameras.fx / 2)
    img = half.images.image(0).astype(np.float64)
    src = full.images.image(0).astype(np.float64)
    # alpha is the plain box average
    np.testing.assert_allclose(img[..., 3], src[..., 3].reshape(8, 2, 8, 2).mean(axis=(1, 3)), atol=0.51)


def test_missing_time_on_some_frames(dynamic_scene):
    meta = json.loads((dynamic_scene / "transforms_train.json").read_text())
    del meta["frames"][3]["time"]
    (dynamic_scene / "transforms_train.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match=r"frames\[3\]\.time.*missing"):
        parse(dynamic_scene)


def test_auto_downscale_follows_the_dnerf_protocol(tmp_path):
    """downscale 0 (the default): a full-size (800-pixel) D-NeRF scene trains at 400, as the protocol says;
    NeRF-synthetic and small images stay at full size; the choice is recorded."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_c", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    big = mod.write_blender_scene(tmp_path / "big", n_train=2, n_test=1, size=800, dynamic=True)
    out = parse(big)
    assert out.images.hw == (400, 400)
    assert out.metadata["resolution"] == "downscale auto: 2 (800x800 -> 400x400, D-NeRF protocol)"
    assert parse(big, downscale=1).images.hw == (800, 800)
    static = mod.write_blender_scene(tmp_path / "static", n_train=2, n_test=1, size=800)
    assert parse(static).images.hw == (800, 800)
    assert "NeRF-synthetic trains at full size" in parse(static).metadata["resolution"]


def test_a_bare_file_path_finds_the_one_image_of_that_name(static_scene):
    """file_path without an extension means .png; a scene converted to JPEG (no PNG of that name) loads its JPEGs
    (RGB, so no alpha and no background), and two candidates of one name are an error naming both."""
    import imageio.v3 as iio

    for png in static_scene.rglob("*.png"):
        iio.imwrite(png.with_suffix(".jpg"), iio.imread(png)[..., :3])
        png.unlink()
    out = parse(static_scene)
    assert out.images.channels == 3 and not out.has_alpha
    assert [p.name for p in out.images.paths][:2] == ["r_0.jpg", "r_1.jpg"]
    iio.imwrite(static_scene / "train" / "r_1.jpeg", iio.imread(static_scene / "train" / "r_1.jpg"))
    with pytest.raises(DataError, match=r"\[frames\[1\]\.file_path\]: no extension and several images named r_1: "
                                        r"r_1\.jpeg, r_1\.jpg; give the extension"):
        parse(static_scene)
