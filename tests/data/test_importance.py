"""ISG / IST weights on hand-made frames (golden numbers), the sliding-window identity, the weight caches, and the
hierarchical sampler's distribution and stages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import darenerf_plugin.data.importance as imp
from darenerf_plugin.data.dataparser import DataparserOutputs
from darenerf_plugin.data.samplers import SamplerContext
from darenerf_plugin.data.video_cache import CameraFrames, VideoFrameSource, VideoInfo, write_npy_stream
from darenerf_plugin.errors import ConfigError


def reopened(source: VideoFrameSource) -> VideoFrameSource:
    """The same cached cameras opened afresh (as a second run would)."""
    return VideoFrameSource([CameraFrames(c.info, c.start, c.count, c.factor, c.path.parent.parent)
                             for c in source.cameras])


def synthetic_source(tmp_path: Path, clips: list[np.ndarray]) -> VideoFrameSource:
    """A video source whose frame caches hold exactly ``clips`` (uint8 [T, H, W, 3] each): the cache files are
    written at the keyed paths the cameras expect, so nothing is ever decoded."""
    cams = []
    for i, frames in enumerate(clips):
        src = tmp_path / f"cam{i:02d}.mp4"
        src.write_bytes(b"stand-in for a video")  # only its size / mtime enter the cache key
        t, h, w, _ = frames.shape
        cam = CameraFrames(VideoInfo(src, t, w, h), 0, t, 1, tmp_path / "cache")
        write_npy_stream(cam.path, cam.shape, np.uint8, [frames])
        cams.append(cam)
    return VideoFrameSource(cams)


class FakeData(DataparserOutputs):
    """The part of DataparserOutputs a sampler reads."""

    def __init__(self, images: VideoFrameSource):  # a sampler reads no other field
        self.images = images
        self.metadata = {}  # no per-camera depth bounds: the rig-spacing rule does not apply


def sampler(source: VideoFrameSource, max_steps: int = 1000, **kw) -> imp.HierarchicalSampler:
    return imp.HierarchicalSamplerConfig(**kw).setup(data=FakeData(source), context=SamplerContext(max_steps))


# ------------------------------------------------------------------------------------------------ formulas
def test_lower_temporal_median():
    frames = np.zeros((4, 1, 2, 3), np.uint8)
    frames[:, 0, 0, 0] = [10, 200, 30, 40]  # sorted 10 30 40 200: the lower median is 30
    frames[:, 0, 1, 2] = [9, 9, 250, 250]
    med = imp.temporal_median(frames)
    assert med[0, 0, 0] == 30 and med[0, 1, 2] == 9 and med.dtype == np.uint8
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (7, 5, 6, 3), dtype=np.uint8)
    np.testing.assert_array_equal(imp.temporal_median(x, budget_bytes=7 * 6 * 3 * 2), np.median(x, axis=0))  # odd T


def test_isg_golden_values():
    median = np.zeros((1, 3, 3), np.uint8)
    frame = np.array([[[255, 0, 0], [51, 51, 51], [0, 0, 0]]], np.uint8)
    w = imp.isg_frame(frame, median, gamma=0.02)
    # d = 1 on one channel: (1 / (1 + 0.0004)) / 3 = 0.33320005; d = 0.2 on all: 0.04 / 0.0404 = 0.99009901; d = 0: 0
    np.testing.assert_allclose(w[0], [0.33320005, 0.99009901, 0.0], rtol=1e-6)
    w = imp.isg_frame(frame, median, gamma=0.2)
    np.testing.assert_allclose(w[0], [1 / 1.04 / 3, 0.5, 0.0], rtol=1e-6)


def test_ist_golden_values():
    v = np.array([0, 10, 10, 100, 10], np.uint8)  # one grey pixel over 5 frames
    frames = np.repeat(v[:, None, None, None], 3, axis=3)
    w = imp.ist_tile(frames, shift=1, alpha=0.2)[:, 0, 0]
    # |diffs| to the neighbours: t0 10, t1 10, t2 90, t3 90, t4 90 (/255), floored at 0.2
    np.testing.assert_allclose(w, [0.2, 0.2, 90 / 255, 90 / 255, 90 / 255], rtol=1e-6)
    w = imp.ist_tile(frames, shift=1, alpha=0.0)[:, 0, 0]
    np.testing.assert_allclose(w, np.array([10, 10, 90, 90, 90]) / 255, rtol=1e-6)
    # shift 2: t0 sees 10, 10 -> 10; t1 sees 0, 10, 100 -> 90; t3 (100) sees 10, 10, 10 -> 90
    w = imp.ist_tile(frames, shift=2, alpha=0.0)[:, 0, 0]
    np.testing.assert_allclose(w, np.array([10, 90, 90, 90, 90]) / 255, rtol=1e-6)
    # the channel mean comes after the max over shifts (K-Planes' order)
    f = np.zeros((2, 1, 1, 3), np.uint8)
    f[1, 0, 0] = [30, 60, 90]
    np.testing.assert_allclose(imp.ist_tile(f, 1, 0.0)[:, 0, 0], [60 / 255, 60 / 255], rtol=1e-6)


def test_ist_equals_the_definition_over_all_shifts():
    rng = np.random.default_rng(1)
    x = rng.integers(0, 256, (60, 2, 3, 3), dtype=np.uint8)
    got = imp.ist_tile(x, shift=25, alpha=0.1)
    xf = x.astype(np.float32) / 255
    ref = np.zeros(x.shape[:3], np.float32)
    for t in range(60):
        best = np.zeros(x.shape[1:], np.float32)
        for s in range(-25, 26):
            if s and 0 <= t + s < 60:
                best = np.maximum(best, np.abs(xf[t] - xf[t + s]))
        ref[t] = np.maximum(best.mean(-1), 0.1)
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("radius", [1, 2, 7, 25])
def test_sliding_max_min_matches_brute_force(radius):
    x = np.random.default_rng(radius).integers(0, 256, (41, 4), dtype=np.uint8)
    mx, mn = imp.sliding_max_min(x, radius)
    for t in range(41):
        win = x[max(0, t - radius): t + radius + 1]
        np.testing.assert_array_equal(mx[t], win.max(0))
        np.testing.assert_array_equal(mn[t], win.min(0))


def test_block_sum():
    w = np.arange(15, dtype=np.float32).reshape(1, 3, 5)
    np.testing.assert_array_equal(imp.block_sum(w, 2)[0], [[0 + 1 + 5 + 6, 2 + 3 + 7 + 8, 4 + 9],
                                                           [10 + 11, 12 + 13, 14]])


# ------------------------------------------------------------------------------------------------ caches
def two_cameras(t: int = 6, h: int = 6, w: int = 8, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    clips = []
    for _ in range(2):
        base = rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8).repeat(t, 0)
        base[:, 1:3, 2:5] = rng.integers(0, 256, (t, 2, 3, 3), dtype=np.uint8)  # a moving patch
        clips.append(base)
    return clips


def test_weights_cached_beside_frames_and_reused(tmp_path, monkeypatch):
    clips = two_cameras()
    src = synthetic_source(tmp_path, clips)
    s = sampler(src, isg_gamma_stage1=0.02, isg_gamma_stage2=0.05)
    s.prepare()
    derived = sorted(p.name for p in (tmp_path / "cache" / "derived").glob("*.npy"))
    # per camera: median, two ISG (two gammas), IST, and the row sums of each weight kind
    assert len(derived) == 2 * 7 and all(n.startswith(("cam00-", "cam01-")) for n in derived)
    isg = s.stages[1][0].weights(1)
    med = np.asarray(s.source.cameras[1].array()).copy()
    med.partition((6 - 1) // 2, axis=0)
    np.testing.assert_allclose(isg[4], imp.isg_frame(clips[1][4], med[(6 - 1) // 2], 0.05), rtol=1e-5, atol=2e-6)

    import types

    recompute = lambda *a, **k: (_ for _ in ()).throw(AssertionError("recomputed"))  # noqa: E731
    for name in ("isg_frame", "ist_tile", "temporal_median"):  # the NumPy twins and the compiled kernels
        monkeypatch.setattr(imp, name, recompute)
    monkeypatch.setattr(imp, "_kernels", lambda: types.SimpleNamespace(
        temporal_median_u8=recompute, isg_weights=recompute, ist_weights=recompute))
    again = sampler(reopened(src), isg_gamma_stage1=0.02, isg_gamma_stage2=0.05)
    again.prepare()
    np.testing.assert_array_equal(again.stages[1][0].weights(1), isg)
    with pytest.raises(AssertionError, match="recomputed"):  # a new gamma is a new cache entry
        sampler(reopened(src), isg_gamma_stage2=0.07).prepare()


def test_construction_computes_nothing(tmp_path, monkeypatch):
    """Evaluation builds the datamanager (and so the sampler) too: weights wait for the first batch."""
    monkeypatch.setattr(imp, "build_table", lambda *a, **k: (_ for _ in ()).throw(AssertionError("computed")))
    s = sampler(synthetic_source(tmp_path, two_cameras()))
    assert "IST alpha 0.2" in s.describe()
    with pytest.raises(AssertionError, match="computed"):
        s.sample(8, 0, torch.Generator())


# ------------------------------------------------------------------------------------------------ sampler
def expected_pixel_probs(table: imp.WeightTable, mask: np.ndarray | None = None) -> np.ndarray:
    w = np.concatenate([table.weights(c) for c in range(len(table.row_cum))])  # (C*T, H, W)
    if mask is not None:
        w = w * mask[:, None, None]
    return (w / w.sum()).reshape(-1)


def chi_square_ok(counts: np.ndarray, probs: np.ndarray) -> bool:
    n = counts.sum()
    keep = probs > 0
    exp = probs[keep] * n
    stat = float(((counts[keep] - exp) ** 2 / exp).sum())
    dof = int(keep.sum()) - 1
    return stat < dof + 6 * np.sqrt(2 * dof)


@pytest.mark.parametrize("stage_step", [0, 300, 900])
def test_sampled_pixels_follow_the_stage_distribution(tmp_path, stage_step):
    src = synthetic_source(tmp_path, two_cameras())
    s = sampler(src, keyframe_every=3)
    n = 400_000
    idx = s.sample(n, stage_step, torch.Generator().manual_seed(1)).numpy()
    stage = s.stage(stage_step)
    table, mask = s.stages[stage]
    probs = expected_pixel_probs(table, mask)
    counts = np.bincount(idx, minlength=len(probs))
    assert counts[probs == 0].sum() == 0  # zero-weight pixels (static ones under ISG, non-keyframes) never drawn
    assert chi_square_ok(counts, probs)
    if stage == 0:
        frames = np.unique(idx // (6 * 8)) % 6
        assert set(frames.tolist()) <= {0, 3}


@pytest.mark.parametrize("stage_step", [0, 300])
def test_uniform_fraction_mixes_a_uniform_floor_into_the_weights(tmp_path, stage_step):
    src = synthetic_source(tmp_path, two_cameras())
    f, n = 0.3, 400_000
    s = sampler(src, keyframe_every=3, uniform_fraction=f)
    idx = s.sample(n, stage_step, torch.Generator().manual_seed(4)).numpy()
    assert len(idx) == n
    table, mask = s.stages[s.stage(stage_step)]
    frames = np.ones(2 * 6) if mask is None else mask.astype(np.float64)  # stage 1: keyframes only
    uniform = np.repeat(frames / frames.sum() / (6 * 8), 6 * 8)
    probs = (1 - f) * expected_pixel_probs(table, mask) + f * uniform
    counts = np.bincount(idx, minlength=len(probs))
    assert counts[probs == 0].sum() == 0  # still no non-keyframe in stage 1
    assert chi_square_ok(counts, probs)
    # ISG leaves the pixels that never leave the median undrawn; the floor reaches them in the share f
    undrawn = expected_pixel_probs(table, mask) == 0
    assert counts[undrawn & (probs > 0)].sum() / n == pytest.approx(f * uniform[undrawn].sum(), rel=0.05)
    # f = 0 is the sampler without the option, draw for draw
    a = sampler(src, keyframe_every=3).sample(1000, stage_step, torch.Generator().manual_seed(5))
    b = sampler(src, keyframe_every=3, uniform_fraction=0.0).sample(1000, stage_step, torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_block_sampling_draws_uniformly_inside_blocks(tmp_path):
    clips = two_cameras(h=6, w=7)  # a partial block column at the right edge
    s = sampler(synthetic_source(tmp_path, clips), weight_block=2)
    idx = s.sample(300_000, 900, torch.Generator().manual_seed(2)).numpy()
    counts = np.bincount(idx, minlength=2 * 6 * 6 * 7).reshape(12, 6, 7)
    # expected: the block's total weight spread evenly over the pixels the block holds
    full = [imp.ist_tile(c, 25, 0.2) for c in clips]
    w = np.concatenate(full)
    probs = np.zeros_like(w, dtype=np.float64)
    for r in range(0, 6, 2):
        for c in range(0, 7, 2):
            blk = w[:, r:r + 2, c:c + 2]
            probs[:, r:r + 2, c:c + 2] = blk.sum(axis=(1, 2), keepdims=True) / blk[0].size
    probs /= probs.sum()
    assert chi_square_ok(counts.reshape(-1), probs.reshape(-1))


def test_stage_boundaries_scale_with_max_steps(tmp_path):
    s = sampler(synthetic_source(tmp_path, two_cameras()), max_steps=2000)
    assert s.boundaries == (200, 1200)
    assert [s.stage(k) for k in (0, 199, 200, 1199, 1200, 1999)] == [0, 0, 1, 1, 2, 2]
    s = sampler(synthetic_source(tmp_path, two_cameras()), max_steps=100_000)
    assert s.boundaries == (10_000, 60_000)  # DaReNeRF: 10k / 50k / 40k


def test_ist_warmup_comes_before_the_isg_stages_which_share_the_rest(tmp_path):
    src = synthetic_source(tmp_path, two_cameras())
    s = sampler(src, max_steps=2000, ist_warmup=0.2)
    assert (s.warmup_end, s.boundaries) == (400, (560, 1360))  # 400 + 0.1 / 0.6 of the remaining 1600
    assert [s.stage(k) for k in (0, 399, 400, 559, 560, 1359, 1360, 1999)] == [2, 2, 0, 0, 1, 1, 2, 2]
    # the warm-up draws by the IST table, draw for draw as the IST stage does
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    assert torch.equal(s.sample(500, 10, g()), s.sample(500, 1500, g()))
    assert s.describe().startswith("hierarchical: IST alpha 0.2 (+-25 frames) steps 0-399, ISG gamma 0.02 on "
                                   "keyframes (every 30) steps 400-559, ISG gamma 0.02 steps 560-1359, IST alpha")
    with pytest.raises(ConfigError, match="ist-warmup"):
        sampler(src, ist_warmup=1.0)


def test_description_names_each_stage_a_run_reaches(tmp_path):
    s = sampler(synthetic_source(tmp_path, two_cameras()), max_steps=2000)
    text = s.describe()
    assert "keyframes (every" in text and "steps 0-199," in text
    assert "steps 200-1199," in text and "frames) steps 1200-1999;" in text
    short = sampler(synthetic_source(tmp_path, two_cameras()), max_steps=2)  # boundaries (0, 1): stage 1 empty
    assert short.boundaries == (0, 1)
    text = short.describe()
    assert "keyframes" not in text and "--" not in text
    assert text.startswith("hierarchical: ISG gamma 0.02 steps 0-0, IST alpha")
    # data without per-camera depth bounds (a parser that gives none): no spacing, so the stage fractions hold
    assert s.spacing is None and not s.wide_rig
    assert s.reason().startswith("no per-camera depth bounds")


def test_static_clip_falls_back_to_uniform_under_isg(tmp_path):
    still = np.full((4, 4, 6, 3), 77, np.uint8)
    s = sampler(synthetic_source(tmp_path, [still]), keyframe_every=2)
    idx = s.sample(20_000, 500, torch.Generator().manual_seed(0)).numpy()
    counts = np.bincount(idx, minlength=4 * 24)
    assert chi_square_ok(counts, np.full(4 * 24, 1 / (4 * 24)))
    assert set((s.sample(1000, 0, torch.Generator()).numpy() // 24).tolist()) <= {0, 2}


def test_invalid_configs_and_non_video_data(tmp_path):
    src = synthetic_source(tmp_path, two_cameras())
    with pytest.raises(ConfigError, match="stage-fractions"):
        sampler(src, stage_fractions=(0.5, 0.5, 0.5))
    with pytest.raises(ConfigError, match="ist-alpha"):
        sampler(src, ist_alpha=2.0)
    with pytest.raises(ConfigError, match="uniform-fraction"):
        sampler(src, uniform_fraction=1.5)
    from darenerf_plugin.data.images import ArraySource

    with pytest.raises(ConfigError, match="multi-view video"):
        imp.HierarchicalSamplerConfig().setup(data=FakeData(ArraySource(np.zeros((2, 4, 4, 3), np.uint8))),
                                              context=SamplerContext(10))


def test_registered_as_hierarchical_and_used_by_the_plenoptic_presets():
    from darenerf_plugin import registry
    from darenerf_plugin.data.scene import SceneInfo
    from darenerf_plugin.method_configs.baselines import hexplane_config

    assert registry.component_class("samplers/hierarchical") is imp.HierarchicalSamplerConfig
    scene = SceneInfo(family="plenoptic", dynamic=True, forward_facing=True, has_alpha=False, num_times=300,
                      image_hw=(1014, 1352), num_train_images=18 * 300,
                      scene_box=((-2.5, -2.0, -1.0), (2.5, 2.0, 1.0)), near=0.0, far=1.0)
    for preset in ("paper", "quick"):
        cfg = hexplane_config(preset, scene)
        assert isinstance(cfg.datamanager.sampler, imp.HierarchicalSamplerConfig), preset
    paper = hexplane_config("paper", scene).datamanager.sampler
    assert (paper.stage_fractions, paper.isg_gamma_stage1, paper.isg_gamma_stage2, paper.ist_alpha) == \
        ((0.1, 0.5, 0.4), 0.02, 0.02, 0.2)


def test_bisect_right_matches_searchsorted():
    rng = np.random.default_rng(3)
    cum = np.cumsum(rng.random((50, 37)) * (rng.random((50, 37)) > 0.3), axis=1)  # with zero-weight steps
    target = rng.random(50) * cum[:, -1]
    rows = np.arange(50)
    got = imp.bisect_right(lambda i: cum[rows, i], target, 37)
    expected = [min(np.searchsorted(c, v, side="right"), 36) for c, v in zip(cum, target)]
    np.testing.assert_array_equal(got, expected)


# ------------------------------------------------------------------------------------------------ compiled kernels
def _clip(seed: int = 3, t: int = 37, h: int = 9, w: int = 11) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 256, (t, h, w, 3), dtype=np.uint8)
    x[:, 2:5, 3:7] = x[:1, 2:5, 3:7]  # a still patch: ISG 0 there, IST at its floor
    return x


@pytest.mark.parametrize("block", [1, 2])
def test_compiled_weights_equal_the_numpy_twins(block, monkeypatch):
    from darenerf_plugin.kernels import native

    if native.load() is None:
        pytest.skip("no C++ toolchain: the NumPy twins are the only path")
    x = _clip()
    budget = 9 * 11 * 3 * 5  # tiny tiles: chunk and halo boundaries inside the clip
    med = imp.median_image(x, budget)
    isg = np.concatenate(list(imp._isg_frames(x, med, 0.02, block, budget)))
    ist = np.concatenate(list(imp._ist_frames(x, 4, 0.2, block, budget)))
    monkeypatch.setattr(imp, "_kernels", lambda: None)
    np.testing.assert_array_equal(med, imp.temporal_median(x, budget))
    np.testing.assert_array_equal(isg, np.concatenate(list(imp._isg_frames(x, med, 0.02, block, budget))))
    np.testing.assert_array_equal(ist, np.concatenate(list(imp._ist_frames(x, 4, 0.2, block, budget))))
    # and the twins are the formulas: frame 5's IST by brute force over the clipped +-4 window
    t = 5
    diff = np.max([np.abs(x[t].astype(int) - x[s].astype(int)) for s in range(1, 10)], axis=0)
    brute = np.maximum(diff.mean(-1) / 255.0, 0.2)
    if block == 1:  # stored as running sums along rows
        np.testing.assert_allclose(np.diff(ist[t], axis=-1, prepend=0.0), brute, atol=1e-5)


def test_compiled_median_of_an_even_clip_is_the_lower_median():
    from darenerf_plugin.kernels import native

    if native.load() is None:
        pytest.skip("no C++ toolchain")
    x = _clip(t=8)
    np.testing.assert_array_equal(imp.median_image(x, 1 << 20), np.sort(x, axis=0)[3])


def test_weight_progress_reports_time_left():
    import io

    out = io.StringIO()
    p = imp.WeightProgress("ISG (gamma 0.02)", total=4, every=0.0, stream=out)
    p.t0 -= 30.0  # as if the first camera took 30 s
    p.step()
    line = out.getvalue().strip()
    assert line.startswith("[darenerf] importance weights ISG (gamma 0.02): camera 1/4, 30 s")
    left = float(line.split("about ")[1].split(" min")[0])
    assert 1.4 <= left <= 1.6  # 3 cameras at 30 s each
