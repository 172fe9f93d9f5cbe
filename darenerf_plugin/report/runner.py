"""Train report variants under wall-clock budgets and evaluate them at budget and step checkpoints.

Clock
-----
The training clock is the Trainer's ``train_seconds``: the sum of optimisation-step times only. The report hooks
the Trainer's ``on_step`` callback (run after each step, outside that clock): when ``train_seconds`` has crossed
the next budget, or the step is a step checkpoint, it evaluates there, so the training clock at an evaluation is
always >= its budget (it overshoots by less than one step). A variant stops after the evaluation of its largest
budget (or at ``max_steps`` when that comes first; budgets not reached then take the final evaluation, flagged
``reached: false``).

Evaluation time (keeping the whole report within budget sum x (1 + max_overhead))
---------------------------------------------------------------------------------
Everything that is not a training step (building the pipeline, rendering and scoring test images, compressed
exports, checkpoints, logging) is overhead, measured as this variant's wall time minus its training-clock time.
With time budgets, each variant may spend at most ``max_overhead x largest budget`` on it (default 15 %, leaving
5 % of a 20 % bound for process start-up, planning and rendering the report). Intermediate evaluations render
the *curve subset* (``eval_images`` evenly spaced test images, the same at every checkpoint and for every
variant); the final one renders ``final_images`` (all by default) plus that subset. The costs are measured as
the run goes: seconds per image at every evaluation, and seconds per model byte of an export and of a
checkpoint at the first evaluation (which therefore always exports, for masked variants, and checkpoints).
Before each evaluation the image count is cut -- to at least 1 image, and for the final one to at least the
curve subset -- when the overhead spent so far, plus this evaluation, plus a reserve for the final evaluation's
curve subset, export and checkpoint, would pass the allowance. Every evaluation records its images and whether
it was cut (``shrunk``); the tables mark cut values. Full-test-set numbers of any kept run are one
``darenerf-eval --run <output>/runs/<variant>`` away, outside the budget.

Resume
------
Each variant trains in ``<output>/runs/<slug>/`` (a normal run folder: darenerf-eval / darenerf-render work on
it) and keeps its results in ``report_entry.json`` there, written atomically after every evaluation. Checkpoints
are written at the first and the final evaluation and every ``--checkpoint-every`` steps (every evaluation with
``checkpoint_at_evals``). Re-running the same command skips finished variants and resumes an interrupted one
from its last checkpoint (evaluations after that checkpoint are dropped and redone). Results made with
different settings are never replaced silently: the command refuses and names the differing fields, unless the
variant is named with ``--rerun``. The one difference that needs no retraining is how the model file is written
(its bit depths): those sizes are re-encoded from the run's checkpoints (:mod:`.remeasure`).

Order
-----
Variants train one after the other, or with ``turns`` in turns of that many training seconds each, one thread per
variant and one of them training at a time (:mod:`.turns`): the machine's drift then meets them alike. A variant
waiting for its turn waits between two steps, off its training clock, and the wait is neither its overhead nor
its wall time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import re
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from collections.abc import Callable, Iterator
from typing import Any

import torch

from darenerf_plugin.configs import serialize
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.engine.evaluate import evenly_spaced
from darenerf_plugin.errors import ConfigError, Terminated, UserError
from darenerf_plugin.export.evaluation import file_settings, is_masked
from darenerf_plugin.launch import build_config
from darenerf_plugin.report import evaluation as ev
from darenerf_plugin.report.edits import apply_all
from darenerf_plugin.report.modes import Variant
from darenerf_plugin.report.remeasure import differs_in_file_only, remeasure_model_files
from darenerf_plugin.report.turns import Aborted, Turns
from darenerf_plugin.utils.io import atomic_write_text

ENTRY_FILE = "report_entry.json"
ENTRY_FORMAT = "darenerf-report-entry/1"
# config fields that do not change what a run computes (left out of the resume fingerprint)
_FREE_FIELDS = {"output_dir", "resume", "log_every", "checkpoint_every", "keep_checkpoints", "keep_optimizer_states",
                "eval_every", "eval_images", "eval_chunk"}


@dataclasses.dataclass(frozen=True)
class ReportSettings:
    """How every variant of a report is trained and evaluated (the same for all of them)."""

    budgets: tuple[float, ...] = ()
    """Wall-clock training budgets in seconds (sorted); empty = train to max_steps."""
    steps: tuple[int, ...] = ()
    """Step checkpoints (evaluated when reached)."""
    preset: str = "quick"
    max_steps: int | None = None
    """Override of the preset's max_steps (None = keep it)."""
    seed: int = 42
    device: str = "auto"
    threads: int = 0
    train_args: tuple[str, ...] = ()
    """Extra darenerf-train flags for every variant (e.g. ``--datamanager.batch-size 1024``)."""
    eval_images: int = 4
    """Test images per intermediate evaluation."""
    final_images: int | None = None
    """Test images of the final evaluation (None = all)."""
    lpips: str = "auto"
    """auto | alex | vgg | both | none."""
    max_overhead: float = 0.15
    """Non-training time allowed per variant, as a fraction of its largest budget (see the module docstring)."""
    eval_chunk: int = -1
    data_format: str | None = None
    compressed: str = "masked"
    """Which variants get a compressed size (darenerf_plugin.export): masked | all | none."""
    compressed_every: bool = False
    """Compressed size at every evaluation (default: at the first and the final one; an export takes seconds)."""
    checkpoint_at_evals: bool = False
    """Checkpoint at every evaluation (finer resume; a DaReNeRF-S checkpoint at 160^3 is ~0.6 GB). Default: at the
    first and the final evaluation, plus the trainer's checkpoint_every."""
    turns: float = 0.0
    """Train the variants in turns of this many training seconds each (0: one after the other), so that the
    machine's drift over the report meets every variant alike (:mod:`.turns`); every variant is held in memory."""

    def __post_init__(self) -> None:
        if any(b <= 0 or not math.isfinite(b) for b in self.budgets):
            raise ConfigError(f"--budgets must be positive seconds, got {list(self.budgets)}")
        if any(s < 1 for s in self.steps):
            raise ConfigError(f"step checkpoints must be >= 1, got {list(self.steps)}")
        if self.eval_images < 1:
            raise ConfigError(f"--eval-images must be >= 1, got {self.eval_images}")
        if self.final_images is not None and self.final_images < 1:
            raise ConfigError(f"--final-images must be >= 1, got {self.final_images}")
        if self.max_overhead <= 0:
            raise ConfigError(f"--max-overhead must be > 0, got {self.max_overhead}")
        if self.turns < 0 or not math.isfinite(self.turns):
            raise ConfigError(f"--turns must be >= 0 seconds, got {self.turns}")
        if self.compressed not in ("masked", "all", "none"):
            raise ConfigError(f"--compressed must be masked, all or none, got {self.compressed!r}")
        object.__setattr__(self, "budgets", tuple(sorted(set(float(b) for b in self.budgets))))
        object.__setattr__(self, "steps", tuple(sorted(set(int(s) for s in self.steps))))


REPORT_FORMAT = "darenerf-report/1"
"""The ``format`` of report.json (darenerf-report --render-only refuses any other)."""

def slug(name: str) -> str:
    """A folder name for a variant: ``darenerf-s lambda_m=1e-10`` -> ``darenerf-s_lambda_m_1e-10``."""
    s = re.sub(r"[^A-Za-z0-9.+-]+", "_", name).strip("_")
    return s or "variant"


def variant_config(variant: Variant, data: Path, settings: ReportSettings, run_dir: Path) -> TrainConfig:
    """The TrainConfig of a variant: darenerf-train's parse of the method + pass-through flags, then the
    variant's edits, then the settings every variant shares (seed, device, threads, max_steps, run folder)."""
    argv = ["--data", str(data), "--preset", settings.preset]
    if settings.data_format:
        argv += ["--format", settings.data_format]
    cfg = build_config(variant.method, argv + list(settings.train_args))
    cfg.seed = settings.seed  # before the edits: a variant of a multi-seed report sets its own (SetSeed)
    apply_all(cfg, variant.edits)
    cfg.output_dir = Path(run_dir)
    cfg.device = settings.device  # type: ignore[assignment]
    cfg.threads = settings.threads
    cfg.eval_every = 0
    if settings.max_steps is not None:
        if settings.max_steps < 1:
            raise ConfigError(f"--max-steps must be >= 1, got {settings.max_steps}")
        cfg.max_steps = settings.max_steps
    return cfg


def _drop_inert(cfg: Any, d: Any) -> None:
    """Remove from ``d`` (``cfg`` serialised) every field that a config node of ``cfg`` declares inert."""
    if dataclasses.is_dataclass(cfg) and isinstance(d, dict):
        inert = cfg.inert_fields() if hasattr(cfg, "inert_fields") else ()
        for f in dataclasses.fields(cfg):
            if f.name in inert:
                d.pop(f.name, None)
            elif f.name in d:
                _drop_inert(getattr(cfg, f.name), d[f.name])
    elif isinstance(cfg, (list, tuple)) and isinstance(d, list):
        for c, x in zip(cfg, d):
            _drop_inert(c, x)


def comparable_config(cfg: TrainConfig) -> dict[str, Any]:
    """``cfg`` serialised without the fields that cannot change a variant's results: output and logging
    settings, and the fields its components declare inert (a dense DaReNeRF's mask weight)."""
    c = serialize.to_dict(cfg)
    _drop_inert(cfg, c)
    for k in _FREE_FIELDS:
        c.pop(k, None)
    return c


def _measures_file(cfg: TrainConfig, settings: ReportSettings) -> bool:
    """Whether the variant's evaluations measure a model file (``compressed``: all, or masked and its planes are)."""
    planes = getattr(getattr(cfg.model, "field", None), "planes", None)
    return settings.compressed == "all" or (settings.compressed == "masked" and bool(getattr(planes, "masks", False)))


def fingerprint(variant: Variant, cfg: TrainConfig, settings: ReportSettings) -> dict[str, Any]:
    """What a variant's results depend on; a stored entry is reused only when this is equal. A variant whose sizes
    come from a model file depends on how the file is written too (its bit depths)."""
    c = comparable_config(cfg)
    fp = {"variant": variant.describe(), "config": c, "budgets": list(settings.budgets),
          "steps": list(settings.steps), "eval_images": settings.eval_images,
          "final_images": settings.final_images, "lpips": settings.lpips, "compressed": settings.compressed,
          "compressed_every": settings.compressed_every}
    if _measures_file(cfg, settings):
        fp["model_file"] = file_settings()
    return fp


def stored_fingerprint(fp: dict[str, Any]) -> dict[str, Any]:
    """A stored entry's fingerprint with its config read back through TrainConfig, so that a config field added
    since the entry was written takes its default and is no difference (as ``with_defaults`` does for a run), and
    inert fields are left out as in :func:`fingerprint`; one that really differs still is. A config that does not
    read back (a field since removed) is compared as it is."""
    saved = fp.get("config", {})
    try:
        config = comparable_config(serialize.from_dict(TrainConfig, saved))
    except ConfigError:
        config = {k: v for k, v in saved.items() if k not in _FREE_FIELDS} if isinstance(saved, dict) else saved
    return {**fp, "config": config}


def diff_paths(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            out += diff_paths(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".") or "(all)"]


def read_entry(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        entry = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise UserError(f"{path}: unreadable report entry; move it away or pass --rerun for this variant") from None
    if entry.get("format") != ENTRY_FORMAT:
        raise UserError(f"{path}: not a darenerf report entry ({ENTRY_FORMAT})")
    return entry


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def machine_info(device: str) -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {"cpu": cpu, "logical_cpus": os.cpu_count(), "torch": torch.__version__,
                            "python": platform.python_version(), "torch_threads": torch.get_num_threads()}
    try:
        info["load_average"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    if torch.cuda.is_available() and device != "cpu":
        info["gpu"] = torch.cuda.get_device_name()
    return info


class _Stop(Exception):
    def __init__(self, reason: str):
        self.reason = reason


# ------------------------------------------------------------------------------------------------------ progress
class Progress:
    """What is running: a rich progress bar per variant on a terminal, one line per event otherwise."""

    def __init__(self, quiet: bool = False, stream: Any = None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self._rich = None
        self._tasks: dict[Any, tuple[float, float]] = {}  # rich task id -> (total, last update)
        if not quiet and self.stream.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, Progress as RichProgress, TextColumn, TimeElapsedColumn

            self._rich = RichProgress(TextColumn("[bold]{task.description}"), BarColumn(),
                                      TextColumn("{task.fields[clock]}"), TimeElapsedColumn(),
                                      TextColumn("{task.fields[info]}"), console=Console(file=self.stream))

    def __enter__(self) -> "Progress":
        if self._rich is not None:
            self._rich.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._rich is not None:
            self._rich.stop()

    def line(self, text: str) -> None:
        if self.quiet:
            return
        if self._rich is not None:
            self._rich.console.print(text, markup=False, highlight=False)
        else:
            print(text, file=self.stream, flush=True)

    def start(self, label: str, total: float, unit: str) -> Any:
        """A bar for one variant; returns its handle for :meth:`update` (variants in turns have one each)."""
        task = None
        if self._rich is not None:
            task = self._rich.add_task(label, total=total, clock="", info="")
            self._tasks[task] = (total, 0.0)
        self.line(f"[report] {label}: training to {total:g} {unit}")
        return task

    def update(self, task: Any, done: float, clock: str, info: str, force: bool = False) -> None:
        now = time.perf_counter()
        if self._rich is None or task not in self._tasks:
            return
        total, last = self._tasks[task]
        if not force and now - last < 0.25:
            return
        self._tasks[task] = (total, now)
        self._rich.update(task, completed=min(done, total), clock=clock, info=info)


# ------------------------------------------------------------------------------------------------------ one variant
class VariantRunner:
    """Trains one variant with budget / step evaluations (see the module docstring)."""

    def __init__(self, variant: Variant, cfg: TrainConfig, settings: ReportSettings, run_dir: Path,
                 entry: dict[str, Any], nets: tuple[str, ...], progress: Progress, label: str,
                 save_entry: Callable[[dict[str, Any]], None], turns: Turns | None = None):
        self.variant, self.cfg, self.settings = variant, cfg, settings
        self.run_dir, self.entry, self.nets = run_dir, entry, nets
        self.progress, self.label, self.save_entry = progress, label, save_entry
        self.allowance = settings.max_overhead * settings.budgets[-1] if settings.budgets else None
        self.cost_per_image: float | None = None
        self.export_rate: float | None = None  # seconds per dense model byte, measured
        self.save_rate: float | None = None
        self.wants_compressed = False
        self.total_images = 0
        self.turns = turns
        self.waited = 0.0  # seconds of this session spent waiting for the other variants' turns
        self.trainer: Any = None
        self.task: Any = None  # its progress bar

    # --------------------------------------------------------------------------------------------- clock
    def overhead(self) -> float:
        """Non-training seconds of this session so far (waiting for other variants' turns not counted)."""
        return (time.perf_counter() - self.t_start - self.waited) - (self.trainer.train_seconds - self.train_at_start)

    def _pending(self) -> None:
        done_b = {t["value"] for e in self.entry["evaluations"] for t in e["triggers"] if t["kind"] == "budget"}
        done_s = {t["value"] for e in self.entry["evaluations"] for t in e["triggers"] if t["kind"] == "step"}
        self.budgets = [b for b in self.settings.budgets if b not in done_b]
        self.steps = [s for s in self.settings.steps if s not in done_s and s <= self.cfg.max_steps]

    def _fixed_cost(self, export: bool, save: bool, dense: int) -> float:
        """Estimated seconds of an export and / or checkpoint of a model of ``dense`` bytes (0 while unmeasured)."""
        cost = 0.0
        if export and self.export_rate:
            cost += 1.25 * self.export_rate * dense
        if save and self.save_rate:
            cost += 1.25 * self.save_rate * dense
        return cost

    def _image_ids(self, final: bool, dense: int, own_fixed: float) -> tuple[list[int], bool]:
        """Test images of this evaluation and whether they were cut to fit the overhead allowance.

        Intermediate evaluations use the curve subset (``eval_images`` evenly spaced images, the same at every
        checkpoint and for every variant); a cut one uses an evenly spaced part of it, and each keeps a reserve
        for the final evaluation's curve subset, export and checkpoint. The final evaluation uses ``final_images``
        (all by default) plus the curve subset, cut first to what the allowance leaves but never below the curve
        subset, so the curve's last point is on the same images as the others. ``own_fixed`` is this
        evaluation's own export / checkpoint estimate.
        """
        total = self.total_images
        subset = self.subset
        n_fin = total if self.settings.final_images is None else min(self.settings.final_images, total)
        full = sorted(set(evenly_spaced(total, n_fin)) | set(subset))
        want = full if final else subset
        c = self.cost_per_image
        if self.allowance is None or c is None:
            return want, False
        reserve = 0.0 if final else len(subset) * c + self._fixed_cost(self.wants_compressed, True, dense)
        afford = math.floor((self.allowance - self.overhead() - reserve - own_fixed) / c)
        if afford >= len(want):
            return want, False
        if final:  # never less than the curve subset at the end
            n = max(afford - len(subset), 0)
            extra = [i for i in full if i not in subset]
            keep = [extra[j] for j in evenly_spaced(len(extra), n)] if n and extra else []
            ids = sorted(set(subset) | set(keep))
            return ids, len(ids) < len(want)
        ids = [subset[j] for j in evenly_spaced(len(subset), max(afford, 1))]
        return ids, len(ids) < len(want)  # one image is never cut below: a subset of one is not "cut"

    # --------------------------------------------------------------------------------------------- evaluate
    def evaluate(self, triggers: list[dict[str, Any]], final: bool, stop_reason: str | None = None) -> None:
        """Evaluate now; the first evaluation of a session also exports / checkpoints once to measure their cost
        (the final always checkpoints, intermediate ones only with checkpoint_at_evals)."""
        tr = self.trainer
        t0 = time.perf_counter()
        dense = ev.sizes(tr.model)["dense_bytes"]
        do_export = self.wants_compressed and (final or self.settings.compressed_every or self.export_rate is None)
        do_save = final or self.settings.checkpoint_at_evals or self.save_rate is None
        ids, shrunk = self._image_ids(final, dense, self._fixed_cost(do_export, do_save, dense))
        what = ", ".join(f"{t['kind']} {t['value']:g}" for t in triggers) or "end"
        self.progress.update(self.task, tr.train_seconds, f"{tr.train_seconds:.0f} s",
                             f"evaluating at {what} ({len(ids)} images)", force=True)
        res = ev.evaluate_report_images(tr.model, tr.datamanager, ids, self.nets, chunk=self.settings.eval_chunk)
        size = ev.sizes(tr.model)
        t_images = time.perf_counter() - t0
        comp, comp_err = None, None
        if do_export:
            comp, comp_err = ev.compressed_bytes(tr.model, self.cfg)
            self.export_rate = (time.perf_counter() - t0 - t_images) / max(dense, 1)
        t_eval = time.perf_counter() - t0
        curve_ids = [i for i in ids if i in set(self.subset)]
        rec: dict[str, Any] = {
            "triggers": triggers, "final": final, "step": tr.step, "train_seconds": tr.train_seconds,
            "num_images": len(ids), "image_ids": ids, "shrunk": shrunk,
            **res.means(), "num_nonfinite": res.num_nonfinite,
            "curve": {"image_ids": curve_ids, **res.means(curve_ids)},
            "per_image": ev.per_image_columns(res),
            "dense_bytes": size["dense_bytes"], "kept_bytes": size["kept_bytes"], "sparsity": size["sparsity"],
            "compressed_bytes": comp, "compressed_error": comp_err,
            "model_file": file_settings() if comp is not None else None,
            "eval_seconds": t_eval, "render_seconds": res.render_seconds, "export_seconds": t_eval - t_images,
        }
        if stop_reason is not None:
            rec["stop_reason"] = stop_reason
        per_img = t_images / max(len(ids), 1)
        self.cost_per_image = 1.25 * max(per_img, (self.cost_per_image or 0.0) / 1.25)
        rec["checkpoint"], rec["save_seconds"] = None, 0.0
        if do_save:
            t1 = time.perf_counter()
            rec["checkpoint"] = str(tr.save().relative_to(self.run_dir))
            rec["save_seconds"] = time.perf_counter() - t1
            self.save_rate = rec["save_seconds"] / max(dense, 1)
        self.entry["evaluations"].append(rec)
        self.entry["timing"]["eval_seconds"] += t_eval
        self.entry["timing"]["save_seconds"] += rec["save_seconds"]
        self._flush_timing()
        self.save_entry(self.entry)
        psnr = "n/a" if rec["psnr"] is None else f"{rec['psnr']:.2f}"
        self.last_psnr = psnr
        self.progress.line(f"[report] {self.label} @ {what}: step {tr.step}, {tr.train_seconds:.1f} s of training, "
                           f"PSNR {psnr} on {len(ids)} image(s)"
                           f"{' (cut to fit the overhead allowance)' if shrunk else ''}, "
                           f"{size['dense_bytes'] / 1e6:.2f} MB, eval {t_eval:.1f} s")

    def _flush_timing(self) -> None:
        t = self.entry["timing"]
        now = time.perf_counter()
        t["wall_seconds"] = self.wall_before + (now - self.t_start - self.waited)
        t["train_seconds"] = self.trainer.train_seconds
        t["overhead_seconds"] = self.overhead_before + self.overhead()
        t["steps"] = self.trainer.step

    # --------------------------------------------------------------------------------------------- callback
    def on_step(self, trainer: Any, step: int) -> None:
        triggers: list[dict[str, Any]] = []
        while self.budgets and trainer.train_seconds >= self.budgets[0]:
            triggers.append({"kind": "budget", "value": self.budgets.pop(0)})
        if self.steps and step >= self.steps[0]:
            while self.steps and step >= self.steps[0]:
                triggers.append({"kind": "step", "value": self.steps.pop(0)})
        reason = None
        if self.settings.budgets and not self.budgets:
            reason = "budget"
        elif step >= self.cfg.max_steps:
            reason = "max_steps"
        if triggers or reason:
            self.evaluate(triggers, final=reason is not None, stop_reason=reason)
        self._progress(trainer)
        if reason is not None:
            raise _Stop(reason)
        if self.turns is not None:
            if trainer.train_seconds >= self.turn_end:
                self.turns.pass_on(self.variant.name)
                self.waited += self.turns.wait(self.variant.name)
                self.turn_end = trainer.train_seconds + self.turns.seconds
            if self.turns.stopping and not trainer.stop_requested:
                # interrupted: the trainer checkpoints before its next step and stops (signals reach the main
                # thread only)
                trainer.stop_requested.append(self.turns.stop_signal)

    def _progress(self, trainer: Any) -> None:
        if self.settings.budgets:
            nxt = f"next budget {self.budgets[0]:g} s" if self.budgets else "done"
            self.progress.update(self.task, trainer.train_seconds,
                                 f"{trainer.train_seconds:.0f}/{self.settings.budgets[-1]:g} s",
                                 f"step {trainer.step}  {nxt}  last PSNR {self.last_psnr}")
        else:
            self.progress.update(self.task, trainer.step, f"{trainer.step}/{self.cfg.max_steps} steps",
                                 f"{trainer.train_seconds:.0f} s  last PSNR {self.last_psnr}")

    # --------------------------------------------------------------------------------------------- run
    def run(self) -> dict[str, Any]:
        from darenerf_plugin.engine.trainer import Trainer

        if self.turns is not None:  # nothing of this variant is built before its first turn
            self.turns.wait(self.variant.name)
            if self.turns.stopping:
                raise Aborted("the report was interrupted before this variant's first turn")
        self.t_start = time.perf_counter()
        t = self.entry["timing"]
        self.wall_before = t["wall_seconds"]
        self.overhead_before = t["overhead_seconds"]
        self.last_psnr = "n/a"
        self.cfg.resume = (self.run_dir / "config.json").is_file()
        self.trainer = Trainer(self.cfg, quiet=True, on_step=self.on_step)
        tr = self.trainer
        self.turn_end = tr.train_seconds + (self.turns.seconds if self.turns is not None else 0.0)
        self.train_at_start = tr.train_seconds
        t["init_seconds"] += time.perf_counter() - self.t_start
        self.entry["sessions"] += 1
        self.entry.setdefault("machines", []).append(machine_info(self.settings.device))
        # evaluations after the checkpoint we resumed from describe a state that no longer exists: redo them
        self.entry["evaluations"] = [e for e in self.entry["evaluations"] if e["step"] <= tr.step]
        self._pending()
        self.total_images = tr.datamanager.num_eval_images()
        if self.total_images == 0:
            raise ConfigError(f"{self.cfg.data}: the dataset has no test images to evaluate")
        self.subset = evenly_spaced(self.total_images, self.settings.eval_images)
        self.wants_compressed = (self.settings.compressed == "all"
                                 or (self.settings.compressed == "masked" and is_masked(tr.model)))
        if self.settings.budgets:
            self.task = self.progress.start(self.label, self.settings.budgets[-1], "s of training")
        else:
            self.task = self.progress.start(self.label, float(self.cfg.max_steps), "steps")
        reason = None
        last = self.entry["evaluations"][-1] if self.entry["evaluations"] else None
        try:
            if last is not None and last["final"] and last["step"] == tr.step:
                reason = last.get("stop_reason")  # interrupted after the final evaluation was written
            elif (tr.step >= self.cfg.max_steps or (self.settings.budgets and not self.budgets)
                  or (self.budgets and tr.train_seconds >= self.budgets[-1])):
                self.on_step(tr, tr.step)  # resumed at (or past) the end: evaluate what remains and stop
            else:
                self.on_step_initial(tr)
                tr.train()
                reason = "max_steps"  # train() returned: only when it ended without our callback stopping it
        except _Stop as stop:
            reason = stop.reason
        finally:
            tr.logger.close()
        self.entry["status"] = "finished"
        self.entry["stop_reason"] = reason
        self._flush_timing()
        self.save_entry(self.entry)
        return self.entry

    def on_step_initial(self, trainer: Any) -> None:
        """Budgets already passed by a resumed run are evaluated now, before training continues."""
        if self.budgets and trainer.train_seconds >= self.budgets[0]:
            triggers = []
            while self.budgets and trainer.train_seconds >= self.budgets[0]:
                triggers.append({"kind": "budget", "value": self.budgets.pop(0)})
            self.evaluate(triggers, final=False)


# ------------------------------------------------------------------------------------------------------ a report
def _remeasure(entry: dict[str, Any], fp: dict[str, Any], run_dir: Path, settings: ReportSettings,
               say: Callable[[str], None]) -> None:
    """The entry's results were made with other model-file settings only: its sizes are re-encoded from the
    checkpoints (nothing is retrained) and the entry then carries today's settings."""
    say("the model file is written differently since its sizes were measured; re-encoding them from checkpoints")
    done, dropped = remeasure_model_files(entry, run_dir, settings.device, say)
    entry["fingerprint"].pop("model_file", None)
    if "model_file" in fp:
        entry["fingerprint"]["model_file"] = fp["model_file"]
    write_json(run_dir / ENTRY_FILE, entry)
    say(f"{done} size(s) re-measured" + (f", {dropped} dropped (checkpoint no longer kept)" if dropped else ""))


def run_in_turns(runners: list[VariantRunner], turns: Turns, on_done: Callable[[dict[str, Any]], None]) -> None:
    """Run every runner in its own thread, one training at a time (:class:`.turns.Turns`). ``on_done`` gets each
    entry as its variant finishes, one call at a time, from that variant's thread while it still holds its turn (the
    report writes report.json there, as the sequential path does after each variant). The first failure stops the
    others and is raised; Ctrl-C or SIGTERM makes each checkpoint and stop."""
    errors: list[BaseException] = []
    lock = threading.Lock()

    def work(i: int, runner: VariantRunner) -> None:
        try:
            entry = runner.run()
            with lock:
                on_done(entry)
        except Aborted:
            pass
        except BaseException as exc:  # noqa: BLE001 -- handed to the main thread, which raises it
            errors.append(exc)
            turns.abort()
        finally:
            turns.finish(runner.variant.name)
            ended[i].set()

    ended = [threading.Event() for _ in runners]
    threads = [threading.Thread(target=work, args=(i, r), name=f"report-{r.variant.name}", daemon=True)
               for i, r in enumerate(runners)]
    with _ctrl_c_raises():
        _start_and_wait(threads, ended, turns, errors)
    if errors:
        raise errors[0]


def _start_and_wait(threads: list[threading.Thread], ended: list[Any], turns: Turns,
                    errors: list[BaseException]) -> None:
    try:
        for t in threads:
            t.start()
        _join(ended)
    except (KeyboardInterrupt, Terminated) as exc:  # Ctrl-C, or the console scripts' SIGTERM handler
        turns.stop(signal.SIGINT if isinstance(exc, KeyboardInterrupt) else signal.SIGTERM)
        for t, e in zip(threads, ended):
            if t.ident is None:  # the signal came before this variant's thread was started: nothing to stop
                e.set()
        while True:  # each variant is writing its checkpoint: a repeated Ctrl-C must not cut that short
            try:
                _join(ended)
                break
            except (KeyboardInterrupt, Terminated):
                continue
        if errors:
            raise errors[0] from None
        raise


@contextlib.contextmanager
def _ctrl_c_raises() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt in the main thread while the variants train, even where it was ignored (a
    background job of a shell script): the trainer of a sequential report installs its own handler, which does
    the same, and the variants' threads cannot."""
    try:
        old = signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:  # not in the main thread: signals are not ours to set
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _join(ended: list[Any]) -> None:
    """Wait until every variant's thread has ended (its event set), in short waits so that Ctrl-C gets through.
    Events, not Thread.join: a join cut short by KeyboardInterrupt can leave the thread reported as ended while it
    still runs (CPython before 3.13), and the report would then exit under a thread still writing its checkpoint."""
    for e in ended:
        while not e.wait(0.2):
            pass


def new_entry(variant: Variant, fp: dict[str, Any], run_rel: str, cfg: TrainConfig) -> dict[str, Any]:
    return {"format": ENTRY_FORMAT, **variant.describe(), "slug": Path(run_rel).name, "run_dir": run_rel,
            "status": "running", "stop_reason": None, "max_steps": cfg.max_steps, "sessions": 0,
            "fingerprint": fp, "evaluations": [],
            "timing": {"init_seconds": 0.0, "eval_seconds": 0.0, "save_seconds": 0.0, "train_seconds": 0.0,
                       "overhead_seconds": 0.0, "wall_seconds": 0.0, "steps": 0}}


def run_report(mode: str, title: str, summary_columns: tuple[str, ...], data: Path, output: Path,
               variants: list[Variant], settings: ReportSettings, rerun: tuple[str, ...] = (),
               quiet: bool = False, render: bool = True, baseline: str | None = None) -> dict[str, Any]:
    """Train and evaluate every variant (skipping finished ones), writing report.json (+ md / png). ``baseline``
    (the scene's baseline method) is recorded for the paired differences over seeds."""
    from darenerf_plugin.launch import scene_info
    from darenerf_plugin.report.render import render_report

    t_start = time.perf_counter()
    data = Path(data).expanduser().resolve()
    output = Path(output).expanduser().resolve()
    unknown = set(rerun) - {v.name for v in variants} - {slug(v.name) for v in variants}
    if unknown:
        raise ConfigError(f"--rerun names no variant of this report: {sorted(unknown)}; "
                          f"variants: {[v.name for v in variants]}")
    scene = scene_info(data, settings.data_format)
    report_path = output / "report.json"
    if report_path.is_file():
        try:
            old = json.loads(report_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            old = None
        # a damaged report.json is rebuilt from the variants' entries (each one still checked against this report's
        # settings below); only a readable one of another report or scene is refused
        readable = (isinstance(old, dict) and isinstance(old.get("mode"), str) and isinstance(old.get("scene"), dict)
                    and isinstance(old["scene"].get("data"), str))
        if readable and (old["mode"] != mode or old["scene"]["data"] != str(data)):
            raise UserError(f"{output} holds a report of mode {old['mode']} on {old['scene']['data']}; choose "
                            f"another --output")
    nets, missing = ev.available_nets(ev.lpips_nets_for(settings.lpips, scene.family))
    # plan everything first, so a settings clash is reported before any training starts
    plans = []
    for v in variants:
        run_rel = f"runs/{slug(v.name)}"
        run_dir = output / run_rel
        cfg = variant_config(v, data, settings, run_dir)
        fp = fingerprint(v, cfg, settings)
        entry = read_entry(run_dir / ENTRY_FILE)
        wanted = v.name in rerun or slug(v.name) in rerun
        stored = stored_fingerprint(entry["fingerprint"]) if entry is not None else None
        file_only = False
        if stored is not None and not wanted and stored != fp:
            diff = diff_paths(stored, fp)
            file_only = differs_in_file_only(diff)
            if not file_only:
                raise UserError(f"{run_dir} holds results of {v.name!r} made with different settings (they differ in "
                                f"{', '.join(diff[:5])}{' ...' if len(diff) > 5 else ''}); pass --rerun {v.name!r} "
                                f"to discard them, or choose another --output")
        plans.append((v, cfg, fp, run_dir, run_rel, entry, wanted, file_only))
    header = {
        "format": REPORT_FORMAT, "mode": mode, "title": title, "summary_columns": list(summary_columns),
        "baseline": baseline,
        "scene": {"data": str(data), "name": data.name, "family": scene.family, "kind": scene.kind,
                  "image_hw": list(scene.image_hw), "num_train_images": scene.num_train_images},
        "settings": {**dataclasses.asdict(settings), "lpips_nets": list(nets), "lpips_unavailable": missing},
        "machine": machine_info(settings.device),
    }
    entries: list[dict[str, Any]] = []

    def write_report(final: bool) -> dict[str, Any]:
        done = {e["name"]: e for e in entries}
        report = {**header, "variants": [done[v.name] for v in variants if v.name in done],
                  "complete": final and len(done) == len(variants),
                  "wall_seconds": time.perf_counter() - t_start}
        output.mkdir(parents=True, exist_ok=True)
        write_json(report_path, report)
        if render:
            render_report(report, output)
        return report

    with Progress(quiet=quiet) as progress:
        runners: list[VariantRunner] = []
        turns = Turns([v.name for v, *_ in plans], settings.turns) if settings.turns > 0 else None
        for i, (v, cfg, fp, run_dir, run_rel, entry, wanted, file_only) in enumerate(plans):
            label = f"[{i + 1}/{len(plans)}] {v.name}"
            if wanted and run_dir.exists():
                shutil.rmtree(run_dir)
                entry = None
            if entry is not None and file_only:
                _remeasure(entry, fp, run_dir, settings, lambda s, lb=label: progress.line(f"[report] {lb}: {s}"))
            if entry is not None and entry["status"] == "finished":
                progress.line(f"[report] {label}: finished earlier, reusing {run_rel}/{ENTRY_FILE}")
                entries.append(entry)
                if turns is not None:
                    turns.finish(v.name)
                continue
            if entry is None:
                if run_dir.exists() and any(run_dir.iterdir()) and not (run_dir / "config.json").is_file():
                    raise UserError(f"{run_dir} exists and is not a run folder of this report; move it away")
                entry = new_entry(v, fp, run_rel, cfg)
            entry_path = run_dir / ENTRY_FILE
            runner = VariantRunner(v, cfg, settings, run_dir, entry, nets, progress, label,
                                   lambda e, p=entry_path: write_json(p, e), turns)
            if turns is not None:
                runners.append(runner)
                continue
            entries.append(runner.run())
            if i + 1 < len(plans):
                write_report(final=False)
        if turns is not None:
            def finished(entry: dict[str, Any]) -> None:
                entries.append(entry)
                write_report(final=False)

            run_in_turns(runners, turns, finished)
    return write_report(final=True)
