"""Data-parallel training on PyTorch's distributed engine (``torchrun``): process group, rank streams, gradient sync.

One run, N processes. Every rank holds the whole model and draws its own ``batch_size / N`` rays each step; after the
backward pass the gradients are averaged over the ranks with one all-reduce, so every rank applies the same update
to the same parameters and the schedule events (upsampling, occupancy updates, optimiser rebuilds), which are
deterministic functions of the parameters and the step, happen identically everywhere. Rank 0 alone writes the
run folder (logs, evaluations, checkpoints).

Why an explicit all-reduce rather than ``DistributedDataParallel``: a training step here is several forward/backward
passes sharing one prepared state (``Model.prepare_passes``: DaReNeRF decodes its planes once per step) whose
gradient goes back through the decode after the last pass, outside any module ``forward``; DDP's reducer expects one
forward through the wrapper per backward, and the parameters are replaced when the grid is upsampled (DDP would have
to be rebuilt). One flat all-reduce after the step's last backward fits every case, and it also carries the
non-finite and stop flags, so ranks agree on skipping a step or stopping without a second collective.
``benchmarks/bench_distributed.py`` measures both on the real parameter sets (BENCHMARKS.md, "Data-parallel").

Random streams: with N > 1 the ray draws and sample jitter of rank r at step s come from generators seeded with
:func:`stream_seed` ``(seed, stream, r, s)``, so they are distinct per rank, reproducible, and need no checkpointed
state (a resumed run, or a checkpoint written when another rank died, continues the same streams). A single process
keeps its checkpointed generators (bit-identical SIGKILL resume).
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import re
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor

from darenerf_plugin.errors import ConfigError, UserError

T = TypeVar("T")

# how long a rank waits in a collective for the others (rank 0 evaluates and writes checkpoints meanwhile)
TIMEOUT = datetime.timedelta(minutes=30)

# stream ids of :func:`stream_seed`
DATA_STREAM = 1
JITTER_STREAM = 2


class RankLost(Exception):
    """A collective failed: another process of the run stopped (killed, crashed, lost its node)."""

    exit_code = 4


class PeerError(UserError):
    """The error rank 0 reported, re-raised on the other ranks (the CLI prints it once, on rank 0)."""

    quiet = True


@dataclasses.dataclass(frozen=True)
class DistInfo:
    """Where this process stands in the run (a single process is rank 0 of 1)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def env_info() -> DistInfo:
    """Rank facts from torchrun's environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``); rank 0 of 1 without."""
    try:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
    except ValueError as exc:
        raise ConfigError(f"torchrun environment: {exc}") from None
    return DistInfo(rank=rank, world_size=world, local_rank=local)


def is_main_process() -> bool:
    """True unless this is a non-zero rank of a torchrun job (used to print errors once)."""
    return env_info().rank == 0


def setup(device_name: str) -> tuple[DistInfo, torch.device]:
    """Join the torchrun process group (if launched by torchrun with more than one process) and pick the device.

    NCCL when training on CUDA (one GPU per local rank), gloo on CPU.
    """
    from darenerf_plugin.engine.pipeline import resolve_device

    info = env_info()
    device = resolve_device(device_name)
    if not info.enabled:
        return info, device
    if device.type == "cuda":
        if info.local_rank >= torch.cuda.device_count():
            raise ConfigError(f"local rank {info.local_rank} has no GPU ({torch.cuda.device_count()} visible); "
                              f"use at most that many --nproc-per-node, or --device cpu")
        device = torch.device("cuda", info.local_rank)
        torch.cuda.set_device(device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        preload_before_group()
        dist.init_process_group(backend=backend, timeout=TIMEOUT,
                                **({"device_id": device} if device.type == "cuda" else {}))
    return dataclasses.replace(info, backend=backend), device


def preload_before_group() -> None:
    """Import ``torch._dynamo`` now, before the process group exists.

    ``torch.optim`` imports it lazily when the first optimiser is built; imported while a process group exists, it
    leaves references to that group which ``destroy_process_group`` cannot drop (torch 2.13: the default group's
    reference count goes from 10 to 20 and its gloo threads outlive the destroy). Those threads then run into
    interpreter shutdown, where a rank aborts now and then (SIGABRT, "terminate called without an active
    exception") and a finished run fails as a job. Imported first, the import takes no reference and the destroy
    ends the group's threads (tests/engine/test_distributed.py shows both). The import is paid once either way.
    """
    import torch._dynamo  # noqa: F401


def shutdown(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()


def leave_together(info: DistInfo) -> None:
    """End a finished run's process group on every rank at once: wait for the others, then leave.

    A rank that destroys its gloo group and exits while a peer still holds the connection (rank 0 writing the
    final checkpoint, then evaluating) can abort in gloo's threads ("terminate called without an active
    exception", SIGABRT), which turns a finished run into a failed job; the destroy ends those threads only if
    nothing else holds the group (see :func:`preload_before_group`). After this no collective is possible.
    """
    if not info.enabled or not dist.is_initialized():
        return
    try:
        dist.barrier()
    except RuntimeError as exc:
        raise _lost(exc) from None
    dist.destroy_process_group()


def stream_seed(seed: int, stream: int, rank: int, step: int) -> int:
    """Seed of random stream ``stream`` of rank ``rank`` at step ``step`` (well mixed: nearby inputs give unrelated
    streams)."""
    return int(np.random.SeedSequence([seed, stream, rank, step]).generate_state(1, np.uint64)[0])


def _lost(exc: BaseException) -> RankLost:
    """gloo's first sentence, without its source location: "[.../tcp/pair.cc:537] Read error [127.0.0.1]:30617:
    Connection reset by peer. This is typically caused by ..." -> "Read error [127.0.0.1]:30617: Connection reset
    by peer"."""
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    detail = re.sub(r"^\[[^\]]*\.(?:cc|cpp|h|hpp):\d+\]\s*", "", detail)
    detail = re.split(r"(?<=[a-z])\.\s", detail, maxsplit=1)[0].rstrip(".")
    return RankLost(detail[:200])


def main_first(info: DistInfo, fn: Callable[[], T], share: bool = False) -> T:
    """Run ``fn`` on rank 0, then (unless ``share``) on the others; rank 0's user error stops every rank.

    With ``share`` the other ranks do not run ``fn`` but receive rank 0's result (picklable). Rank 0 going first
    lets it write shared caches once and report a bad input once.
    """
    if not info.enabled:
        return fn()
    result: Any = None
    message: list[Any] = [None, None]
    if info.is_main:
        try:
            result = fn()
            message = [None, result if share else None]
        except UserError as exc:
            message = [(type(exc).__name__, str(exc), getattr(exc, "exit_code", 2)), None]
            _broadcast(message)
            raise
        except BaseException as exc:
            message = [("Error", f"rank 0 failed: {type(exc).__name__}: {exc}", 1), None]
            _broadcast(message)
            raise
    _broadcast(message)
    err, shared = message
    if err is not None:
        e = PeerError(err[1])
        e.exit_code = err[2]
        raise e
    if info.is_main:
        return result
    return shared if share else fn()


def _broadcast(message: list[Any]) -> None:
    try:
        dist.broadcast_object_list(message, src=0)
    except RuntimeError as exc:
        raise _lost(exc) from None


def broadcast_parameters(info: DistInfo, module: torch.nn.Module) -> None:
    """Copy rank 0's parameters and buffers to every rank (the starting point must be the same everywhere)."""
    if not info.enabled:
        return
    try:
        with torch.no_grad():
            for t in list(module.parameters()) + list(module.buffers()):
                dist.broadcast(t.data, src=0)
    except RuntimeError as exc:
        raise _lost(exc) from None


def broadcast_object(info: DistInfo, obj: T) -> T:
    """Rank 0's ``obj`` on every rank."""
    if not info.enabled:
        return obj
    box = [obj if info.is_main else None]
    _broadcast(box)
    return box[0]


@dataclasses.dataclass
class StepSync:
    """What the ranks agreed on at the end of a step."""

    ok: bool
    stop: bool
    ray_means: tuple[float, ...]
    """The step's per-ray loss terms, averaged over the ranks (the mean over the global batch)."""
    samples: float


def sync_step(info: DistInfo, params: list[torch.nn.Parameter], ok: bool, stop: bool, ray_means: Sequence[float],
              samples: float) -> StepSync:
    """Average the gradients of ``params`` over the ranks, and agree on the step's flags, in one all-reduce.

    A parameter without a gradient on a rank counts as a zero gradient there; it keeps ``grad = None`` only if it
    has none on every rank (as a single process over the whole batch would). A rank whose loss was non-finite
    contributes NaN, so every rank sees a non-finite gradient and skips the step. ``stop``: a rank received
    SIGINT / SIGTERM; every rank then stops after this step. ``ray_means``: this rank's per-ray loss terms (those
    declared ``ray_mean``; per-step terms are the same on every rank). Returns the agreed flags, the per-ray terms
    averaged over the ranks and the total samples.
    """
    ref = params[0]
    grads = [p.grad.reshape(-1) if p.grad is not None else torch.zeros(p.numel(), device=ref.device, dtype=p.dtype)
             for p in params]
    nr = len(ray_means)
    head = torch.tensor([0.0 if ok else float("nan"), float(stop), samples, *ray_means]
                        + [0.0 if p.grad is None else 1.0 for p in params], device=ref.device, dtype=torch.float32)
    flat = torch.cat([head] + [g.float() for g in grads])
    try:
        dist.all_reduce(flat)
    except RuntimeError as exc:
        raise _lost(exc) from None
    world = info.world_size
    flat /= world
    nh = 3 + nr + len(params)
    # one host read per step for the flags (the logged loss comes with it)
    head_h = flat[:nh].cpu()
    offset = nh
    for i, p in enumerate(params):
        n = p.numel()
        if float(head_h[3 + nr + i]) > 0:
            g = flat[offset:offset + n].view_as(p).to(p.dtype)
            if p.grad is None:
                p.grad = g.clone()
            else:
                p.grad.copy_(g)
        else:
            p.grad = None
        offset += n
    agreed_ok = bool(torch.isfinite(head_h[0]))
    if not agreed_ok:
        for p in params:
            p.grad = None
    return StepSync(ok=agreed_ok, stop=float(head_h[1]) > 0, ray_means=tuple(float(v) for v in head_h[3:3 + nr]),
                    samples=float(head_h[2]) * world)


def gather_objects(info: DistInfo, obj: Any) -> list[Any]:
    """Every rank's ``obj``, in rank order (a list of one without torchrun)."""
    if not info.enabled:
        return [obj]
    out: list[Any] = [None] * info.world_size
    try:
        dist.all_gather_object(out, obj)
    except RuntimeError as exc:
        raise _lost(exc) from None
    return out


def parameter_digest(params: list[Tensor]) -> float:
    """A float64 checksum of parameter values (ranks compare them to prove they hold the same model)."""
    return float(sum(float(p.detach().double().sum()) + float((p.detach().double() ** 2).sum()) for p in params))
