"""Training passes sharing one stacked pair table per group against stacking the planes again in every pass.

A step of a large batch on CPU trains in passes of about 2^18 samples (``--train-chunk -1``) that share one decoded
state. The plane-pair sampler reads the planes of a group stacked in one row table; the passes share that table as
a leaf of their own (``PlaneFieldState.pass_tables``), whose gradient goes back through the stacking once at the end
of the step. The alternative, the table stacked from the planes in each pass and its gradient split back into them
in each pass's backward, is what this script compares with, in real steps of a finished run resumed where it ended
(a copy in a temporary folder; the run is not touched), the two ways alternating step by step in one process so
that machine load hits both alike. Reported: the median step of each, the median of the per-round ratios, the
passes per step and the tables stacked per step in each way.

    python benchmarks/bench_pass_tables.py --run outputs/tensorf-paper-4096 --rounds 12 --threads 2
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import benchlib


def per_pass(field: Any) -> None:
    """Make ``field``'s passes stack their tables each (the shared tables dropped; :func:`shared` undoes it)."""
    from darenerf_plugin.fields import plane_field

    def detach_state(state: Any) -> Any:
        # the field's own detach with no batch of pairs to stack: the planes' leaves only
        batches = plane_field.pair_batches
        plane_field.pair_batches = lambda planes: []
        try:
            return plane_field.PlaneField.detach_state(field, state)
        finally:
            plane_field.pair_batches = batches

    field.detach_state = detach_state


def shared(field: Any) -> None:
    field.__dict__.pop("detach_state", None)


def compare(run: Path, rounds: int, warmup: int, threads: int) -> dict[str, Any]:
    import torch

    from darenerf_plugin.fields import plane_field
    from darenerf_plugin.kernels import plane_sampling

    torch.set_num_threads(threads)
    work = Path(tempfile.mkdtemp(prefix="bench_pass_tables_"))
    stacked = [0]
    real = (plane_field.pair_table, plane_sampling.pair_table)
    trainer = None
    try:
        trainer = benchlib.resumed_trainer(run, work / run.name, threads)
        field = trainer.model.field
        # count the stacked tables: in the field (shared per step) and in the sampler (per call when none is given)
        def counted(f: Any) -> Any:
            return lambda *a: stacked.__setitem__(0, stacked[0] + 1) or f(*a)

        plane_field.pair_table, plane_sampling.pair_table = counted(real[0]), counted(real[1])
        ways = {"shared": shared, "per_pass": per_pass}
        times: dict[str, list[float]] = {w: [] for w in ways}
        tables: dict[str, int] = {}
        for r in range(warmup + rounds):
            for name, setup in ways.items():
                setup(field)
                stacked[0] = 0
                start = time.perf_counter()
                trainer.train_step()
                trainer.step += 1
                if r >= warmup:
                    times[name].append(time.perf_counter() - start)
                tables[name] = stacked[0]
        ratios = [a / b for a, b in zip(times["shared"], times["per_pass"])]
        batch = trainer.config.datamanager.batch_size
        return {"run": str(run), "step_from": trainer.step - 2 * (warmup + rounds), "rounds": rounds,
                "batch": batch, "pass_rays": trainer.pass_rays(batch),
                "median_ms": {w: 1e3 * statistics.median(t) for w, t in times.items()},
                "ratio_median_per_round": statistics.median(ratios), "tables_per_step": tables}
    finally:
        plane_field.pair_table, plane_sampling.pair_table = real
        if trainer is not None and trainer.lock is not None:
            trainer.lock.release()
        shutil.rmtree(work, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished run folder (resumed from a copy)")
    ap.add_argument("--rounds", type=int, default=12, help="timed rounds (one step each way)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed rounds first")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    import torch

    res = compare(args.run, args.rounds, args.warmup, args.threads)
    res["machine"] = benchlib.machine_info(torch.device("cpu"), args.threads)
    m = res["median_ms"]
    print(f"{args.run}: batch {res['batch']} in passes of {res['pass_rays']} rays, {args.rounds} rounds from step "
          f"{res['step_from']}: median step shared tables {m['shared']:.1f} ms ({res['tables_per_step']['shared']} "
          f"stacked per step), per pass {m['per_pass']:.1f} ms ({res['tables_per_step']['per_pass']}); "
          f"shared / per pass, median per round {res['ratio_median_per_round']:.3f}")
    benchlib.write_json(args.json, res)


if __name__ == "__main__":
    main()
