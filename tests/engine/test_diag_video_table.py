"""The table of video diagnostics (benchmarks/diag_video_table.py): one row per summary.json, and the correlation
between the static pixels' PSNR and their depth."""

import json
import sys

import pytest


def _summary(static: float, depth: float) -> dict:
    return {"test_psnr_mean": 28.0, "test_psnr_by_region": {"moving": 27.5, "static": static, "moving_share": 0.2},
            "test_static_depth_time_std": {"mean": 0.05, "median_depth": depth, "pixels": 10, "frames": 11},
            "train_psnr_per_camera": {"cam01": 29.0, "cam02": 30.5}}


def test_row_reads_the_diagnostic_figures(load_benchmark):
    table = load_benchmark("diag_video_table")
    assert table.row(_summary(31.0, 4.5)) == {"test": 28.0, "moving": 27.5, "static": 31.0, "depth": 4.5,
                                             "depth_std": 0.05, "train_min": 29.0, "train_max": 30.5}


def test_correlation_golden(load_benchmark):
    table = load_benchmark("diag_video_table")
    rows = [table.row(_summary(s, d)) for s, d in [(28.0, 2.5), (32.0, 4.5), (30.0, 3.5)]]
    assert table.static_depth_correlation(rows) == pytest.approx(1.0)  # static PSNR = 2 * depth + 23 exactly
    rows = [table.row(_summary(s, d)) for s, d in [(28.0, 2.0), (30.0, 4.0), (28.0, 4.0), (30.0, 2.0)]]
    assert table.static_depth_correlation(rows) == pytest.approx(0.0)  # hand-computed: the cross terms cancel
    assert table.static_depth_correlation(rows[:1]) is None


def test_a_folder_without_summary_is_refused_by_name(load_benchmark, tmp_path, monkeypatch, capsys):
    table = load_benchmark("diag_video_table")
    good, bad = tmp_path / "run-a", tmp_path / "run-a.log"
    good.mkdir()
    (good / "summary.json").write_text(json.dumps(_summary(31.0, 4.5)))
    bad.write_text("log")
    monkeypatch.setattr(sys, "argv", ["diag_video_table.py", str(good), str(bad)])
    with pytest.raises(SystemExit) as exc:
        table.main()
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "no summary.json" in err and str(bad) in err and "Traceback" not in err
