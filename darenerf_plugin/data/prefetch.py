"""Drawing the next training batch on a worker thread while the current step trains (``--datamanager.prefetch``).

The batches are exactly those of drawing each one when its step starts: one worker draws them one step ahead, in
step order, from the same generator, and the main thread never touches that generator while the worker holds it.
What a checkpoint must record is the generator *before* the batch of the next step it has not trained, so
:meth:`BatchPrefetcher.rewind` undoes a drawn-ahead batch (restoring the generator state taken when it was
submitted) before anything reads or writes the generator, and the resumed run draws that batch again.
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Callable

import torch

from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.data.datamanager import DataManager, HostBatch


class BatchPrefetcher:
    """One step ahead: :meth:`get` returns step ``s``'s batch and starts drawing step ``s + 1``'s.

    Args:
        datamanager: draws (:meth:`DataManager.draw`) and moves (:meth:`DataManager.to_device`) the batches.
        rays: rays per batch (this rank's share under torchrun).
        last_step: no batch is drawn ahead for this step or later (the run's max_steps).
        reseed: called with the step before each draw, on the thread that draws (under torchrun the data stream is
            seeded per rank and step); None for one sequential stream.
    """

    def __init__(self, datamanager: DataManager, rays: int, last_step: int,
                 reseed: Callable[[int], None] | None = None):
        self.dm = datamanager
        self.rays = rays
        self.last_step = last_step
        self.reseed = reseed
        self._pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="darenerf-batches")
        self._pending: tuple[int, torch.Tensor, cf.Future[HostBatch]] | None = None

    def _draw(self, step: int) -> HostBatch:
        if self.reseed is not None:
            self.reseed(step)
        return self.dm.draw(step, self.rays)

    def get(self, step: int) -> RayBatch:
        """Step ``step``'s batch on the device (drawn ahead if it was, else now), then start the next one."""
        if self._pending is not None and self._pending[0] == step:
            pending, self._pending = self._pending, None
            host = pending[2].result()  # a draw that failed raises here, on the training thread
        else:
            self.rewind()
            host = self._draw(step)
        if step + 1 < self.last_step:
            state = self.dm.generator.get_state()
            self._pending = (step + 1, state, self._pool.submit(self._draw, step + 1))
        return self.dm.to_device(host)

    def rewind(self) -> None:
        """Drop a batch drawn ahead and put the generator back where it was before it (checkpoints, evaluation
        and anything else that reads the data stream call this first)."""
        if self._pending is None:
            return
        _, state, future = self._pending
        self._pending = None
        try:
            future.result()
        finally:
            self.dm.generator.set_state(state)

    def close(self) -> None:
        """Rewind and stop the worker. A draw ahead that failed is dropped silently here: the run is ending (often
        for another error, which must not be masked), and its step was never trained."""
        try:
            self.rewind()
        except Exception:  # noqa: BLE001
            pass
        finally:
            self._pool.shutdown(wait=True)
