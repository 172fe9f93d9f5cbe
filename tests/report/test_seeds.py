"""Reports over several seeds: variant expansion, the seed reaching the run, and the statistics (hand-computed)."""

import importlib.util
from pathlib import Path

import pytest

from darenerf_plugin.errors import ConfigError
from darenerf_plugin.report import render
from darenerf_plugin.report.edits import SetSeed, SetTrainFraction
from darenerf_plugin.report.modes import Variant
from darenerf_plugin.report.runner import ReportSettings, variant_config
from darenerf_plugin.report.seeds import paired_name, seed_summary, split_name, with_seeds


def test_with_seeds_expands_each_variant_once_per_seed():
    vs = [Variant("darenerf", "darenerf"), Variant("hexplane 50%", "hexplane", (SetTrainFraction(0.5),))]
    out = with_seeds(vs, (0, 1))
    assert [v.name for v in out] == ["darenerf seed=0", "darenerf seed=1", "hexplane 50% seed=0", "hexplane 50% seed=1"]
    assert out[3].edits == (SetTrainFraction(0.5), SetSeed(1))
    assert with_seeds(vs, (3,)) == vs and with_seeds(vs, ()) == vs
    with pytest.raises(ConfigError, match="repeats"):
        with_seeds(vs, (1, 1))


def test_one_seed_is_the_seed_of_every_variant():
    from darenerf_plugin.cli.report import ReportArgs, settings_from

    assert settings_from(ReportArgs(seeds=(7,)), []).seed == 7
    assert settings_from(ReportArgs(seed=5), []).seed == 5
    assert settings_from(ReportArgs(seed=5, seeds=(0, 1)), []).seed == 5  # each variant then sets its own


def test_names_split_and_pair_with_the_baseline():
    assert split_name("darenerf 50% seed=3") == ("darenerf 50%", 3)
    assert split_name("darenerf") == ("darenerf", None)
    assert paired_name("darenerf 50%", "darenerf", "hexplane") == "hexplane 50%"
    assert paired_name("darenerf-s", "darenerf-s", "hexplane") == "hexplane"
    assert paired_name("hexplane", "hexplane", "hexplane") is None


def test_the_seed_edit_wins_over_the_report_seed(tmp_path):
    spec = importlib.util.spec_from_file_location("_seed_conftest", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    scene = mod.write_blender_scene(tmp_path / "scene")
    v = with_seeds([Variant("tensorf", "tensorf")], (7, 8))[0]
    cfg = variant_config(v, scene, ReportSettings(seed=42), tmp_path / "run")
    assert cfg.seed == 7
    assert variant_config(Variant("tensorf", "tensorf"), scene, ReportSettings(seed=42), tmp_path / "r2").seed == 42


def _entry(name: str, method: str, step500: float, final: float) -> dict:
    return {"name": name, "method": method, "evaluations": [
        {"final": False, "triggers": [{"kind": "step", "value": 500}], "psnr": step500 - 1, "curve": {"psnr": step500}},
        {"final": True, "triggers": [], "psnr": final, "curve": {"psnr": final + 0.1}}]}


def _report() -> dict:
    # darenerf final 27.0 / 27.5 / 28.0, hexplane 26.5 / 27.5 / 27.0 -> paired differences 0.5 / 0.0 / 1.0
    vs = [_entry(f"darenerf seed={s}", "darenerf", 25 + s, f) for s, f in zip((0, 1, 2), (27.0, 27.5, 28.0))]
    vs += [_entry(f"hexplane seed={s}", "hexplane", 25.5, f) for s, f in zip((0, 1, 2), (26.5, 27.5, 27.0))]
    vs.append(_entry("darenerf-s seed=0", "darenerf-s", 24.0, 26.0))  # one seed only: no row
    return {"variants": vs, "baseline": "hexplane"}


def test_seed_summary_means_spreads_and_paired_differences():
    rows = {(r["variant"], r["point"]): r for r in seed_summary(_report(), "hexplane")}
    assert set(rows) == {("darenerf", "step 500"), ("darenerf", "final"), ("hexplane", "step 500"),
                         ("hexplane", "final")}
    fin = rows[("darenerf", "final")]
    assert fin["psnr"]["mean"] == pytest.approx(27.5) and fin["psnr"]["std"] == pytest.approx(0.5)
    assert fin["diff"]["mean"] == pytest.approx(0.5) and fin["diff"]["std"] == pytest.approx(0.5)
    assert fin["paired_with"] == "hexplane" and fin["seeds"] == [0, 1, 2]
    step = rows[("darenerf", "step 500")]  # the curve subset: 25, 26, 27 against 25.5 each
    assert step["psnr"]["mean"] == pytest.approx(26.0) and step["psnr"]["std"] == pytest.approx(1.0)
    assert step["diff"]["mean"] == pytest.approx(0.5) and step["diff"]["std"] == pytest.approx(1.0)
    assert rows[("hexplane", "final")]["diff"] is None  # the baseline is not paired with itself


def test_report_markdown_shows_the_seed_table():
    lines = "\n".join(render.seeds.markdown(seed_summary(_report(), "hexplane")))
    assert "| darenerf | final | 0, 1, 2 | 27.50 ± 0.50 (n=3) | +0.50 ± 0.50 (n=3) | hexplane |" in lines
