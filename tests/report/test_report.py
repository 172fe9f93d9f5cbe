"""darenerf-report on a micro scene: budget clock and order, step checkpoints, resume and refusal, JSON -> md/png
consistency, and the config changes of every ablation mode."""

import json
import re
from pathlib import Path

import pytest

from darenerf_plugin.data.scene import default_scene_info
from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.errors import ConfigError, UserError
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig
from darenerf_plugin.report import render
from darenerf_plugin.report.edits import SetWaveletLevels
from darenerf_plugin.report.modes import MODES, ModeContext, Variant, baseline_for, build_variants, parse_values
from darenerf_plugin.report.runner import ReportSettings, VariantRunner, run_report, variant_config

MICRO = ("--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096", "--model.grid.final-voxels", "13824",
         "--model.grid.upsample-steps", "3", "--model.occupancy.update-steps", "3", "--model.grid.time-init", "4",
         "--model.grid.time-final", "6", "--log-every", "1")
BUDGETS = (0.6, 1.2)


def settings(**kw):
    base = dict(budgets=BUDGETS, steps=(2,), threads=1, train_args=MICRO, eval_images=1, lpips="none",
                max_overhead=1000.0)  # no cutting of evaluations at these tiny budgets
    base.update(kw)
    return ReportSettings(**base)


def _write_blender_scene():
    """tests/conftest.py's scene writer (loaded by path: the module-scoped fixtures here cannot use its
    function-scoped fixtures, and --import-mode=importlib puts no tests/ folder on sys.path)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("_darenerf_tests_conftest", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_blender_scene


def _scene(tmp_path_factory):
    return _write_blender_scene()(tmp_path_factory.mktemp("scene") / "dyn", dynamic=True)


@pytest.fixture(scope="module")
def report_run(tmp_path_factory):
    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("report") / "out"
    variants = [Variant("darenerf", "darenerf"), Variant("hexplane", "hexplane")]
    report = run_report("compare", "test report", MODES["compare"].summary_columns, scene, out, variants,
                        settings(), quiet=True)
    return scene, out, variants, report


def test_budgets_are_evaluated_in_order_on_the_training_clock(report_run):
    scene, out, variants, report = report_run
    assert report["complete"] and [v["name"] for v in report["variants"]] == ["darenerf", "hexplane"]
    for entry in report["variants"]:
        assert entry["status"] == "finished" and entry["stop_reason"] == "budget"
        evals = entry["evaluations"]
        budget_evals = [(t["value"], e) for e in evals for t in e["triggers"] if t["kind"] == "budget"]
        assert [b for b, _ in budget_evals] == list(BUDGETS)
        for b, e in budget_evals:
            assert e["train_seconds"] >= b  # the clock had crossed the budget when it was evaluated
        # evaluations in training order, clock and step increasing; the largest budget is the final one
        assert [e["step"] for e in evals] == sorted(e["step"] for e in evals)
        assert [e["train_seconds"] for e in evals] == sorted(e["train_seconds"] for e in evals)
        # (on a loaded machine the step-2 evaluation can fall on the same step as the last budget: one evaluation
        # with both triggers)
        assert evals[-1]["final"] and {"kind": "budget", "value": BUDGETS[-1]} in evals[-1]["triggers"]
        assert sum(e["final"] for e in evals) == 1
        step_evals = [e for e in evals if any(t["kind"] == "step" for t in e["triggers"])]
        assert len(step_evals) == 1 and step_evals[0]["step"] == 2
        # a budget evaluation is on the first step past the budget: one step earlier was still under it
        for b, e in budget_evals:
            earlier = [x for x in evals if x["step"] < e["step"]]
            assert all(x["train_seconds"] < b for x in earlier)
        assert all(e["psnr"] is not None and 0 < e["psnr"] < 60 for e in evals)
        # checkpoints at the first and the final evaluation only (default)
        assert [bool(e["checkpoint"]) for e in evals] == [True] + [False] * (len(evals) - 2) + [True]
        assert all(e["dense_bytes"] > 0 and not e["shrunk"] for e in evals)
        # checkpoints: the curve subset (1 image); the final one: every test image (2), the subset included
        assert [e["num_images"] for e in evals] == [1] * (len(evals) - 1) + [2]
        assert all(e["curve"]["image_ids"] == [0] for e in evals)
        t = entry["timing"]
        assert t["train_seconds"] == evals[-1]["train_seconds"] and t["steps"] == evals[-1]["step"]
        assert t["wall_seconds"] >= t["train_seconds"] + t["eval_seconds"]


def test_run_folders_are_kept_and_load(report_run):
    scene, out, variants, report = report_run
    for entry in report["variants"]:
        run = out / entry["run_dir"]
        final = entry["evaluations"][-1]
        assert (run / final["checkpoint"]).is_file()
        loaded = load_run(run, device="cpu")
        assert loaded.step == final["step"] and loaded.train_seconds == pytest.approx(final["train_seconds"])
        planes = loaded.config.model.field.planes
        assert isinstance(planes, DarePlaneConfig if entry["method"] == "darenerf" else DensePlaneConfig)
    dare, hex_ = report["variants"]
    # same seed, same data: at step 2 both have seen the same batches; DaRe planes hold 4x the plane values
    assert dare["evaluations"][0]["dense_bytes"] > hex_["evaluations"][0]["dense_bytes"]


def test_json_renders_to_the_same_md_and_png(report_run, tmp_path):
    scene, out, variants, report = report_run
    saved = json.loads((out / "report.json").read_text())
    paths = render.render_report(saved, tmp_path)
    assert [p.name for p in paths] == [render.MD_FILE, render.TIME_PLOT, render.SIZE_PLOT]
    for p in paths:
        assert p.read_bytes() == (out / p.name).read_bytes(), p.name
    # the tables show the JSON's numbers
    md = (out / render.MD_FILE).read_text()
    # no --max-steps: the settings line gives the variants' own (from their training config), not a word
    assert saved["settings"]["max_steps"] is None
    assert f", max_steps {saved['variants'][0]['max_steps']}, seed" in md
    section = md.split("## PSNR at each wall-clock budget")[1].split("\n\n")[1]
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]] for r in section.splitlines()[2:]}
    for entry in saved["variants"]:
        want = [f"{e['curve']['psnr']:.2f}" for b in BUDGETS for e in entry["evaluations"]
                if {"kind": "budget", "value": b} in e["triggers"]]
        assert rows[entry["name"]] == want
    summary = md.split("## Summary")[1].split("\n\n")[1]
    for entry in saved["variants"]:
        line = next(r for r in summary.splitlines() if r.startswith(f"| {entry['name']} |"))
        assert f"| {entry['evaluations'][-1]['psnr']:.2f} |" in line
    # the plots draw exactly series(report)
    data = render.series(saved)
    fig = render.figures(saved)[render.TIME_PLOT]
    lines = [ln for ln in fig.axes[0].get_lines() if ln.get_label() in data]
    assert [ln.get_label() for ln in lines] == [v["name"] for v in saved["variants"]]
    for ln in lines:
        xs, ys = ln.get_data()
        assert list(xs) == data[ln.get_label()]["time"] and list(ys) == data[ln.get_label()]["psnr"]
        entry = next(v for v in saved["variants"] if v["name"] == ln.get_label())
        assert list(ys) == [e["curve"]["psnr"] for e in entry["evaluations"]]


def test_rerun_reuses_finished_results_and_refuses_other_settings(report_run):
    scene, out, variants, report = report_run
    before = {p: p.stat().st_mtime_ns for p in out.rglob("report_entry.json")}
    again = run_report("compare", "test report", MODES["compare"].summary_columns, scene, out, variants, settings(),
                       quiet=True)
    assert [v["evaluations"] for v in again["variants"]] == [v["evaluations"] for v in report["variants"]]
    assert all(v["sessions"] == 1 for v in again["variants"])
    with pytest.raises(UserError, match="different settings.*budgets"):
        run_report("compare", "test report", MODES["compare"].summary_columns, scene, out, variants,
                   settings(budgets=(0.6, 2.0)), quiet=True, render=False)
    with pytest.raises(UserError, match="holds a report of mode compare on "):
        run_report("levels", "t", (), scene, out, variants, settings(), quiet=True, render=False)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("report_entry.json")} == before


def test_a_damaged_report_json_is_rebuilt_from_the_entries(report_run, tmp_path):
    """A truncated report.json used to refuse the folder ("holds a unknown report on None"): the variants' entries
    are intact, so the same command rebuilds it without training."""
    import shutil

    scene, out, variants, report = report_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    text = (copy / "report.json").read_text()
    (copy / "report.json").write_text(text[:300])
    again = run_report("compare", "test report", MODES["compare"].summary_columns, scene, copy, variants, settings(),
                       quiet=True)
    assert [v["evaluations"] for v in again["variants"]] == [v["evaluations"] for v in report["variants"]]
    assert all(v["sessions"] == 1 for v in again["variants"]) and again["complete"]
    assert json.loads((copy / "report.json").read_text())["variants"] == again["variants"]


def test_results_recorded_before_a_config_field_existed_are_reused(report_run, tmp_path):
    """A report written before a config field was added (its fingerprints lack the field) is reused, not refused
    as made with different settings; the same entry with a field that really differs is refused, naming it."""
    import shutil

    scene, out, variants, report = report_run
    old = tmp_path / "old"
    shutil.copytree(out, old)
    # HexPlane's entry: the field's default is HexPlane's value, as it was for every run before the field existed
    entry_path = old / "runs" / "hexplane" / "report_entry.json"
    entry = json.loads(entry_path.read_text())
    optim = entry["fingerprint"]["config"]["optim"]
    assert optim.pop("highpass_lr_scale") == 1.0  # as a report written before the field existed
    entry_path.write_text(json.dumps(entry))
    again = run_report("compare", "test report", MODES["compare"].summary_columns, scene, old, variants,
                       settings(), quiet=True, render=False)
    assert [v["evaluations"] for v in again["variants"]] == [v["evaluations"] for v in report["variants"]]
    assert all(v["sessions"] == 1 for v in again["variants"])
    optim["lr_grid"] = 0.5
    entry_path.write_text(json.dumps(entry))
    with pytest.raises(UserError, match=r"different settings.*config\.optim\.lr_grid"):
        run_report("compare", "test report", MODES["compare"].summary_columns, scene, old, variants, settings(),
                   quiet=True, render=False)


def test_settings_that_change_nothing_do_not_make_results_differ(report_run, tmp_path):
    """A dense DaReNeRF's results depend neither on the mask settings (it has no masks) nor, at one wavelet level,
    on the q-shift filters: a stored entry that differs only there is reused. Turning the masks on is a real
    difference, and is refused, naming the field."""
    import shutil

    scene, out, variants, report = report_run
    old = tmp_path / "old"
    shutil.copytree(out, old)
    entry_path = old / "runs" / "darenerf" / "report_entry.json"
    entry = json.loads(entry_path.read_text())
    planes = entry["fingerprint"]["config"]["model"]["field"]["planes"]
    assert planes["_type"] == "planes/dare" and planes["masks"] is False and planes["levels"] == 1
    assert "mask_weight" not in planes and "qshift" not in planes  # stored without them
    planes.update(mask_weight=123.0, mask_init=-4.0, qshift="qshift_d")
    entry_path.write_text(json.dumps(entry))
    again = run_report("compare", "test report", MODES["compare"].summary_columns, scene, old, variants,
                       settings(), quiet=True, render=False)
    assert [v["evaluations"] for v in again["variants"]] == [v["evaluations"] for v in report["variants"]]
    assert all(v["sessions"] == 1 for v in again["variants"])
    planes["masks"] = True
    entry_path.write_text(json.dumps(entry))
    with pytest.raises(UserError, match=r"different settings.*config\.model\.field\.planes\.mask_init"):
        run_report("compare", "test report", MODES["compare"].summary_columns, scene, old, variants, settings(),
                   quiet=True, render=False)


def test_the_mask_settings_of_masked_planes_are_compared():
    """With masks on, the mask weight is part of what a variant's results depend on."""
    from darenerf_plugin.engine.train_config import TrainConfig
    from darenerf_plugin.planes.dare import DarePlaneConfig
    from darenerf_plugin.report.runner import comparable_config

    def planes(**kw):
        cfg = TrainConfig()
        cfg.model.field.planes = DarePlaneConfig(**kw)
        return comparable_config(cfg)["model"]["field"]["planes"]

    assert planes(masks=True, mask_weight=1e-9) != planes(masks=True, mask_weight=2e-9)
    assert planes(masks=False, mask_weight=1e-9) == planes(masks=False, mask_weight=2e-9)
    assert planes(levels=2, qshift="qshift_a") != planes(levels=2, qshift="qshift_b")
    assert planes(levels=1, qshift="qshift_a") == planes(levels=1, qshift="qshift_b")


def test_an_interrupted_variant_resumes_from_its_last_evaluation(tmp_path_factory, monkeypatch):
    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("resume") / "out"
    variants = [Variant("hexplane", "hexplane")]
    real = VariantRunner.evaluate

    def evaluate_then_crash(self, triggers, final, stop_reason=None):
        real(self, triggers, final, stop_reason)
        raise RuntimeError("simulated crash")

    monkeypatch.setattr(VariantRunner, "evaluate", evaluate_then_crash)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_report("compare", "t", (), scene, out, variants, settings(steps=()), quiet=True, render=False)
    entry = json.loads((out / "runs/hexplane/report_entry.json").read_text())
    assert entry["status"] == "running" and len(entry["evaluations"]) == 1
    first = entry["evaluations"][0]
    monkeypatch.setattr(VariantRunner, "evaluate", real)
    report = run_report("compare", "t", (), scene, out, variants, settings(steps=()), quiet=True, render=False)
    (entry,) = report["variants"]
    assert entry["status"] == "finished" and entry["sessions"] == 2
    assert entry["evaluations"][0] == first
    assert [t["value"] for e in entry["evaluations"] for t in e["triggers"]] == list(BUDGETS)
    assert entry["evaluations"][1]["train_seconds"] >= BUDGETS[1] > first["train_seconds"]
    assert "resumed from" in (out / "runs/hexplane/events.log").read_text()


def test_max_steps_before_the_budget_ends_the_variant(tmp_path_factory):
    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("maxsteps") / "out"
    report = run_report("compare", "t", MODES["compare"].summary_columns, scene, out, [Variant("hexplane", "hexplane")],
                        settings(budgets=(1000.0,), steps=(2, 50), max_steps=4, compressed="all"), quiet=True)
    (entry,) = report["variants"]
    assert entry["stop_reason"] == "max_steps" and entry["timing"]["steps"] == 4
    assert [e["step"] for e in entry["evaluations"]] == [2, 4] and entry["evaluations"][-1]["final"]
    # the compressed size is the model file's (first evaluation: to measure its cost; final: the number); both
    # evaluations checkpoint (the first one measures the cost of a checkpoint)
    assert all(0 < e["compressed_bytes"] < e["dense_bytes"] and e["compressed_error"] is None
               for e in entry["evaluations"])
    assert all(e["checkpoint"] for e in entry["evaluations"])
    md = (out / render.MD_FILE).read_text()
    assert "†" in md and "budget not reached" in md
    # the sizes say how the file was written, and so does the fingerprint: sizes measured under other bit
    # depths are not reused
    from darenerf_plugin.export.evaluation import file_settings

    assert all(e["model_file"] == file_settings() for e in entry["evaluations"])
    assert entry["fingerprint"]["model_file"] == file_settings()
    assert "- compressed sizes: model file version 2, DTCWT lowpass 6 / highpass 5 bits, dense 8" in md


def test_an_evaluation_on_all_its_planned_images_is_not_marked_cut(tmp_path_factory):
    """With no allowance left an intermediate evaluation keeps one image; when one was planned (--eval-images 1)
    nothing was cut, and report.md must not mark it with the "fewer images than planned" footnote."""
    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("nocut") / "out"
    report = run_report("compare", "t", (), scene, out, [Variant("hexplane", "hexplane")],
                        settings(budgets=(), steps=(2,), max_steps=4, max_overhead=1e-6), quiet=True)
    (first, final) = report["variants"][0]["evaluations"]
    assert first["num_images"] == 1 and not first["shrunk"]
    assert "fewer images than planned" not in (out / render.MD_FILE).read_text()


def test_sizes_measured_under_other_file_settings_are_re_encoded_not_retrained(tmp_path_factory):
    """An entry whose only difference is how the model file is written (here: written before the file settings
    were recorded, with a size no longer right) is not refused: its sizes are re-encoded from the checkpoints
    still on disk, one whose checkpoint is gone loses its size and says why, and nothing is retrained. Another
    difference next to it is still refused."""
    from darenerf_plugin.export.evaluation import file_settings
    from darenerf_plugin.report.remeasure import GONE

    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("refile") / "out"
    variants = [Variant("hexplane", "hexplane")]
    kw = dict(budgets=(1000.0,), steps=(2,), max_steps=4, compressed="all")
    (entry,) = run_report("compare", "t", (), scene, out, variants, settings(**kw), quiet=True,
                          render=False)["variants"]
    sizes = [e["compressed_bytes"] for e in entry["evaluations"]]
    entry_path = out / "runs/hexplane/report_entry.json"
    old = json.loads(entry_path.read_text())
    del old["fingerprint"]["model_file"]
    for e in old["evaluations"]:
        del e["model_file"]
        e["compressed_bytes"] = 12345  # as if measured under other bit depths
    entry_path.write_text(json.dumps(old))
    (out / "runs/hexplane" / old["evaluations"][0]["checkpoint"]).unlink()  # pruned by keep_checkpoints
    with pytest.raises(UserError, match=r"different settings \(they differ in budgets, model_file\)"):
        run_report("compare", "t", (), scene, out, variants, settings(**{**kw, "budgets": (999.0,)}), quiet=True,
                   render=False)
    assert json.loads(entry_path.read_text()) == old  # a refusal changes nothing
    (again,) = run_report("compare", "t", (), scene, out, variants, settings(**kw), quiet=True,
                          render=False)["variants"]
    first, final = again["evaluations"]
    assert again["sessions"] == 1 and again["timing"] == entry["timing"]  # not retrained
    assert final["compressed_bytes"] == sizes[1] and final["model_file"] == file_settings()
    assert final["compressed_error"] is None and final["psnr"] == entry["evaluations"][1]["psnr"]
    assert first["compressed_bytes"] is None and first["model_file"] is None and first["compressed_error"] == GONE
    assert again["fingerprint"] == entry["fingerprint"]
    assert json.loads(entry_path.read_text()) == again
    # the next run finds nothing to do
    (third,) = run_report("compare", "t", (), scene, out, variants, settings(**kw), quiet=True,
                          render=False)["variants"]
    assert third == again


def _step_results(report):
    return {v["name"]: [(e["step"], e["psnr"], e["ssim"], e["dense_bytes"]) for e in v["evaluations"]]
            for v in report["variants"]}


def test_variants_trained_in_turns_compute_what_they_compute_alone(tmp_path_factory, monkeypatch):
    """--turns: the variants take turns of a few training seconds (here: every step), and each one's evaluations
    equal those of the same report trained one variant after the other, to the bit; waiting for the others'
    turns is not counted as a variant's overhead."""
    from darenerf_plugin.report import runner as runner_mod

    scene = _scene(tmp_path_factory)
    variants = [Variant("darenerf", "darenerf"), Variant("hexplane", "hexplane")]
    kw = dict(budgets=(), steps=(2, 4), max_steps=6)
    alone = run_report("compare", "t", (), scene, tmp_path_factory.mktemp("alone") / "out", variants,
                       settings(**kw), quiet=True, render=False)
    handed: list[str] = []

    class Recorded(runner_mod.Turns):
        def pass_on(self, name):
            handed.append(name)
            super().pass_on(name)

    written: list[tuple[list[str], bool]] = []
    real_write = runner_mod.write_json

    def recorded_write(path, obj):
        if path.name == "report.json":
            written.append(([v["name"] for v in obj["variants"]], obj["complete"]))
        real_write(path, obj)

    monkeypatch.setattr(runner_mod, "Turns", Recorded)
    monkeypatch.setattr(runner_mod, "write_json", recorded_write)
    out = tmp_path_factory.mktemp("turns") / "out"
    turned = run_report("compare", "t", (), scene, out, variants, settings(**kw, turns=1e-9), quiet=True)
    # report.json is written as each variant finishes, as one after the other, not only at the end
    assert len(written[0][0]) == 1 and not written[0][1] and len(written) == 3
    assert written[-1] == (["darenerf", "hexplane"], True)
    assert _step_results(turned) == _step_results(alone)
    assert [e["step"] for e in turned["variants"][0]["evaluations"]] == [2, 4, 6]
    # one turn per step, alternating, until darenerf stops at max_steps and hexplane trains on alone
    assert handed[:4] == ["darenerf", "hexplane", "darenerf", "hexplane"] and len(handed) >= 10
    # a variant's wall time is its own turns: the variants' times add up to no more than the whole command's
    # (counting the waits, each would be about the whole)
    assert sum(v["timing"]["wall_seconds"] for v in turned["variants"]) <= turned["wall_seconds"]
    assert "- variants trained in turns of 1e-09 s of training each" in (out / render.MD_FILE).read_text()


def test_a_variant_failing_in_turns_stops_the_report(tmp_path_factory, monkeypatch):
    """One variant raising stops the others at their next turn (none trains on unattended) and the error comes
    out of run_report; the variants' results so far stay on disk for a resume."""
    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("turnfail") / "out"
    variants = [Variant("darenerf", "darenerf"), Variant("hexplane", "hexplane")]
    real = VariantRunner.evaluate

    def fail_for_hexplane(self, triggers, final, stop_reason=None):
        if self.variant.name == "hexplane":
            raise RuntimeError("simulated failure")
        real(self, triggers, final, stop_reason)

    monkeypatch.setattr(VariantRunner, "evaluate", fail_for_hexplane)
    with pytest.raises(RuntimeError, match="simulated failure"):
        run_report("compare", "t", (), scene, out, variants, settings(budgets=(), steps=(2, 4), max_steps=40,
                                                                       turns=1e-9), quiet=True, render=False)
    entry = json.loads((out / "runs/darenerf/report_entry.json").read_text())
    assert entry["status"] == "running" and [e["step"] for e in entry["evaluations"]] == [2]
    assert (out / "runs/darenerf/checkpoints").is_dir()


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_ctrl_c_during_turns_checkpoints_every_variant_and_resumes(tmp_path_factory, monkeypatch, signal_name):
    """Ctrl-C and SIGTERM reach the main thread only (here: its wait for the variants' threads raises
    KeyboardInterrupt, or the console scripts' Terminated, while HexPlane holds its turn at step 4, and once
    more while the variants stop): every variant checkpoints at its next step and stops, the report raises the
    trainer's Interrupted naming the signal (the CLI's exit 130 / 143 with the checkpoint named), and the same
    command resumes and finishes both."""
    import signal
    import threading
    import time

    from darenerf_plugin.engine.checkpoint import checkpoint_step, latest_checkpoint
    from darenerf_plugin.engine.trainer import Interrupted
    from darenerf_plugin.errors import Terminated
    from darenerf_plugin.report import runner as runner_mod

    scene = _scene(tmp_path_factory)
    out = tmp_path_factory.mktemp("turnint") / "out"
    variants = [Variant("darenerf", "darenerf"), Variant("hexplane", "hexplane")]
    kw = dict(budgets=(), steps=(2, 4), max_steps=6, turns=1e-9)
    real = VariantRunner.evaluate
    hit = threading.Event()

    def hold_hexplane_at_step_4(self, triggers, final, stop_reason=None):
        real(self, triggers, final, stop_reason)
        if self.variant.name == "hexplane" and self.trainer.step == 4:
            hit.set()
            deadline = time.monotonic() + 60
            while not self.turns.stopping and time.monotonic() < deadline:
                time.sleep(0.01)

    real_join = runner_mod._join
    raised = []

    def join_then_ctrl_c(ended):  # the signal comes twice (a repeated Ctrl-C cuts the stop's first wait too)
        if len(raised) == 2:
            return real_join(ended)
        assert hit.wait(60)
        raised.append(True)
        raise KeyboardInterrupt if signal_name == "SIGINT" else Terminated()

    monkeypatch.setattr(VariantRunner, "evaluate", hold_hexplane_at_step_4)
    monkeypatch.setattr(runner_mod, "_join", join_then_ctrl_c)
    with pytest.raises(Interrupted) as stopped:
        run_report("compare", "t", (), scene, out, variants, settings(**kw), quiet=True, render=False)
    assert stopped.value.exit_code == 128 + getattr(signal, signal_name)
    for name in ("darenerf", "hexplane"):
        entry = json.loads((out / f"runs/{name}/report_entry.json").read_text())
        assert entry["status"] == "running"
        assert checkpoint_step(latest_checkpoint(out / f"runs/{name}")) >= entry["evaluations"][-1]["step"]
    monkeypatch.setattr(VariantRunner, "evaluate", real)
    monkeypatch.undo()
    report = run_report("compare", "t", (), scene, out, variants, settings(**kw), quiet=True, render=False)
    assert report["complete"]
    assert all([e["step"] for e in v["evaluations"]] == [2, 4, 6] and v["sessions"] == 2 for v in report["variants"])


def test_ctrl_c_stops_turns_even_where_sigint_was_ignored():
    """A background job of a shell script starts with SIGINT ignored; the trainer of a sequential report installs
    its own handler, so ``kill -INT`` stops it, and the turns must stop the same way (they used to ignore it)."""
    import os
    import signal
    import time
    from types import SimpleNamespace

    from darenerf_plugin.report.runner import run_in_turns
    from darenerf_plugin.report.turns import Turns

    turns = Turns(["a", "b"], 5.0)
    started = set()

    class Runner(VariantRunner):  # a variant that trains nothing: it waits for the stop
        def __init__(self, name):
            self.variant = SimpleNamespace(name=name)

        def run(self):
            started.add(self.variant.name)
            if self.variant.name == "a":
                deadline = time.monotonic() + 30
                while len(started) < 2 and time.monotonic() < deadline:
                    time.sleep(0.01)
                os.kill(os.getpid(), signal.SIGINT)
            deadline = time.monotonic() + 30
            while not turns.stopping and time.monotonic() < deadline:
                time.sleep(0.01)
            assert turns.stopping
            return {"name": self.variant.name}

    done = []
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_in_turns([Runner("a"), Runner("b")], turns, done.append)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # put back as it was
    finally:
        signal.signal(signal.SIGINT, old)
    assert sorted(e["name"] for e in done) == ["a", "b"]  # both stopped of their own accord, after the signal


def test_turns_rotate_over_the_variants_still_training():
    from darenerf_plugin.report.turns import Aborted, Turns

    t = Turns(["a", "b", "c"], 5.0)
    assert t.current == "a" and t.wait("a") >= 0.0  # its own turn: no wait
    t.pass_on("a")
    assert t.current == "b"
    t.finish("b")  # b leaves while holding its turn: c is next
    assert t.current == "c"
    t.pass_on("c")  # past the end of the rotation: back to a
    assert t.current == "a"
    t.pass_on("b")  # not b's turn: nothing changes
    assert t.current == "a"
    t.finish("c")  # c leaves while it is not its turn
    t.pass_on("a")  # the only one left keeps the machine
    assert t.current == "a"
    t.finish("a")
    assert t.current is None
    t.abort()
    with pytest.raises(Aborted):
        t.wait("c")
    t.stop()  # once stopping, everyone runs on to checkpoint, even after a failure
    assert t.wait("c") >= 0.0
    with pytest.raises(ValueError):
        Turns(["a"], 0.0)


# ------------------------------------------------------------------------------------------------- ablation configs
@pytest.fixture(scope="module")
def dyn_scene(tmp_path_factory):
    return _scene(tmp_path_factory)


_BASE_CONFIGS: dict = {}


def _configs(mode, scene_path, values=None, methods=None):
    """(variant, config) of a mode: each method's config parsed once (tyro is slow), the edits on a copy -- what
    variant_config does (test_variant_config_applies_the_edits checks that it does)."""
    import copy

    from darenerf_plugin.report.edits import apply_all
    from darenerf_plugin.launch import scene_info

    ctx = ModeContext(scene_info(scene_path), "quick", methods, parse_values(mode, values))
    out = []
    for v in build_variants(mode, ctx):
        key = (str(scene_path), v.method)
        if key not in _BASE_CONFIGS:
            _BASE_CONFIGS[key] = variant_config(Variant(v.method, v.method), scene_path, settings(), Path("/x"))
        out.append((v, apply_all(copy.deepcopy(_BASE_CONFIGS[key]), v.edits)))
    return out


def _names(mode, scene_path, methods=None):
    from darenerf_plugin.launch import scene_info

    return [v.name for v in build_variants(mode, ModeContext(scene_info(scene_path), "quick", methods, None))]


def test_compare_and_equal_time_derive_the_baseline_from_the_registry(dyn_scene):
    assert _names("compare", dyn_scene) == ["darenerf", "darenerf-s", "hexplane"]
    assert _names("equal-time", dyn_scene) == ["darenerf", "hexplane"]
    assert _names("train-fraction", dyn_scene) == ["darenerf 75%", "darenerf 50%", "hexplane 75%", "hexplane 50%"]
    assert baseline_for("darenerf", default_scene_info("dynamic")) == "hexplane"
    assert baseline_for("darenerf-s", default_scene_info("dynamic")) == "hexplane"
    assert baseline_for("darenerf", default_scene_info("static")) == "tensorf"
    assert baseline_for("hexplane", default_scene_info("dynamic")) is None


def test_variant_config_applies_the_edits(dyn_scene):
    v = Variant("darenerf J=2", "darenerf", (SetWaveletLevels(2),))
    cfg = variant_config(v, dyn_scene, settings(seed=7, max_steps=123), Path("/x/run"))
    assert cfg.model.field.planes.levels == 2 and cfg.seed == 7 and cfg.max_steps == 123
    assert cfg.threads == 1 and cfg.output_dir == Path("/x/run") and cfg.datamanager.batch_size == 64  # MICRO


def test_ablation_variants_make_their_config_changes(dyn_scene):
    levels = _configs("levels", dyn_scene)
    for v, cfg in levels:
        assert cfg.model.field.planes.levels == v.edits[0].levels and cfg.model.field.planes.masks is False
    assert [cfg.model.field.planes.levels for _, cfg in levels] == [1, 2, 3]
    masks = _configs("mask-weight", dyn_scene)
    assert [cfg.model.field.planes.mask_weight for _, cfg in masks] == [1e-10, 5e-11, 2.5e-11, 0.0]
    assert all(cfg.model.field.planes.masks for _, cfg in masks)
    frac = _configs("train-fraction", dyn_scene)
    assert [(v.method, cfg.datamanager.train_fraction) for v, cfg in frac] == [
        ("darenerf", 0.75), ("darenerf", 0.5), ("hexplane", 0.75), ("hexplane", 0.5)]
    filt = _configs("filters", dyn_scene)
    assert [cfg.model.field.planes.biort for _, cfg in filt] == ["near_sym_a", "near_sym_b", "antonini", "legall"]
    # nothing else changed: each variant differs from its method's config only where its edit says
    import dataclasses

    def diff(a, b, prefix=""):  # dotted names of the differing leaves (serialize.to_dict is slow)
        if dataclasses.is_dataclass(a) and type(a) is type(b):
            return [d for f in dataclasses.fields(a) for d in diff(getattr(a, f.name), getattr(b, f.name),
                                                                   f"{prefix}{f.name}.")]
        return [] if a == b else [prefix.rstrip(".")]

    fields = {"SetWaveletLevels": ["model.field.planes.levels"], "SetBiort": ["model.field.planes.biort"],
              "SetTrainFraction": ["datamanager.train_fraction"], "SetMaskWeight": ["model.field.planes.mask_weight"]}
    for v, cfg in levels[1:2] + filt[1:2] + frac[:1] + frac[2:3] + masks[:1]:
        ref = _BASE_CONFIGS[(str(dyn_scene), v.method)]
        assert diff(ref, cfg) == fields[type(v.edits[0]).__name__]


def test_values_and_edits_are_checked(dyn_scene):
    with pytest.raises(ConfigError, match="not an integer"):
        _configs("levels", dyn_scene, values=("two",))
    with pytest.raises(ConfigError, match="needs DTCWT planes"):
        _configs("levels", dyn_scene, methods=("hexplane",))
    with pytest.raises(ConfigError, match="unknown level-1 filter"):
        _configs("filters", dyn_scene, values=("haar",))
    with pytest.raises(ConfigError, match="does not train dynamic"):
        _configs("compare", dyn_scene, methods=("tensorf",))
    assert SetWaveletLevels(3).describe() == "model.field.planes.levels = 3"


def test_cli_parses_durations_and_renders_only(report_run, tmp_path, capsys):
    from darenerf_plugin.cli.report import main, parse_duration

    assert [parse_duration(t) for t in ("30", "90s", "1.5m", "10min", "1h")] == [30, 90, 90, 600, 3600]
    with pytest.raises(ConfigError):
        parse_duration("ten minutes")
    scene, out, variants, report = report_run
    before = (out / render.MD_FILE).read_bytes()
    main(["--output", str(out), "--render-only"])
    assert (out / render.MD_FILE).read_bytes() == before
    assert re.search(r"wrote .*report\.md", capsys.readouterr().out)
