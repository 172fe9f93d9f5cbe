"""The video diagnostic's split of the test PSNR into moving and static pixels (benchmarks/diag_video.py)."""

import numpy as np


def test_moving_pixels_against_the_median_golden_case(load_benchmark):
    diag = load_benchmark("diag_video")
    from darenerf_plugin.data.importance import temporal_median

    clip = np.full((5, 2, 3, 3), 128, np.uint8)
    clip[1, 0, 0] = 230                                                    # one frame far from the median 128
    clip[:, 1, 2] = np.array([20, 50, 80, 110, 140], np.uint8)[:, None]    # a ramp: lower median 80
    clip[2, 0, 1, 0] = 133                                                 # 5 / 255 / 3 = 0.0065 < 0.01
    med = temporal_median(clip)
    got = np.stack([diag.moving_pixels(f, med, 0.01) for f in clip])
    expected = np.zeros((5, 2, 3), bool)
    expected[1, 0, 0] = True
    expected[[0, 1, 3, 4], 1, 2] = True  # frame 2 of the ramp equals the median
    np.testing.assert_array_equal(got, expected)
    # a float frame in [0, 1] (a render target) against the uint8 median: the same decision
    assert np.array_equal(np.stack([diag.moving_pixels(f.astype(np.float32) / 255, med, 0.01) for f in clip]),
                          expected)


def test_region_error_psnr_per_region_and_rms_image(load_benchmark):
    diag = load_benchmark("diag_video")
    r = diag.RegionError()
    r.add(np.array([[1e-2, 1e-4], [1e-4, 1e-4]]), np.array([[True, False], [False, False]]))
    r.add(np.array([[1e-2, 1e-4], [1e-4, 1e-4]]), np.array([[True, False], [False, False]]))
    assert r.summary() == {"moving": 20.0, "static": 40.0, "moving_share": 0.25}
    np.testing.assert_allclose(r.rms_image(), [[0.1, 0.01], [0.01, 0.01]])
    still = diag.RegionError()
    still.add(np.full((2, 2), 1e-3), np.zeros((2, 2), bool))
    assert still.summary() == {"moving": None, "static": 30.0, "moving_share": 0.0}


def test_streamed_top_share_equals_the_sorted_share(load_benchmark):
    diag = load_benchmark("diag_video")

    def top_share(frames, k):
        acc = diag.TopShare(k)
        for f in frames:
            acc.add(f)
        return acc.share()

    rng = np.random.default_rng(0)
    frames = [rng.exponential(size=(7, 9)) ** 3 for _ in range(6)]
    flat = np.sort(np.concatenate([f.ravel() for f in frames]))[::-1]
    for k in (1, 5, 20, len(flat)):
        expected = flat[:k].sum() / flat.sum()
        assert abs(top_share(iter(frames), k) - expected) < 1e-6
    # golden case: the two largest of 1..8 hold 15 / 36 of the total
    assert abs(top_share(iter([np.arange(1, 5.0), np.arange(5, 9.0)]), 2) - 15 / 36) < 1e-7


def test_static_depth_spread_golden_case(load_benchmark):
    diag = load_benchmark("diag_video")
    depths = [np.array([[2.0, 5.0], [3.0, 9.0]]), np.array([[4.0, 1.0], [3.0, 9.0]])]
    moving = np.array([[False, True], [False, False]])  # the pixel at (0, 1) moves: left out
    # static pixels' stds over the two frames: 1, 0, 0 -> mean 1/3; their depths 2, 4, 3, 3, 9, 9 -> median 3.5
    assert diag.static_depth_spread(depths, moving) == {"mean": 0.3333, "median_depth": 3.5, "pixels": 3,
                                                        "frames": 2}
    assert diag.static_depth_spread(depths[:1], moving) is None
    assert diag.static_depth_spread(depths, np.ones((2, 2), bool)) is None
