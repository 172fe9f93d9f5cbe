"""Early ray termination when rendering without gradients (``--model.render-early-stop auto|on|off``): the same
colour as the full march (to float rounding without a background, within ``weight_threshold`` with one), fewer
density evaluations behind opaque surfaces, ``auto`` on only for rays without a background, and training
untouched."""

import pytest
import torch

from darenerf_plugin.cli.train import build_config
from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.engine.pipeline import Pipeline


def _model(scene, tmp_path, method="hexplane", step_ratio=0.5):
    args = ["--data", str(scene), "--output-dir", str(tmp_path / "run"), "--threads", "1",
            "--model.grid.init-voxels", str(48**3), "--model.step-ratio", str(step_ratio)]
    if method != "tensorf":
        args += ["--model.grid.time-init", "4"]
    model = Pipeline(build_config(method, args), torch.device("cpu")).model
    model.eval()
    return model


def _with_wall(model, wall=0.2, sigma=40.0):
    """The field's own density plus an opaque slab beyond z = ``wall`` (normalised box coordinates), counting the
    points the density is asked for."""
    field, inner = model.field, model.field.density
    field.points_asked = 0

    def density(state, x, t):
        field.points_asked += x.shape[0]
        return inner(state, x, t) + sigma * (x[:, 2] > wall).to(x.dtype)

    field.density = density
    return field


def _rays(model, n=300, seed=0, background=None, times=True):
    """Rays from behind the box's low-z face towards +z (through the wall), with jittered directions."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = model.aabb[0], model.aabb[1]
    centre, size = (lo + hi) / 2, hi - lo
    xy = centre[:2] + (torch.rand(n, 2, generator=g) - 0.5) * 0.5 * size[:2]
    origins = torch.cat([xy, (lo[2] - 0.3 * size[2]).expand(n, 1)], dim=-1)
    dirs = torch.cat([0.1 * (torch.rand(n, 2, generator=g) - 0.5), torch.ones(n, 1)], dim=-1)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    bg = None if background is None else torch.full((n, 3), float(background))
    t = torch.rand(n, generator=g) if times else None
    return RayBatch(origins, dirs, times=t, background=bg)


def _render(model, rays, early_stop):
    model.config.render_early_stop = {True: "on", False: "off"}.get(early_stop, early_stop)
    model.field.points_asked = 0
    out = model.render(rays, chunk=97)
    return out, model.field.points_asked


@pytest.mark.parametrize("method", ["hexplane", "darenerf", "tensorf"])
def test_colour_is_the_full_march_colour_without_a_background(method, dynamic_scene, static_scene, tmp_path):
    model = _model(static_scene if method == "tensorf" else dynamic_scene, tmp_path, method)
    _with_wall(model)
    rays = _rays(model, times=method != "tensorf")
    full, asked_full = _render(model, rays, early_stop=False)
    stop, asked_stop = _render(model, rays, early_stop=True)
    # to float rounding: the density is evaluated in other batches (vectorised kernels round by position)
    torch.testing.assert_close(stop["rgb"], full["rgb"], rtol=0, atol=1e-6)
    thr = model.config.weight_threshold
    assert float(full["accumulation"].min()) > 1 - thr  # every ray reaches the wall
    assert float((full["accumulation"] - stop["accumulation"]).abs().max()) <= thr
    far = float(torch.linalg.norm(model.aabb[1] - model.aabb[0])) + 1.0
    assert float((full["depth"] - stop["depth"]).abs().max()) <= thr * far
    # the slab fills the far 40 % of the box: most of the density samples lie behind its face
    assert asked_stop < 0.75 * asked_full


def test_colour_with_a_background_moves_by_at_most_the_threshold(dynamic_scene, tmp_path):
    model = _model(dynamic_scene, tmp_path)
    _with_wall(model, wall=-0.5, sigma=1.0)  # a gradual wall: the transmittance falls over several samples
    rays = _rays(model, background=1.0)
    full, asked_full = _render(model, rays, early_stop=False)
    stop, asked_stop = _render(model, rays, early_stop=True)
    assert asked_stop < 0.6 * asked_full
    thr = model.config.weight_threshold
    assert float((full["rgb"] - stop["rgb"]).abs().max()) <= thr
    assert float((full["accumulation"] - stop["accumulation"]).abs().max()) <= thr


def test_a_ray_stops_only_below_the_threshold(dynamic_scene, tmp_path):
    """A uniform medium with optical depth 0.1 per sample: T_i = exp(-0.1 i) crosses 1e-4 at sample 92 and the
    colour threshold (w_i = 0.095 T_i > 1e-4) holds up to sample 68, so a march that stopped at any segment
    boundary before sample 92 would lose coloured samples; stopping after it loses none."""
    model = _model(dynamic_scene, tmp_path, step_ratio=0.2)
    step, _ = model._step_and_samples()
    sigma = 0.1 / (step * model.config.distance_scale)
    field = model.field
    field.points_asked = 0

    def medium(state, x, t):
        field.points_asked += x.shape[0]
        return torch.full((x.shape[0],), sigma)

    field.density = medium
    rays = _rays(model)
    full, asked_full = _render(model, rays, early_stop=False)
    stop, asked_stop = _render(model, rays, early_stop=True)
    assert asked_full > 128 * len(rays)  # long enough rays: the medium is what stops them
    assert asked_stop == 96 * len(rays)  # the segment [96, 128) starts below the threshold: never evaluated
    # a march that stopped at 64 would lose samples 64-67 (w_i > 1e-4 each: > 4e-4 of colour)
    torch.testing.assert_close(stop["rgb"], full["rgb"], rtol=0, atol=1e-6)


def test_transparent_rays_are_marched_to_the_end(dynamic_scene, tmp_path):
    """No wall: rays that never turn opaque evaluate exactly the samples of the full march."""
    model = _model(dynamic_scene, tmp_path)
    field = _with_wall(model, wall=10.0)  # beyond the box: never reached
    with torch.no_grad():
        for p in field.parameters():
            p.mul_(1e-3)  # a faint field: no ray reaches the stopping depth
    rays = _rays(model)
    full, asked_full = _render(model, rays, early_stop=False)
    stop, asked_stop = _render(model, rays, early_stop=True)
    assert asked_stop == asked_full
    for k in ("rgb", "accumulation", "depth"):
        assert torch.equal(stop[k], full[k])


def test_training_forward_marches_every_sample(dynamic_scene, tmp_path):
    """With gradients the full march runs whatever the option says: training is unchanged."""
    model = _model(dynamic_scene, tmp_path)
    model.train()
    field = _with_wall(model)
    rays = _rays(model)
    counts = []
    for early_stop in (False, True):
        model.config.render_early_stop = "on" if early_stop else "off"
        field.points_asked = 0
        out = model.forward(rays, jitter=False)
        assert out["rgb"].requires_grad
        counts.append((field.points_asked, int(out["num_samples"])))
    assert counts[0] == counts[1]


def test_a_chunk_whose_rays_all_miss_the_box(dynamic_scene, tmp_path):
    """No ray of a chunk meets the box (no sample slots at all): background and zero depth, as the full march."""
    model = _model(dynamic_scene, tmp_path)
    rays = _rays(model, n=50, background=1.0)
    rays.dirs = -rays.dirs  # pointing away from the box
    outs = [_render(model, rays, early_stop=e)[0] for e in (False, True)]
    for k in ("rgb", "accumulation", "depth"):
        assert torch.equal(outs[0][k], outs[1][k])
    assert torch.equal(outs[1]["rgb"], torch.ones(50, 3)) and float(outs[1]["accumulation"].abs().max()) == 0


def test_auto_stops_rays_without_a_background_only(dynamic_scene, tmp_path):
    """The default ``auto``: rays with nothing to composite behind them (captures without alpha) stop early; rays
    with a background (object captures) are marched in full, as with ``off``."""
    model = _model(dynamic_scene, tmp_path)
    assert model.config.render_early_stop == "auto"
    _with_wall(model)
    for background, stops in ((None, True), (1.0, False)):
        rays = _rays(model, background=background)
        full, asked_full = _render(model, rays, early_stop=False)
        auto, asked_auto = _render(model, rays, early_stop="auto")
        assert (asked_auto < 0.75 * asked_full) if stops else (asked_auto == asked_full)
        if not stops:
            for k in ("rgb", "accumulation", "depth"):
                assert torch.equal(auto[k], full[k])
