"""Video frames decoded once into an on-disk uint8 cache, read back as memory maps.

Upstream loaders keep every frame in RAM as float32 (HexPlane preallocates ``[N_cam, 300, H*W, 3]`` float32, about
50 GB at 1024x768; K-Planes' loaders peak above 120 GB, K-Planes #16 / #29). Here each camera's frames are decoded
one frame at a time (imageio's PyAV plugin), area-downscaled, and streamed into one ``.npy`` file per camera,
``uint8 [T, H, W, 3]``; training reads pixels through ``np.load(mmap_mode="r")``, so the resident set is what the
page cache holds, never a copy of the dataset, and a float conversion happens only per ray batch. (The RSS the
OS reports includes the clean, file-backed pages of the maps that training has touched, about 64 KiB per random
access with the kernel's fault-around; the kernel reclaims them under pressure, unlike an anonymous float copy.)

Cache files live under a cache root (default ``$XDG_CACHE_HOME/darenerf`` or ``~/.cache/darenerf``), never in the
dataset folder (which may be read-only). A file's name carries a key hashed from everything that decides its
content: the source file's resolved path, size and mtime, the downscale factor, the frame range, the decoder and
the cache layout version. A file is written under a temporary name and renamed when complete (``atomic_write``),
so a killed build leaves at most an orphaned temporary file, which is never read (and is removed once stale).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import time
from pathlib import Path
from collections.abc import Callable, Iterable, Iterator
from typing import IO

import numpy as np
from numpy.typing import DTypeLike

from darenerf_plugin.data.image_files import MAX_PIXELS
from darenerf_plugin.data.images import ImageSource, downscale_area
from darenerf_plugin.errors import DataError, FileError
from darenerf_plugin.utils.io import atomic_write, atomic_write_text

CACHE_VERSION = 1
"""Bump when the layout or the decoding of cached frames changes (old files are then never matched)."""

STALE_TEMP_SECONDS = 6 * 3600
"""Temporary files of killed builds older than this are deleted by the next build of the same file."""


def default_cache_root() -> Path:
    """``$XDG_CACHE_HOME/darenerf``, else ``~/.cache/darenerf``."""
    base = os.environ.get("XDG_CACHE_HOME")
    return (Path(base) if base else Path.home() / ".cache") / "darenerf"


@dataclasses.dataclass(frozen=True)
class VideoInfo:
    """What a video's header says (read without decoding a frame).

    Attributes:
        path: the file.
        frames: number of frames in the stream.
        width, height: frame size in pixels.
        fps: the stream's average frame rate (None where the container gives none).
    """

    path: Path
    frames: int
    width: int
    height: int
    fps: float | None = None

    @property
    def name(self) -> str:
        return self.path.stem


def probe_video(path: Path) -> VideoInfo:
    """Frame count and size from the container header, read with PyAV (imageio's pyav backend), and the display
    rotation from the first frame (the only one decoded).

    PyAV directly rather than ``imageio.v3.improps``: the plugin's ``close()`` runs ``gc.collect()`` (about 50 ms
    in a process holding torch), which would dominate ``scene_info`` for 20 videos.

    Raises:
        DataError: the file is missing or not a readable video, or it carries a display rotation.
    """
    import av

    if not path.is_file():
        raise DataError(path, "video", "file is missing")
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise DataError(path, "video", "holds no video stream")
            stream = container.streams.video[0]
            n, w, h = int(stream.frames), int(stream.codec_context.width), int(stream.codec_context.height)
            rate = stream.average_rate or stream.guessed_rate
            fps = float(rate) if rate else None
            if n <= 0:  # some containers carry no frame count: count packets (demuxing decodes nothing)
                n = sum(1 for p in container.demux(stream) if p.size)
                container.seek(0)
            rotation = _display_rotation(container, stream)
    except DataError:
        raise
    except Exception as exc:  # av.error.InvalidDataError and friends for non-videos
        raise DataError(path, "video", f"not a readable video ({type(exc).__name__}: {exc})") from None
    if n <= 0 or h <= 0 or w <= 0:
        raise DataError(path, "video", f"holds no video frames (header: {n} frames of {w}x{h})")
    if rotation % 360:
        # the same refusal as an image's EXIF orientation: frames extracted with FFmpeg (as for COLMAP) come out
        # rotated, the frames decoded here do not, so the poses may describe other pixels than the ones trained on
        raise DataError(path, "video", f"display rotation {rotation:g} degrees (a rotated video): camera poses may "
                                       "have been computed on the stored or on the rotated pixels; re-encode it "
                                       "upright without the rotation tag")
    if w * h > MAX_PIXELS:  # decoding one such frame would allocate gigabytes
        raise DataError(path, "video", f"header claims {w}x{h} pixels per frame (over {MAX_PIXELS}); refused before "
                                       "decoding")
    return VideoInfo(path=path, frames=n, width=w, height=h, fps=fps if fps and math.isfinite(fps) else None)


def _display_rotation(container, stream) -> float:
    """The stream's display rotation in degrees (0 without a display matrix), from the first decoded frame's side
    data: PyAV exposes the display matrix on frames, not on the stream. One frame is decoded per video."""
    for frame in container.decode(stream):
        return float(getattr(frame, "rotation", 0) or 0)
    return 0.0


def decoder_name() -> str:
    """The decoder identity that enters the cache key (a different FFmpeg may decode other pixels)."""
    import av

    return f"imageio-pyav/{av.__version__}"


def decode_frames(path: Path, start: int, count: int) -> Iterator[np.ndarray]:
    """Frames ``start .. start + count - 1`` of a video, as uint8 (H, W, 3) RGB, one at a time.

    Frames are decoded sequentially from the first (seeking in H.264 lands on keyframes, so exact frame indices
    need a sequential decode anyway). Untagged streams decode as BT.601, as FFmpeg does by default.

    Raises:
        DataError: the stream ends early or a frame fails to decode (naming the file and the frame).
    """
    import imageio.v3 as iio

    n = 0  # frames decoded so far (= index of the next frame)
    end = start + count
    frames = iio.imiter(path, plugin="pyav", format="rgb24")
    while n < end:
        try:
            frame = next(frames)
        except StopIteration:
            break
        except Exception as exc:  # PyAV / FFmpeg errors on damaged packets
            raise DataError(path, f"frame {n}", f"cannot decode ({type(exc).__name__}: {exc})") from None
        if n >= start:
            yield frame
        n += 1
    if n < end:
        raise DataError(path, f"frame {n}", f"the stream ends after {n} frames; frames {start}..{end - 1} are needed")


def write_npy_stream(path: Path, shape: tuple[int, ...], dtype: DTypeLike, chunks: Iterable[np.ndarray]) -> None:
    """Atomically write an ``.npy`` file from consecutive leading-axis chunks (never holding the whole array).

    Raises:
        ValueError: the chunks do not add up to ``shape``.
        DiskSpaceError: the disk cannot hold the file (checked before anything is written).
    """
    from darenerf_plugin.utils.diskspace import require_free

    dtype = np.dtype(dtype)
    expected = int(np.prod(shape)) * dtype.itemsize
    require_free(path, expected, f"this cache file ({'x'.join(map(str, shape))} {dtype.name})",
                 "free space, or put the caches on another disk (--dataparser.cache-root DIR)")

    def write(fh: IO[bytes]) -> None:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": tuple(shape)})
        written = 0
        for chunk in chunks:
            data = np.ascontiguousarray(chunk, dtype=dtype)
            if data.shape[1:] != tuple(shape[1:]):
                raise ValueError(f"chunk of shape {data.shape} does not fit an array of shape {shape}")
            fh.write(data.tobytes())
            written += data.nbytes
        if written != expected:
            raise ValueError(f"wrote {written} bytes, an array of shape {shape} needs {expected}")

    _remove_stale_temps(path)
    atomic_write(path, write)


def _remove_stale_temps(path: Path) -> None:
    if not path.parent.is_dir():
        return
    now = time.time()
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            if now - tmp.stat().st_mtime > STALE_TEMP_SECONDS:
                tmp.unlink()
        except FileNotFoundError:
            pass


def open_npy(path: Path, shape: tuple[int, ...], dtype: DTypeLike) -> np.memmap | None:
    """Memory-map a cached ``.npy`` if it exists and has the expected shape and dtype, else None."""
    if not path.is_file():
        return None
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError):  # truncated or foreign file: rebuild it
        return None
    if tuple(arr.shape) != tuple(shape) or arr.dtype != np.dtype(dtype):
        return None
    return arr


@contextlib.contextmanager
def cache_errors(path: Path) -> Iterator[None]:
    """A cache folder that cannot be read or written: one DataError naming the file and the cache_root field
    (the failed file itself is never left half-written: atomic_write removes it)."""
    try:
        yield
    except DataError:
        raise
    except FileError as exc:
        raise DataError(exc.path, "cache_root", f"{exc.problem}; set --dataparser.cache-root to a writable "
                                                "folder") from None
    except OSError as exc:
        raise DataError(exc.filename or path, "cache_root", f"cannot use the cache folder "
                                                             f"({exc.strerror or exc}); set --dataparser.cache-root "
                                                             "to a writable folder") from None


def content_key(fields: dict) -> str:
    """A short stable hash of a JSON-serialisable description of a cached file's content."""
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


class CameraFrames:
    """One camera's frames in the cache: built on first use, then memory-mapped.

    Args:
        info: the video's header.
        start: first frame used.
        count: number of frames used.
        factor: integer area-downscaling factor.
        root: cache root.
    """

    def __init__(self, info: VideoInfo, start: int, count: int, factor: int, root: Path):
        self.info = info
        self.start = start
        self.count = count
        self.factor = factor
        st = info.path.stat()
        self.key_fields = {
            "version": CACHE_VERSION, "source": str(info.path.resolve()), "size": st.st_size,
            "mtime_ns": st.st_mtime_ns, "factor": factor, "start": start, "count": count, "decoder": decoder_name(),
        }
        self.key = content_key(self.key_fields)
        self.path = Path(root) / "frames" / f"{info.name}-{self.key}.npy"
        self._array: np.memmap | None = None

    @property
    def hw(self) -> tuple[int, int]:
        return self.info.height // self.factor, self.info.width // self.factor

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (self.count, *self.hw, 3)

    def is_cached(self) -> bool:
        return open_npy(self.path, self.shape, np.uint8) is not None

    def _frames(self) -> Iterator[np.ndarray]:
        for k, frame in enumerate(decode_frames(self.info.path, self.start, self.count)):
            if frame.shape != (self.info.height, self.info.width, 3):
                raise DataError(self.info.path, f"frame {self.start + k}",
                                f"frame is {frame.shape[1]}x{frame.shape[0]} but the header says "
                                f"{self.info.width}x{self.info.height}")
            yield downscale_area(frame, self.factor)[None]

    def ensure(self) -> Path:
        """Build the cache file unless a complete one exists; returns its path."""
        if self._array is None and not self.is_cached():
            from darenerf_plugin.utils.progress import track

            with cache_errors(self.path):
                frames = track(self._frames(), f"frame cache {self.info.path.name}", total=self.count)
                write_npy_stream(self.path, self.shape, np.uint8, frames)
                atomic_write_text(self.path.with_suffix(".json"), json.dumps(self.key_fields, indent=1) + "\n")
        return self.path

    def array(self) -> np.memmap:
        """The frames (T, H, W, 3) uint8, memory-mapped read-only."""
        if self._array is None:
            self.ensure()
            arr = open_npy(self.path, self.shape, np.uint8)
            if arr is None:
                raise DataError(self.path, "frame cache", "cache file vanished or is damaged after being built")
            self._array = arr
        return self._array


class VideoFrameSource(ImageSource):
    """Frames of several cameras as one image list: image ``c * T + t`` is frame ``t`` of camera ``c``.

    Args:
        cameras: the cameras' caches (same frame count and size).
    """

    def __init__(self, cameras: list[CameraFrames]):
        if not cameras:
            raise ValueError("a video source needs at least one camera")
        self.cameras = list(cameras)
        self.frames_per_camera = cameras[0].count
        self._hw = cameras[0].hw

    def __len__(self) -> int:
        return len(self.cameras) * self.frames_per_camera

    @property
    def hw(self) -> tuple[int, int]:
        return self._hw

    @property
    def channels(self) -> int:
        return 3

    def locate(self, i: int) -> tuple[int, int]:
        """(camera, frame) of image ``i``."""
        return divmod(int(i), self.frames_per_camera)

    def image(self, i: int) -> np.ndarray:
        c, t = self.locate(i)
        return np.array(self.cameras[c].array()[t])  # a writable copy of one frame, detached from the map

    def gather(self, img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        cam, t = np.divmod(np.asarray(img, dtype=np.int64), self.frames_per_camera)
        out = np.empty((len(cam), 3), np.uint8)
        for c in np.unique(cam):
            sel = cam == c
            out[sel] = self.cameras[int(c)].array()[t[sel], rows[sel], cols[sel]]
        return out

    def load_all(self) -> None:
        """Decode every camera into the cache now (one camera at a time), so a bad video fails before training.

        The disk is sized for all the cameras still to be cached before the first is decoded: a disk that holds
        five of twenty is refused at once, not after an hour of decoding."""
        from darenerf_plugin.utils.diskspace import require_free

        todo = [cam for cam in self.cameras if not cam.is_cached()]
        if todo:
            need = sum(int(np.prod(cam.shape)) for cam in todo)  # uint8
            t, h, w, _ = todo[0].shape
            require_free(todo[0].path, need, f"the frame caches of {len(todo)} camera(s) ({t}x{h}x{w}x3 uint8 each)",
                         "free space, or put the caches on another disk (--dataparser.cache-root DIR)")
        for cam in self.cameras:
            cam.ensure()

    def arrays(self) -> list[np.memmap]:
        """Each camera's frames (T, H, W, 3) uint8, memory-mapped."""
        return [c.array() for c in self.cameras]


def derived_path(frames: CameraFrames, kind: str, params: dict, shape: tuple[int, ...], dtype: DTypeLike) -> Path:
    """Where :func:`derived_cache` keeps that array: keyed by the frame cache's key, ``kind`` and ``params``."""
    key = content_key({"frames": frames.key, "kind": kind, "params": params, "shape": list(shape),
                       "dtype": np.dtype(dtype).str})
    return frames.path.parent.parent / "derived" / f"{frames.info.name}-{kind}-{key}.npy"


def derived_cache(frames: CameraFrames, kind: str, params: dict, shape: tuple[int, ...], dtype: DTypeLike,
                  compute: Callable[[], Iterable[np.ndarray]]) -> np.memmap:
    """A per-camera array derived from cached frames (importance weights), cached beside the frame cache.

    Its key extends the frame cache's key with ``kind`` and ``params``; ``compute`` yields the array in leading-axis
    chunks and runs only when no complete file exists.
    """
    path = derived_path(frames, kind, params, shape, dtype)
    arr = open_npy(path, shape, dtype)
    if arr is None:
        with cache_errors(path):
            write_npy_stream(path, shape, dtype, compute())
            atomic_write_text(path.with_suffix(".json"),
                              json.dumps({"frames": frames.key_fields, "kind": kind, "params": params}, indent=1)
                              + "\n")
        arr = open_npy(path, shape, dtype)
        if arr is None:
            raise DataError(path, kind, "cache file vanished or is damaged after being built")
    return arr
