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
