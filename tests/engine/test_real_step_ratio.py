"""The real-run step-ratio benchmark: its ratios are computed from the training clocks of the two runs' logs."""

import json
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_real_step_ratio")


def _run(tmp: Path, name: str, seconds_per_step, steps=range(50, 1050, 50)) -> Path:
    run = tmp / name
    run.mkdir()
    lines = [json.dumps({"step": s, "wall_seconds": seconds_per_step(s) * s, "loss": 0.1}) for s in steps]
    # the final evaluation's record repeats the last step with the clock at the end: not a step of its own
    lines.append(json.dumps({"step": steps[-1], "wall_seconds": 1e9, "test_psnr": 20.0, "final": 1.0}))
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return run


def test_ratios_golden(bench, tmp_path):
    a = bench.clock(_run(tmp_path, "a", lambda s: 1.1))
    b = bench.clock(_run(tmp_path, "b", lambda s: 1.0))
    res = bench.ratios(a, b, windows=3)
    assert res["last_step"] == 1000
    assert res["ratio_total"] == pytest.approx(1.1)
    assert [w["steps"] for w in res["windows"]] == [[50, 350], [350, 700], [700, 1000]]
    assert all(w["ratio"] == pytest.approx(1.1) for w in res["windows"])
    assert "ratio_per_sample" not in res["windows"][0]


def test_ratio_per_sample_leaves_out_skipped_space(bench, tmp_path):
    # a takes 1.2x the time per step but evaluates 1.2x the samples (its occupancy grid skips less): per sample the
    # two cost the same
    a = bench.clock(_run(tmp_path, "a", lambda s: 1.2))
    b = bench.clock(_run(tmp_path, "b", lambda s: 1.0))
    sa = {s: 1.2e5 for s in a}
    sb = {s: 1.0e5 for s in b}
    res = bench.ratios(a, b, windows=2, samples_a=sa, samples_b=sb)
    assert all(w["ratio"] == pytest.approx(1.2) for w in res["windows"])
    assert all(w["ratio_per_sample"] == pytest.approx(1.0) for w in res["windows"])


def test_window_ratio_isolates_a_slower_stretch(bench, tmp_path):
    # a runs at b's pace until step 500, then each step costs it twice as much
    steps = list(range(100, 1100, 100))
    run_a = tmp_path / "a"
    run_a.mkdir()
    (run_a / "metrics.jsonl").write_text("".join(
        json.dumps({"step": s, "wall_seconds": s if s <= 500 else 500 + 2 * (s - 500)}) + "\n" for s in steps))
    run_b = tmp_path / "b"
    run_b.mkdir()
    (run_b / "metrics.jsonl").write_text("".join(json.dumps({"step": s, "wall_seconds": s}) + "\n" for s in steps))
    res = bench.ratios(bench.clock(run_a), bench.clock(run_b), windows=2)
    assert [w["steps"] for w in res["windows"]] == [[100, 500], [500, 1000]]
    assert res["windows"][-1]["ratio"] == pytest.approx(2.0)
    assert res["ratio_total"] == pytest.approx(1500 / 1000)


def test_too_few_common_steps(bench, tmp_path):
    a = {50: 1.0}
    with pytest.raises(ValueError, match="fewer than two"):
        bench.ratios(a, {50: 1.0, 100: 2.0})


def _tree(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def test_resumed_rounds_time_both_runs_from_where_they_ended_and_leave_them_alone(bench, tiny_run):
    before = _tree(tiny_run)
    res = bench.resumed_rounds([tiny_run, tiny_run], rounds=3, warmup=1, threads=1, profile=1)
    assert res["steps_from"] == [30, 30]  # the newest checkpoint of a 30-step run
    assert res["rounds"] == 3 and len(res["median_ms"]) == 2 and min(res["median_ms"]) > 0
    # the same run against itself: the per-round ratios straddle 1 within a shared machine's noise
    assert 0.5 < res["ratio_median_per_round"] < 2.0
    # one profiled step of each: the optimiser step of both runs is among their ops, in ms per step
    assert len(res["profile"]) == 2 and all(p.get("Optimizer.step#Adam.step", 0) > 0 for p in res["profile"])
    assert _tree(tiny_run) == before  # trained in copies: not a byte of the run changed
