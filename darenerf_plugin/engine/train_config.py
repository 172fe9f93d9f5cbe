"""The top-level training config: one dataclass tree describes a whole run, and it is the CLI."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from collections.abc import Iterator
from typing import Literal

import tyro

from darenerf_plugin.configs.checks import at_least, port, ray_chunk
from darenerf_plugin.data.datamanager import DataManagerConfig
from darenerf_plugin.data.dataparser import DataParserConfig
from darenerf_plugin.models.base import ModelConfig
from darenerf_plugin.models.radiance import RadianceModelConfig
from darenerf_plugin.utils.heap import CpuHeap


@dataclasses.dataclass
class OptimizerConfig:
    """Adam over the planes (grid, with its wavelet lowpass as a group of its own) and the networks, with
    exponential learning-rate decay (TensoRF / HexPlane)."""

    lr_grid: float = 0.02
    """Learning rate of the planes, coefficients and masks (supplementary E: 0.02)."""
    lr_net: float = 1e-3
    """Learning rate of V^RF, the density basis and the colour MLP (supplementary E: 0.001)."""
    lowpass_lr_scale: float = 1.0
    """Multiplier on lr_grid for wavelet lowpass coefficients (DaReNeRF; planes without them ignore it). The
    level-1 lowpass is a full-size map seen through the synthesis lowpass filter; in the NeRF, with the subbands
    frozen, it fits as fast as HexPlane's texels at the same rate, and at half the rate about 1 dB slower
    (BENCHMARKS.md, "Where DaReNeRF's fitting deficit comes from"). 1 = the paper."""
    highpass_lr_scale: float = 1.0
    """Multiplier on lr_grid for the oriented wavelet subbands (DaReNeRF; planes without them ignore it). At the
    planes' rate the subbands' Adam steps move a decoded plane further than its lowpass does, and more than
    HexPlane's texels move per step, with steps that are mostly batch noise (BENCHMARKS.md, "Where DaReNeRF's
    fitting deficit comes from"). 1 = the paper."""
    betas: tuple[float, float] = (0.9, 0.99)
    """Adam betas (supplementary E: 0.9, 0.99)."""
    eps: float = 1e-8
    """Adam epsilon."""
    lr_decay_ratio: float = 0.1
    """Learning rates decay exponentially to this fraction by the last step (TensoRF's lr_decay_target_ratio)."""
    reset_on_upsample: bool = False
    """Restart the decay from the initial rates when the grid is upsampled (TensoRF's lr_upsample_reset); HexPlane
    keeps following the global decay."""
    max_grad_norm: float = 0.0
    """Clip the gradient norm to this value (0 = off)."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """Values that cannot train (checked at start by :func:`~darenerf_plugin.configs.checks.check_config`)."""
        yield from at_least("lr_grid", self.lr_grid, 0.0)
        yield from at_least("lr_net", self.lr_net, 0.0)
        yield from at_least("lowpass_lr_scale", self.lowpass_lr_scale, 0.0)
        yield from at_least("highpass_lr_scale", self.highpass_lr_scale, 0.0)
        if not all(0.0 <= b < 1.0 for b in self.betas):
            yield "betas", f"must both be in [0, 1), got {self.betas}"
        if not self.eps > 0:
            yield "eps", f"must be > 0, got {self.eps}"
        if not 0 < self.lr_decay_ratio <= 1:
            yield "lr_decay_ratio", f"must be in (0, 1], got {self.lr_decay_ratio}"
        yield from at_least("max_grad_norm", self.max_grad_norm, 0.0)


@dataclasses.dataclass
class TrainConfig:
    """A whole training run: data, datamanager, model, optimiser and the run's own settings."""

    method_name: tyro.conf.Suppress[str] = "unnamed"
    """Registered method this config was made for."""
    data: Path = Path(".")
    """Dataset folder."""
    format: str = "auto"
    """Dataset format by registered dataparser name (auto = detected from the folder's contents)."""
    output_dir: Path | None = None
    """The run folder itself (default: outputs/<scene>/<method>/<timestamp>)."""
    preset: Literal["quick", "paper"] = "quick"
    """quick = sized for a 100x100 scene in about 10 minutes on 2 CPU cores; paper = the supplementary's settings
    for the dataset family. Not named: paper when training on a GPU, quick on CPU."""
    preset_why: tyro.conf.Suppress[str] = ""
    """Why this preset (named on the command line, or chosen by the device); recorded in components.json."""
    max_steps: int = 30000
    """Training steps."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to train (auto = CUDA when available)."""
    seed: int = 42
    """Seed of every random choice (initialisation, ray batches, sample jitter)."""
    threads: int = 0
    """CPU threads for torch (0 = torch's default)."""
    cpu_heap: CpuHeap = "keep"
    """CPU memory between steps: 'keep' reuses freed buffers of up to 1 GiB instead of returning them to the OS,
    which would fault every page of the next step's tensors in again (glibc only; about half of a CPU render's
    time on a video scene); 'system' leaves the C library's defaults. Results are the same either way."""
    checkpoint_every: int = 1000
    """Write a checkpoint every N steps (and always at the end and on SIGINT / SIGTERM)."""
    keep_checkpoints: int = 3
    """How many of the latest checkpoints to keep."""
    keep_optimizer_states: int = 1
    """How many of the latest checkpoints keep the optimiser state (Adam's moments, twice the model's size), which
    --resume continues with; the older ones are rewritten with the model and the run state only. A resume that
    has to fall back to one of those (every newer one unreadable) restarts the moments, and events.log says so."""
    resume: bool = False
    """Continue the run in --output-dir from its latest checkpoint."""
    log_every: int = 50
    """Log scalars (metrics.jsonl, TensorBoard) every N steps."""
    eval_every: int = 0
    """Render some test images and log their PSNR every N steps (0 = only at the end)."""
    eval_images: int = 3
    """How many test images (evenly spaced) those evaluations render."""
    eval_chunk: int = -1
    """Rays per rendering chunk; -1 = automatic (on CPU about 2^19 sample slots, e.g. 950 rays at 550 samples per ray,
    which renders 1.7-2x faster than 8192-ray chunks; on CUDA 8192)."""
    train_chunk: int = -1
    """Rays per forward/backward pass inside a training step: 0 = the whole batch in one pass; -1 = automatic (on
    CPU, passes of about 2^18 samples, e.g. 595 rays at 440 samples per ray; on CUDA the whole batch). The
    gradients of the passes are accumulated, so the step is the same (the photometric loss stays the mean over the
    batch, the plane regularisers are counted once); on CPU smaller passes keep the per-sample tensors small and
    were measured 1.6x faster at batch 4096 (BENCHMARKS.md, "Training in passes")."""
    viewer: bool = False
    """Serve the web viewer while training (needs the viewer extra, ``pip install 'darenerf[viewer]'``): the
    render from the browser's camera, step, loss, PSNR and pause / resume; after the last step it keeps serving
    the trained run until Ctrl-C. Rendering takes at most 4 % of the training time."""
    viewer_port: int = 7007
    """Port of the viewer (--viewer)."""
    viewer_host: str = "127.0.0.1"
    """Address the viewer binds to (127.0.0.1: this machine only; 0.0.0.0: every interface)."""
    mixed_precision: Literal["auto", "off", "bf16"] = "auto"
    """Autocast of the forward pass: bf16 = bfloat16 autocast (the parameters, gradients and Adam state stay fp32;
    the DTCWT and the volume compositing run in fp32 inside it); auto = bf16 on CUDA, fp32 on CPU
    (components.json says whether this CPU has bf16 instructions: without them bf16 is emulated, several times
    slower)."""
    max_nonfinite_steps: int = 20
    """Stop after this many consecutive steps with a non-finite loss or gradient (each such step is skipped)."""
    inject_nonfinite_steps: tyro.conf.Suppress[tuple[int, ...]] = ()
    """Test hook, not a command-line flag: make the loss at these steps NaN (the non-finite guard's tests set it
    through ``tests/engine/nonfinite_train.py``)."""
    dataparser: DataParserConfig = dataclasses.field(default_factory=DataParserConfig)
    """Dataset format (detected from the folder's contents unless named with --format)."""
    datamanager: DataManagerConfig = dataclasses.field(default_factory=DataManagerConfig)
    """Ray batches."""
    model: ModelConfig = dataclasses.field(default_factory=RadianceModelConfig)
    """Sampler, field and renderer."""
    optim: OptimizerConfig = dataclasses.field(default_factory=OptimizerConfig)
    """Optimiser and learning-rate schedule."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """Run settings that cannot work (a zero --log-every or --eval-chunk would fail only after training)."""
        for name in ("max_steps", "checkpoint_every", "keep_checkpoints", "keep_optimizer_states", "log_every",
                     "max_nonfinite_steps"):
            yield from at_least(name, getattr(self, name), 1)
        yield from ray_chunk("eval_chunk", self.eval_chunk)
        for name in ("eval_every", "eval_images", "threads"):
            yield from at_least(name, getattr(self, name), 0)
        if self.train_chunk < -1:
            yield "train_chunk", f"must be -1 (automatic), 0 (whole batch) or a ray count, got {self.train_chunk}"
        yield from port("viewer_port", self.viewer_port)
