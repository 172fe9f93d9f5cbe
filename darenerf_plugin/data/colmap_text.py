"""A COLMAP text model read line by line into the records of :mod:`darenerf_plugin.data.colmap_model_refs`, each
malformed line a DataError naming the file, the line and the column (pycolmap's own message names neither file nor
line). Text files cannot make COLMAP allocate more than the file holds, so they are left to pycolmap and read here
only once it has refused a model. The layouts follow COLMAP's ``reconstruction_io_text.cc``.
"""

from __future__ import annotations

import re
from pathlib import Path

from darenerf_plugin.data.colmap_files import camera_model_names
from darenerf_plugin.data.colmap_model_refs import (At, CameraRecord, FrameRecord, ImageRecord, ModelReader,
                                                    PointRecord, RigRecord, Sensor)
from darenerf_plugin.errors import DataError

_INT = re.compile(r"[+-]?\d+")
# what C++ stream extraction reads as a double: decimal digits with an optional exponent (no nan, no inf)
_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
# the sensor types COLMAP's text reader accepts in a rig or a frame (INVALID parses, then fails a check)
_SENSOR_TYPES = ("CAMERA", "IMU")
_POSE = ("QW", "QX", "QY", "QZ", "TX", "TY", "TZ")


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


def _read(path: Path) -> str:
    return path.read_text(encoding="utf-8", errors="replace")


def _data_lines(path: Path) -> list[tuple[int, str]]:
    """(1-based line number, stripped line) of every line that is neither blank nor a comment."""
    return [(k + 1, s) for k, line in enumerate(_lines(_read(path))) if (s := line.strip()) and not s.startswith("#")]


def read_cameras(path: Path) -> list[CameraRecord]:
    """Every camera line well formed, with the parameter count of its model."""
    models = camera_model_names()
    out = []
    for n, line in _data_lines(path):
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
        out.append(CameraRecord(At(f"line {n}"), int(tokens[0])))
    return out


def read_images(path: Path) -> list[ImageRecord]:
    """Image lines in pairs (pose line, then the 2D points line, which may be empty)."""
    lines = _lines(_read(path))
    out = []
    k = 0
    while k < len(lines):
        line = lines[k].strip()
        k += 1
        if not line or line.startswith("#"):
            continue
        tokens = line.split()
        at = At(f"line {k}")
        _check_fields(tokens, ("IMAGE_ID", "QW", "QX", "QY", "QZ", "TX", "TY", "TZ", "CAMERA_ID", "NAME"),
                      "ifffffffis", at.label, path)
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
        out.append(ImageRecord(at, int(tokens[0]), int(tokens[8]), [int(t) for t in points[2::3]]))
    return out


def read_points(path: Path) -> list[PointRecord]:
    """Every point line and its track of (IMAGE_ID, POINT2D_IDX) pairs."""
    out = []
    for n, line in _data_lines(path):
        tokens = line.split()
        _check_fields(tokens, ("POINT3D_ID", "X", "Y", "Z", "R", "G", "B", "ERROR"), "ifffiiif", f"line {n}", path)
        track = tokens[8:]
        if len(track) % 2:
            raise DataError(path, f"line {n}, TRACK", f"{len(track)} values, not pairs (IMAGE_ID POINT2D_IDX)")
        for token in track:
            if problem := _problem(token, "int"):
                raise DataError(path, f"line {n}, TRACK", problem)
        pairs = list(zip(map(int, track[0::2]), map(int, track[1::2])))
        out.append(PointRecord(At(f"line {n}"), int(tokens[0]), pairs))
    return out


def _sensor(tokens: list[str], at: int, names: tuple[str, str], where: str, path: Path) -> Sensor:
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


def read_rigs(path: Path) -> list[RigRecord]:
    """Every rig line: RIG_ID NUM_SENSORS, the reference sensor (type, id), then per further sensor (type, id,
    HAS_POSE and, when it is not 0, the seven values of sensor_from_rig)."""
    out = []
    for n, line in _data_lines(path):
        tokens = line.split()
        where = f"line {n}"
        _check_fields(tokens, ("RIG_ID", "NUM_SENSORS"), "ii", where, path)
        count = int(tokens[1])
        if count < 0:
            raise DataError(path, f"{where}, NUM_SENSORS", f"{count} is negative")
        sensors = []
        at = 2
        for k in range(count):
            what = f"sensor {k + 1} of NUM_SENSORS {count} (SENSOR_TYPE SENSOR_ID" + (")" if k == 0 else
                                                                                     " HAS_POSE)")
            _ends_within(tokens, at, 2 if k == 0 else 3, what, f"{where}, SENSORS", path)
            names = ("REF_SENSOR_TYPE", "REF_SENSOR_ID") if k == 0 else ("SENSOR_TYPE", "SENSOR_ID")
            sensors.append(_sensor(tokens, at, names, where, path))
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
        out.append(RigRecord(At(where), int(tokens[0]), sensors))
    return out


def read_frames(path: Path) -> list[FrameRecord]:
    """Every frame line: FRAME_ID RIG_ID, rig_from_world (7 values), NUM_DATA_IDS, then per data id (type, sensor
    id, data id)."""
    out = []
    for n, line in _data_lines(path):
        tokens = line.split()
        where = f"line {n}"
        _check_fields(tokens, ("FRAME_ID", "RIG_ID", *_POSE, "NUM_DATA_IDS"), "ii" + "f" * 7 + "i", where, path)
        count = int(tokens[9])
        if count < 0:
            raise DataError(path, f"{where}, NUM_DATA_IDS", f"{count} is negative")
        data = []
        for k in range(count):
            at = 10 + 3 * k
            _ends_within(tokens, at, 3, f"data id {k + 1} of NUM_DATA_IDS {count} (SENSOR_TYPE SENSOR_ID DATA_ID)",
                         f"{where}, DATA_IDS", path)
            sensor = _sensor(tokens, at, ("SENSOR_TYPE", "SENSOR_ID"), where, path)
            if problem := _problem(tokens[at + 2], "int"):
                raise DataError(path, f"{where}, DATA_ID", problem)
            data.append((sensor, int(tokens[at + 2])))
        out.append(FrameRecord(At(where), int(tokens[0]), int(tokens[1]), data))
    return out


TEXT_READER = ModelReader(cameras=read_cameras, rigs=read_rigs, frames=read_frames, images=read_images,
                          points=read_points)
