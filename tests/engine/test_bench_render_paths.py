"""benchmarks/bench_render_paths.py: its ``before`` path really runs the autograd kernel with a state per chunk, the
full march and the PyTorch occupancy lookup, every path restores the model afterwards, and all render the same
image."""

import argparse

import torch


def test_paths_render_the_same_image_and_restore_the_model(load_benchmark, tiny_run):
    bench = load_benchmark("bench_render_paths")
    from darenerf_plugin.kernels import native, plane_sampling
    from darenerf_plugin.models import radiance

    _, model, batches = bench.benchlib.load_test_batches(tiny_run, "cpu", 1)
    counter = bench.count_density(model)
    with torch.no_grad():
        full = model.render(batches[0])["rgb"]
        for path in ("before", "forward-only", bench.early_stop_path(8)):
            counter["points"] = 0
            with bench.render_path(model, path):
                assert model.config.render_early_stop == ("on" if path.startswith("+ early stop") else "off")
                assert (model.render_state() is None) == (path == "before")
                assert (plane_sampling.native is native) == (path != "before")
                assert ("query" in model.occupancy.__dict__) == (path == "before")  # the PyTorch occupancy twin
                if path != "before":
                    assert radiance.EARLY_STOP_SEGMENT == (8 if path.startswith("+") else 32)
                out = model.render(batches[0])["rgb"]
            torch.testing.assert_close(out, full, rtol=0, atol=1e-6)
            assert counter["points"] > 0
    assert plane_sampling.native is native and radiance.EARLY_STOP_SEGMENT == 32
    assert model.config.render_early_stop == "auto" and model.render_state() is not None
    assert "query" not in model.occupancy.__dict__

    args = argparse.Namespace(device="cpu", images=1, warmup=0, repeats=1)
    row = bench.bench_run(tiny_run, args, ["before", "forward-only", bench.early_stop_path(32)])
    assert row["max_abs_rgb_diff_from_before"]["forward-only"] == 0.0  # the forward-only kernel is bit-identical
    assert row["density_points"]["before"] >= row["density_points"][bench.early_stop_path(32)]
