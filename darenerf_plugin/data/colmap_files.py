"""Checks of a COLMAP model's binary files that pycolmap does not make, and the records of a model that pycolmap
refused, each problem a DataError naming the file and the field.

Binary files are walked record by record before pycolmap sees them: COLMAP trusts every count and length field
(number of cameras, images, points, 2D points per image, track length, sensors per rig, data ids per frame) and
keeps reading past the end of the file, so one damaged field makes it allocate gigabytes for minutes before it
fails with ``std::bad_alloc``. The walk reads only the fixed-size headers and skips the payloads, so it costs
about half a second per million points.

Once pycolmap has refused a model, :data:`BINARY_READER` reads its records (text models:
:mod:`darenerf_plugin.data.colmap_text`) for the checks of the references between the files that COLMAP makes
(:mod:`darenerf_plugin.data.colmap_model_refs`): pycolmap's own message names neither the file nor the record.

The layouts (little-endian, no padding) follow COLMAP's ``reconstruction_io_binary.cc``.
"""

from __future__ import annotations

import functools
import mmap
import struct
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from darenerf_plugin.data.colmap_model_refs import (At, CameraRecord, FrameRecord, ImageRecord, ModelReader,
                                                    PointRecord, RigRecord, Sensor)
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
T = TypeVar("T")
Buffer = mmap.mmap | bytes  # a mapped file, or b"" for an empty one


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
def _count(buf: Buffer, path: Path, field: str, noun: str, min_record: int) -> int:
    """The leading uint64 record count, refused when even records of the smallest size would not fit."""
    if len(buf) < 8:
        raise DataError(path, field, f"file of {len(buf)} bytes is too short for its 8-byte record count")
    n = _U64.unpack_from(buf, 0)[0]
    need = 8 + n * min_record
    if need > len(buf):
        raise DataError(path, field, f"{n} {noun} need at least {need} bytes, the file has {len(buf)}")
    return n


def _fits(buf: Buffer, off: int, size: int, path: Path, field: str, what: str) -> None:
    if off + size > len(buf):
        raise DataError(path, field, f"{what} needs {size} bytes at byte {off}, the file has {len(buf)}")


def _payload(buf: Buffer, off: int, n: int, item: int, path: Path, field: str, noun: str) -> int:
    """The offset after ``n`` items of ``item`` bytes at ``off``; a length field past the file's end is refused."""
    need = n * item
    if need > len(buf) - off:
        raise DataError(path, field, f"{n} {noun} need {need} bytes, {len(buf) - off} remain in the file")
    return off + need


def walk_rigs(buf: Buffer, path: Path) -> None:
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


def walk_cameras(buf: Buffer, path: Path) -> None:
    counts = camera_param_counts()
    off = 8
    for i in range(_count(buf, path, "num_cameras", "cameras", _CAMERA + 8 * min(counts.values()))):
        _fits(buf, off, _CAMERA, path, f"cameras[{i}]", "the record")
        model = _I32.unpack_from(buf, off + 4)[0]
        if model not in counts:
            raise DataError(path, f"cameras[{i}].model_id", f"unknown camera model id {model}")
        off = _payload(buf, off + _CAMERA, counts[model], 8, path, f"cameras[{i}].params", "parameters")


def walk_frames(buf: Buffer, path: Path) -> None:
    off = 8
    for i in range(_count(buf, path, "num_frames", "frames", _FRAME)):
        _fits(buf, off, _FRAME, path, f"frames[{i}]", "the record")
        n = _U32.unpack_from(buf, off + _FRAME - 4)[0]
        off = _payload(buf, off + _FRAME, n, _DATA_ID, path, f"frames[{i}].num_data_ids", "data ids")


def walk_images(buf: Buffer, path: Path) -> None:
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


def walk_points3d(buf: Buffer, path: Path) -> None:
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
        if path.is_file():
            _mapped(path, walk)


# ------------------------------------------------------------------------------------------ binary records
# COLMAP's SensorType enum as the binary files store it (INVALID = -1)
_SENSOR_TYPE_NAMES = {0: "CAMERA", 1: "IMU"}
_NO_POINT3D = 2**64 - 1  # kInvalidPoint3DId: a 2D point without a 3D point (-1 in the text format)
_D = 8  # a double


def _mapped(path: Path, read: Callable[[Buffer, Path], T]) -> T:
    """``read(buffer, path)`` over the file mapped read-only (mmap refuses an empty file: bytes then)."""
    with open(path, "rb") as f:
        if path.stat().st_size == 0:
            return read(b"", path)
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            return read(buf, path)


def _binary_sensor(buf: Buffer, off: int, path: Path, where: At, field: str) -> Sensor:
    kind, sensor_id = _I32.unpack_from(buf, off)[0], _U32.unpack_from(buf, off + 4)[0]
    if kind not in _SENSOR_TYPE_NAMES:
        raise DataError(path, where.field(field), f"unknown sensor type {kind} (expected 0 = CAMERA or 1 = IMU)")
    return _SENSOR_TYPE_NAMES[kind], sensor_id


# The record readers below run only on files the walk above has passed (every count and length fits the file).
def _cameras(buf: Buffer, path: Path) -> list[CameraRecord]:
    counts, out, off = camera_param_counts(), [], 8
    for i in range(_count(buf, path, "num_cameras", "cameras", 0)):
        out.append(CameraRecord(At(f"cameras[{i}]", binary=True), _U32.unpack_from(buf, off)[0]))
        off += _CAMERA + _D * counts[_I32.unpack_from(buf, off + 4)[0]]
    return out


def _rigs(buf: Buffer, path: Path) -> list[RigRecord]:
    out, off = [], 8
    for i in range(_count(buf, path, "num_rigs", "rigs", 0)):
        at = At(f"rigs[{i}]", binary=True)
        rig_id, n = _U32.unpack_from(buf, off)[0], _U32.unpack_from(buf, off + 4)[0]
        off += _RIG
        sensors = []
        if n:
            sensors.append(_binary_sensor(buf, off, path, at, "REF_SENSOR_TYPE"))
            off += _REF_SENSOR
        for _ in range(max(n - 1, 0)):
            sensors.append(_binary_sensor(buf, off, path, at, "SENSOR_TYPE"))
            off += _SENSOR + (_SENSOR_POSE if buf[off + _SENSOR - 1] else 0)
        out.append(RigRecord(at, rig_id, sensors))
    return out


def _frames(buf: Buffer, path: Path) -> list[FrameRecord]:
    out, off = [], 8
    for i in range(_count(buf, path, "num_frames", "frames", 0)):
        at = At(f"frames[{i}]", binary=True)
        frame_id, rig_id = _U32.unpack_from(buf, off)[0], _U32.unpack_from(buf, off + 4)[0]
        n = _U32.unpack_from(buf, off + _FRAME - 4)[0]
        off += _FRAME
        data = []
        for _ in range(n):
            data.append((_binary_sensor(buf, off, path, at, "SENSOR_TYPE"), _U64.unpack_from(buf, off + 8)[0]))
            off += _DATA_ID
        out.append(FrameRecord(at, frame_id, rig_id, data))
    return out


def _images(buf: Buffer, path: Path) -> list[ImageRecord]:
    out, off = [], 8
    for i in range(_count(buf, path, "num_images", "images", 0)):
        image_id, camera_id = _U32.unpack_from(buf, off)[0], _U32.unpack_from(buf, off + _IMAGE - 4)[0]
        off = buf.find(b"\0", off + _IMAGE) + 1
        n = _U64.unpack_from(buf, off)[0]
        ids = [_U64.unpack_from(buf, off + 8 + k * _POINT2D + 2 * _D)[0] for k in range(n)]
        off += 8 + n * _POINT2D
        out.append(ImageRecord(At(f"images[{i}]", binary=True), image_id, camera_id,
                               [-1 if p == _NO_POINT3D else p for p in ids]))
    return out


def _points(buf: Buffer, path: Path) -> list[PointRecord]:
    out, off = [], 8
    for i in range(_count(buf, path, "num_points3D", "points", 0)):
        point_id, n = _U64.unpack_from(buf, off)[0], _U64.unpack_from(buf, off + _POINT - 8)[0]
        off += _POINT
        track = [(_U32.unpack_from(buf, off + k * _TRACK_ELEMENT)[0],
                  _U32.unpack_from(buf, off + k * _TRACK_ELEMENT + 4)[0]) for k in range(n)]
        off += n * _TRACK_ELEMENT
        out.append(PointRecord(At(f"points3D[{i}]", binary=True), point_id, track))
    return out


def _of_file(read: Callable[[Buffer, Path], T]) -> Callable[[Path], T]:
    return lambda path: _mapped(path, read)


BINARY_READER = ModelReader(cameras=_of_file(_cameras), rigs=_of_file(_rigs), frames=_of_file(_frames),
                            images=_of_file(_images), points=_of_file(_points))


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
