"""darenerf-process: structure-from-motion with pycolmap on a generated textured scene (self-contained) and on the
shared shelf images against their true cameras; video frame sampling; captures that do not reconstruct."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.cli.process import Images, main
from darenerf_plugin.data.colmap import read_colmap_model
from darenerf_plugin.data_parsers.llff import LLFFDataParserConfig
from darenerf_plugin.data_parsers.nerfstudio import NerfstudioDataParserConfig
from darenerf_plugin.errors import UserError
from darenerf_plugin.process.frames import extract_frames, sharpness

pycolmap = pytest.importorskip("pycolmap")


def centre_error(model_dir: Path, truth: dict[str, np.ndarray]) -> tuple[int, float]:
    """(registered, largest camera-centre error / extent of the true centres) after a similarity alignment."""
    m = read_colmap_model(model_dir)
    c = m.c2w[:, :, 3]
    t = np.array([truth[n] for n in m.names])
    sim = np.asarray(pycolmap.estimate_sim3d(c, t).matrix())
    err = np.linalg.norm(c @ sim[:, :3].T + sim[:, 3] - t, axis=1)
    return len(m.names), float(err.max() / np.ptp(t, axis=0).max())


def _texture(rng: np.random.Generator, n: int = 256) -> np.ndarray:
    """Multi-scale smooth noise (blobs SIFT can find) as an (n, n, 3) float image."""
    out = np.zeros((n, n, 3))
    for k in (4, 8, 16, 32, 64):
        coarse = rng.uniform(0, 1, (k, k, 3))
        out += np.kron(coarse, np.ones((n // k, n // k, 1)))[:n, :n] / (64 / k) ** 0.5
    out -= out.min()
    return out / out.max()


def write_textured_scene(root: Path, n_views: int = 10, w: int = 160, h: int = 120) -> dict[str, np.ndarray]:
    """Three textured walls of a room corner seen by forward-facing cameras (pinhole, ray cast); returns the true
    camera centres by image name."""
    import imageio.v3 as iio

    rng = np.random.default_rng(0)
    tex = [_texture(rng) for _ in range(3)]
    root.mkdir(parents=True)
    f = 0.9 * w
    centres = {}
    for i in range(n_views):
        a = 2 * np.pi * i / n_views
        eye = np.array([0.6 * np.cos(a), 0.4 * np.sin(a), 0.2 * np.sin(2 * a)])  # not coplanar (Sim3 needs that)
        target = np.array([0.0, 0.0, -3.0])
        back = (eye - target) / np.linalg.norm(eye - target)
        right = np.cross([0.0, 1.0, 0.0], back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        ys, xs = np.mgrid[0:h, 0:w] + 0.5
        d = (xs[..., None] - w / 2) / f * right - (ys[..., None] - h / 2) / f * up - back
        img = np.zeros((h, w, 3))
        best = np.full((h, w), np.inf)
        # walls: z = -4 (back), x = -1.5 (left), y = -1.2 (floor)
        for k, (axis, value) in enumerate(((2, -4.0), (0, -1.5), (1, -1.2))):
            t = (value - eye[axis]) / np.where(np.abs(d[..., axis]) < 1e-9, 1e-9, d[..., axis])
            p = eye + t[..., None] * d
            others = [a for a in range(3) if a != axis]
            uv = ((p[..., others] + 4.0) / 8.0 * 255).clip(0, 255).astype(int)
            hit = (t > 0) & (t < best)
            img[hit] = tex[k][uv[..., 0], uv[..., 1]][hit]
            best = np.where(hit, t, best)
        iio.imwrite(root / f"view{i:02d}.png", (img * 255 + 0.5).astype(np.uint8))
        centres[f"view{i:02d}.png"] = eye
    return centres


def test_generated_capture_reconstructs_in_both_forms(tmp_path):
    truth = write_textured_scene(tmp_path / "photos")
    out = main(Images(data=tmp_path / "photos", output=tmp_path / "ds", camera_model="PINHOLE", threads=1))
    n, err = centre_error(out / "sparse" / "0", truth)
    assert n >= 9 and err < 0.02, (n, err)
    summary = json.loads((out / "process.json").read_text())
    assert summary["registered"] == n and summary["forward_facing"]
    # both forms parse, with the same cameras up to their own normalisations
    llff = LLFFDataParserConfig(data=out, holdout_every=0).setup().get_outputs("train")
    ns = NerfstudioDataParserConfig(data=out, train_split_fraction=1.0).setup().get_outputs("train")
    assert len(ns.images) == n and len(llff.images) == n - 1
    assert (out / "images_2").is_dir() and (out / "sparse_pc.ply").is_file()
    assert np.load(out / "poses_bounds.npy").shape == (n, 17)
    # one thread and a seed (recorded) make a reconstruction repeatable to the bit
    assert summary["seed"] == 0
    again = main(Images(data=tmp_path / "photos", output=tmp_path / "ds2", camera_model="PINHOLE", threads=1))
    assert np.array_equal(np.load(again / "poses_bounds.npy"), np.load(out / "poses_bounds.npy"))


def test_unrelated_images_stop_with_how_many_registered(tmp_path):
    import imageio.v3 as iio

    rng = np.random.default_rng(3)
    (tmp_path / "noise").mkdir()
    for i in range(4):
        iio.imwrite(tmp_path / "noise" / f"n{i}.png", rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
    with pytest.raises(UserError, match=r"only \d of 4 images registered.*try:"):
        main(Images(data=tmp_path / "noise", output=tmp_path / "ds", camera_model="PINHOLE", threads=1))
    assert not (tmp_path / "ds").exists()  # nothing left behind
    with pytest.raises(UserError, match="image folder is missing"):
        main(Images(data=tmp_path / "none", output=tmp_path / "ds2"))
    assert not (tmp_path / "ds2").exists()


def test_video_frames_keep_the_sharpest_of_each_stretch(tmp_path):
    import imageio.v3 as iio

    rng = np.random.default_rng(1)
    sharp = np.kron(rng.uniform(0, 255, (12, 16, 1)), np.ones((4, 4, 3))).astype(np.uint8)  # survives H.264
    blurred = np.full_like(sharp, 128)
    # 12 frames, 4 stretches of 3: the sharp frame is the middle one of each stretch
    frames = np.stack([sharp if i % 3 == 1 else blurred for i in range(12)])
    video = tmp_path / "clip.mp4"
    iio.imwrite(video, frames, plugin="pyav", codec="libx264", fps=10)
    files = extract_frames(video, tmp_path / "frames", 4)
    assert len(files) == 4
    for f in files:  # each kept frame is the sharp one (a flat frame differs from it by ~64 grey levels)
        img = iio.imread(f).astype(np.float64)
        assert np.abs(img - sharp).mean() < 16 and sharpness(img) > 100 * (sharpness(blurred) + 1)
    with pytest.raises(UserError, match="video file is missing"):
        extract_frames(tmp_path / "none.mp4", tmp_path / "f2", 4)


def test_shelf_reconstructs_like_its_true_cameras(shared_data, tmp_path):
    """>= 90 % of the shelf images registered; camera centres within 2 % of the true cameras' extent after a
    similarity alignment (the default OPENCV model, undistorted to PINHOLE). One COLMAP thread and a fixed seed make
    the reconstruction repeatable: with two threads the bundle adjustment's order varies from run to run (measured
    here: centre errors 0.50-0.69 %, processed PSNR 19.5-20.2 dB over eight runs, and 17.6 dB once on another machine)."""
    root = shared_data / "llff" / "shelf"
    gt = json.loads((root / "gt_cameras.json").read_text())
    truth = {Path(f["file"]).name: np.array(f["c2w_blender_opengl"])[:3, 3] for f in gt["frames"]}
    out = main(Images(data=root / "images", output=tmp_path / "shelf", threads=1, seed=0))
    n, err = centre_error(out / "sparse" / "0", truth)
    assert n >= 0.9 * len(truth) and err < 0.02, (n, err)
    # and it trains: a short TensoRF run on the processed capture (our SfM, undistorted) reaches the PSNR of the
    # same run on the shared dataset (read through its own COLMAP model), on the same held-out views
    psnr = {name: short_training_psnr(data, tmp_path / f"run-{name}") for name, data in (("processed", out),
                                                                                          ("shared", root))}
    # measured: 20.12 dB processed (one thread, seed 0) against 18.55 dB shared here; 150 steps rank small pose
    # differences loosely (17.6-20.2 dB processed over the reconstructions above, all within the centre bound)
    assert psnr["processed"] > psnr["shared"] - 1.5, psnr


def short_training_psnr(data: Path, out: Path) -> float:
    from darenerf_plugin.engine.trainer import Trainer
    from darenerf_plugin.launch import build_config

    cfg = build_config("tensorf", ["--data", str(data), "--format", "llff", "--preset", "quick", "--max-steps", "150",
                                   "--dataparser.downscale", "2", "--datamanager.batch-size", "1024",
                                   "--model.grid.init-voxels", str(32**3), "--model.grid.final-voxels", str(48**3),
                                   "--model.grid.upsample-steps", "75", "--model.occupancy.update-steps", "100",
                                   "--eval-every", "0", "--threads", "2"])
    cfg.output_dir = out
    trainer = Trainer(cfg, quiet=True)
    trainer.train()
    value = trainer.evaluate_psnr()
    assert value is not None
    return value
