"""Data-parallel training with torchrun on CPU (two gloo processes): 2 ranks x B/2 rays equal 1 process x B rays,
every rank keeps the same model through the schedule events, and a run whose rank is killed stops with a clear line,
leaves a resumable checkpoint and, resumed, ends bit-identical to the uninterrupted run."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from darenerf_plugin.engine import distributed as ddp

BIN = Path(sys.executable).parent
STEPS = 24
BATCH = 128
# on CPU with gloo whatever the machine (two ranks need two GPUs under NCCL)
ARGS = ["--device", "cpu", "--preset", "quick", "--max-steps", str(STEPS), "--checkpoint-every", "4", "--keep-checkpoints", "2", "--threads", "1",
        "--datamanager.batch-size", str(BATCH), "--model.grid.init-voxels", "4096",
        "--model.grid.final-voxels", "13824", "--model.grid.upsample-steps", "6", "12",
        "--model.occupancy.update-steps", "4", "10", "--model.grid.time-init", "4", "--model.grid.time-final", "6",
        "--eval-images", "1", "--log-every", "1"]
METHOD = "darenerf"
TIMEOUT = 240  # seconds any torchrun launch may take before the test fails (never hangs)


def torchrun(nproc: int, scene: Path, out: Path, extra=()) -> list[str]:
    return [str(BIN / "torchrun"), "--standalone", "--nproc-per-node", str(nproc), "--no-python",
            str(BIN / "darenerf-train"), METHOD, "--data", str(scene), "--output-dir", str(out), *ARGS, *extra]


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1"}


def final_model(run: Path) -> dict[str, torch.Tensor]:
    ckpts = sorted((run / "checkpoints").glob("step-*.pt"))
    data = torch.load(ckpts[-1], weights_only=True)
    assert data["step"] == STEPS
    return data["model"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    import importlib.util

    # the conftest's scene writer (--import-mode=importlib puts no tests/ folder on sys.path)
    spec = importlib.util.spec_from_file_location("_darenerf_tests_conftest", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_blender_scene(tmp_path_factory.mktemp("ddp") / "scene", dynamic=True)


@pytest.fixture(scope="module")
def two_rank_run(scene, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ddp_run") / "run"
    proc = subprocess.run(torchrun(2, scene, out), capture_output=True, text=True, timeout=TIMEOUT, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def _reference(scene: Path, out: Path, world: int) -> dict[str, torch.Tensor]:
    """One process, batch B, whose rays and jitter are those the ``world`` ranks draw (their B/world shares in
    rank order, trained as ``world`` passes of accumulated gradients)."""
    from darenerf_plugin.launch import build_config
    from darenerf_plugin.data.batch import RayBatch
    from darenerf_plugin.engine.trainer import Trainer

    share = BATCH // world
    cfg = build_config(METHOD, ["--data", str(scene), "--output-dir", str(out), *ARGS, "--train-chunk", str(share)])
    trainer = Trainer(cfg, quiet=True)
    dm, model = trainer.datamanager, trainer.model
    draw, forward = dm.next_batch, model.forward
    passes = {"step": -1, "n": 0}

    def next_batch(step, n=None):
        parts = []
        for r in range(world):
            dm.generator.manual_seed(ddp.stream_seed(cfg.seed, ddp.DATA_STREAM, r, step))
            parts.append(draw(step, share))
        return RayBatch(*[None if getattr(parts[0], k) is None else torch.cat([getattr(p, k) for p in parts])
                          for k in ("origins", "dirs", "times", "rgb", "background")])

    def forward_as_rank(batch, jitter=True, state=None):
        if jitter:  # pass r of a step draws rank r's jitter
            if passes["step"] != trainer.step:
                passes.update(step=trainer.step, n=0)
            trainer.jitter.manual_seed(ddp.stream_seed(cfg.seed, ddp.JITTER_STREAM, passes["n"], trainer.step))
            passes["n"] += 1
        return forward(batch, jitter=jitter, state=state)

    dm.next_batch = next_batch
    model.forward = forward_as_rank
    trainer.train()
    return final_model(out)


def test_two_ranks_with_half_batches_equal_one_process_with_the_whole_batch(scene, two_rank_run, tmp_path):
    got = final_model(two_rank_run)
    ref = _reference(scene, tmp_path / "ref", world=2)
    assert got.keys() == ref.keys()
    worst = max(float((got[k].float() - ref[k].float()).abs().max()) for k in ref if ref[k].is_floating_point())
    # the two differ by float summation order only (a + b on the wire vs accumulated passes); stated tolerance
    assert worst < 1e-4, worst
    # and the comparison can fail: the same batch size drawn as 4 streams of B/4 (other rays) is far from it
    other = _reference(scene, tmp_path / "ref4", world=4)
    assert max(float((got[k].float() - other[k].float()).abs().max()) for k in ref if ref[k].is_floating_point()) > 100 * max(worst, 1e-6)
    events = (two_rank_run / "events.log").read_text()
    assert "data parallel: 2 processes (gloo), 64 rays each per step" in events
    assert "upsample to" in events and "occupancy grid" in events
    metrics = [json.loads(x) for x in (two_rank_run / "metrics.jsonl").read_text().splitlines()]
    assert metrics[-1].get("final") == 1.0 and metrics[-1]["test_psnr"] is not None


def test_rank_streams_are_distinct_and_reproducible():
    seeds = {ddp.stream_seed(42, s, r, t) for s in (1, 2) for r in range(4) for t in range(50)}
    assert len(seeds) == 2 * 4 * 50
    assert ddp.stream_seed(42, 1, 1, 7) == ddp.stream_seed(42, 1, 1, 7)


def _descendants(pid: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _rank_pid(launcher: int, rank: int) -> int | None:
    for pid in _descendants(launcher):
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in env and b"TORCHELASTIC_RUN_ID=" in b" ".join(env):
            return pid
    return None


def _logged_step(run: Path) -> int:
    try:
        lines = (run / "metrics.jsonl").read_text().splitlines()
        return max((json.loads(x)["step"] for x in lines if x.strip()), default=0)
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="finds the rank's process through /proc")
@pytest.mark.parametrize("victim", [1])
def test_killed_rank_stops_the_run_with_a_checkpoint_and_resume_finishes_identically(scene, two_rank_run, tmp_path,
                                                                                     victim):
    run = tmp_path / "run"
    proc = subprocess.Popen(torchrun(2, scene, run), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(), start_new_session=True)
    try:
        deadline = time.time() + TIMEOUT
        while _logged_step(run) < 9 and proc.poll() is None:
            assert time.time() < deadline, "the run did not reach step 9"
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        pid = _rank_pid(proc.pid, victim)
        assert pid is not None, "rank process not found"
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode != 0
    # the surviving rank says what happened, where the work is, and how to go on
    line = next((x for x in err.splitlines() if "another process of the run stopped" in x), None)
    assert line is not None, err[-3000:]
    assert "checkpoint step-" in line and "--resume" in line
    assert "Traceback" not in line
    stopped = int(line.split("during step ")[1].split()[0])
    assert 9 <= stopped < STEPS
    saved = sorted((run / "checkpoints").glob("step-*.pt"))
    assert saved, "no checkpoint to resume from"
    resumed = subprocess.run(torchrun(2, scene, run, extra=["--resume"]), capture_output=True, text=True,
                             timeout=TIMEOUT, env=_env())
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed from step-" in (run / "events.log").read_text()
    a, b = final_model(two_rank_run), final_model(run)
    for k in a:
        assert torch.equal(a[k], b[k]), f"{k} differs from the uninterrupted run"


def test_batches_drawn_ahead_on_a_worker_train_the_same_two_rank_run(scene, two_rank_run, tmp_path):
    # each rank's worker seeds its data stream per step as the main thread would: bit-identical parameters
    out = tmp_path / "prefetch"
    proc = subprocess.run(torchrun(2, scene, out, extra=["--datamanager.prefetch", "on"]), capture_output=True,
                          text=True, timeout=TIMEOUT, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    got, ref = final_model(out), final_model(two_rank_run)
    assert got.keys() == ref.keys()
    for k in ref:
        assert torch.equal(got[k], ref[k]), k


# Two gloo ranks that build an optimiser (whose first construction imports torch._dynamo) and leave the group the
# way a finished run does; each prints how many of gloo's threads are still alive afterwards.
_THREADS_SCRIPT = """
import os, sys, torch
import torch.distributed as dist
from darenerf_plugin.engine import distributed as ddp

def gloo_threads():
    names = []
    for t in os.listdir("/proc/self/task"):
        try:
            names.append(open(f"/proc/self/task/{t}/comm").read().strip())
        except OSError:
            pass
    return sum(n.startswith(("gloo", "pt_gloo")) for n in names)

if sys.argv[1] == "trainer":
    info, _ = ddp.setup("cpu")
else:  # the group first, the import after it (what the trainer did before it preloaded)
    dist.init_process_group("gloo")
    info = ddp.env_info()
ddp.broadcast_object(info, 1)  # a collective: gloo's work threads run
torch.optim.Adam([torch.nn.Parameter(torch.ones(3))])
before = gloo_threads()
ddp.leave_together(ddp.DistInfo(info.rank, info.world_size, info.local_rank, "gloo"))
print(f"rank {info.rank} gloo threads {before} -> {gloo_threads()}", flush=True)
"""


def _gloo_threads_after_leaving(tmp_path: Path, mode: str) -> list[tuple[int, int]]:
    script = tmp_path / "threads.py"
    script.write_text(_THREADS_SCRIPT)
    proc = subprocess.run([str(BIN / "torchrun"), "--standalone", "--nproc-per-node", "2", str(script), mode],
                          capture_output=True, text=True, timeout=TIMEOUT, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    # the ranks share the launcher's stdout, so their lines can interleave
    counts = [(int(a), int(b)) for a, b in re.findall(r"gloo threads (\d+) -> (\d+)", proc.stdout)]
    assert len(counts) == 2, proc.stdout
    return counts


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="counts the process's threads through /proc")
def test_leaving_the_group_ends_its_threads_although_the_optimiser_imports_dynamo(tmp_path):
    # gloo threads alive at interpreter shutdown are what made a finished rank abort now and then (SIGABRT)
    for before, after in _gloo_threads_after_leaving(tmp_path, "trainer"):
        assert before > 0 and after == 0, (before, after)
    # the cause the setup works around: dynamo imported while the group exists keeps the group (and its threads)
    # alive through destroy_process_group
    assert all(after > 0 for _, after in _gloo_threads_after_leaving(tmp_path, "import-after-group"))


def test_a_lost_peer_is_named_by_gloos_first_sentence_without_its_source_location():
    raw = ("[/__w/pytorch/pytorch/third_party/gloo/gloo/transport/tcp/pair.cc:537] Read error [127.0.0.1]:30617: "
           "Connection reset by peer. This is typically caused by a remote worker hanging or bugs in the applic")
    assert str(ddp._lost(RuntimeError(raw))) == "Read error [127.0.0.1]:30617: Connection reset by peer"
    raw = "[../third_party/gloo/gloo/transport/tcp/pair.cc:534] Connection closed by peer [127.0.0.1]:5555"
    assert str(ddp._lost(RuntimeError(raw))) == "Connection closed by peer [127.0.0.1]:5555"
    assert str(ddp._lost(RuntimeError("Timed out after 1800 s.\nmore lines"))) == "Timed out after 1800 s"
