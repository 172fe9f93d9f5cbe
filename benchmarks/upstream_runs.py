"""The official TensoRF and HexPlane codes, run beside ours by the benchmarks (never part of the project).

A user fetches the checkouts (``git clone https://github.com/apchenstu/TensoRF`` and
``https://github.com/Caoang327/HexPlane`` into one folder) and an interpreter with their dependencies (their
requirements files; the torch build is the user's choice: the same as ours gives the fairest comparison). The
benchmark passes ``--upstream-dir`` and ``--upstream-python``; nothing of theirs is copied or patched.

Throughput is measured the same way for their code as for ours: the same command run twice, for ``short`` and
``long`` iterations (both before the first upsampling), and rays/s = batch * (long - short) / (t_long - t_short)
from the two processes' wall clocks, so start-up, data loading and the final checkpoint cancel out.

Both codes size their Blender-format images as 800 / downsample pixels: the downsample is derived from the scene's
own image width, so that they train at its native size as ours does. The CPU builds of torch on PyPI come without
a torchvision that imports beside them; both codes use only ``torchvision.transforms.ToTensor`` (in their Blender
and D-NeRF loaders), so where ``import torchvision.transforms`` fails in ``--upstream-python`` a stand-in for those
two names is put on its PYTHONPATH, and the result says so. HexPlane's config (``config/config.py``) gives dataclass
instances as field defaults, which Python 3.11 refuses ("mutable default ... use default_factory"): under Python >=
3.11 its ``main.py`` is started by a small launcher that turns exactly those defaults into default factories of the
same values before running it unchanged.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

CHECKOUTS = {"tensorf": "TensoRF", "hexplane": "HexPlane"}

# torchvision.transforms as both codes use it: ToTensor of a PIL image (uint8 -> float in [0, 1], HWC -> CHW)
_TRANSFORMS_STANDIN = '''"""Stand-in written by darenerf's benchmarks/upstream_runs.py: ToTensor and Compose only."""
import numpy as np
import torch


class ToTensor:
    def __call__(self, pic):
        a = np.asarray(pic)
        if a.ndim == 2:
            a = a[:, :, None]
        t = torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)
        return t.float().div(255) if t.dtype == torch.uint8 else t.float()


class Compose:
    def __init__(self, transforms):
        self.transforms = transforms

    def __call__(self, x):
        for t in self.transforms:
            x = t(x)
        return x
'''


# HexPlane under Python >= 3.11: dataclass-instance defaults become factories of the same value, then main.py runs
_HEXPLANE_LAUNCHER = '''"""Written by darenerf's benchmarks/upstream_runs.py: HexPlane's main.py on Python >= 3.11."""
import copy
import dataclasses
import runpy
import sys

_get_field = dataclasses._get_field


def _field(cls, name, type_, *rest):
    default = cls.__dict__.get(name, dataclasses.MISSING)
    if dataclasses.is_dataclass(default) and not isinstance(default, type) and type(default).__hash__ is None:
        setattr(cls, name, dataclasses.field(default_factory=lambda d=default: copy.deepcopy(d)))
    return _get_field(cls, name, type_, *rest)


dataclasses._get_field = _field
sys.argv = sys.argv[1:]
sys.path.insert(0, ".")
runpy.run_path(sys.argv[0], run_name="__main__")
'''


def checkout(upstream_dir: Path, method: str) -> Path:
    path = Path(upstream_dir) / CHECKOUTS[method]
    entry = path / ("train.py" if method == "tensorf" else "main.py")
    if not entry.is_file():
        raise SystemExit(f"--upstream-dir {upstream_dir}: no {CHECKOUTS[method]} checkout ({entry} not found; "
                         f"clone it there)")
    return path


def _image_width(data: Path) -> int:
    """Width of the scene's first training image (Blender JSON)."""
    import imageio.v3 as iio

    meta = json.loads((data / "transforms_train.json").read_text())
    first = meta["frames"][0]["file_path"]
    path = data / first
    if not path.suffix:
        path = path.with_suffix(".png")
    return int(iio.improps(path).shape[1])


def command(method: str, code: Path, data: Path, batch: int, iters: int, out: Path, python: str,
            launcher: Path | None = None) -> list[str]:
    """Their training command at their config (TensoRF: lego's VM-192; HexPlane: D-NeRF slim) for ``iters``;
    ``launcher``: HexPlane's main.py is started through it (Python >= 3.11)."""
    downsample = 800 / _image_width(data)
    if method == "tensorf":
        return [python, "train.py", "--config", "configs/lego.txt", "--datadir", str(data), "--expname", "bench",
                "--basedir", str(out), "--n_iters", str(iters), "--batch_size", str(batch),
                "--downsample_train", str(downsample), "--downsample_test", str(downsample), "--render_test", "0",
                "--N_vis", "0", "--progress_refresh_rate", "1000000"]
    return [python, *([str(launcher)] if launcher else []), "main.py", "config=config/dnerf_slim.yaml",
            f"data.datadir={data}", f"data.downsample={downsample}", f"optim.n_iters={iters}",
            f"optim.batch_size={batch}",
            "render_test=False", "render_path=False", f"systems.basedir={out}", "expname=bench",
            "systems.vis_every=100000000", "systems.progress_refresh_rate=100000000"]


def _env(python: str, threads: int, scratch: Path) -> tuple[dict[str, str], bool]:
    """Their process's environment, and whether the torchvision stand-in is on its path."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    probe = subprocess.run([python, "-c", "import torchvision.transforms"], capture_output=True, env=env)
    if probe.returncode == 0:
        return env, False
    shim = scratch / "shim" / "torchvision"
    shim.mkdir(parents=True, exist_ok=True)
    (shim / "__init__.py").write_text('"""Stand-in (see transforms.py)."""\n')
    (shim / "transforms.py").write_text(_TRANSFORMS_STANDIN)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(scratch / "shim"), env.get("PYTHONPATH", "")) if p)
    return env, True


class UpstreamCode:
    """The two checkouts in ``upstream_dir``, run with ``python`` on ``threads`` threads (one scratch folder for
    their logs and the stand-in; :meth:`close` removes it)."""

    def __init__(self, upstream_dir: Path, python: str, threads: int):
        self.dir = Path(upstream_dir)
        self.python = python
        self._tmp = tempfile.TemporaryDirectory()
        self.scratch = Path(self._tmp.name)
        self.env, self.standin = _env(python, threads, self.scratch)
        version = subprocess.run([python, "-c", "import sys; print(sys.version_info >= (3, 11))"],
                                 capture_output=True, text=True, env=self.env)
        self.launcher: Path | None = None
        if version.stdout.strip() == "True":
            self.launcher = self.scratch / "run_hexplane_main.py"
            self.launcher.write_text(_HEXPLANE_LAUNCHER)

    def seconds(self, method: str, data: Path, batch: int, iters: int) -> float:
        """Wall seconds of one whole training process of theirs for ``iters`` iterations."""
        code = checkout(self.dir, method)
        out = self.scratch / f"{method}-{batch}-{iters}"
        cmd = command(method, code, data, batch, iters, out, self.python,
                      self.launcher if method == "hexplane" else None)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=code, env=self.env, capture_output=True, text=True)
        seconds = time.perf_counter() - t0
        if proc.returncode != 0:
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise SystemExit(f"{CHECKOUTS[method]} failed ({' '.join(cmd)}):\n{tail}")
        return seconds

    def commit(self, method: str) -> str | None:
        return _commit(checkout(self.dir, method))

    def close(self) -> None:
        self._tmp.cleanup()


def _commit(code: Path) -> str | None:
    proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=code, capture_output=True, text=True)
    return proc.stdout.strip() or None if proc.returncode == 0 else None
