"""The video diagnostic's split of the test PSNR into moving and static pixels (benchmarks/diag_video.py)."""

import math

import torch


def test_moving_mask_marks_pixels_away_from_the_temporal_median(load_benchmark):
    diag = load_benchmark("diag_video")
    clip = torch.full((5, 2, 3, 3), 0.5)
    clip[1, 0, 0] = 0.9          # one frame of one pixel far from the median 0.5
    clip[:, 1, 2] = torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5])[:, None]  # a ramp: lower median 0.3
    clip[2, 0, 1, 0] = 0.52      # 0.02 on one channel = 0.0067 mean over RGB: under the threshold
    m = diag.moving_mask(clip, 0.01)
    expected = torch.zeros(5, 2, 3, dtype=torch.bool)
    expected[1, 0, 0] = True
    expected[[0, 1, 3, 4], 1, 2] = True  # |0.1-0.3|, |0.2-0.3|, |0.4-0.3|, |0.5-0.3|; frame 2 equals the median
    assert torch.equal(m, expected)


def test_region_psnr_of_each_region_from_its_own_pixels(load_benchmark):
    diag = load_benchmark("diag_video")
    sq = torch.tensor([[1e-2, 1e-4], [1e-4, 1e-4]])
    mask = torch.tensor([[True, False], [False, False]])
    r = diag.region_psnr(sq, mask)
    assert r == {"moving": 20.0, "static": 40.0, "moving_share": 0.25}
    r = diag.region_psnr(sq, torch.zeros(2, 2, dtype=torch.bool))
    assert r["moving"] is None and math.isclose(r["static"], round(-10 * math.log10(sq.mean().item()), 2))
