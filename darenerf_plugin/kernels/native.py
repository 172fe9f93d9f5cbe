"""The optional compiled CPU kernels: bilinear plane sampling (bilinear_cpu.cpp), the level-1 DTCWT
(dtcwt_cpu.cpp), the video importance weights (importance_cpu.cpp), the occupancy-grid lookup
(occupancy_cpu.cpp), the TV loss with its gradient (tv_cpu.cpp) and DaReNeRF-S's straight-through mask
(mask_cpu.cpp), with the vector type of simd_cpu.cpp; each file says why it exists.

It is compiled on first use with ``torch.utils.cpp_extension.load_inline`` (needs a C++ compiler and ninja;
about 30 s on 2 cores, then cached under ``$TORCH_EXTENSIONS_DIR``). If compilation is impossible the caller
falls back to the pure-PyTorch ``embedding_bag`` path, after one warning; results agree to float round-off.
Set ``DARENERF_NATIVE=0`` to never build it.

The build never hangs. torch guards a build folder with a bare ``lock`` file (``FileBaton``) that a build killed
by SIGKILL leaves behind, and every later load then sleeps on it forever. Builds here first take a kernel
``flock`` of their own in the same folder (dropped by the kernel whatever ends the holder), so torch's ``lock``
found while holding it can only be such a leftover and is removed, with a warning. A build still running in
another process is waited for at most ``DARENERF_NATIVE_LOCK_TIMEOUT`` seconds (default 600), then the reference
kernel is used, with a warning. A build prints one line while it compiles. The trainer loads the kernel before its
clock starts, so neither the build nor the wait counts as training time.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from darenerf_plugin.errors import KernelWarning
from darenerf_plugin.utils.locks import FileLock, LockHeld

_SOURCES = [Path(__file__).with_name(n)
            for n in ("simd_cpu.cpp", "bilinear_cpu.cpp", "dtcwt_cpu.cpp", "importance_cpu.cpp", "occupancy_cpu.cpp",
                      "tv_cpu.cpp", "mask_cpu.cpp")]


def _ninja_on_path() -> None:
    """torch looks for the ``ninja`` executable on PATH; the pip package puts it beside the interpreter, which is
    not on PATH when a console script is run without activating its virtual environment. The package's ninja goes
    first even when PATH has another one: two ninja versions read each other's build log as stale (ninja 1.12
    changed its format), so a command run with the environment activated and one run without it rebuilt the
    kernels for each other, 45-50 s each time, in the one build folder."""
    import sys

    candidates = [os.path.dirname(sys.executable)]
    try:
        import ninja  # type: ignore[import-not-found]

        candidates.insert(0, ninja.BIN_DIR)
    except Exception:
        pass
    path = os.environ.get("PATH", "")
    for d in candidates:
        if os.path.exists(os.path.join(d, "ninja")):
            if path.split(os.pathsep)[0] != d:
                os.environ["PATH"] = d + os.pathsep + path
            return


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


DEFAULT_LOCK_TIMEOUT = 600.0
"""Seconds to wait for another process's build (a cold build takes about 30 s on 2 idle cores, minutes on a loaded
machine)."""


# -march=native: the build is cached per machine, so it may use this CPU's vector units (AVX-512 here)
CFLAGS = ["-O3", "-fopenmp", "-march=native"]


def build_folder(src: str | None = None) -> tuple[str, Path]:
    """The extension's name and build folder (torch's: under ``$TORCH_EXTENSIONS_DIR`` when set).

    The name's key holds the sources, the flags, the CPU's feature flags (a cache copied to another CPU is never
    reused) and the torch installation compiled against (its path and version), so that virtual environments
    sharing one cache folder do not rebuild over each other's module.
    """
    from torch.utils import cpp_extension

    src = "\n".join(p.read_text() for p in _SOURCES) if src is None else src
    key = src + " ".join(CFLAGS) + _cpu_flags() + torch.__version__ + os.path.dirname(torch.__file__)
    name = f"darenerf_planes_cpu_{hashlib.sha1(key.encode()).hexdigest()[:12]}"
    return name, Path(cpp_extension._get_build_directory(name, verbose=False))


def _unavailable(why: str) -> None:
    warnings.warn(f"native CPU plane-sampling kernel unavailable, using embedding_bag instead ({why})",
                  KernelWarning, stacklevel=3)


@functools.lru_cache(maxsize=1)
def load() -> Any | None:
    """The compiled module, or None (with one warning) when it cannot be built."""
    if os.environ.get("DARENERF_NATIVE", "1") == "0":
        return None
    try:
        from torch.utils import cpp_extension

        _ninja_on_path()
        src = "\n".join(p.read_text() for p in _SOURCES)
        name, folder = build_folder(src)
        timeout = float(os.environ.get("DARENERF_NATIVE_LOCK_TIMEOUT", DEFAULT_LOCK_TIMEOUT))
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        _unavailable(f"{type(exc).__name__}: {first}")
        return None
    guard = FileLock(folder / "darenerf-build.lock")
    try:
        guard.acquire(timeout=timeout)
    except LockHeld as held:
        _unavailable(f"another process ({held.holder or 'unknown'}) has been building it in {folder} for over "
                     f"{timeout:g} s; set DARENERF_NATIVE_LOCK_TIMEOUT to wait longer")
        return None
    except OSError as exc:
        _unavailable(f"cannot lock its build folder {folder}: {exc.strerror or exc}")
        return None
    try:
        stale = folder / "lock"
        if stale.exists():  # torch's own baton, left by a build that was killed: nobody else builds while we hold
            stale.unlink(missing_ok=True)
            warnings.warn(f"removed a stale build lock left by a killed build: {stale}", KernelWarning, stacklevel=2)
        if not (folder / f"{name}.so").exists():
            print(f"darenerf: compiling the CPU kernel, once (cached in {folder})", file=sys.stderr, flush=True)
        return cpp_extension.load_inline(
            name=name,
            cpp_sources=[src],
            functions=["plane_sample", "plane_sample_backward", "plane_pair_sample", "plane_pair_sample_backward",
                       "plane_pair_sample_forward",
                       "dtcwt_l1_analysis", "dtcwt_l1_synthesis", "temporal_median_u8", "isg_weights",
                       "ist_weights", "occupancy_query", "total_variation_fused", "straight_through_forward",
                       "straight_through_backward"],
            extra_cflags=CFLAGS,
            extra_ldflags=["-fopenmp"],
            verbose=False,
        )
    except Exception as exc:  # no compiler / ninja: the pure-PyTorch path is used
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        _unavailable(f"{type(exc).__name__}: {first}")
        return None
    finally:
        guard.release()


class PlaneSample(torch.autograd.Function):
    """Sample K planes stacked in ``table`` (N, C) at columns ``axes`` (K, 2) of ``points`` (P, D).

    ``dims`` (K, 3) holds each plane's first row in the table and its height and width. Returns (K, P, C).
    Differentiable with respect to ``table`` only (sample positions are constants, as in every grid NeRF).
    """

    @staticmethod
    def forward(ctx: Any, table: Tensor, points: Tensor, axes: Tensor, dims: Tensor) -> Tensor:
        out, idx, w = load().plane_sample(table.contiguous(), points.contiguous(), axes, dims)
        ctx.save_for_backward(idx, w)
        ctx.num_rows = table.shape[0]
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None, None]:
        idx, w = ctx.saved_tensors
        return load().plane_sample_backward(grad.contiguous(), idx, w, ctx.num_rows), None, None, None


class PlanePairSample(torch.autograd.Function):
    """out[k] = A_k * B_k with A_k, B_k sampled like :class:`PlaneSample` from the same ``table`` (one fused op
    for HexPlane's plane x partner products; saves the intermediate stacking and the separate multiply)."""

    @staticmethod
    def forward(ctx: Any, table: Tensor, points: Tensor, axes_a: Tensor, dims_a: Tensor, axes_b: Tensor,
                dims_b: Tensor) -> Tensor:
        out, ia, wa, va, ib, wb, vb = load().plane_pair_sample(table.contiguous(), points.contiguous(), axes_a,
                                                               dims_a, axes_b, dims_b)
        ctx.save_for_backward(ia, wa, va, ib, wb, vb)
        ctx.num_rows = table.shape[0]
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None, None, None, None]:
        ia, wa, va, ib, wb, vb = ctx.saved_tensors
        g = load().plane_pair_sample_backward(grad.contiguous(), ia, wa, va, ib, wb, vb, ctx.num_rows)
        return g, None, None, None, None, None


class TotalVariation(torch.autograd.Function):
    """``weight`` times HexPlane's TV of ``x`` read as (B, H, W, K) (see tv_cpu.cpp); the gradient is computed in
    the forward, with the value and already weighted, and the backward hands it on."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, b: int, h: int, w: int, k: int, width_weight: float, weight: float) -> Tensor:
        loss, grad = load().total_variation_fused(x.contiguous(), b, h, w, k, float(width_weight), float(weight),
                                                  bool(ctx.needs_input_grad[0]))
        if ctx.needs_input_grad[0]:
            ctx.save_for_backward(grad)
        return loss

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        (grad,) = ctx.saved_tensors
        # A loss summed into the total as it is gets grad_out 1: the saved gradient is the answer, and handing it
        # on saves a pass over every value (16 M coefficients at the quick video preset's final grid).
        if grad_out.numel() == 1 and bool(grad_out == 1):
            return grad, None, None, None, None, None, None
        return grad * grad_out, None, None, None, None, None, None


def available() -> bool:
    return load() is not None
