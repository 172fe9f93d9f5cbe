"""The one evaluation path: ids, per-image rows, sample standard deviations, non-finite renders counted (never
averaged away), the paper's LPIPS backbone per family, and darenerf-eval's exit status on a non-finite render."""

import json
import math
import types

import pytest
import torch

from darenerf_plugin.engine.evaluate import eval_json, evaluate_images, evenly_spaced, mean_std, paper_lpips_net
from darenerf_plugin.eval import metrics

H, W = 16, 12


class FakeRays:
    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n


class FakeData:
    """A datamanager of len(preds) test images whose renders are given (NaN allowed)."""

    def __init__(self, gts):
        self.gts = gts
        self.test = types.SimpleNamespace(image_names=[f"img_{i}" for i in range(len(gts))])
        self.calls = []

    def num_eval_images(self):
        return len(self.gts)

    def eval_image(self, i):
        self.calls.append(i)
        return FakeRays(i + 1000), self.gts[i]


class FakeModel(torch.nn.Module):
    def __init__(self, preds):
        super().__init__()
        self.preds = preds

    def render(self, rays, chunk=0):
        assert not self.training
        return {"rgb": self.preds[len(rays) - 1000].reshape(-1, 3)}


def images(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    gts = [torch.rand(H, W, 3, generator=g, dtype=torch.float64) for _ in range(n)]
    preds = [(gt + 0.05 * torch.randn(H, W, 3, generator=g, dtype=torch.float64)).clamp(0, 1) for gt in gts]
    return preds, gts


def test_evenly_spaced_ids():
    assert evenly_spaced(10, 3) == [0, 4, 9] and evenly_spaced(10, None) == list(range(10))
    assert evenly_spaced(5, 1) == [0] and evenly_spaced(5, 50) == [0, 1, 2, 3, 4] and evenly_spaced(0, 3) == []


def test_rows_means_and_sample_std_as_torch_std_mean():
    preds, gts = images(4)
    dm, model = FakeData(gts), FakeModel(preds)
    model.train()
    ev = evaluate_images(model, dm, [0, 2, 3], ("psnr", "ssim", "dssim"))
    assert model.training and dm.calls == [0, 2, 3]  # each view rendered once; training mode restored
    assert [r["name"] for r in ev.rows] == ["img_0", "img_2", "img_3"] and ev.rays == 1000 * 3 + 0 + 2 + 3
    psnrs = [float(metrics.psnr(preds[i], gts[i])) for i in (0, 2, 3)]
    assert [r["psnr"] for r in ev.rows] == pytest.approx(psnrs, abs=1e-9)
    std, mean = torch.std_mean(torch.tensor(psnrs, dtype=torch.float64))  # Bessel-corrected, as ns-eval
    s = ev.summary()
    assert s["psnr"] == pytest.approx(float(mean)) and s["psnr_std"] == pytest.approx(float(std))
    assert s["psnr_std"] > float(torch.tensor(psnrs).std(unbiased=False))
    assert s["num_nonfinite"] == 0 and s["fps"] == pytest.approx(3 / ev.render_seconds)
    assert s["num_rays_per_sec"] == pytest.approx(ev.rays / ev.render_seconds)
    assert ev.means([2])["psnr"] == pytest.approx(psnrs[1])
    assert mean_std([1.0]) == (1.0, None)


def test_a_nonfinite_render_is_counted_and_makes_every_mean_null():
    preds, gts = images(3)
    preds[1] = preds[1].clone()
    preds[1][3, 4, 0] = float("nan")
    ev = evaluate_images(FakeModel(preds), FakeData(gts), None, ("psnr", "ssim"))
    assert [r["finite"] for r in ev.rows] == [True, False, True]
    assert ev.rows[1]["psnr"] is None and ev.rows[1]["ssim"] is None and ev.rows[0]["psnr"] is not None
    s = ev.summary()
    assert s["num_nonfinite"] == 1 and s["psnr"] is None and s["psnr_std"] is None and s["ssim"] is None
    # the finite images alone still average (the report's curve subset, say)
    assert ev.means([0, 2])["psnr"] is not None


def test_renders_only_call_back_with_every_image():
    preds, gts = images(2)
    got = []
    ev = evaluate_images(FakeModel(preds), FakeData(gts), None, (), on_image=lambda i, p, g: got.append(i))
    assert got == [0, 1] and ev.metrics == () and ev.summary()["num_nonfinite"] == 0


@pytest.mark.parametrize("family,net", [("dnerf", "vgg"), ("plenoptic", "alex"), ("blender", "alex"),
                                        ("llff", "alex")])
def test_results_lpips_is_the_papers_backbone(family, net, monkeypatch):
    preds, gts = images(2)
    ev = evaluate_images(FakeModel(preds), FakeData(gts), None, ("psnr",))
    for r, v in zip(ev.rows, (0.1, 0.3)):  # stand-ins for the two backbones' values
        r["lpips_alex"], r["lpips_vgg"] = v, 2 * v
    ev.metrics = ("psnr", "lpips_alex", "lpips_vgg")
    pipeline = types.SimpleNamespace(train=types.SimpleNamespace(family=family), model=torch.nn.Linear(2, 3),
                                     datamanager=types.SimpleNamespace(device="cpu"))
    loaded = types.SimpleNamespace(pipeline=pipeline, config=types.SimpleNamespace(data=types.SimpleNamespace(
        name="s"), method_name="m"), checkpoint="c", checkpoint_warnings=[], step=1, train_seconds=1.0)
    r = eval_json(loaded, ev)["results"]
    assert paper_lpips_net(family) == net and r["lpips"] == r[f"lpips_{net}"]
    assert r["lpips_std"] == pytest.approx(float(torch.tensor([0.1, 0.3]).std()) * (2 if net == "vgg" else 1))
    assert r["model_bytes_dense"] == 9 * 4
    json.dumps(r, allow_nan=False)


def test_darenerf_eval_exits_3_on_a_nonfinite_render_after_writing_the_json(dynamic_scene, tmp_path, monkeypatch,
                                                                            capsys):
    from darenerf_plugin.cli import evaluate as eval_cli
    from darenerf_plugin.engine import loading
    from darenerf_plugin.engine.trainer import Trainer
    from tests.export.test_model_file import micro_config

    run = Trainer(micro_config("hexplane", dynamic_scene, tmp_path / "run"), quiet=True).train()
    load = loading.load_run

    def nan_load(*a, **k):
        loaded = load(*a, **k)
        model = loaded.pipeline.model
        render = model.render
        model.render = lambda rays, chunk=4096: {**render(rays, chunk), "rgb": render(rays, chunk)["rgb"] * math.nan}
        return loaded

    monkeypatch.setattr(loading, "load_run", nan_load)
    with pytest.raises(SystemExit) as exc, eval_cli.cli_errors(eval_cli.PROG):
        eval_cli.main(eval_cli.EvalArgs(run=run))
    assert exc.value.code == 3
    assert "2 of 2 test renders hold NaN or infinity" in capsys.readouterr().err
    r = json.loads((run / "eval.json").read_text())["results"]
    assert r["num_nonfinite"] == 2 and r["psnr"] is None and r["lpips"] is None
    assert not (run / "model.drnf").exists()
