"""Large writes are sized first: a disk that cannot hold a cache file or a checkpoint refuses it with one line,
before anything is written and with the older checkpoints intact; the preset follows the device when none is named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.data.video_cache import write_npy_stream
from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.utils import diskspace
from darenerf_plugin.utils.diskspace import DiskSpaceError


def _disk_of(monkeypatch, free: int) -> None:
    monkeypatch.setattr(diskspace, "free_bytes", lambda path: free)


def test_cache_file_refused_when_the_disk_is_short(tmp_path, monkeypatch):
    _disk_of(monkeypatch, 100 << 20)
    path = tmp_path / "cache" / "frames" / "cam00.npy"
    shape = (300, 1014, 1352, 3)  # one full-size camera: 1.15 GiB
    with pytest.raises(DiskSpaceError, match=r"cam00.npy: this cache file \(300x1014x1352x3 uint8\) needs 1.1 GiB "
                                             r"but the disk holds only 100.0 MiB free; .*--dataparser.cache-root"):
        write_npy_stream(path, shape, np.uint8, iter(()))
    assert not path.parent.exists() or not any(path.parent.iterdir())  # nothing written, no temporary left
    _disk_of(monkeypatch, 10 << 30)
    write_npy_stream(path, (2, 3), np.float32, [np.zeros((2, 3), np.float32)])
    assert np.load(path).shape == (2, 3)


def test_checkpoint_refused_and_older_ones_kept(tmp_path, monkeypatch):
    payload = {"model": {"w": torch.zeros(1 << 20)}, "optimizer": {}}  # 4 MiB of tensors
    first = ckpt.save_checkpoint(tmp_path, 1, payload, keep=3)
    _disk_of(monkeypatch, (64 << 20) + (2 << 20))  # the margin plus 2 MiB: less than the new file
    with pytest.raises(DiskSpaceError, match=r"step-000000002.pt: checkpoint step-000000002.pt needs 4.0 MiB"):
        ckpt.save_checkpoint(tmp_path, 2, payload, keep=3)
    assert ckpt.list_checkpoints(tmp_path) == [first]
    assert ckpt._tensor_bytes({"a": [torch.zeros(3, dtype=torch.float64)], "b": 1}) == 24


def test_preset_follows_the_device_when_none_is_named(monkeypatch):
    from darenerf_plugin import launch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert launch.default_preset("auto") == "paper" and launch.default_preset("cuda") == "paper"
    assert launch.default_preset("cpu") == "quick"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert launch.default_preset("auto") == "quick"


def test_preset_reason_is_recorded(static_scene, tmp_path):
    from darenerf_plugin.launch import build_config

    cfg = build_config("tensorf", ["--data", str(static_scene), "--device", "cpu"])
    assert cfg.preset == "quick" and cfg.preset_why == "no --preset: quick on CPU (paper on a GPU)"
    cfg = build_config("tensorf", ["--data", str(static_scene), "--preset", "paper"])
    assert cfg.preset == "paper" and cfg.preset_why == "named with --preset"


def test_frame_caches_sized_for_every_camera_before_the_first_decode(tmp_path, monkeypatch):
    from darenerf_plugin.data.video_cache import CameraFrames, VideoFrameSource, VideoInfo

    cams = []
    for i in range(4):
        src = tmp_path / f"cam{i:02d}.mp4"
        src.write_bytes(b"not decoded: the size check comes first")
        cams.append(CameraFrames(VideoInfo(src, 300, 1352, 1014), 0, 300, 1, tmp_path / "cache"))
    one = 300 * 1014 * 1352 * 3
    _disk_of(monkeypatch, (64 << 20) + 2 * one)  # room for two of the four
    decoded = []
    monkeypatch.setattr(CameraFrames, "ensure", lambda self: decoded.append(self))
    with pytest.raises(DiskSpaceError, match=r"the frame caches of 4 camera\(s\) \(300x1014x1352x3 uint8 each\) "
                                             r"needs 4.6 GiB but the disk holds only 2.4 GiB free; "
                                             r".*--dataparser.cache-root"):
        VideoFrameSource(cams).load_all()
    assert decoded == []  # refused before any camera was decoded
    _disk_of(monkeypatch, (64 << 20) + 4 * one)
    VideoFrameSource(cams).load_all()
    assert decoded == cams


def test_weight_tables_sized_for_every_camera_before_the_first(tmp_path, monkeypatch):
    import darenerf_plugin.data.importance as imp
    from darenerf_plugin.data.video_cache import CameraFrames, VideoInfo

    cams = []
    for i in range(3):
        src = tmp_path / f"cam{i:02d}.mp4"
        src.write_bytes(b"stand-in")
        t, h, w = 6, 8, 10
        cam = CameraFrames(VideoInfo(src, t, w, h), 0, t, 1, tmp_path / "cache")
        write_npy_stream(cam.path, cam.shape, np.uint8, [np.full(cam.shape, 7 * i, np.uint8)])
        cams.append(cam)
    # table (6 x 4 x 5 float32) + row totals (6 x 4 float64) + median (8 x 10 x 3) per camera
    per_cam = 6 * 4 * 5 * np.dtype(imp.CUM_DTYPE).itemsize + 6 * 4 * 8 + 8 * 10 * 3
    _disk_of(monkeypatch, (64 << 20) + 3 * per_cam - 1)
    with pytest.raises(DiskSpaceError, match=r"the ISG weights of 3 camera\(s\) needs"):
        imp.build_table(cams, "isg", {"gamma": 0.02}, 2, 1 << 20)
    assert not (tmp_path / "cache" / "derived").exists() or not any((tmp_path / "cache" / "derived").iterdir())
    _disk_of(monkeypatch, (64 << 20) + 3 * per_cam)
    imp.build_table(cams, "isg", {"gamma": 0.02}, 2, 1 << 20)
    # cached now: nothing left to size, a full disk no longer matters
    _disk_of(monkeypatch, 0)
    imp.build_table(cams, "isg", {"gamma": 0.02}, 2, 1 << 20)
