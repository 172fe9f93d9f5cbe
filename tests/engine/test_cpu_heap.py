"""The CPU heap setting (``--cpu-heap``): 'keep' reuses freed buffers instead of faulting fresh pages in every
step, and a run trains to the same bits either way."""

import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from darenerf_plugin.utils import heap

pytestmark = pytest.mark.skipif(heap._glibc() is None or heap.user_tuned(),
                                reason="needs glibc's mallopt and no MALLOC_* tuning in the environment")

# a 64 MiB buffer: above glibc's largest dynamic mmap threshold (32 MiB), so by default every allocation of it is
# a fresh mapping whose 16384 pages fault in when first written; kept, the heap serves it from freed memory
FAULTS_SCRIPT = """
import resource, sys, torch
from darenerf_plugin.utils import heap
print(heap.configure(sys.argv[1]), file=sys.stderr)
for _ in range(12):  # warm-up: the heap settles (a few freed copies coalesce before reuse is exact)
    x = torch.ones(1 << 24); del x
for _ in range(9):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = torch.ones(1 << 24); del x
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> list[int]:
    """Minor page faults of each of 9 allocations of the buffer, after the warm-up."""
    proc = subprocess.run([sys.executable, "-c", FAULTS_SCRIPT, mode], capture_output=True, text=True, timeout=120,
                          check=True)
    return [int(x) for x in proc.stdout.split()]


def test_keep_reuses_a_freed_buffer_and_system_faults_it_in_again():
    pages = (1 << 24) * 4 // resource.getpagesize()
    system, keep = _faults("system"), _faults("keep")
    # the median allocation: one that the machine's heap had to map afresh (a neighbour mapping blocking the
    # heap's growth, say) does not decide it, a mode that fails to keep or to release does
    assert sorted(system)[4] >= pages * 0.9, system  # released: each allocation faults (nearly) all its pages in
    assert sorted(keep)[4] < pages * 0.05, keep  # kept: the freed buffer's pages are still mapped, almost no faults


def test_configure_says_what_holds_and_rejects_unknown_modes():
    assert "1024 MiB kept" in heap.configure("keep")
    assert heap.configure("system") == "the C library's"
    # ValueError from the check, or the test run's runtime type checker naming the Literal first
    with pytest.raises((ValueError, TypeError), match="keep"):
        heap.configure("fast")  # type: ignore[arg-type]
    heap.configure("keep")  # as every trainer in this process sets it


ARGS = ["--max-steps", "4", "--threads", "1", "--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096",
        "--model.grid.final-voxels", "13824", "--model.grid.upsample-steps", "2", "--model.occupancy.update-steps",
        "3", "--eval-images", "2", "--log-every", "1", "--checkpoint-every", "4"]


def _train(scene: Path, out: Path, method: str, mode: str) -> tuple[dict, list[dict]]:
    if mode == "keep":  # the run that reuses memory gets a heap full of freed NaN buffers first
        exe = [sys.executable, str(Path(__file__).with_name("poisoned_heap_train.py"))]
    else:
        exe = [str(Path(sys.executable).parent / "darenerf-train")]
    extra = ["--model.grid.time-init", "4", "--model.grid.time-final", "6"] if method != "tensorf" else []
    subprocess.run([*exe, method, "--data", str(scene), "--output-dir", str(out), "--cpu-heap", mode, *ARGS, *extra],
                   check=True, capture_output=True, timeout=600)
    state = torch.load(out / "checkpoints" / "step-000000004.pt", weights_only=True)["model"]
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x.strip()]
    return state, [{k: v for k, v in r.items() if k not in ("wall_seconds", "rays_per_sec")} for r in rows]


@pytest.mark.parametrize("method,kind", [("darenerf-s", "dynamic"), ("tensorf", "static")])
def test_a_run_trains_to_the_same_bits_with_either_heap(method, kind, static_scene, dynamic_scene, tmp_path):
    scene = dynamic_scene if kind == "dynamic" else static_scene
    state_sys, rows_sys = _train(scene, tmp_path / "system", method, "system")
    state_keep, rows_keep = _train(scene, tmp_path / "keep", method, "keep")
    assert rows_keep == rows_sys  # losses, PSNRs, sample counts and the final test PSNR, exactly
    assert any("test_psnr" in r for r in rows_sys)
    assert state_keep.keys() == state_sys.keys()
    for name, value in state_sys.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(state_keep[name], value), name
