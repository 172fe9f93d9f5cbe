"""benchmarks/bench_pass_tables.py on a tiny finished run: the shared way stacks each group's table once per step,
the per-pass way once per pass, so the two timings compare what the script says they do."""

from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.launch import build_config
from tests.engine.test_train_smoke import micro


def test_the_two_ways_stack_once_per_step_and_once_per_pass(load_benchmark, static_scene, tmp_path):
    bench = load_benchmark("bench_pass_tables")
    cfg = micro(build_config("tensorf", ["--data", str(static_scene)]), tmp_path / "run")
    cfg.datamanager.batch_size, cfg.train_chunk = 96, 40  # 40 + 40 + 16 rays: three passes per step
    cfg.model.weight_threshold = 0.0  # colour at every sample with any weight: both groups sampled in every pass
    run = Trainer(cfg, quiet=True).train()
    res = bench.compare(run, rounds=2, warmup=0, threads=1)
    assert res["pass_rays"] == 40 and res["batch"] == 96 and res["step_from"] == 2
    # two groups (density, appearance), one table each: once per step, or in each of the three passes
    assert res["tables_per_step"] == {"shared": 2, "per_pass": 6}
    assert all(ms > 0 for ms in res["median_ms"].values()) and res["ratio_median_per_round"] > 0
    # the run itself is untouched (the steps trained on a copy)
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step-000000002.pt"]
