"""benchmarks/make_video_rig.py writes the rig's poses as the shared Plenoptic scenes hold them: LLFF rows whose
rotation columns are [down, right, backwards] of Blender's camera, then [H, W, focal] and the near / far depths."""

import numpy as np

from darenerf_plugin.data.poses import parse_poses_bounds


def test_blender_camera_becomes_the_llff_row_of_the_shared_studio_rig(load_benchmark):
    bench = load_benchmark("make_video_rig")
    # the studio rig's cam00: Blender matrix_world (gt_cameras.json) and its row of poses_bounds.npy
    c2w = [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0889320, -0.9960377, -3.6], [0.0, 0.9960377, 0.0889320, 0.05],
           [0.0, 0.0, 0.0, 1.0]]
    cameras = {"width": 128, "height": 96, "cameras": [{"c2w": c2w, "focal": 124.4444, "near_far": [2.297, 6.6549]}]}
    row = bench.llff_rows(cameras)
    expected = [0, 1, 0, 0, 96, -0.0889320, 0, -0.9960377, -3.6, 128, -0.9960377, 0, 0.0889320, 0.05, 124.4444,
                2.297, 6.6549]
    np.testing.assert_allclose(row, [expected], atol=1e-7)
    back, hwf, bounds = parse_poses_bounds(row)
    np.testing.assert_allclose(back[0], np.asarray(c2w)[:3], atol=1e-12)
    assert hwf[0].tolist() == [96, 128, 124.4444] and bounds[0].tolist() == [2.297, 6.6549]
