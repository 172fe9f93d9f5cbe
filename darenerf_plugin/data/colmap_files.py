"""Checks of a COLMAP model's files that pycolmap does not make, each a DataError naming the file and the field.

Binary files are walked record by record before pycolmap sees them: COLMAP trusts every count and length field
(number of cameras, images, points, 2D points per image, track length, sensors per rig, data ids per frame) and
keeps reading past the end of the file, so one damaged field makes it allocate gigabytes for minutes before it
fails with ``std::bad_alloc``. The walk reads only the fixed-size headers and skips the payloads, so it costs
about half a second per million points.

Text files cannot make COLMAP allocate more than the file holds, so they are left to pycolmap; when it refuses
one, :func:`diagnose_text_model` finds the line at fault (pycolmap's own message names neither file nor line).

The layouts (little-endian, no padding) follow COLMAP's ``reconstruction_io_binary.cc`` / ``_text.cc``.
"""

from __future__ import annotations

import functools
import mmap
import re
import struct
from pathlib import Path

from darenerf_plugin.errors import DataError

_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_U64 = struct.Struct("<Q")

# fixed part of each record: rig (rig_id u32, num_sensors u32); camera (camera_id u32, model_id i32, width u64,
# height u64); frame (frame_id u32, rig_id u32, 7 doubles rig_from_world, num_data_ids u32); image (image_id u32,
# 7 doubles cam_from_world, camera_id u32, then the name); point (point3D_id u64, 3 doubles xyz, 3 u8 rgb,
# double error, track_length u64)
_RIG, _CAMERA, _FRAME, _IMAGE, _POINT = 8, 24, 68, 64, 51
_REF_SENSOR, _SENSOR, _SENSOR_POSE = 8, 9, 56  # (type i32, id u32); (type, id, has_pose u8); 7 doubles
_DATA_ID, _POINT2D, _TRACK_ELEMENT = 16, 24, 8  # (type i32, id u32, data id u64); (x, y, point3D id); (2 x u32)
_MIN_NAME = 1  # the NUL of an empty name


@functools.lru_cache(maxsize=1)
def camera_param_counts() -> dict[int, int]:
    """COLMAP camera model id -> number of parameters, from the installed pycolmap (the reader that must agree)."""
    import pycolmap

    create = getattr(pycolmap.Camera, "create_from_model_id", None) or pycolmap.Camera.create  # before 3.12
    counts = {}
    for model in pycolmap.CameraModelId.__members__.values():
        if int(model.value) >= 0:
            counts[int(model.value)] = len(create(1, model, 1.0, 1, 1).params)
    return counts


@functools.lru_cache(maxsize=1)
def camera_model_names() -> dict[str, int]:
    """COLMAP camera model name -> number of parameters."""
    import pycolmap

    counts = camera_param_counts()
    return {name: counts[int(m.value)] for name, m in pycolmap.CameraModelId.__members__.items() if int(m.value) >= 0}


# ------------------------------------------------------------------------------------------------ binary files
def _count(buf: mmap.mmap | bytes, path: Path, field: str, noun: str, min_record: int) -> int:
    """The leading uint64 record count, refused when even records of the smallest size would not fit."""
    if len(buf) < 8:
        raise DataError(path, field, f"file of {len(buf)} bytes is too short for its 8-byte record count")
    n = _U64.unpack_from(buf, 0)[0]
    need = 8 + n * min_record
    if need > len(buf):
        raise DataError(path, field, f"{n} {noun} need at least {need} bytes, the file has {len(buf)}")
    return n


def _fits(buf: mmap.mmap | bytes, off: int, size: int, path: Path, field: str, what: str) -> None:
    if off + size > len(buf):
        raise DataError(path, field, f"{what} needs {size} bytes at byte {off}, the file has {len(buf)}")


def _payload(buf: mmap.mmap | bytes, off: int, n: int, item: int, path: Path, field: str, noun: str) -> int:
    """The offset after ``n`` items of ``item`` bytes at ``off``; a length field past the file's end is refused."""
    need = n * item
    if need > len(buf) - off:
        raise DataError(path, field, f"{n} {noun} need {need} bytes, {len(buf) - off} remain in the file")
    return off + need


def walk_rigs(buf: mmap.mmap | bytes, path: Path) -> None:
    off = 8
    for i in range(_count(buf, path, "num_rigs", "rigs", _RIG)):
        _fits(buf, off, _RIG, path, f"rigs[{i}]", "the record")
        n = _U32.unpack_from(buf, off + 4)[0]
        off += _RIG
        if n == 0:
            continue
        _fits(buf, off, _REF_SENSOR, path, f"rigs[{i}].num_sensors", "the reference sensor")
        off += _REF_SENSOR
        # checked before the loop: a garbage count of up to 2^32 sensors would take minutes to walk
        _payload(buf, off, n - 1, _SENSOR, path, f"rigs[{i}].num_sensors", "sensors")
        for _ in range(n - 1):
            _fits(buf, off, _SENSOR, path, f"rigs[{i}].num_sensors", "a sensor")
            has_pose = buf[off + _SENSOR - 1]
            off += _SENSOR
            if has_pose:
                _fits(buf, off, _SENSOR_POSE, path, f"rigs[{i}].sensor_from_rig", "a sensor pose")
                off += _SENSOR_POSE


def walk_cameras(buf: mmap.mmap | bytes, path: Path) -> None:
    counts = camera_param_counts()
    off = 8
    for i in range(_count(buf, path, "num_cameras", "cameras", _CAMERA + 8 * min(counts.values()))):
        _fits(buf, off, _CAMERA, path, f"cameras[{i}]", "the record")
        model = _I32.unpack_from(buf, off + 4)[0]
        if model not in counts:
            raise DataError(path, f"cameras[{i}].model_id", f"unknown camera model id {model}")
        off = _payload(buf, off + _CAMERA, counts[model], 8, path, f"cameras[{i}].params", "parameters")


def walk_frames(buf: mmap.mmap | bytes, path: Path) -> None:
    off = 8
    for i in range(_count(buf, path, "num_frames", "frames", _FRAME)):
        _fits(buf, off, _FRAME, path, f"frames[{i}]", "the record")
        n = _U32.unpack_from(buf, off + _FRAME - 4)[0]
        off = _payload(buf, off + _FRAME, n, _DATA_ID, path, f"frames[{i}].num_data_ids", "data ids")


def walk_images(buf: mmap.mmap | bytes, path: Path) -> None:
    off = 8
    for i in range(_count(buf, path, "num_images", "images", _IMAGE + _MIN_NAME + 8)):
        _fits(buf, off, _IMAGE, path, f"images[{i}]", "the record")
        end = buf.find(b"\0", off + _IMAGE)
        if end < 0:
            raise DataError(path, f"images[{i}].name", "the name has no NUL terminator before the end of the file")
        off = end + 1
        _fits(buf, off, 8, path, f"images[{i}].num_points2D", "the count")
        n = _U64.unpack_from(buf, off)[0]
        off = _payload(buf, off + 8, n, _POINT2D, path, f"images[{i}].num_points2D", "2D points")


def walk_points3d(buf: mmap.mmap | bytes, path: Path) -> None:
    off = 8
    for i in range(_count(buf, path, "num_points3D", "points", _POINT)):
        _fits(buf, off, _POINT, path, f"points3D[{i}]", "the record")
        n = _U64.unpack_from(buf, off + _POINT - 8)[0]
        off = _payload(buf, off + _POINT, n, _TRACK_ELEMENT, path, f"points3D[{i}].track_length", "track elements")


_WALKS = {"rigs": walk_rigs, "cameras": walk_cameras, "frames": walk_frames, "images": walk_images,
          "points3D": walk_points3d}


def check_binary_model(model_dir: Path) -> None:
    """Walk every binary file of the model (rigs.bin and frames.bin where present): each count and length field
    must fit in the file. Raises a DataError naming the file and the field."""
    for stem, walk in _WALKS.items():
        path = model_dir / f"{stem}.bin"
        if not path.is_file():
            continue
        with open(path, "rb") as f:
            if path.stat().st_size == 0:  # mmap refuses empty files
                walk(b"", path)
                continue
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                walk(buf, path)


# ------------------------------------------------------------------------------------------------ text files
_INT = re.compile(r"[+-]?\d+")
# what C++ stream extraction reads as a double: decimal digits with an optional exponent (no nan, no inf)
_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def _problem(token: str, kind: str) -> str | None:
    """Why ``token`` is not a value of ``kind`` ("int" or "float"), or None."""
    if kind == "int":
        return None if _INT.fullmatch(token) else f"{token!r} is not an integer"
    return None if _FLOAT.fullmatch(token) else f"{token!r} is not a decimal number"


def _check_fields(tokens: list[str], names: tuple[str, ...], kinds: str, where: str, path: Path) -> None:
    """Tokens against names with kinds ("i" int, "f" float, "s" any), the first bad one naming its column."""
    if len(tokens) < len(names):
        raise DataError(path, where, f"{len(tokens)} values, expected at least {len(names)} ({' '.join(names)})")
    for token, name, kind in zip(tokens, names, kinds):
        problem = None if kind == "s" else _problem(token, "int" if kind == "i" else "float")
        if problem:
            raise DataError(path, f"{where}, {name}", problem)


def _lines(text: str) -> list[str]:
    """The lines as COLMAP's getline sees them: split at newlines only (a damaged file may hold other line breaks
    that would shift the numbers), with no empty line after a final newline."""
    lines = text.split("\n")
    return lines[:-1] if lines[-1] == "" else lines


def _data_lines(text: str) -> list[tuple[int, str]]:
    """(1-based line number, stripped line) of every line that is neither blank nor a comment."""
    return [(k + 1, s) for k, line in enumerate(_lines(text)) if (s := line.strip()) and not s.startswith("#")]


def check_cameras_text(text: str, path: Path) -> set[int]:
    """Every camera line well formed, with the parameter count of its model; returns the camera ids."""
    models = camera_model_names()
    ids = set()
    for n, line in _data_lines(text):
        tokens = line.split()
        _check_fields(tokens, ("CAMERA_ID", "MODEL", "WIDTH", "HEIGHT"), "isii", f"line {n}", path)
        if tokens[1] not in models:
            raise DataError(path, f"line {n}, MODEL", f"unknown camera model {tokens[1]!r}")
        params = tokens[4:]
        if len(params) != models[tokens[1]]:
            raise DataError(path, f"line {n}, PARAMS", f"{tokens[1]} needs {models[tokens[1]]} parameters, the line "
                                                       f"has {len(params)}")
        for token in params:
            if problem := _problem(token, "float"):
                raise DataError(path, f"line {n}, PARAMS", problem)
        ids.add(int(tokens[0]))
    return ids


def check_images_text(text: str, path: Path, camera_ids: set[int]) -> set[int]:
    """Image lines in pairs (pose line, then the 2D points line, which may be empty); returns the image ids."""
    lines = _lines(text)
    ids = set()
    k = 0
    while k < len(lines):
        line = lines[k].strip()
        k += 1
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        _check_fields(tokens, ("IMAGE_ID", "QW", "QX", "QY", "QZ", "TX", "TY", "TZ", "CAMERA_ID", "NAME"),
                      "ifffffffis", f"line {k}", path)
        if int(tokens[8]) not in camera_ids:
            raise DataError(path, f"line {k}, CAMERA_ID", f"camera {tokens[8]} is not in cameras.txt")
        ids.add(int(tokens[0]))
        if k == len(lines):  # COLMAP drops an image whose 2D points line is missing
            raise DataError(path, f"line {k}, POINTS2D", "the file ends before the image's 2D points line (which "
                                                         "may be blank, but must be there)")
        points = lines[k].split()  # the next line, blank or not, holds the image's 2D points
        k += 1
        if len(points) % 3:
            raise DataError(path, f"line {k}, POINTS2D", f"{len(points)} values, not triples (X Y POINT3D_ID)")
        for j, token in enumerate(points):
            if problem := _problem(token, "int" if j % 3 == 2 else "float"):
                raise DataError(path, f"line {k}, POINTS2D", problem)
    return ids


def check_points3d_text(text: str, path: Path, image_ids: set[int]) -> None:
    for n, line in _data_lines(text):
        tokens = line.split()
        _check_fields(tokens, ("POINT3D_ID", "X", "Y", "Z", "R", "G", "B", "ERROR"), "ifffiiif", f"line {n}", path)
        track = tokens[8:]
        if len(track) % 2:
            raise DataError(path, f"line {n}, TRACK", f"{len(track)} values, not pairs (IMAGE_ID POINT2D_IDX)")
        for j, token in enumerate(track):
            if problem := _problem(token, "int"):
                raise DataError(path, f"line {n}, TRACK", problem)
            if j % 2 == 0 and int(token) not in image_ids:
                raise DataError(path, f"line {n}, TRACK", f"image {token} is not in images.txt")


def diagnose_text_model(files: dict[str, Path]) -> DataError | None:
    """After pycolmap refused a text model: the first malformed line of cameras.txt, images.txt or points3D.txt
    (read in COLMAP's order, with the ids each file refers to), or None when these checks find nothing."""
    def text(name: str) -> str:
        return files[name].read_text(encoding="utf-8", errors="replace")

    try:
        cameras = check_cameras_text(text("cameras"), files["cameras"])
        images = check_images_text(text("images"), files["images"], cameras)
        check_points3d_text(text("points3D"), files["points3D"], images)
    except DataError as exc:
        return exc
    return None
