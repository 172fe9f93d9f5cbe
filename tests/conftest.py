"""Shared fixtures: micro scenes generated in tmp_path, the bundled scene, and the optional shared datasets.

The suite never needs ../shared: tests on the shared datasets skip when it is absent (a fresh clone), and
everything else runs on scenes generated here or on the scene bundled in ``scenes/``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import sys
from pathlib import Path

import jaxtyping

# Contracts are checked: every darenerf_plugin module the suite imports goes through jaxtyping's import hook with
# beartype, so shapes, dtypes and plain annotations are enforced at each call (what `pytest
# --jaxtyping-packages=darenerf_plugin,beartype.beartype` does, with one setting that flag cannot pass:
# is_pep484_tower, PEP 484's rule that an int is a valid float, which beartype leaves off by default).
# Installed before anything imports the package; subprocess runs of the CLI are not checked.
# (Some tests load this file again by path for its helpers: the hook is installed once per process.)
if not getattr(jaxtyping, "_darenerf_tests_hook", False):
    assert "darenerf_plugin" not in sys.modules, "darenerf_plugin was imported before the type-check hook"
    jaxtyping.install_import_hook("darenerf_plugin",
                                  "beartype.beartype(conf=beartype.BeartypeConf(is_pep484_tower=True))")
    jaxtyping._darenerf_tests_hook = True  # type: ignore[attr-defined]

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO / ".." / "shared" / "data").resolve()
BUNDLED_SCENE = REPO / "scenes" / "twister"

os.environ.setdefault("OMP_NUM_THREADS", "2")

@contextlib.contextmanager
def rejected(match: str):
    """Expect a call with a deliberately wrong argument to fail: with the function's own ``ValueError`` matching
    ``match`` (what a caller without a type checker gets), or, where the argument also breaks the annotation, with
    the error of the suite's jaxtyping / beartype import hook, which checks it first."""
    from beartype.roar import BeartypeCallHintViolation
    from jaxtyping import TypeCheckError

    with pytest.raises(Exception) as info:
        yield
    if isinstance(info.value, (TypeCheckError, BeartypeCallHintViolation)):
        return
    assert isinstance(info.value, ValueError), repr(info.value)
    assert re.search(match, str(info.value)), f"{match!r} not in {info.value}"


requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
"""The one marker of tests that need a GPU: ``@requires_cuda`` (from tests.conftest); skipped without one."""


def look_at_c2w(eye: np.ndarray, target=np.zeros(3), up=np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Camera-to-world (OpenGL axes: camera looks down -z) for a camera at ``eye`` looking at ``target``."""
    fwd = target - eye
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right = right / np.linalg.norm(right)
    cam_up = np.cross(right, fwd)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, cam_up, -fwd, eye
    return m


def write_blender_scene(root: Path, n_train: int = 6, n_test: int = 2, size: int = 16, dynamic: bool = False,
                        alpha: bool = True, seed: int = 0) -> Path:
    """A tiny NeRF-synthetic / D-NeRF scene: a coloured ball seen from a ring of cameras at radius 4.

    The images are rendered analytically (ray-sphere hit -> colour by normal), so they are consistent across
    views and a few training steps reduce the loss.
    """
    import imageio.v3 as iio

    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    fov = 0.69
    focal = 0.5 * size / math.tan(0.5 * fov)
    for split, n in (("train", n_train), ("val", n_test), ("test", n_test)):
        (root / split).mkdir(exist_ok=True)
        frames = []
        for i in range(n):
            az = 2 * math.pi * (i + (0.5 if split != "train" else 0.0)) / n + rng.uniform(-0.1, 0.1)
            el = 0.4 + 0.3 * math.sin(3 * az)
            eye = 4.0 * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            c2w = look_at_c2w(eye)
            t = i / max(n - 1, 1)
            img = _render_ball(c2w, size, focal, shift=0.3 * t if dynamic else 0.0)
            if not alpha:
                img = (img[..., :3].astype(np.float32) * img[..., 3:4] / 255 + 255 * (1 - img[..., 3:4] / 255))
                img = img.astype(np.uint8)
            iio.imwrite(root / split / f"r_{i}.png", img)
            frame = {"file_path": f"./{split}/r_{i}", "rotation": 0.0, "transform_matrix": c2w.tolist()}
            if dynamic:
                frame["time"] = t
            frames.append(frame)
        (root / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": fov, "frames": frames}))
    return root


def _render_ball(c2w: np.ndarray, size: int, focal: float, shift: float, radius: float = 0.8) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    d_cam = np.stack([(xs - size / 2) / focal, -(ys - size / 2) / focal, -np.ones_like(xs)], -1)
    d = d_cam @ c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = c2w[:3, 3] - np.array([shift, 0.0, 0.0])
    b = d @ o
    c = o @ o - radius**2
    disc = b * b - c
    hit = disc > 0
    t = -b - np.sqrt(np.maximum(disc, 0))
    p = o + t[..., None] * d
    n = p / radius
    rgb = np.clip(0.5 + 0.5 * n, 0, 1)
    img = np.zeros((size, size, 4), np.uint8)
    img[..., :3] = (rgb * 255).astype(np.uint8)
    img[..., 3] = np.where(hit, 255, 0)
    img[~hit, :3] = 0
    return img


@pytest.fixture
def static_scene(tmp_path: Path) -> Path:
    return write_blender_scene(tmp_path / "static_scene")


@pytest.fixture
def dynamic_scene(tmp_path: Path) -> Path:
    return write_blender_scene(tmp_path / "dynamic_scene", dynamic=True)


BENCHMARKS_DIR = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="session")
def load_benchmark():
    """Import a script of benchmarks/ by name (``load_benchmark("bench_viewer")``); benchmarks/ is on sys.path
    while the session runs, since the scripts import their sibling benchlib."""
    import importlib.util

    sys.path.insert(0, str(BENCHMARKS_DIR))
    loaded = {}

    def load(name: str):
        if name not in loaded:
            spec = importlib.util.spec_from_file_location(name, BENCHMARKS_DIR / f"{name}.py")
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            loaded[name] = mod
        return loaded[name]

    try:
        yield load
    finally:
        sys.path.remove(str(BENCHMARKS_DIR))


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """A dynamic ball scene trained 30 steps on a 16^3 HexPlane (about 10 s): enough for a visible, time-varying
    render."""
    import dataclasses

    from darenerf_plugin.cli.train import build_config
    from darenerf_plugin.engine.trainer import Trainer

    root = tmp_path_factory.mktemp("tiny_run")
    scene = write_blender_scene(root / "scene", dynamic=True, size=16)
    cfg = build_config("hexplane", ["--data", str(scene), "--output-dir", str(root / "run"), "--max-steps", "30",
                                    "--datamanager.batch-size", "256", "--optim.lr-grid", "0.1"])
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=16**3, final_voxels=16**3, upsample_steps=(),
                                         time_init=4, time_final=4)
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=())
    cfg.eval_images = 1
    return Trainer(cfg, quiet=True).train()


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared datasets not present at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def bundled_scene() -> Path:
    assert BUNDLED_SCENE.is_dir(), "the bundled demo scene must ship with the repository"
    return BUNDLED_SCENE


def blender_to_nerfstudio(src: Path, dst: Path, aabb_scale: float | None = 1.0) -> Path:
    """Rewrite a Blender / D-NeRF scene in nerfstudio's form: one transforms.json with explicit intrinsics and split
    lists (train / val / test as in the Blender files), images copied beside it. ``aabb_scale`` = 1 is
    instant-ngp's box for NeRF-synthetic scenes ([-1.5, 1.5]^3 in the scene's world)."""
    import shutil

    from PIL import Image

    dst.mkdir(parents=True, exist_ok=True)
    frames, lists, intr = [], {}, None
    for split in ("train", "val", "test"):
        meta_file = src / f"transforms_{split}.json"
        if not meta_file.is_file():
            continue
        meta = json.loads(meta_file.read_text())
        names = []
        for fr in meta["frames"]:
            rel = fr["file_path"] if Path(fr["file_path"]).suffix else fr["file_path"] + ".png"
            rel = str(Path(rel))  # drop "./"
            # the same image may serve two splits (test doubling as val): one frame, listed in both
            out = Path(split) / Path(rel).name
            (dst / split).mkdir(exist_ok=True)
            shutil.copyfile(src / rel, dst / out)
            if intr is None:
                with Image.open(src / rel) as im:
                    w, h = im.size
                f = 0.5 * w / math.tan(0.5 * meta["camera_angle_x"])
                intr = {"fl_x": f, "fl_y": f, "cx": w / 2, "cy": h / 2, "w": w, "h": h}
            frame = {"file_path": str(out), "transform_matrix": fr["transform_matrix"]}
            if "time" in fr:
                frame["time"] = fr["time"]
            frames.append(frame)
            names.append(str(out))
        lists[f"{split}_filenames"] = names
    out_meta = {"camera_model": "OPENCV", **intr, "frames": frames, **lists}
    if aabb_scale is not None:
        out_meta["aabb_scale"] = aabb_scale
    (dst / "transforms.json").write_text(json.dumps(out_meta, indent=1))
    return dst


@pytest.fixture
def nerfstudio_form():
    """:func:`blender_to_nerfstudio` (test modules are imported by path, so helpers travel as fixtures)."""
    return blender_to_nerfstudio


@pytest.fixture
def look_at():
    """:func:`look_at_c2w`."""
    return look_at_c2w
