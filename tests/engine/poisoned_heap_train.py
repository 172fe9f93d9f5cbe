"""``darenerf-train`` in a process whose heap already holds freed buffers full of NaN, for the CPU-heap tests.

Usage: ``python poisoned_heap_train.py METHOD --data DIR [darenerf-train flags]``. With the heap set to keep freed
buffers (``--cpu-heap keep``), tensors the run allocates later reuse this memory instead of fresh zero-filled
pages; code that read memory it never wrote (``torch.empty`` taken for zeros) would pick up the NaN.
"""

import sys

import torch

from darenerf_plugin.cli import train as train_cli
from darenerf_plugin.utils import heap


def poison() -> None:
    heap.configure("keep")
    held = [torch.full((n,), float("nan")) for n in (1 << 16, 1 << 18, 1 << 20, 1 << 22, 1 << 24, 1 << 25)]
    del held


if __name__ == "__main__":
    poison()
    train_cli.entrypoint(sys.argv[1:])
