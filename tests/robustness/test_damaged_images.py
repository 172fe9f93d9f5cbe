"""A PNG whose compressed pixel data is damaged (header and size intact) is refused with the file's name, never
decoded to a half-filled image: Pillow reads a PNG's EXIF block by decoding the image, so an error swallowed
there must not leave a partial decode for the pixels."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from darenerf_plugin.data.image_files import read_image
from darenerf_plugin.errors import DataError


def _png(path: Path) -> np.ndarray:
    rgb = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    rgb[:, :32] = 200  # a compressible half, so that the damage lands in the middle of the stream
    Image.fromarray(rgb).save(path)
    return rgb


def test_an_intact_png_reads_back_exactly(tmp_path):
    rgb = _png(tmp_path / "ok.png")
    np.testing.assert_array_equal(read_image(tmp_path / "ok.png", "frames[0]"), rgb)


def test_damaged_pixel_data_is_a_one_line_error_naming_the_file(tmp_path):
    path = tmp_path / "bad.png"
    _png(path)
    data = bytearray(path.read_bytes())
    start = data.find(b"IDAT") + 200
    for k in range(start, start + 50):
        data[k] ^= 0x55
    path.write_bytes(bytes(data))
    with pytest.raises(OSError):  # Pillow itself refuses it
        Image.open(path).load()
    with pytest.raises(DataError, match=r"bad\.png.*frames\[3\].*cannot decode image") as info:
        read_image(path, "frames[3]")
    assert "\n" not in str(info.value)


def test_a_directory_in_place_of_an_image_is_named_as_one(tmp_path, static_scene):
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(DataError, match=r"dir\.png \[frames\[0\]\]: is a directory, not an image file"):
        read_image(tmp_path / "dir.png", "frames[0]")
    from darenerf_plugin.data_parsers.blender import BlenderDataParserConfig

    image = static_scene / "train" / "r_1.png"
    image.unlink()
    image.mkdir()
    with pytest.raises(DataError, match=r"r_1\.png \[transforms_train\.json frames\[1\]\.file_path\]: is a "
                                        r"directory, not an image file"):
        BlenderDataParserConfig(data=static_scene).setup().get_outputs("train")
