"""Byte-level codecs of the compressed model file: min/scale quantisation, bit packing and entropy coding.

Pure NumPy and the standard library (``zlib``, ``lzma``); nothing here knows about models or files.

* :func:`quantize` / :func:`dequantize`: per-tensor uniform quantisation to ``bits`` bits with the tensor's
  minimum and step stored as float32 (MWN ``compress.py``'s ``quantize_int``, without its reserved code 0: the
  binary mask already says which coefficients exist, so all 2^bits codes carry values). Every element is
  reconstructed within ``scale / 2`` (plus the float32 rounding of the result).
* :func:`pack_bits` / :func:`unpack_bits`: boolean arrays to bytes with ``np.packbits`` (big-endian bit order,
  C order, the last byte zero-padded), as MWN does before its run-length + Huffman stage.
* :func:`compress` / :func:`decompress`: the entropy coder applied to a whole section of the file. ``lzma``
  (xz container, preset 9 | extreme) replaces MWN's run-length encoding + hand-written Huffman: it is a
  maintained standard-library codec, its LZ77 stage does what the RLE did (long runs of equal bytes cost a few
  bits) and its adaptive range coder does what Huffman did, without Huffman's floor of 1 bit per symbol.
  Measured on the masks of a darenerf-s run on D-NeRF twister (300 steps, lambda_m = 2e-8, 2.36 % of 2,488,320
  coefficients kept): packed 311,040 bytes; lzma 10,260; lzma preset 6 10,652; bz2 12,329; zlib 13,127;
  MWN's byte RLE + Huffman about 19,071; i.i.d. (order-0) entropy bound 50,113. On the 8-bit codes lzma saves
  21-35 % (58,684 -> 46,388 bytes there; 2,488,320 -> 1,610,576 on an unpruned run). ``zlib`` and ``raw`` are
  kept so that a file can be stored fast or as is.
"""

from __future__ import annotations

import dataclasses
import lzma
import zlib
from typing import Literal

import numpy as np

Codec = Literal["raw", "zlib", "lzma"]
CODECS: tuple[Codec, ...] = ("raw", "zlib", "lzma")

_LZMA_PRESET = 9 | lzma.PRESET_EXTREME


class CodecError(ValueError):
    """Encoded bytes that cannot be decoded (corrupt or truncated data, or lengths that do not match)."""


# ----------------------------------------------------------------------------------------------- quantisation
@dataclasses.dataclass(frozen=True)
class Quantized:
    """A quantised 1-D array: ``value = minimum + code * scale``.

    Attributes:
        codes: unsigned integer codes, uint8 for bits <= 8 and little-endian uint16 up to 16 bits.
        minimum: float32 value of code 0.
        scale: float32 step between codes (0 when all values are equal).
        bits: bits per code.
    """

    codes: np.ndarray
    minimum: float
    scale: float
    bits: int


def code_dtype(bits: int) -> np.dtype:
    """Storage dtype of the codes: one byte up to 8 bits, two (little-endian) up to 16."""
    if not 1 <= bits <= 16:
        raise ValueError(f"bits must be in 1..16, got {bits}")
    return np.dtype(np.uint8) if bits <= 8 else np.dtype("<u2")


def quantize(values: np.ndarray, bits: int = 8) -> Quantized:
    """Quantise ``values`` uniformly between their minimum and maximum with 2^bits levels.

    The minimum and the step are rounded to float32 *before* the codes are computed, and the step is rounded
    up where needed, so that the decoder (which only has the float32 numbers) reconstructs every element within
    ``scale / 2`` of its input.

    Args:
        values: float array (any shape; flattened).
        bits: bits per code, 1..16.

    Returns:
        The codes, float32 minimum and float32 step.
    """
    dtype = code_dtype(bits)
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        return Quantized(np.zeros(0, dtype), 0.0, 0.0, bits)
    if not np.isfinite(x).all():
        raise ValueError("cannot quantise non-finite values")
    levels = (1 << bits) - 1
    lo = np.float32(x.min())
    if lo > x.min():  # float32 rounding went up: step one float32 down so lo <= every value
        lo = np.nextafter(lo, np.float32(-np.inf))
    span = float(x.max()) - float(lo)
    scale = np.float32(span / levels)
    while float(lo) + levels * float(scale) < float(x.max()):  # rounding the step down would clip the maximum
        scale = np.nextafter(scale, np.float32(np.inf))
    if scale == 0:
        return Quantized(np.zeros(x.size, dtype), float(lo), 0.0, bits)
    codes = np.clip(np.rint((x - float(lo)) / float(scale)), 0, levels).astype(dtype)
    return Quantized(codes, float(lo), float(scale), bits)


def dequantize(codes: np.ndarray, minimum: float, scale: float) -> np.ndarray:
    """Float32 values ``minimum + codes * scale`` (computed in float64, then rounded once)."""
    return (np.float64(minimum) + codes.astype(np.float64) * np.float64(scale)).astype(np.float32)


# ----------------------------------------------------------------------------------------------- bit packing
def pack_bits(mask: np.ndarray) -> bytes:
    """Pack a boolean array (C order) into ceil(n / 8) bytes, most significant bit first."""
    return np.packbits(np.asarray(mask, dtype=bool).ravel(), bitorder="big").tobytes()


def unpack_bits(data: bytes | memoryview, count: int) -> np.ndarray:
    """Inverse of :func:`pack_bits`: the first ``count`` bits of ``data`` as a flat boolean array.

    Raises:
        CodecError: if ``data`` is not exactly ceil(count / 8) bytes or the padding bits are not zero.
    """
    nbytes = (count + 7) // 8
    if len(data) != nbytes:
        raise CodecError(f"{count} bits need {nbytes} bytes, got {len(data)}")
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), bitorder="big")
    if bits[count:].any():
        raise CodecError("non-zero padding bits after the last mask bit")
    return bits[:count].astype(bool)


# ----------------------------------------------------------------------------------------------- entropy coding
def compress(data: bytes, codec: Codec) -> bytes:
    """Encode a section with ``codec`` (``raw`` = unchanged)."""
    if codec == "raw":
        return bytes(data)
    if codec == "zlib":
        return zlib.compress(data, 9)
    if codec == "lzma":
        return lzma.compress(data, format=lzma.FORMAT_XZ, check=lzma.CHECK_NONE, preset=_LZMA_PRESET)
    raise ValueError(f"unknown codec {codec!r}; known: {', '.join(CODECS)}")


def decompress(data: bytes | memoryview, codec: str, length: int) -> bytes:
    """Decode a section that must decode to exactly ``length`` bytes.

    The decoders are bounded by ``length`` (a corrupt length field cannot make them allocate more).

    Raises:
        CodecError: unknown codec, undecodable data, or a decoded length other than ``length``.
    """
    try:
        if codec == "raw":
            out = bytes(data)
        elif codec == "zlib":
            d = zlib.decompressobj()
            out = d.decompress(bytes(data), length + 1)
            if not d.eof or d.unused_data:
                raise CodecError("zlib stream is truncated or has trailing data")
        elif codec == "lzma":
            d = lzma.LZMADecompressor(format=lzma.FORMAT_XZ)
            out = d.decompress(bytes(data), max_length=length + 1)
            if not d.eof or d.unused_data:
                raise CodecError("xz stream is truncated or has trailing data")
        else:
            raise CodecError(f"unknown codec {codec!r}; known: {', '.join(CODECS)}")
    except (zlib.error, lzma.LZMAError) as exc:
        raise CodecError(f"{codec} data cannot be decoded ({exc})") from None
    if len(out) != length:
        raise CodecError(f"{codec} data decodes to {len(out)} bytes, expected {length}")
    return out
