"""benchmarks/bench_occupancy_query.py on a tiny scene: the grid is active in the timed steps, the trainer with
the PyTorch twin really uses it, and both trainers log the same losses (the lookups agree bit for bit)."""

import argparse


def test_both_lookups_train_alike(load_benchmark, dynamic_scene, tmp_path, monkeypatch):
    bench = load_benchmark("bench_occupancy_query")
    from darenerf_plugin.models.occupancy import OccupancyGrid

    calls = {"reference": 0}
    real = OccupancyGrid.query_reference

    def counted(self, x):
        calls["reference"] += 1
        return real(self, x)

    monkeypatch.setattr(OccupancyGrid, "query_reference", counted)
    made = bench.trainer_for

    def trainer_for(*a, **k):
        tr = made(*a, **k)
        tr.model.config.occupancy.threshold = 1e-9  # a few steps leave the density faint: keep its voxels
        return tr

    monkeypatch.setattr(bench, "trainer_for", trainer_for)
    args = argparse.Namespace(data=dynamic_scene, steps=8, update_step=3, block=2, threads=1, device="cpu", seed=0,
                              render_images=1, warmup=0, repeats=1)
    row = bench.run_method("hexplane", args, tmp_path)
    assert row["occupancy_active"] and row["losses_identical"]
    assert calls["reference"] >= 4  # the twin's trainer steps after the update, and its render
    assert row["ms_kernel"] > 0 and row["ms_reference"] > 0 and row["render_rays_per_sec_reference"] > 0
