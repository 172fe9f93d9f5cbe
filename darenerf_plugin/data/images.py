"""Image sources: uint8 pixels, decoded lazily, gathered per ray batch.

Images stay uint8 from disk to batch; the conversion to float happens per batch of rays only (a float32 copy of a
dataset is 4x its uint8 size, the cause of most out-of-memory reports against upstream loaders).
"""

from __future__ import annotations

import abc
import os
from pathlib import Path

import numpy as np

from darenerf_plugin.data.image_files import read_image
from darenerf_plugin.errors import DataError


class ImageSource(abc.ABC):
    """A list of same-sized uint8 images (H, W, C) with C = 3 (RGB) or 4 (straight-alpha RGBA)."""

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @property
    @abc.abstractmethod
    def hw(self) -> tuple[int, int]:
        """(height, width), equal for all images."""

    @property
    @abc.abstractmethod
    def channels(self) -> int:
        """3 or 4."""

    @abc.abstractmethod
    def image(self, i: int) -> np.ndarray:
        """Image ``i`` as uint8 (H, W, C)."""

    def gather(self, img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Pixels (R, C) uint8 at integer (image, row, col) triples. Subclasses override with a vectorised path."""
        out = np.empty((len(img), self.channels), np.uint8)
        for i in np.unique(img):
            sel = img == i
            out[sel] = self.image(int(i))[rows[sel], cols[sel]]
        return out

    def load_all(self) -> None:
        """Decode everything now (so that corrupt files fail before a run folder is written)."""

    def verify(self) -> None:
        """Check that every image decodes, keeping nothing that is not needed later (evaluation splits are checked
        this way before the first training step). Default: :meth:`load_all`."""
        self.load_all()


def downscale_area(img: np.ndarray, factor: int) -> np.ndarray:
    """Area (box) downscaling by an integer factor; RGBA is averaged premultiplied so edges don't darken.

    Trailing rows/columns that do not fill a whole box are cropped (as integer-factor downscaling does in LLFF's
    ``images_N`` folders and in D-NeRF's half-resolution protocol for 800 px images, where nothing is cropped).
    """
    if factor == 1:
        return img
    h, w = (img.shape[0] // factor) * factor, (img.shape[1] // factor) * factor
    x = img[:h, :w].astype(np.float32).reshape(h // factor, factor, w // factor, factor, img.shape[2])
    if img.shape[2] == 4:
        a = x[..., 3:4] / 255.0
        rgb = (x[..., :3] * a).mean(axis=(1, 3))
        alpha = a.mean(axis=(1, 3))
        rgb = np.where(alpha > 0, rgb / np.maximum(alpha, 1e-8), 0.0)
        out = np.concatenate([rgb, alpha * 255.0], axis=-1)
    else:
        out = x.mean(axis=(1, 3))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def check_memory(nbytes: int, path: Path, field: str) -> None:
    """Refuse to allocate ``nbytes`` of decoded images when the machine does not have them (image headers can
    claim any size; a failed allocation of many GB kills the process or the machine instead of saying why)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    if nbytes > 0.8 * total:
        raise DataError(path, field, f"the images need {nbytes / 2**30:.1f} GiB decoded (uint8) but the machine has "
                                     f"{total / 2**30:.1f} GiB of memory; use a downscale factor "
                                     "(--dataparser.downscale) or fewer images")


class ImageFileSource(ImageSource):
    """Images read from files on first use, kept in one uint8 array.

    Args:
        paths: image files.
        fields: for each file, the name of the dataset field it came from (for error messages).
        hw: expected (height, width) after downscaling (from the headers); a decoded image of another size is an
            error naming the file.
        channels: expected channel count (3 or 4).
        downscale: integer area-downscaling factor applied on load.
    """

    def __init__(self, paths: list[Path], fields: list[str], hw: tuple[int, int], channels: int, downscale: int = 1):
        self.paths = list(paths)
        self.fields = list(fields)
        self._hw = hw
        self._channels = channels
        self.downscale = downscale
        self._cache: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def hw(self) -> tuple[int, int]:
        return self._hw

    @property
    def channels(self) -> int:
        return self._channels

    def _decode(self, i: int) -> np.ndarray:
        img = downscale_area(read_image(self.paths[i], self.fields[i]), self.downscale)
        if img.shape[:2] != self._hw:
            raise DataError(self.paths[i], self.fields[i],
                            f"image is {img.shape[1]}x{img.shape[0]} but the others are {self._hw[1]}x{self._hw[0]}")
        if img.shape[2] != self._channels:
            raise DataError(self.paths[i], self.fields[i],
                            f"image has {img.shape[2]} channels but the others have {self._channels}")
        return img

    def load_all(self) -> None:
        if self._cache is None:
            check_memory(len(self) * self._hw[0] * self._hw[1] * self._channels, self.paths[0], self.fields[0])
            cache = np.empty((len(self), *self._hw, self._channels), np.uint8)
            for i in range(len(self)):
                cache[i] = self._decode(i)
            self._cache = cache

    def image(self, i: int) -> np.ndarray:
        if self._cache is not None:
            return self._cache[i]
        return self._decode(i)

    def verify(self) -> None:
        if self._cache is None:
            for i in range(len(self)):
                self._decode(i)

    def gather(self, img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        self.load_all()
        assert self._cache is not None
        return self._cache[img, rows, cols]


class SubsetSource(ImageSource):
    """A subset of another source's images (e.g. a fraction of the training frames)."""

    def __init__(self, source: ImageSource, indices: np.ndarray):
        self.source = source
        self.indices = np.asarray(indices, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def hw(self) -> tuple[int, int]:
        return self.source.hw

    @property
    def channels(self) -> int:
        return self.source.channels

    def image(self, i: int) -> np.ndarray:
        return self.source.image(int(self.indices[i]))

    def gather(self, img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return self.source.gather(self.indices[img], rows, cols)

    def load_all(self) -> None:
        self.source.load_all()

    def verify(self) -> None:
        self.source.verify()


class ArraySource(ImageSource):
    """Images already in memory as one uint8 array (N, H, W, C) (tests, generated scenes)."""

    def __init__(self, array: np.ndarray):
        if array.dtype != np.uint8 or array.ndim != 4 or array.shape[3] not in (3, 4):
            raise ValueError(f"expected uint8 (N, H, W, 3|4), got {array.dtype} {array.shape}")
        self.array = array

    def __len__(self) -> int:
        return self.array.shape[0]

    @property
    def hw(self) -> tuple[int, int]:
        return self.array.shape[1], self.array.shape[2]

    @property
    def channels(self) -> int:
        return self.array.shape[3]

    def image(self, i: int) -> np.ndarray:
        return self.array[i]

    def gather(self, img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return self.array[img, rows, cols]
