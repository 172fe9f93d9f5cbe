"""darenerf-process images: every photo is decoded before SfM (a damaged one is named in one line, nothing is
written), errors name the user's folder rather than the work copy a failure removes, and COLMAP's own log (and
its image decoders' messages) stays out of the terminal unless --verbose asks for it."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.cli.process import entrypoint as process

from .conftest import assert_one_line_error, tree

pytest.importorskip("pycolmap")

PROG = "darenerf-process"
# glog's line prefix: severity, date, time (COLMAP's log lines)
COLMAP_LOG = re.compile(r"^[IWEF]\d{8} \d\d:\d\d:\d\d", re.MULTILINE)


def _photos(folder: Path, n: int = 4, size: int = 48, identical: bool = False) -> list[Path]:
    import imageio.v3 as iio

    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    first = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    files = []
    for i in range(n):
        img = first if identical else rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
        files.append(folder / f"im{i}.png")
        iio.imwrite(files[-1], img)
    return files


def _damage_idat(path: Path) -> None:
    """Zero bytes inside the compressed pixel data, leaving the size and the header intact."""
    data = bytearray(path.read_bytes())
    at = data.index(b"IDAT") + 40
    data[at:at + 30] = bytes(30)
    path.write_bytes(bytes(data))


def test_truncated_photo_is_named_before_anything_runs(tmp_path, cli_fd):
    files = _photos(tmp_path / "photos")
    files[2].write_bytes(files[2].read_bytes()[:300])
    code, out, err = cli_fd(process, PROG, ["images", tmp_path / "photos", "--output", tmp_path / "ds",
                                          "--threads", "1"])
    assert_one_line_error(code, err, PROG, f"{files[2]}: cannot decode the image (image file is truncated)")
    assert out == "" and not (tmp_path / "ds").exists()


def test_damaged_photos_are_counted(tmp_path, cli_fd):
    files = _photos(tmp_path / "photos", n=5)
    _damage_idat(files[1])
    files[3].write_bytes(b"not an image")
    (tmp_path / "ds").mkdir()  # an empty output folder is allowed; it stays empty
    code, _, err = cli_fd(process, PROG, ["images", tmp_path / "photos", "--output", tmp_path / "ds",
                                        "--threads", "1"])
    line = assert_one_line_error(code, err, PROG, f"{files[1]}: cannot decode the image (",
                                 "; 1 more cannot be decoded either (im3.png)")
    assert "libpng" not in err and tree(tmp_path / "ds") == [], line


@pytest.mark.parametrize("flags,needle", [
    (["--num-downscales", "-1"], "--num-downscales must be >= 0, got -1"),
    (["--max-image-size", "0"], "--max-image-size must be >= 16, got 0"),
    (["--min-registered", "nan"], "--min-registered must be a finite number, got nan"),
    (["--min-registered", "1.5"], "--min-registered must be in (0, 1], got 1.5"),
    (["--threads", "0"], "--threads must be -1 (all) or a thread count >= 1, got 0"),
])
def test_bad_flags_are_refused_before_the_photos_are_read(flags, needle, tmp_path, cli_fd):
    _photos(tmp_path / "photos")
    code, out, err = cli_fd(process, PROG, ["images", tmp_path / "photos", "--output", tmp_path / "ds", *flags])
    assert_one_line_error(code, err, PROG, needle)
    assert out == "" and not (tmp_path / "ds").exists()


def test_too_few_photos_name_the_input_folder(tmp_path, cli_fd):
    _photos(tmp_path / "one", n=1)
    code, _, err = cli_fd(process, PROG, ["images", tmp_path / "one", "--output", tmp_path / "ds"])
    assert_one_line_error(code, err, PROG, f"{tmp_path / 'one'}: 1 image(s); structure-from-motion needs at least 3")
    assert "colmap" not in err and not (tmp_path / "ds").exists()


def _lines_that_are_not_ours(err: str) -> list[str]:
    """stderr lines other than our stage notices ("  [1/4] ...") and the final error."""
    return [x for x in err.splitlines() if x.strip() and not x.startswith("  ") and not x.startswith(f"{PROG}: ")]


def test_failed_reconstruction_names_the_input_folder_and_keeps_colmap_quiet(tmp_path, cli_fd):
    _photos(tmp_path / "same", n=3, identical=True)  # no baseline: nothing registers
    args = ["images", tmp_path / "same", "--threads", "1", "--camera-model", "PINHOLE"]
    code, out, err = cli_fd(process, PROG, [*args, "--output", tmp_path / "ds"])
    assert code == 2 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"{PROG}: error: {tmp_path / 'same'}: only 0 of 3 images registered"), last
    assert "(--verbose shows COLMAP's log)" in last and "colmap/input" not in err
    assert _lines_that_are_not_ours(err) == [] and not COLMAP_LOG.search(out + err), err
    assert not (tmp_path / "ds").exists()
    # --verbose: COLMAP's log in the terminal, the same error line
    code, out, err = cli_fd(process, PROG, [*args, "--output", tmp_path / "ds2", "--verbose"])
    assert code == 2 and err.strip().splitlines()[-1] == last
    assert COLMAP_LOG.search(err) and "Feature extraction" in err


def test_good_capture_writes_colmap_log_to_a_file(tmp_path, cli_fd, capfd):
    from tests.test_process import write_textured_scene

    write_textured_scene(tmp_path / "photos")
    code, out, err = cli_fd(process, PROG, ["images", tmp_path / "photos", "--output", tmp_path / "ds",
                                            "--threads", "1", "--camera-model", "PINHOLE"])
    assert code == 0, err
    assert re.search(r"^(\d+) of 10 images registered", out, re.MULTILINE), out
    assert _lines_that_are_not_ours(err) == [] and not COLMAP_LOG.search(out + err), err
    log = (tmp_path / "ds" / "colmap" / "sfm" / "colmap.log").read_text()
    assert "Feature extraction" in log and len(COLMAP_LOG.findall(log)) > 10
    # the terminal is handed back: what native code writes now reaches it again
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "after\n"
