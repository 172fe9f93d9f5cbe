"""The references between a COLMAP model's files, checked the same way whether the model was read from text or
binary files: ids listed once, a rig's cameras in the cameras file, a frame's rig in the rigs file and its sensors
in that rig, each image in exactly one frame and with a camera that exists, each track element's 2D point in range
and pointing back to its point. COLMAP checks each of these while it reads a model and stops with a message that
names neither file nor record; run after pycolmap has refused a model, these name both.

The records come from :mod:`darenerf_plugin.data.colmap_text` (line by line) or from
:mod:`darenerf_plugin.data.colmap_files` (record by record); a record knows where it sits (:class:`At`), so one
rule names a text line and its column or a binary record and its field.
"""

from __future__ import annotations

from pathlib import Path
from collections.abc import Callable
from typing import NamedTuple

from darenerf_plugin.errors import DataError

Sensor = tuple[str, int]  # (type name, sensor id): ("CAMERA", camera id) or ("IMU", id)


class At(NamedTuple):
    """Where a record sits: ``line 12`` of a text file or ``frames[3]`` of a binary one."""

    label: str
    binary: bool = False

    def field(self, name: str) -> str:
        """The location of one of its fields, named as each format names it (COLMAP's column in text)."""
        return f"{self.label}.{name.lower()}" if self.binary else f"{self.label}, {name}"


class CameraRecord(NamedTuple):
    at: At
    id: int


class RigRecord(NamedTuple):
    at: At
    id: int
    sensors: list[Sensor]  # the reference sensor first


class FrameRecord(NamedTuple):
    at: At
    id: int
    rig: int
    data: list[tuple[Sensor, int]]  # (sensor, data id: the image id for a camera)


class ImageRecord(NamedTuple):
    at: At
    id: int
    camera: int
    point3d_ids: list[int]  # one per 2D point, -1 where it has none


class PointRecord(NamedTuple):
    at: At
    id: int
    track: list[tuple[int, int]]  # (image id, 2D point index)


def _once(records: list, path: Path, noun: str, id_field: str) -> None:
    seen: set[int] = set()
    for r in records:
        if r.id in seen:
            raise DataError(path, r.at.field(id_field), f"{noun} {r.id} is listed twice")
        seen.add(r.id)


def check_cameras(cameras: list[CameraRecord], path: Path) -> set[int]:
    """No camera id twice; returns the ids."""
    _once(cameras, path, "camera", "CAMERA_ID")
    return {c.id for c in cameras}


def check_rigs(rigs: list[RigRecord], path: Path, camera_ids: set[int], cameras_file: Path) -> dict[int, set[Sensor]]:
    """No rig id twice, no sensor twice in a rig, a camera sensor in the cameras file; returns each rig's sensors."""
    _once(rigs, path, "rig", "RIG_ID")
    out: dict[int, set[Sensor]] = {}
    for rig in rigs:
        sensors: set[Sensor] = set()
        for sensor in rig.sensors:
            if sensor in sensors:
                raise DataError(path, rig.at.field("SENSORS"), f"sensor ({sensor[0]}, {sensor[1]}) is listed twice")
            if sensor[0] == "CAMERA" and sensor[1] not in camera_ids:
                raise DataError(path, rig.at.field("SENSORS"), f"camera {sensor[1]} is not in {cameras_file.name}")
            sensors.add(sensor)
        out[rig.id] = sensors
    return out


def check_frames(frames: list[FrameRecord], path: Path, rigs: dict[int, set[Sensor]], rigs_file: Path) -> dict[int, int]:
    """No frame id twice, the frame's rig in the rigs file and each of its sensors one of that rig's, no image in
    two frames; returns image id -> frame id."""
    _once(frames, path, "frame", "FRAME_ID")
    image_frame: dict[int, int] = {}
    for frame in frames:
        if frame.rig not in rigs:
            raise DataError(path, frame.at.field("RIG_ID"), f"rig {frame.rig} is not in {rigs_file.name}")
        for sensor, data_id in frame.data:
            if sensor not in rigs[frame.rig]:
                raise DataError(path, frame.at.field("DATA_IDS"), f"sensor ({sensor[0]}, {sensor[1]}) is not one of "
                                                                   f"rig {frame.rig}'s in {rigs_file.name}")
            if sensor[0] == "CAMERA":
                if data_id in image_frame:
                    raise DataError(path, frame.at.field("DATA_IDS"), f"image {data_id} is in frame "
                                                                       f"{image_frame[data_id]} too")
                image_frame[data_id] = frame.id
    return image_frame


def check_images(images: list[ImageRecord], path: Path, camera_ids: set[int], cameras_file: Path,
                 image_frame: dict[int, int] | None, frames_file: Path | None) -> dict[int, list[int]]:
    """Each image's camera in the cameras file, no image id twice, and (rig layout) each image in a frame; returns
    each image's POINT3D_IDs."""
    for image in images:
        if image.camera not in camera_ids:
            raise DataError(path, image.at.field("CAMERA_ID"), f"camera {image.camera} is not in {cameras_file.name}")
    _once(images, path, "image", "IMAGE_ID")
    points = {image.id: image.point3d_ids for image in images}
    if image_frame is not None and (orphans := sorted(points.keys() - image_frame.keys())):
        more = f" ({len(orphans)} images are not)" if len(orphans) > 1 else ""
        field = "data_ids" if images[0].at.binary else "DATA_IDS"
        raise DataError(frames_file, field, f"image {orphans[0]} of {path.name} is in no frame{more}")
    return points


def check_points(points: list[PointRecord], path: Path, images: dict[int, list[int]], images_file: Path) -> None:
    """No point id twice; each track element names an image of the images file, a 2D point index in range, and a
    2D point whose POINT3D_ID is this point."""
    _once(points, path, "point", "POINT3D_ID")
    for point in points:
        for image, index in point.track:
            where = point.at.field("TRACK")
            if image not in images:
                raise DataError(path, where, f"image {image} is not in {images_file.name}")
            if not 0 <= index < len(images[image]):
                raise DataError(path, where, f"image {image} has {len(images[image])} 2D points, no index {index}")
            if images[image][index] != point.id:
                raise DataError(path, where, f"2D point {index} of image {image} belongs to point "
                                             f"{images[image][index]} in {images_file.name}, not to {point.id}")


class ModelReader(NamedTuple):
    """How one format reads each file into records (each reader raises a DataError for a malformed record)."""

    cameras: Callable[[Path], list[CameraRecord]]
    rigs: Callable[[Path], list[RigRecord]]
    frames: Callable[[Path], list[FrameRecord]]
    images: Callable[[Path], list[ImageRecord]]
    points: Callable[[Path], list[PointRecord]]


def diagnose(files: dict[str, Path], reader: ModelReader) -> DataError | None:
    """The first malformed record or broken reference of the model, reading the files in COLMAP's order (cameras,
    rigs, frames, images, points3D) and checking each against those read before it; None when all hold.
    ``files`` holds rigs and frames for the 4.x layout."""
    try:
        cameras = check_cameras(reader.cameras(files["cameras"]), files["cameras"])
        image_frame = None
        if "rigs" in files:
            rigs = check_rigs(reader.rigs(files["rigs"]), files["rigs"], cameras, files["cameras"])
            image_frame = check_frames(reader.frames(files["frames"]), files["frames"], rigs, files["rigs"])
        images = check_images(reader.images(files["images"]), files["images"], cameras, files["cameras"],
                              image_frame, files.get("frames"))
        check_points(reader.points(files["points3D"]), files["points3D"], images, files["images"])
    except DataError as exc:
        return exc
    return None
