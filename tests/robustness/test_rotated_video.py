"""A camera video with a display rotation (what phones write) is refused with the file's name, as an image with an
EXIF orientation is: FFmpeg extracts such frames rotated (so COLMAP saw them rotated) while the decoder here reads
the stored pixels. An untagged video of the same pixels is read."""

from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.data.video_cache import probe_video
from darenerf_plugin.errors import DataError


def _video(path: Path, rotation: float | None) -> None:
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=30)
        stream.width, stream.height, stream.pix_fmt = 32, 24, "yuv420p"
        if rotation is not None:
            stream.set_display_rotation(rotation)
        for t in range(4):
            frame = av.VideoFrame.from_ndarray(np.full((24, 32, 3), 40 * t, np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def test_an_untagged_video_is_probed(tmp_path):
    _video(tmp_path / "cam00.mp4", None)
    info = probe_video(tmp_path / "cam00.mp4")
    assert (info.frames, info.width, info.height) == (4, 32, 24)


@pytest.mark.parametrize("rotation", [90.0, -90.0, 180.0])
def test_a_rotated_video_is_a_one_line_error_naming_it(tmp_path, rotation):
    _video(tmp_path / "cam01.mp4", rotation)
    with pytest.raises(DataError, match=rf"cam01\.mp4 \[video\]: display rotation -?{abs(rotation):g} degrees") as info:
        probe_video(tmp_path / "cam01.mp4")
    assert "\n" not in str(info.value)
