"""Helpers of the robustness tests: run a console script in-process and check that it failed cleanly (exit status,
one line naming the file / field / flag, no traceback, nothing written)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from PIL import Image

# a run small enough to train in about a second per step on a loaded CPU
MICRO = ["--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096", "--model.grid.final-voxels", "13824",
         "--model.grid.upsample-steps", "2", "--model.occupancy.update-steps", "2", "--eval-images", "1",
         "--threads", "1", "--log-every", "1"]


def tree(root: Path) -> list[str]:
    """Every path under ``root`` (relative), sorted: what a failed command must leave unchanged."""
    return sorted(str(p.relative_to(root)) for p in Path(root).rglob("*")) if Path(root).exists() else []


def _runner(capture, monkeypatch) -> Callable[..., tuple[int, str, str]]:
    def call(entrypoint: Callable[..., None], prog: str, argv: list[str]) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", [prog, *map(str, argv)])
        code = 0
        try:
            entrypoint()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        out, err = capture.readouterr()
        return code, out, err

    return call


@pytest.fixture
def cli(capsys, monkeypatch) -> Callable[..., tuple[int, str, str]]:
    """``cli(entrypoint, prog, argv) -> (exit status, stdout, stderr)`` for an entry point reading sys.argv."""
    return _runner(capsys, monkeypatch)


@pytest.fixture
def cli_fd(capfd, monkeypatch) -> Callable[..., tuple[int, str, str]]:
    """:func:`cli`, captured at the file descriptors, where native code (COLMAP, libpng) writes."""
    return _runner(capfd, monkeypatch)


def assert_one_line_error(code: int, err: str, prog: str, *needles: str, status: int = 2) -> str:
    """The command failed with ``status`` and printed exactly one line, ``prog: error: ...``, holding every needle."""
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("warning: ")]
    assert code == status, err
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def llff_scene(root: Path, n: int = 3) -> Path:
    """An LLFF folder of n flat grey 16 x 12 images and a poses_bounds.npy: cameras 0.2 apart on the x axis looking
    down -z, focal 14, near / far 2 / 8."""
    (root / "images").mkdir(parents=True)
    rows = []
    for i in range(n):
        Image.fromarray(np.full((12, 16, 3), 40 * i, np.uint8)).save(root / "images" / f"im{i}.png")
        c2w = np.concatenate([np.eye(3), [[0.2 * i], [0.0], [0.0]]], axis=1)
        mat = np.stack([-c2w[:, 1], c2w[:, 0], c2w[:, 2], c2w[:, 3], np.array([12, 16, 14.0])], axis=1)
        rows.append(np.concatenate([mat.reshape(-1), [2.0, 8.0]]))
    np.save(root / "poses_bounds.npy", np.array(rows))
    return root
