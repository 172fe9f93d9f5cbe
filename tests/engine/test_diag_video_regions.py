"""The video diagnostic's split of the test PSNR into moving and static pixels (benchmarks/diag_video.py)."""

import numpy as np


def test_lower_median_in_row_tiles_equals_the_sorted_middle(load_benchmark):
    diag = load_benchmark("diag_video")
    rng = np.random.default_rng(0)
    clip = rng.integers(0, 256, (6, 7, 5, 3), dtype=np.uint8)  # even T: the lower of the two middle values
    med = diag.lower_median(clip, rows=2)  # tiles of 2, 2, 2, 1 rows
    assert med.dtype == np.uint8
    np.testing.assert_array_equal(med, np.sort(clip, axis=0)[2])


def test_moving_pixels_against_the_median_golden_case(load_benchmark):
    diag = load_benchmark("diag_video")
    clip = np.full((5, 2, 3, 3), 0.5, np.float32)
    clip[1, 0, 0] = 0.9                                                    # one frame far from the median 0.5
    clip[:, 1, 2] = np.array([0.1, 0.2, 0.3, 0.4, 0.5])[:, None]           # a ramp: lower median 0.3
    clip[2, 0, 1, 0] = 0.52                                                # 0.02 / 3 = 0.0067 < 0.01
    med = diag.lower_median(clip)
    got = np.stack([diag.moving_pixels(f, med, 0.01) for f in clip])
    expected = np.zeros((5, 2, 3), bool)
    expected[1, 0, 0] = True
    expected[[0, 1, 3, 4], 1, 2] = True  # frame 2 of the ramp equals the median
    np.testing.assert_array_equal(got, expected)
    # uint8 frames are read as value / 255, the same decision
    u8 = np.round(clip * 255).astype(np.uint8)
    med8 = diag.lower_median(u8)
    assert np.array_equal(np.stack([diag.moving_pixels(f, med8, 0.01) for f in u8]), expected)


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
