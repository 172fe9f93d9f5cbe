"""Checks of a COLMAP model's files that pycolmap does not make, each a DataError naming the file and the field.

Binary files are walked record by record before pycolmap sees them: COLMAP trusts every count and length field
(number of cameras, images, points, 2D points per image, track length, sensors per rig, data ids per frame) and
keeps reading past the end of the file, so one damaged field makes it allocate gigabytes for minutes before it
fails with ``std::bad_alloc``. The walk reads only the fixed-size headers and skips the payloads, so it costs
about half a second per million points.

Text files cannot make COLMAP allocate more than the file holds, so they are left to pycolmap; when it refuses
one, :func:`diagnose_text_model` finds the line at fault (pycolmap's own message names neither file nor line).
Rigs and frames (COLMAP >= 3.12) are checked too, with the references between the files that COLMAP checks: a
rig's cameras in cameras.txt, a frame's rig in rigs.txt and its sensors in that rig, each image in one frame.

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
        if int(tokens[0]) in ids:
            raise DataError(path, f"line {n}, CAMERA_ID", f"camera {tokens[0]} is listed twice")
        ids.add(int(tokens[0]))
    return ids


def check_images_text(text: str, path: Path, camera_ids: set[int]) -> dict[int, list[int]]:
    """Image lines in pairs (pose line, then the 2D points line, which may be empty); returns each image's
    POINT3D_IDs, one per 2D point."""
    lines = _lines(text)
    ids: dict[int, list[int]] = {}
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
        if int(tokens[0]) in ids:
            raise DataError(path, f"line {k}, IMAGE_ID", f"image {tokens[0]} is listed twice")
        image = ids.setdefault(int(tokens[0]), [])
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
        image.extend(int(token) for token in points[2::3])
    return ids


def check_points3d_text(text: str, path: Path, images: dict[int, list[int]]) -> None:
    """Every point line, and its track against images.txt: each (IMAGE_ID, POINT2D_IDX) names a 2D point of that
    image whose POINT3D_ID is this point (COLMAP checks both)."""
    ids = set()
    for n, line in _data_lines(text):
        tokens = line.split()
        _check_fields(tokens, ("POINT3D_ID", "X", "Y", "Z", "R", "G", "B", "ERROR"), "ifffiiif", f"line {n}", path)
        point = int(tokens[0])
        if point in ids:
            raise DataError(path, f"line {n}, POINT3D_ID", f"point {point} is listed twice")
        ids.add(point)
        track = tokens[8:]
        if len(track) % 2:
            raise DataError(path, f"line {n}, TRACK", f"{len(track)} values, not pairs (IMAGE_ID POINT2D_IDX)")
        for token in track:
            if problem := _problem(token, "int"):
                raise DataError(path, f"line {n}, TRACK", problem)
        for image, index in zip(map(int, track[0::2]), map(int, track[1::2])):
            if image not in images:
                raise DataError(path, f"line {n}, TRACK", f"image {image} is not in images.txt")
            if not 0 <= index < len(images[image]):
                raise DataError(path, f"line {n}, TRACK", f"image {image} has {len(images[image])} 2D points, no "
                                                          f"index {index}")
            if images[image][index] != point:
                raise DataError(path, f"line {n}, TRACK", f"2D point {index} of image {image} belongs to point "
                                                          f"{images[image][index]} in images.txt, not to {point}")


# the sensor types COLMAP's text reader accepts in a rig or a frame (INVALID parses, then fails a check)
_SENSOR_TYPES = ("CAMERA", "IMU")
_POSE = ("QW", "QX", "QY", "QZ", "TX", "TY", "TZ")


def _sensor(tokens: list[str], at: int, names: tuple[str, str], where: str, path: Path) -> tuple[str, int]:
    """The (type, id) pair at ``tokens[at:at + 2]``: a known sensor type and an integer id."""
    if tokens[at] not in _SENSOR_TYPES:
        raise DataError(path, f"{where}, {names[0]}", f"unknown sensor type {tokens[at]!r} (expected "
                                                      f"{' or '.join(_SENSOR_TYPES)})")
    if problem := _problem(tokens[at + 1], "int"):
        raise DataError(path, f"{where}, {names[1]}", problem)
    return tokens[at], int(tokens[at + 1])


def _ends_within(tokens: list[str], at: int, need: int, what: str, where: str, path: Path) -> None:
    if len(tokens) < at + need:
        raise DataError(path, where, f"the line ends within {what} ({len(tokens)} values)")


def check_rigs_text(text: str, path: Path, camera_ids: set[int]) -> dict[int, set[tuple[str, int]]]:
    """Every rig line: RIG_ID NUM_SENSORS, the reference sensor (type, id), then per further sensor (type, id,
    HAS_POSE and, when it is not 0, the seven values of sensor_from_rig); a camera sensor must be in cameras.txt.
    Returns each rig's sensors."""
    rigs: dict[int, set[tuple[str, int]]] = {}
    for n, line in _data_lines(text):
        tokens = line.split()
        where = f"line {n}"
        _check_fields(tokens, ("RIG_ID", "NUM_SENSORS"), "ii", where, path)
        rig_id, count = int(tokens[0]), int(tokens[1])
        if count < 0:
            raise DataError(path, f"{where}, NUM_SENSORS", f"{count} is negative")
        if rig_id in rigs:
            raise DataError(path, f"{where}, RIG_ID", f"rig {rig_id} is listed twice")
        sensors: set[tuple[str, int]] = set()
        at = 2
        for k in range(count):
            what = f"sensor {k + 1} of NUM_SENSORS {count} (SENSOR_TYPE SENSOR_ID" + (")" if k == 0 else
                                                                                     " HAS_POSE)")
            _ends_within(tokens, at, 2 if k == 0 else 3, what, f"{where}, SENSORS", path)
            names = ("REF_SENSOR_TYPE", "REF_SENSOR_ID") if k == 0 else ("SENSOR_TYPE", "SENSOR_ID")
            sensor = _sensor(tokens, at, names, where, path)
            at += 2
            if k > 0:
                if problem := _problem(tokens[at], "int"):
                    raise DataError(path, f"{where}, HAS_POSE", problem)
                at += 1
                if int(tokens[at - 1]):  # COLMAP reads any non-zero integer as "has a pose"
                    _ends_within(tokens, at, 7, f"the pose of sensor {k + 1} ({' '.join(_POSE)})",
                                 f"{where}, SENSORS", path)
                    _check_fields(tokens[at:at + 7], _POSE, "fffffff", where, path)
                    at += 7
            if sensor in sensors:
                raise DataError(path, f"{where}, SENSORS", f"sensor ({sensor[0]}, {sensor[1]}) is listed twice")
            if sensor[0] == "CAMERA" and sensor[1] not in camera_ids:
                raise DataError(path, f"{where}, SENSORS", f"camera {sensor[1]} is not in cameras.txt")
            sensors.add(sensor)
        rigs[rig_id] = sensors
    return rigs


def check_frames_text(text: str, path: Path, rigs: dict[int, set[tuple[str, int]]]) -> dict[int, int]:
    """Every frame line: FRAME_ID RIG_ID, rig_from_world (7 values), NUM_DATA_IDS, then per data id (type, sensor
    id, data id), the sensor one of the rig's; no image in two frames. Returns image id -> frame id."""
    frames: set[int] = set()
    image_frame: dict[int, int] = {}
    for n, line in _data_lines(text):
        tokens = line.split()
        where = f"line {n}"
        _check_fields(tokens, ("FRAME_ID", "RIG_ID", *_POSE, "NUM_DATA_IDS"), "ii" + "f" * 7 + "i", where, path)
        frame_id, rig_id, count = int(tokens[0]), int(tokens[1]), int(tokens[9])
        if frame_id in frames:
            raise DataError(path, f"{where}, FRAME_ID", f"frame {frame_id} is listed twice")
        frames.add(frame_id)
        if rig_id not in rigs:
            raise DataError(path, f"{where}, RIG_ID", f"rig {rig_id} is not in rigs.txt")
        if count < 0:
            raise DataError(path, f"{where}, NUM_DATA_IDS", f"{count} is negative")
        for k in range(count):
            at = 10 + 3 * k
            _ends_within(tokens, at, 3, f"data id {k + 1} of NUM_DATA_IDS {count} (SENSOR_TYPE SENSOR_ID DATA_ID)",
                         f"{where}, DATA_IDS", path)
            sensor = _sensor(tokens, at, ("SENSOR_TYPE", "SENSOR_ID"), where, path)
            if problem := _problem(tokens[at + 2], "int"):
                raise DataError(path, f"{where}, DATA_ID", problem)
            if sensor not in rigs[rig_id]:
                raise DataError(path, f"{where}, DATA_IDS", f"sensor ({sensor[0]}, {sensor[1]}) is not one of rig "
                                                            f"{rig_id}'s in rigs.txt")
            if sensor[0] == "CAMERA":
                image = int(tokens[at + 2])
                if image in image_frame:
                    raise DataError(path, f"{where}, DATA_IDS", f"image {image} is in frame {image_frame[image]} "
                                                                f"too")
                image_frame[image] = frame_id
    return image_frame


def layout_files(model_dir: Path, ext: str) -> dict[str, Path]:
    """The 4.x layout's rigs and frames files of the model, {} for the 3.x layout; one without the other is a
    DataError (COLMAP then fails looking up a rig or a frame, naming neither)."""
    found = {stem: model_dir / f"{stem}.{ext}" for stem in ("rigs", "frames")}
    present = [stem for stem, path in found.items() if path.is_file()]
    if len(present) == 1:
        other = "frames" if present[0] == "rigs" else "rigs"
        raise DataError(found[other], other, f"missing ({present[0]}.{ext} is there: COLMAP's rig layout needs "
                                             f"both, its older layout neither)")
    return found if present else {}


def diagnose_text_model(files: dict[str, Path]) -> DataError | None:
    """After pycolmap refused a text model: the first malformed line of cameras.txt, rigs.txt, frames.txt,
    images.txt or points3D.txt (read in COLMAP's order, with the ids each file refers to), or None when these
    checks find nothing. ``files`` holds rigs and frames for the 4.x layout."""
    def text(name: str) -> str:
        return files[name].read_text(encoding="utf-8", errors="replace")

    try:
        cameras = check_cameras_text(text("cameras"), files["cameras"])
        image_frame = None
        if "rigs" in files:
            rigs = check_rigs_text(text("rigs"), files["rigs"], cameras)
            image_frame = check_frames_text(text("frames"), files["frames"], rigs)
        images = check_images_text(text("images"), files["images"], cameras)
        if image_frame is not None and (orphans := sorted(images.keys() - image_frame.keys())):
            raise DataError(files["frames"], "DATA_IDS", f"image {orphans[0]} of images.txt is in no frame"
                                                         + (f" ({len(orphans)} images are not)" if len(orphans) > 1
                                                            else ""))
        check_points3d_text(text("points3D"), files["points3D"], images)
    except DataError as exc:
        return exc
    return None
