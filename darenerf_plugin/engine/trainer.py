"""The training loop: schedules, non-finite guard, logging, atomic checkpoints, resume and clean signals."""

from __future__ import annotations

import contextlib
import json
import signal
import time
import warnings
from pathlib import Path
from collections.abc import Callable, Iterator
from typing import Any

import torch

from darenerf_plugin.configs import serialize
from darenerf_plugin.configs.checks import check_config
from darenerf_plugin.data.prefetch import BatchPrefetcher
from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.engine import distributed as ddp
from darenerf_plugin.engine import precision
from darenerf_plugin.engine.evaluate import evaluate_images, evenly_spaced
from darenerf_plugin.engine.logging import NullLogger, RunLogger, final_logged
from darenerf_plugin.engine.optim import build_optimizer, lr_scale, set_lr
from darenerf_plugin.engine.pipeline import Component, Pipeline
from darenerf_plugin.engine.run_dir import CONFIG_FILE, discard_failed_start, prepare_run_dir
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError, RunWarning, TrainingDiverged, UserError
from darenerf_plugin.utils.locks import FileLock
from darenerf_plugin.utils import heap


# Samples per training pass on CPU with train_chunk -1. One pass over 4096 rays x 440 samples makes per-sample
# tensors of hundreds of MB; passes of ~2^18 samples keep them small and were measured faster (BENCHMARKS.md,
# "Training in passes": 3091 -> 4839 rays/s for TensoRF at batch 4096 in 512-ray passes).
AUTO_PASS_SAMPLES = 2**18


class Interrupted(Exception):
    """Training stopped by SIGINT / SIGTERM after saving a checkpoint."""

    def __init__(self, signum: int, path: Path | None):
        self.signum = signum
        self.path = path
        self.exit_code = 128 + signum
        super().__init__(f"stopped by {signal.Signals(signum).name}; checkpoint saved to {path}")


class Trainer:
    """Trains one run.

    Args:
        config: the run config.
        quiet: no progress output (the report tool drives several trainers).
        on_step: optional callback ``(trainer, step) -> None`` after each optimisation step (the report tool uses
            it to evaluate at wall-clock budgets; its time is not counted as training time).
    """

    def __init__(self, config: TrainConfig, quiet: bool = False,
                 on_step: Callable[["Trainer", int], None] | None = None):
        check_config(config)
        self.config = config
        self.quiet = quiet
        self.on_step = on_step
        # torchrun: join the process group (rank, world size and the device of this rank)
        self.dist, self.device = ddp.setup(config.device)
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        heap.configure(config.cpu_heap)
        world = self.dist.world_size
        if config.datamanager.batch_size % world:
            raise ConfigError(f"--datamanager.batch-size {config.datamanager.batch_size} must be divisible by the "
                              f"{world} processes (each draws an equal share of the batch)")
        # rays each rank draws per step: the batch is the global one, split evenly, so a config means the same run
        # whatever the number of processes
        self.rank_batch = config.datamanager.batch_size // world
        self.lock: FileLock | None = None  # rank 0's, once it made the run folder
        self.prefetcher: BatchPrefetcher | None = None
        self.step = 0
        self.train_seconds = 0.0
        self.reset_step = 0
        self.nonfinite_total = 0
        self.nonfinite_run = 0
        self.ray_terms: tuple[str, ...] = ()  # the loss terms the model declared per-ray in the last step
        self.last_checkpoint: Path | None = None
        self.already_finished = False  # train() resumed a finished run and left it as it was
        self.last_scalars: dict[str, float] | None = None  # of the latest step that was not skipped (viewer)
        self.stop_requested: list[int] = []  # signals received (filled while train() runs)
        self._events_this_step = False
        self._stop_agreed: list[int] = []  # under torchrun: the signal every rank agreed to stop on
        self.logger: RunLogger | NullLogger = NullLogger()
        self.bf16, why_precision = precision.resolve(config.mixed_precision, self.device)
        try:
            self._start()
            self.optimizer = build_optimizer(config.optim, self.model.param_groups())
            self.pipeline.components.append(Component("precision", "bf16" if self.bf16 else "fp32", why_precision))
            if self.dist.is_main:
                self.logger = RunLogger(self.run_dir, quiet=quiet)
            self.logger.components(self.pipeline.components, config)
            if self.dist.enabled:
                self.logger.event(0, f"data parallel: {world} processes ({self.dist.backend}), {self.rank_batch} "
                                     f"rays each per step")
            if config.resume:
                self._restore()
        except BaseException as exc:
            # a signal (torchrun sends SIGTERM to every rank once one fails) or a lost process before the first
            # step: rank 0 removes what this fresh start wrote, so the same command can simply be run again
            self._abandon_start()
            if isinstance(exc, ddp.RankLost):
                raise ddp.RankLost(f"rank {self.dist.rank}: another process of the run stopped before the first "
                                   f"step ({exc}); nothing was trained; run the same torchrun command again"
                                   ) from None
            raise

    def _start(self) -> None:
        """Build the pipeline, the run folder and the checkpoint to resume from (collectives under torchrun)."""
        config = self.config
        torch.manual_seed(config.seed)  # plane initialisation draws from the global generator
        # rank 0 first: it writes shared caches (importance weights) once and reports a bad input once; the
        # sampler's precompute runs here, before the training clock starts
        self.pipeline = ddp.main_first(self.dist, lambda: _built(Pipeline(config, self.device, training=True)))
        self.model = self.pipeline.model
        self.datamanager = self.pipeline.datamanager
        self.datamanager.seed(config.seed + 1)
        self.jitter = torch.Generator(device=self.device).manual_seed(config.seed + 2)
        self.model.set_generator(self.jitter)  # type: ignore[attr-defined]
        # the next batch drawn on a worker thread while a step trains (--datamanager.prefetch); under torchrun the
        # worker seeds the data stream of each step it draws
        self.prefetcher = (BatchPrefetcher(self.datamanager, self.rank_batch, config.max_steps,
                                           reseed=self._seed_data_stream if self.dist.enabled else None)
                           if self.datamanager.prefetches() else None)
        ddp.broadcast_parameters(self.dist, self.model)
        # rank 0 alone owns (and locks) the run folder; the others learn its path (the default one holds a timestamp)
        self.run_dir = ddp.main_first(self.dist, self._open_run_dir, share=True)
        self._resume_notes: list[str] = []
        # rank 0 reads and checks the checkpoint --resume continues from and sends it to the others
        self._resume_from: tuple[Path, dict[str, Any]] | None = (
            ddp.main_first(self.dist, self._find_resume_checkpoint, share=True) if config.resume else None)

    def _abandon_start(self) -> None:
        if self.prefetcher is not None:
            self.prefetcher.close()
        self.logger.close()
        if self.lock is not None and not self.config.resume:
            discard_failed_start(self.run_dir, self.lock)
        elif self.lock is not None:
            self.lock.release()
        self.lock = None

    def _open_run_dir(self) -> Path:
        self.run_dir, self.lock = prepare_run_dir(self.config)
        return self.run_dir

    # ------------------------------------------------------------------------------------------- state
    def _payload(self) -> dict[str, Any]:
        if self.prefetcher is not None:  # the data stream as it was before the next untrained step's batch
            self.prefetcher.rewind()
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "data": self.datamanager.generator.get_state(),
                    "jitter": self.jitter.get_state()},
            # the run's identity: a checkpoint is refused by any run that differs in a field --resume must keep
            "config": json.dumps(serialize.to_dict(self.config)),
            "trainer": {"train_seconds": self.train_seconds, "reset_step": self.reset_step,
                        "nonfinite_total": self.nonfinite_total, "method": self.config.method_name,
                        "world_size": self.dist.world_size,
                        # the ray space the planes were trained in: evaluation must use the same one even if the
                        # automatic choice (datamanager.plan_rays) changes between versions
                        "ndc": self.datamanager.plan.ndc},
        }

    def state_finite(self) -> bool:
        """Every floating-point parameter and buffer of the model is finite."""
        # isfinite per tensor, not a norm: the norm of large finite values overflows float32
        flags = [torch.isfinite(t.detach()).all() for t in (*self.model.parameters(), *self.model.buffers())
                 if t.is_floating_point() and t.numel()]
        return bool(torch.stack(flags).all()) if flags else True

    def save(self, any_rank: bool = False) -> Path | None:
        """Write a checkpoint of the current step (rank 0 only, unless ``any_rank``: every rank holds the same
        model, so a surviving rank can write it when rank 0 is gone). A non-finite model is never written (it
        would replace the last good one as the newest, and --resume, eval and render would pick it up)."""
        if not (self.dist.is_main or any_rank):
            return None
        if not self.state_finite():
            last = self.last_checkpoint.name if self.last_checkpoint else "none written yet"
            raise TrainingDiverged(f"training diverged: the model holds non-finite values at step {self.step}, "
                                   f"not saved; last good checkpoint: {last}")
        t0 = time.perf_counter()
        self.last_checkpoint = ckpt.save_checkpoint(self.run_dir, self.step, self._payload(),
                                                    self.config.keep_checkpoints, self.config.keep_optimizer_states)
        self.logger.event(self.step, f"checkpoint {self.last_checkpoint.name} ({time.perf_counter() - t0:.2f} s)")
        return self.last_checkpoint

    def _find_resume_checkpoint(self) -> tuple[Path, dict[str, Any]] | None:
        """The checkpoint --resume continues from, checked against this run before anything is logged: a foreign
        or damaged checkpoint is refused while the run folder is still as it was (an unreadable newest one is set
        aside, with a warning, in favour of the next older)."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RunWarning)
            found = ckpt.newest_readable(self.run_dir, set_aside=True,
                                         map_location="cpu" if self.dist.enabled else self.device)
        self._resume_notes = [str(w.message) for w in caught]
        for w in caught:
            warnings.warn(w.message, w.category, stacklevel=3)
        if found is not None:
            ckpt.check_matches(*found, serialize.to_dict(self.config), self.model)
            step = int(found[1]["step"])
            if step > self.config.max_steps:  # training on would do nothing, and the log would say it did
                raise ConfigError(f"{found[0]}: the run is at step {step}, past --max-steps "
                                  f"{self.config.max_steps}; nothing to train (a larger --max-steps continues it)")
        return found

    def _restore(self) -> None:
        for note in self._resume_notes:  # each skipped checkpoint, now that events.log is open
            self.logger.event(0, note)
        if self._resume_from is None:
            self.logger.event(0, "--resume: no checkpoint yet, starting from step 0")
            return
        path, data = self._resume_from
        self._resume_from = None
        ckpt.load_model_state(self.model, data["model"], source=path)
        self.model.to(self.device)
        self.optimizer = build_optimizer(self.config.optim, self.model.param_groups())
        if data["optimizer"] is not None:
            self.optimizer.load_state_dict(data["optimizer"])
        else:  # an older checkpoint (--keep-optimizer-states): the schedule's learning rate, fresh moments
            self.logger.event(int(data["step"]), f"{path.name} holds no optimiser state (only the newest "
                                                 f"{self.config.keep_optimizer_states} keep it): Adam's moments "
                                                 f"restart from zero")
        torch.set_rng_state(data["rng"]["torch"].cpu())
        # under torchrun the data and jitter streams are seeded per rank and step (distributed.stream_seed)
        self.datamanager.generator.set_state(data["rng"]["data"].cpu())
        self.jitter.set_state(data["rng"]["jitter"].cpu())
        self.step = int(data["step"])
        saved_world = int(data["trainer"].get("world_size", 1))
        if saved_world != self.dist.world_size:
            self.logger.event(self.step, f"resumed a run trained on {saved_world} process(es) on "
                                         f"{self.dist.world_size}: the global batch stays "
                                         f"{self.config.datamanager.batch_size} rays; the ray streams differ")
        tr = data["trainer"]
        trained_ndc = tr.get("ndc")
        if trained_ndc is None and self.config.datamanager.ndc == "auto":
            # a checkpoint from before ray spaces were recorded: NDC then went to every forward-facing capture
            trained_ndc = self.datamanager.train.forward_facing
        if trained_ndc is not None and bool(trained_ndc) != self.datamanager.plan.ndc:
            space = "NDC" if trained_ndc else "world-space"
            raise ConfigError(f"{path}: trained with {space} rays but this run plans "
                              f"{'NDC' if self.datamanager.plan.ndc else 'world-space'} rays; resume with "
                              f"--datamanager.ndc {'on' if trained_ndc else 'off'}")
        self.train_seconds = float(tr["train_seconds"])
        self.reset_step = int(tr["reset_step"])
        self.nonfinite_total = int(tr["nonfinite_total"])
        self.last_checkpoint = path
        self.logger.event(self.step, f"resumed from {path.name}")
        if self.dist.is_main:  # config.json holds this session's settings (--max-steps, ...: those --resume may change)
            serialize.save_json(self.config, self.run_dir / CONFIG_FILE)

    # ------------------------------------------------------------------------------------------- loop
    def _grads_finite(self) -> bool:
        grads = [p.grad for g in self.optimizer.param_groups for p in g["params"] if p.grad is not None]
        if not grads:
            return True
        norms = torch._foreach_norm(grads)
        return bool(torch.isfinite(torch.stack(norms)).all())

    def _seed_rank_streams(self) -> None:
        """Under torchrun: this rank's ray draws and jitter at this step (see distributed.stream_seed); with a
        prefetcher the draws are seeded by its worker, per step it draws."""
        if self.prefetcher is None:
            self._seed_data_stream(self.step)
        self.jitter.manual_seed(ddp.stream_seed(self.config.seed, ddp.JITTER_STREAM, self.dist.rank, self.step))

    def _seed_data_stream(self, step: int) -> None:
        self.datamanager.generator.manual_seed(ddp.stream_seed(self.config.seed, ddp.DATA_STREAM, self.dist.rank,
                                                               step))

    def train_step(self) -> dict[str, float] | None:
        """One optimisation step; returns its scalars, or None if it was skipped as non-finite."""
        cfg = self.config
        events = self.model.before_step(self.step)
        self._events_this_step = bool(events)
        if "params" in events:
            self.optimizer = build_optimizer(cfg.optim, self.model.param_groups())
            self.reset_step = self.step
        for e in events:
            if e != "params":
                self.logger.event(self.step, e)
        scale = lr_scale(cfg.optim, self.step, cfg.max_steps, self.reset_step)
        set_lr(self.optimizer, scale)
        if self.dist.enabled:
            self._seed_rank_streams()
        batch = (self.prefetcher.get(self.step) if self.prefetcher is not None
                 else self.datamanager.next_batch(self.step, self.rank_batch))
        self.optimizer.zero_grad(set_to_none=True)
        losses, num_samples, ok = self._forward_backward(batch, scale)
        if self.dist.enabled:
            # average the gradients over the ranks; agree on skipping (non-finite anywhere) and on stopping
            params = [p for g in self.optimizer.param_groups for p in g["params"]]
            # per-ray terms differ between the ranks' rays (the global batch's mean is their average); per-step
            # terms are the same on every rank
            ray_terms = [k for k in self.ray_terms if k in losses]
            agreed = ddp.sync_step(self.dist, params, ok, bool(self.stop_requested),
                                   [float(losses[k].detach()) for k in ray_terms], num_samples)
            ok, num_samples = agreed.ok, agreed.samples
            if agreed.stop:  # some rank got SIGINT / SIGTERM: every rank stops after this same step
                if not self._stop_agreed:
                    self._stop_agreed.append(self.stop_requested[0] if self.stop_requested else signal.SIGTERM)
            for k, v in zip(ray_terms, agreed.ray_means):
                losses[k] = torch.tensor(v, device=losses[k].device)
        loss = sum(losses.values())
        if ok:
            ok = self._grads_finite()
        if not ok:
            self.optimizer.zero_grad(set_to_none=True)
            self.nonfinite_total += 1
            self.nonfinite_run += 1
            self.logger.event(self.step, f"non-finite loss or gradient: step skipped "
                                         f"({self.nonfinite_run} in a row, {self.nonfinite_total} in total)")
            if self.nonfinite_run >= cfg.max_nonfinite_steps:
                last = self.last_checkpoint.name if self.last_checkpoint else "none written yet"
                raise TrainingDiverged(
                    f"training diverged: {self.nonfinite_run} consecutive non-finite steps at step {self.step}; "
                    f"last good checkpoint: {last}")
            return None
        self.nonfinite_run = 0
        if cfg.optim.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_([p for g in self.optimizer.param_groups for p in g["params"]],
                                           cfg.optim.max_grad_norm)
        self.optimizer.step()
        values = {k: float(v) for k, v in losses.items()}
        return {"loss": float(loss.detach()), **self.model.train_metrics(values), "lr_scale": scale,
                "samples": num_samples, **{f"loss_{k}": v for k, v in values.items()}}

    def pass_rays(self, n: int) -> int:
        """Rays per forward/backward pass for a batch of ``n`` (see ``TrainConfig.train_chunk``)."""
        want = self.config.train_chunk
        if want == -1:
            spr = self.model.samples_per_ray()
            if self.device.type == "cuda" or not spr:
                return n
            want = max(64, AUTO_PASS_SAMPLES // spr)
        return want if 0 < want < n else n

    def _forward_backward(self, batch, scale: float) -> tuple[dict[str, torch.Tensor], float, bool]:
        """Losses of ``batch`` and their gradients, in passes of at most ``train_chunk`` rays.

        Each loss term declares its reduction (``models.base.Loss``): a ``ray_mean`` term is back-propagated from
        every pass weighted by the pass's share of the batch (rays / batch), a ``step`` term from the first pass
        only, so the accumulated gradient equals one pass over the whole batch. The passes share one prepared
        state where the model offers it (``Model.prepare_passes``: DaReNeRF decodes its planes once per step, not
        once per pass). Returns the detached losses reduced over the passes, the number of samples, and whether
        the loss is finite.
        """
        n = len(batch)
        chunk = self.pass_rays(n)
        # several passes share one prepared state (planes decoded once); its gradient goes back once at the end
        shared = self.model.prepare_passes() if chunk < n else None
        state, pairs = shared if shared is not None else (None, [])
        total: dict[str, torch.Tensor] = {}
        samples = 0.0
        for start in range(0, n, chunk):
            part = batch if chunk == n else batch.slice(start, start + chunk)
            with self._autocast():
                out = self.model(part) if state is None else self.model(part, state=state)
                terms = self.model.losses(out, part, scale)
            self.ray_terms = tuple(k for k, t in terms.items() if t.reduction == "ray_mean")
            weight = len(part) / n
            losses = {k: t.value * weight if t.reduction == "ray_mean" else t.value
                      for k, t in terms.items() if t.reduction == "ray_mean" or start == 0}
            loss = sum(losses.values())
            if self.step in self.config.inject_nonfinite_steps:
                loss = loss * float("nan")
            if not bool(torch.isfinite(loss)):
                return {k: v.detach() for k, v in losses.items()}, samples, False
            if loss.requires_grad:  # a batch whose rays all miss the box has no graph: nothing to learn
                loss.backward()
            for k, v in losses.items():
                total[k] = total[k] + v.detach() if k in total else v.detach()
            samples += float(out["num_samples"])
        back = [(computed, leaf.grad) for computed, leaf in pairs if leaf.grad is not None and computed.requires_grad]
        if back:
            torch.autograd.backward([c for c, _ in back], [g for _, g in back])
        return total, samples, True

    def evaluate_psnr(self, n_images: int | None = None) -> float | None:
        """Mean PSNR over ``n_images`` evenly spaced test images (all when None); None without test images or
        when a render is not finite (logged as an event, never averaged away)."""
        dm = self.datamanager
        if self.prefetcher is not None:  # no worker reading the images while the test views render
            self.prefetcher.rewind()
        ids = evenly_spaced(dm.num_eval_images(), n_images)
        if not ids:
            return None
        first: dict = {}

        def keep_first(i: int, outputs: dict, gt: torch.Tensor) -> None:
            if not first:
                first.update(outputs=outputs, gt=gt)
        ev = evaluate_images(self.model, dm, ids, ("psnr",), chunk=self.config.eval_chunk, on_outputs=keep_first)
        if first and self.dist.is_main:
            self._log_test_view(first["outputs"], first["gt"])
        if ev.num_nonfinite:
            self.logger.event(self.step, f"test renders not finite: {ev.num_nonfinite} of {len(ids)} images")
        return ev.means()["psnr"]

    def _log_test_view(self, outputs: dict, gt: torch.Tensor) -> None:
        """TensorBoard image ``test_view`` at each evaluation: rgb | depth (turbo) | error of the first test view."""
        from darenerf_plugin.engine import outputs as O

        h, w = gt.shape[:2]
        rgb = (outputs["rgb"].view(h, w, 3).clamp(0, 1).numpy() * 255 + 0.5).astype("uint8")
        depth = O.expected_depth(outputs["depth"], outputs["accumulation"], self.datamanager.plan.ndc).view(h, w)
        acc = outputs["accumulation"].view(h, w).numpy()
        d = depth.numpy()
        img = O.panel(rgb, O.turbo(d, *O.depth_range(d, acc)), (gt.numpy() * 255 + 0.5).astype("uint8"))
        self.logger.image(self.step, "test_view", img)

    def train(self) -> Path:
        """Train to ``max_steps``; returns the run folder. A fresh start that fails in its first step leaves no
        run folder behind (:func:`.run_dir.discard_failed_start`)."""
        failed_start = False
        try:
            # the signal handlers stay in place while a lost rank is reported: torchrun sends SIGTERM to the
            # survivors right away, and the checkpoint must be written first
            with _signals() as stop:
                try:
                    return self._train(stop)
                except ddp.RankLost as exc:
                    raise self._rank_lost(exc) from None
        except BaseException:
            failed_start = self.step == 0 and not self.config.resume and self.dist.is_main
            raise
        finally:
            if self.prefetcher is not None:
                self.prefetcher.close()
            ddp.shutdown(self.dist)
            if failed_start:
                self.logger.close()
                discard_failed_start(self.run_dir, self.lock)
            elif self.lock is not None:
                self.lock.release()

    def _rank_lost(self, exc: ddp.RankLost) -> ddp.RankLost:
        """Another process stopped mid-step: write the last completed step (the parameters are those after it; a
        step that ran schedule events is not written, the previous checkpoint covers it) and say how to go on."""
        path = None
        if not self._events_this_step:
            try:
                path = self.save(any_rank=True)
            except (OSError, UserError):  # disk full, or a model that is no longer finite
                path = None
        path = path or self.last_checkpoint or ckpt.latest_checkpoint(self.run_dir)
        where = f"checkpoint {path.name} holds step {ckpt.checkpoint_step(path)}" if path else "no checkpoint yet"
        return ddp.RankLost(f"rank {self.dist.rank}: another process of the run stopped during step {self.step} "
                            f"({exc}); {where}; run the same torchrun command with --resume to continue")

    def _autocast(self) -> contextlib.AbstractContextManager:
        """The forward pass's mixed precision (``TrainConfig.mixed_precision``): bf16 autocast, parameters and
        optimiser state stay fp32; the DTCWT and the compositing keep fp32 inside (wavelets.transform, the model)."""
        if not self.bf16:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)

    def _check_ranks_agree(self) -> None:
        """Under torchrun: prove every rank holds the same model before rank 0 writes it (a divergence would mean
        a schedule event or update that was not the same everywhere)."""
        if not self.dist.enabled:
            return
        digests = ddp.gather_objects(self.dist, ddp.parameter_digest(list(self.model.parameters())))
        if len(set(digests)) > 1:
            raise RuntimeError(f"step {self.step}: the ranks hold different parameters (digests {digests})")

    def _train(self, stop: list[int]) -> Path:
        cfg = self.config
        with self.logger.progress(cfg.max_steps, self.step) as bar:
            self.stop_requested = stop
            # under torchrun a rank acts on a signal only once every rank knows of it (agreed in train_step's
            # all-reduce), so all stop after the same step and rank 0's checkpoint holds it
            agreed = self._stop_agreed if self.dist.enabled else stop
            interval: list[float] = [0, 0.0]  # steps and seconds since time was last read
            rate = 0.0
            # resumed where the run ended (the demo command run again): its checkpoint holds this step already
            at_end = (self.step == cfg.max_steps and self.last_checkpoint is not None
                      and ckpt.checkpoint_step(self.last_checkpoint) == self.step)
            while self.step < cfg.max_steps:
                if agreed:
                    path = self.save()
                    raise Interrupted(agreed[0], path)
                t0 = time.perf_counter()
                scalars = self.train_step()
                logs = self.step + 1 == cfg.max_steps or (self.step + 1) % cfg.log_every == 0
                cuda = self.device.type == "cuda"
                if cuda and (logs or self.on_step is not None):
                    # the one synchronisation: where time is read (logged steps; the report's wall-clock budgets).
                    # In between, steps are queued asynchronously and their time is counted when it is read.
                    torch.cuda.synchronize()
                dt = time.perf_counter() - t0
                self.train_seconds += dt
                self.step += 1
                interval[0] += 1
                interval[1] += dt
                if scalars is not None:
                    if not cuda or logs or self.on_step is not None:  # a measured time: rays/s since the last one
                        rate = cfg.datamanager.batch_size * interval[0] / max(interval[1], 1e-9)
                        interval[:] = [0, 0.0]
                    scalars["rays_per_sec"] = rate
                    self.last_scalars = scalars
                    bar.update(self.step, scalars)
                    if self.step % cfg.log_every == 0 or self.step == cfg.max_steps:
                        extra = {}
                        if (cfg.eval_every and self.step % cfg.eval_every == 0 and self.step != cfg.max_steps
                                and self.dist.is_main):
                            extra["test_psnr"] = self.evaluate_psnr(cfg.eval_images)
                        self.logger.scalars(self.step, self.train_seconds, {**scalars, **self.model.stats(), **extra})
                if self.on_step is not None:
                    self.on_step(self, self.step)
                # no periodic checkpoint during a run of non-finite steps: the last good one stays the newest
                if self.step % cfg.checkpoint_every == 0 and self.step != cfg.max_steps and self.nonfinite_run == 0:
                    self._check_ranks_agree()
                    self.save()
        if not at_end:
            self._check_ranks_agree()
            self.save()
        ddp.leave_together(self.dist)  # the final evaluation is rank 0's alone: no rank waits in a collective
        if at_end and self.dist.is_main and final_logged(self.run_dir, self.step):
            # nothing to train and the final evaluation is in metrics.jsonl: the run is left as it is (an
            # interruption during that evaluation leaves none, and the resume below does it)
            self.already_finished = True
            self.logger.event(self.step, f"resumed at --max-steps {cfg.max_steps}: the run is finished, "
                                         "nothing to train")
        elif self.dist.is_main:
            final = self.evaluate_psnr(cfg.eval_images)
            if stop:  # a signal during the final evaluation: the final checkpoint is written, stop now
                raise Interrupted(stop[0], self.last_checkpoint)
            self.logger.scalars(self.step, self.train_seconds, {"test_psnr": final, "final": 1.0})
        self.logger.close()
        return self.run_dir


def _built(pipeline: Pipeline) -> Pipeline:
    pipeline.datamanager.prepare()
    pipeline.components = pipeline._components()  # with what prepare decided (e.g. images held on the GPU)
    return pipeline


@contextlib.contextmanager
def _signals() -> Iterator[list[int]]:
    """Turn SIGINT / SIGTERM into a flag checked between steps (so a checkpoint is saved before exiting)."""
    received: list[int] = []
    handler = lambda signum, frame: received.append(signum)  # noqa: E731
    old = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, handler)
    except ValueError:  # not in the main thread: leave signals alone
        pass
    try:
        yield received
    finally:
        for s, h in old.items():
            signal.signal(s, h)
