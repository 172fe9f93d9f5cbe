"""Damaged COLMAP model files: a count or length field that does not fit the binary file is refused before pycolmap
reads it (pycolmap would allocate gigabytes for it), and a malformed line of a text model is named by file, line
and column; each is one line naming the file and the field at the CLI, with exit status 2."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.data.colmap import read_colmap_model
from darenerf_plugin.data.colmap_files import camera_param_counts, check_binary_model
from darenerf_plugin.errors import DataError

from .conftest import MICRO, assert_one_line_error, tree

pycolmap = pytest.importorskip("pycolmap")


def _scene(root: Path, text: bool = False) -> Path:
    """A 10-image LLFF folder with a COLMAP model (4.x layout: rigs and frames too) written by pycolmap."""
    from tests.data_parsers.test_llff import make_rig, write_colmap, write_images

    c2w, pts = make_rig()
    names = [f"img{i:03d}.png" for i in range(len(c2w))]
    write_images(root / "images", names)
    write_colmap(root / "sparse" / "0", c2w, pts, names, text=text)
    return root


@pytest.fixture
def model(tmp_path) -> Path:
    return _scene(tmp_path / "scene") / "sparse" / "0"


@pytest.fixture
def text_model(tmp_path) -> Path:
    return _scene(tmp_path / "scene", text=True) / "sparse" / "0"


def _u64(path: Path, offset: int) -> int:
    return struct.unpack_from("<Q", path.read_bytes(), offset)[0]


def _poke(path: Path, offset: int, fmt: str, value: int) -> None:
    data = bytearray(path.read_bytes())
    struct.pack_into(fmt, data, offset, value)
    path.write_bytes(bytes(data))


def _error(model_dir: Path) -> str:
    with pytest.raises(DataError) as exc:
        read_colmap_model(model_dir)
    return str(exc.value)


# ------------------------------------------------------------------------------------------------ binary models
def test_valid_binary_models_pass_the_walk(model):
    check_binary_model(model)
    # COLMAP ignores bytes after the last record; so does the walk
    with open(model / "points3D.bin", "ab") as f:
        f.write(b"\0" * 5)
    assert len(read_colmap_model(model).names) == 10


def test_shared_model_passes_the_walk(shared_data):
    model = read_colmap_model(shared_data / "llff" / "shelf" / "sparse" / "0")
    assert len(model.names) == 24 and len(model.points) > 1000


def _walk_error(model_dir: Path) -> str:
    """The walk alone, for damage that pycolmap itself would take minutes and gigabytes to refuse (so that a
    regression fails here instead of exhausting the machine)."""
    with pytest.raises(DataError) as exc:
        check_binary_model(model_dir)
    return str(exc.value)


def test_garbage_point_count_is_named_with_the_bytes_it_needs(model):
    path = model / "points3D.bin"
    size = path.stat().st_size
    _poke(path, 0, "<Q", 2**63 - 1)
    assert _walk_error(model) == (f"{path} [num_points3D]: 9223372036854775807 points need at least "
                                  f"{8 + (2**63 - 1) * 51} bytes, the file has {size}")


def test_random_bytes_as_points_file(model):
    """The study's case: 5000 random bytes as points3D.bin (pycolmap: 17 GB and 93 s, then std::bad_alloc)."""
    rng = np.random.default_rng(0)
    garbage = rng.integers(0, 256, 5000, dtype=np.uint8).tobytes()
    (model / "points3D.bin").write_bytes(garbage)
    count = struct.unpack_from("<Q", garbage)[0]
    assert _walk_error(model) == (f"{model / 'points3D.bin'} [num_points3D]: {count} points need at least "
                                  f"{8 + count * 51} bytes, the file has 5000")


@pytest.mark.parametrize(("stem", "field", "noun", "min_record"), [
    ("cameras", "num_cameras", "cameras", 24 + 8 * min(camera_param_counts().values())),
    ("images", "num_images", "images", 64 + 1 + 8),
    ("rigs", "num_rigs", "rigs", 8),
    ("frames", "num_frames", "frames", 68),
])
def test_garbage_record_counts_of_every_file(model, stem, field, noun, min_record):
    path = model / f"{stem}.bin"
    size = path.stat().st_size
    _poke(path, 0, "<Q", 10**6)
    assert _error(model) == (f"{path} [{field}]: 1000000 {noun} need at least {8 + 10**6 * min_record} bytes, "
                             f"the file has {size}")


def test_garbage_track_length_of_a_later_point(model):
    """The walk follows every record: the second point's track length is found after the first's track."""
    path = model / "points3D.bin"
    first = _u64(path, 8 + 43)
    second = 8 + 51 + 8 * first
    _poke(path, second + 43, "<Q", 10**6)
    remain = path.stat().st_size - (second + 51)
    assert _error(model) == (f"{path} [points3D[1].track_length]: 1000000 track elements need 8000000 bytes, "
                             f"{remain} remain in the file")


def test_garbage_2d_point_count_of_an_image(model):
    path = model / "images.bin"
    name_end = path.read_bytes().index(b"\0", 8 + 64)
    _poke(path, name_end + 1, "<Q", 10**6)
    remain = path.stat().st_size - (name_end + 9)
    assert _error(model) == (f"{path} [images[0].num_points2D]: 1000000 2D points need 24000000 bytes, "
                             f"{remain} remain in the file")


def test_unknown_camera_model_id_and_a_truncated_file(model):
    cameras = model / "cameras.bin"
    _poke(cameras, 8 + 4, "<i", 99)
    assert _error(model) == f"{cameras} [cameras[0].model_id]: unknown camera model id 99"
    cameras.write_bytes(b"\x01\x02\x03")
    assert _error(model) == f"{cameras} [num_cameras]: file of 3 bytes is too short for its 8-byte record count"


def test_garbage_sensor_count_of_a_rig(model):
    path = model / "rigs.bin"
    _poke(path, 8 + 4, "<I", 2**32 - 1)
    size = path.stat().st_size
    assert _error(model) == (f"{path} [rigs[0].num_sensors]: {2**32 - 2} sensors need {(2**32 - 2) * 9} bytes, "
                             f"{size - 24} remain in the file")


def test_damaged_model_file_at_the_cli(model, tmp_path, cli):
    path = model / "images.bin"
    _poke(path, path.read_bytes().index(b"\0", 8 + 64) + 1, "<Q", 10**6)
    out = tmp_path / "run"
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", model.parents[1], "--output-dir", out, *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{path} [images[0].num_points2D]: 1000000 2D points need "
                                                       "24000000 bytes")
    assert tree(out) == []


def _refusal_is_named(work: Path, ext: str, edit: object) -> bool:
    """Whether pycolmap refuses the model in ``work``; when it does, the diagnosis must name a file of it."""
    from darenerf_plugin.data.colmap import diagnose_refusal, model_files

    try:
        (pycolmap.Reconstruction().read_binary if ext == "bin" else pycolmap.Reconstruction().read_text)(str(work))
        return False
    except Exception:  # noqa: BLE001 - any refusal
        pass
    found = diagnose_refusal(work, *model_files(work))
    assert found is not None and str(found).startswith(str(work / "")), edit
    return True


def _frame_offset(model: Path, k: int) -> int:
    """Byte offset of frame k's record in frames.bin (the records are 68 bytes plus 16 per data id)."""
    buf, off = (model / "frames.bin").read_bytes(), 8
    for _ in range(k):
        off += 68 + 16 * struct.unpack_from("<I", buf, off + 64)[0]
    return off


def _image_offset(model: Path, k: int) -> int:
    buf, off = (model / "images.bin").read_bytes(), 8
    for _ in range(k):
        off = buf.index(b"\0", off + 64) + 1
        off += 8 + 24 * struct.unpack_from("<Q", buf, off)[0]
    return off


@pytest.mark.parametrize(("stem", "damage", "where", "problem"), [
    ("frames", lambda m: _poke(m / "frames.bin", _frame_offset(m, 2) + 4, "<I", 7),
     "frames[2].rig_id", "rig 7 is not in rigs.bin"),
    ("frames", lambda m: _poke(m / "frames.bin", _frame_offset(m, 1) + 68 + 4, "<I", 5),
     "frames[1].data_ids", "sensor (CAMERA, 5) is not one of rig 1's in rigs.bin"),
    ("frames", lambda m: _poke(m / "frames.bin", _frame_offset(m, 3) + 68 + 8, "<Q", 1),
     "frames[3].data_ids", "image 1 is in frame 1 too"),
    ("frames", lambda m: _poke(m / "frames.bin", _frame_offset(m, 0), "<I", 2),
     "frames[1].frame_id", "frame 2 is listed twice"),
    ("images", lambda m: _poke(m / "images.bin", _image_offset(m, 4) + 60, "<I", 9),
     "images[4].camera_id", "camera 9 is not in cameras.bin"),
    ("rigs", lambda m: _poke(m / "rigs.bin", 8 + 8, "<i", 3),
     "rigs[0].ref_sensor_type", "unknown sensor type 3 (expected 0 = CAMERA or 1 = IMU)"),
    ("points3D", lambda m: _poke(m / "points3D.bin", 8 + 51, "<I", 77),
     "points3D[0].track", "image 77 is not in images.bin"),
])
def test_damaged_id_field_of_a_binary_model_is_named_by_record_and_field(model, stem, damage, where, problem):
    """The walk passes these (every count and length fits); pycolmap refuses them naming neither file nor record
    ("Rig with ID 7 does not exist", "Check failed: rig.HasSensor(...)"); the diagnosis names both."""
    damage(model)
    check_binary_model(model)
    assert _error(model) == f"{model / f'{stem}.bin'} [{where}]: {problem}"


def test_every_byte_edit_of_a_binary_model_pycolmap_refuses_is_named(model, tmp_path):
    """Random edits of one byte (a bit flipped, a byte replaced) or of four (a small or huge id written) in each
    binary file: whatever the walk passes and pycolmap refuses, the diagnosis names a file and a record of it."""
    import random
    import shutil

    rng = random.Random(0)
    refused = 0
    for trial in range(150):
        work = tmp_path / f"m{trial}"
        shutil.copytree(model, work)
        path = work / f"{('cameras', 'rigs', 'frames', 'images', 'points3D')[trial % 5]}.bin"
        data = bytearray(path.read_bytes())
        at, op = rng.randrange(8, len(data)), rng.randrange(3)
        if op == 0:
            data[at] ^= 1 << rng.randrange(8)
        elif op == 1:
            data[at] = rng.randrange(256)
        else:
            data[at:at + 4] = struct.pack("<I", rng.choice([0, 1, 2, 99, 2**31]))[:len(data) - at]
        path.write_bytes(bytes(data))
        try:
            check_binary_model(work)
        except DataError:
            continue
        refused += _refusal_is_named(work, "bin", (path.name, at, op))
    assert refused >= 40  # the edits are often refused: the check exercises the diagnosis


# ------------------------------------------------------------------------------------------------ text models
def _line_of(path: Path, start: str) -> int:
    """1-based number of the first line of ``path`` that starts with ``start``."""
    return next(k + 1 for k, line in enumerate(path.read_text().split("\n")) if line.startswith(start))


def _replace_line(path: Path, number: int, line: str) -> None:
    lines = path.read_text().split("\n")
    lines[number - 1] = line
    path.write_text("\n".join(lines))


def test_text_model_reads(text_model):
    assert len(read_colmap_model(text_model).names) == 10


@pytest.mark.parametrize(("stem", "find", "edit", "where", "problem"), [
    ("cameras", "1 PINHOLE", lambda line: line.replace(" 16 ", " abc ", 1), "WIDTH", "'abc' is not an integer"),
    ("cameras", "1 PINHOLE", lambda line: line + " 3.5", "PARAMS", "PINHOLE needs 4 parameters, the line has 5"),
    ("cameras", "1 PINHOLE", lambda line: "1 PINHOLE", None, "2 values, expected at least 4 (CAMERA_ID MODEL WIDTH "
                                                             "HEIGHT)"),
    ("images", "3 ", lambda line: line.replace(" 1 img002.png", " 7 img002.png"), "CAMERA_ID",
     "camera 7 is not in cameras.txt"),
    ("images", "3 ", lambda line: line.split()[0] + " x " + " ".join(line.split()[2:]), "QW",
     "'x' is not a decimal number"),
    ("points3D", "1 ", lambda line: " ".join(line.split()[:2] + ["zz"] + line.split()[3:]), "Y",
     "'zz' is not a decimal number"),
])
def test_malformed_text_line_is_named_by_file_line_and_column(text_model, stem, find, edit, where, problem):
    path = text_model / f"{stem}.txt"
    n = _line_of(path, find)
    _replace_line(path, n, edit(path.read_text().split("\n")[n - 1]))
    field = f"line {n}" + (f", {where}" if where else "")
    assert _error(text_model) == f"{path} [{field}]: {problem}"


def test_malformed_2d_points_line(text_model):
    path = text_model / "images.txt"
    n = _line_of(path, "2 ") + 1  # the 2D points line of image 2
    _replace_line(path, n, "1.5 2.5")
    assert _error(text_model) == f"{path} [line {n}, POINTS2D]: 2 values, not triples (X Y POINT3D_ID)"


def _tokens(path: Path, n: int) -> list[str]:
    return path.read_text().split("\n")[n - 1].split()


def _edit_line(path: Path, n: int, edit) -> None:  # noqa: ANN001 - list -> list
    _replace_line(path, n, " ".join(edit(_tokens(path, n))))


# the fixture's rig line is "1 1 CAMERA 1"; a frame line is FRAME_ID RIG_ID, 7 pose values, NUM_DATA_IDS, then
# (CAMERA 1 IMAGE_ID); each edit is one COLMAP refuses without naming file or line
@pytest.mark.parametrize(("stem", "edit", "where", "problem"), [
    ("rigs", lambda t: ["x", *t[1:]], "RIG_ID", "'x' is not an integer"),
    ("rigs", lambda t: t[:2], "SENSORS", "the line ends within sensor 1 of NUM_SENSORS 1 (SENSOR_TYPE SENSOR_ID) "
                                         "(2 values)"),
    ("rigs", lambda t: ["1", "2", *t[2:]], "SENSORS", "the line ends within sensor 2 of NUM_SENSORS 2 (SENSOR_TYPE "
                                                      "SENSOR_ID HAS_POSE) (4 values)"),
    ("rigs", lambda t: [*t[:2], "CAMRA", t[3]], "REF_SENSOR_TYPE", "unknown sensor type 'CAMRA' (expected CAMERA "
                                                                   "or IMU)"),
    ("rigs", lambda t: [*t[:3], "9"], "SENSORS", "camera 9 is not in cameras.txt"),
    ("rigs", lambda t: ["1", "2", *t[2:], "IMU", "1", "1", "1", "0", "0", "0", "0.1", "x", "0.3"], "TY",
     "'x' is not a decimal number"),
    ("rigs", lambda t: ["1", "2", *t[2:], "CAMERA", "1", "0"], "SENSORS", "sensor (CAMERA, 1) is listed twice"),
    ("frames", lambda t: [*t[:2], "q", *t[3:]], "QW", "'q' is not a decimal number"),
    ("frames", lambda t: [t[0], "5", *t[2:]], "RIG_ID", "rig 5 is not in rigs.txt"),
    ("frames", lambda t: [*t[:9], "2", *t[10:]], "DATA_IDS", "the line ends within data id 2 of NUM_DATA_IDS 2 "
                                                             "(SENSOR_TYPE SENSOR_ID DATA_ID) (13 values)"),
    ("frames", lambda t: [*t[:10], "IMX", *t[11:]], "SENSOR_TYPE", "unknown sensor type 'IMX' (expected CAMERA or "
                                                                   "IMU)"),
    ("frames", lambda t: [*t[:11], "3", t[12]], "DATA_IDS", "sensor (CAMERA, 3) is not one of rig 1's in rigs.txt"),
    ("frames", lambda t: [*t[:12], "2"], "DATA_IDS", "image 2 is in frame 2 too"),
])
def test_malformed_rig_or_frame_line_is_named_by_file_line_and_column(text_model, stem, edit, where, problem):
    path = text_model / f"{stem}.txt"
    # the rig's line, or the last frame's (image 10), so that a clash with an earlier frame is found on this line
    n = _line_of(path, "1 1 CAMERA") if stem == "rigs" else _line_of(path, "10 1 ")
    _edit_line(path, n, edit)
    assert _error(text_model) == f"{path} [line {n}, {where}]: {problem}"


def test_duplicate_frame_rig_and_camera_ids_are_named(text_model):
    frames = text_model / "frames.txt"
    n = _line_of(frames, "2 1 ")
    _edit_line(frames, n, lambda t: ["1", *t[1:]])
    assert _error(text_model) == f"{frames} [line {n}, FRAME_ID]: frame 1 is listed twice"
    cameras = text_model / "cameras.txt"
    line = cameras.read_text().split("\n")[_line_of(cameras, "1 PINHOLE") - 1]
    cameras.write_text(cameras.read_text().rstrip("\n") + f"\n{line}\n")
    assert _error(text_model) == (f"{cameras} [line {_line_of(cameras, '1 PINHOLE') + 1}, CAMERA_ID]: camera 1 is "
                                  "listed twice")


def test_image_in_no_frame_and_a_missing_frames_file(text_model):
    frames = text_model / "frames.txt"
    n = _line_of(frames, "3 1 ")
    _edit_line(frames, n, lambda t: [*t[:9], "0"])
    assert _error(text_model) == f"{frames} [DATA_IDS]: image 3 of images.txt is in no frame"
    frames.unlink()
    assert _error(text_model) == (f"{frames} [frames]: missing (rigs.txt is there: COLMAP's rig layout needs both, "
                                  "its older layout neither)")


def test_rigs_without_frames_in_a_binary_model(model):
    (model / "rigs.bin").unlink()
    assert _error(model) == (f"{model / 'rigs.bin'} [rigs]: missing (frames.bin is there: COLMAP's rig layout needs "
                             "both, its older layout neither)")


def test_track_that_points_at_another_points_2d_point(text_model):
    path = text_model / "points3D.txt"
    n = _line_of(path, "1 ")
    tokens = _tokens(path, n)
    image, index = int(tokens[8]), int(tokens[9])
    _edit_line(path, n, lambda t: [*t[:9], str(index + 1), *t[10:]])
    err = _error(text_model)
    assert err.startswith(f"{path} [line {n}, TRACK]: 2D point {index + 1} of image {image} belongs to point ")
    _edit_line(path, n, lambda t: [*t[:9], "9999", *t[10:]])
    assert _error(text_model).endswith("no index 9999")


def test_every_line_edit_pycolmap_refuses_is_named(text_model, tmp_path):
    """Random one-line edits of each file of the model (a token replaced, inserted, dropped, the line cut or
    doubled): whenever pycolmap refuses the result, the diagnosis names a file and a line or field of it."""
    import random
    import shutil

    rng = random.Random(0)
    pool = ["x", "-1", "0", "1", "2", "99", "CAMERA", "IMU", "INVALID", "nan", "1.5", "1e3"]
    refused = 0
    for trial in range(120):
        work = tmp_path / f"m{trial}"
        shutil.copytree(text_model, work)
        stem = ("cameras", "rigs", "frames", "images", "points3D")[trial % 5]
        path = work / f"{stem}.txt"
        lines = path.read_text().split("\n")
        k = rng.choice([i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")])
        tokens, op = lines[k].split(), rng.randrange(5)
        if op == 0:
            tokens[rng.randrange(len(tokens))] = rng.choice(pool)
        elif op == 1:
            tokens = tokens[:rng.randrange(len(tokens))]
        elif op == 2:
            tokens.insert(rng.randrange(len(tokens) + 1), rng.choice(pool))
        elif op == 3:
            del tokens[rng.randrange(len(tokens))]
        lines[k:k + 1] = [lines[k], lines[k]] if op == 4 else [" ".join(tokens)]
        path.write_text("\n".join(lines))
        refused += _refusal_is_named(work, "txt", (stem, lines[k] if op != 4 else "doubled line"))
    assert refused >= 60  # the edits are mostly refused: the check exercises the diagnosis


def test_malformed_text_line_at_the_cli(text_model, tmp_path, cli):
    path = text_model / "points3D.txt"
    n = _line_of(path, "1 ")
    _replace_line(path, n, "1 0.5")
    out = tmp_path / "run"
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", text_model.parents[1], "--output-dir", out,
                                                 *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{path} [line {n}]: 2 values, expected at least 8 "
                                                       "(POINT3D_ID X Y Z R G B ERROR)")
    assert tree(out) == []
