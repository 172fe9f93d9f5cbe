"""The compressed model file (``.drnf``): writing a trained model and loading it back, without pickle.

What is stored (following MWN's ``compress.py``; paper tables S3-S6 count "8-bit*" sizes):

* the grid values: the coefficients of the field's 2-D plane parameterisation (``PlaneField.planes``: DaRe
  lowpass and highpass tensors, or the texels of dense HexPlane / TensoRF planes) and the dense lines of static
  scenes (``PlaneField.lines``, the 1-D factors of TensoRF's VM; MWN keeps them fp32, quantising them changed
  no PSNR measured and took about 45 kB off a shelf file), quantised per tensor with the tensor's float32
  minimum and step (:func:`codec.quantize`): dense texels and lines to ``ExportOptions.bits`` (8, the paper's
  "8-bit"), the DTCWT lowpass to 6 and highpass to 5 bits (``lowpass_bits`` / ``highpass_bits``, measured in
  :class:`ExportOptions`). Coefficients that the DaReNeRF-S mask prunes
  are not stored at all; only the kept ones are quantised (so the range is that of the kept values). The codes
  are then lzma-coded (lossless; ``ExportOptions.values_codec="raw"`` stores one byte per kept coefficient, the
  paper's "8-bit*" accounting).
* the binary masks, one bit per coefficient (``np.packbits``), and every other boolean buffer (the occupancy
  grid), bit-packed into one section that is entropy coded with ``lzma`` (xz, preset 9e) where MWN uses run-length
  encoding + Huffman (:mod:`codec` gives the reasons and the measured sizes). A boolean buffer of 2-4 axes is
  packed in the axis order that compresses best (``order``, chosen with a fast lzma pass over each order):
  packing the occupancy grid of the LLFF shelf (212, 236, 141) with its NDC depth axis slowest took 40 kB off
  the bits section of a DaReNeRF-S file (189,552 -> 149,936 bytes; BENCHMARKS.md, "Model file version 2"). The
  masks stay in C order.
* the networks (every other floating-point parameter: the colour MLP, V^RF ``app_basis``, the density weights)
  in ``ExportOptions.network_bits``: fp16 by default (MWN stores them fp32; halving them took 43-76 kB, 6-17 %,
  off the DaReNeRF-S files measured, at no measurable PSNR), fp32, or quantised to 8 bits per tensor like the
  planes.
* the small buffers the model needs to render (``aabb``, ``reso``, ``time_reso``, counters) in their own dtype.
  Networks and buffers go to section ``raw``, lzma-coded losslessly.

Quantisation is post-training: the model trains in fp32 and is quantised when the file is written, so the file's
PSNR can be below the trained model's (``darenerf-eval`` measures both). The paper's "8-bit*" rows do not say
whether they used quantisation-aware training; training with the quantiser in the
loop is not implemented.

Mask logits are not stored: they are rebuilt as +1 (kept) / -1 (pruned), which the straight-through mask turns
back into the same hard mask, and pruned coefficients are rebuilt as 0.

File layout, version 2 (all integers little-endian)::

    offset  size  field
    0       8     magic  b"\\x89DRN\\r\\n\\x1a\\n"  (PNG-style: catches text-mode transfers and truncation at byte 0)
    8       4     uint32 format version (2)
    12      4     uint32 header length H
    16      4     uint32 CRC-32 of the header bytes
    20      H     header: UTF-8 JSON object (below)
    20+H    ...   the sections, back to back in header order; nothing follows the last one

    header = {"format": "darenerf-model", "version": 2, "producer": "darenerf <version>",
              "method": str, "step": int, "planes": class name of the plane parameterisation,
              "sections": [{"name", "codec": "raw"|"zlib"|"lzma", "length": stored bytes,
                            "decoded_length": bytes after decoding, "crc32": of the stored bytes}, ...],
              "tensors": [entry, ...]}                      # in the model's state_dict order

    entry, kind "quantized" (section "values", then "bits" for its mask):
        {"key", "kind", "shape", "bits", "minimum", "scale", "count": stored codes, "offset": byte offset,
         "mask": null (all kept) | {"key": state-dict key of the logits, "offset": byte offset in "bits"}}
    entry, kind "bool" (section "bits"):      {"key", "kind", "shape", "offset", "order": axis permutation}
    entry, kind "raw"  (section "raw"):       {"key", "kind", "shape", "dtype": "float32"|"float16"|..., "offset"}

Codes are uint8 (uint16 for 9-16 bits) and follow the C order of the kept elements; each bit array starts on
a byte boundary and is ``ceil(numel / 8)`` bytes; a bool entry's bits follow the C order of the tensor with its
axes permuted by ``order`` (``tensor.permute(order)``). ``minimum`` and ``scale`` are float32 values written as
JSON numbers (a float32 converts to a double and back exactly). A raw entry whose dtype differs from the model's
(fp16 networks) is cast when loaded. The reader checks the magic, version, lengths, CRCs, that every entry lies
inside its section, that the entries cover each section exactly, that each order is a permutation of the axes,
and that each mask keeps exactly ``count`` coefficients; any failure is a :class:`ConfigError` naming the file.
Version 1 files (no ``order``: C order; fp32 networks and lines) are read too.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import lzma
import math
import struct
import zlib
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from darenerf_plugin import __version__
from darenerf_plugin.engine.checkpoint import load_model_state
from darenerf_plugin.errors import CheckpointError, ConfigError
from darenerf_plugin.export import codec
from darenerf_plugin.planes.base import PlaneParam
from darenerf_plugin.planes.dare import DarePlanes
from darenerf_plugin.utils.io import atomic_write
from darenerf_plugin.utils.sizes import dense_model_bytes

MAGIC = b"\x89DRN\r\n\x1a\n"
VERSION = 2
READABLE_VERSIONS = (1, 2)
FORMAT = "darenerf-model"
PREAMBLE = struct.Struct("<8sIII")  # magic, version, header length, header CRC-32
SUFFIX = ".drnf"

# Section codecs. lzma takes 21-35 % off the 8-bit codes (their histogram is far from flat), ~97 % off the packed
# masks (codec.py has the numbers) and ~9 % off the fp32 networks (160,844 -> 146,600 bytes on twister), losslessly.
SECTION_CODECS: dict[str, codec.Codec] = {"values": "lzma", "bits": "lzma", "raw": "lzma"}

_DTYPES = {"float32": np.float32, "float64": np.float64, "float16": np.float16, "int64": np.int64,
           "int32": np.int32, "int16": np.int16, "int8": np.int8, "uint8": np.uint8}
_KINDS = ("quantized", "bool", "raw")
_MASK_LOGIT = 1.0  # |logit| of rebuilt masks; only the sign matters to the hard mask
NETWORK_BITS = (8, 16, 32)
# boolean buffers of 2-4 axes are packed in the best of their axis orders, ranked by a fast lzma pass (preset 1)
# as a cheap stand-in for the section's own preset 9e
_ORDER_AXES = (2, 3, 4)
_ORDER_PRESET = 1


@dataclasses.dataclass(frozen=True)
class CoefficientSpec:
    """One quantised grid tensor: its state-dict key, the key of its mask logits (None = unmasked, all kept) and
    its role: dense ``texels`` of the 2-D planes, a DTCWT ``lowpass`` or ``highpass`` tensor (each with its own
    bit depth), or the dense ``lines`` of a static scene (which the kept fraction of the plane coefficients does
    not count)."""

    key: str
    mask_key: str | None
    role: Literal["texels", "lowpass", "highpass", "lines"]

    @property
    def plane(self) -> bool:
        return self.role != "lines"


@dataclasses.dataclass(frozen=True)
class ExportOptions:
    """How the coefficients are stored.

    Attributes:
        bits: bits per quantised dense texel (HexPlane / TensoRF planes) and line value (8: the paper's / MWN's
            "8-bit").
        lowpass_bits: bits of the DTCWT lowpass tensors (None: ``bits``).
        highpass_bits: bits of the DTCWT highpass (oriented subband) tensors (None: ``bits``). The DTCWT
            tensors get fewer bits than the paper's 8: they are most of the file, and at DaReNeRF-S's sizes a bit
            of depth is a cheaper way to a smaller file than pruning more (``benchmarks/diag_model_file.py``;
            BENCHMARKS.md "Model file version 2", "DaReNeRF-S on LLFF-format scenes"). On the LLFF shelf,
            DaReNeRF-S at lambda_m 3.8e-10 (three seeds), lowpass / highpass 7 / 6 -> 6 / 5 takes 83 kB (11.5 %)
            off the file for 0.021 dB, where pruning more (lambda_m 4e-10) takes 81 kB for 0.066 dB and a bit
            less again (5 / 5, at 4.2e-10) 35 kB for 0.041 dB. Against the fp32 model, 6 / 5 costs 0.001-0.032
            dB on the DaReNeRF-S runs measured (shelf, the LLFF stills of both video rigs, D-NeRF twister, the
            kitchen and studio videos; files 6-13 % smaller than at 7 / 6) and 0.027-0.047 dB on dense DaReNeRF
            (shelf, studio video; 28-29 % smaller).
        values_codec: codec of the quantised codes. ``lzma`` gives the smallest file; ``raw`` stores one byte
            per kept coefficient, the "8-bit*" accounting of the paper's tables S3-S6.
        network_bits: storage of the networks (colour MLP, ``app_basis``, density weights): 16 = fp16 (a tensor
            that fp16 cannot hold, |value| > 65504, stays fp32), 32 = fp32 (MWN), 8 = quantised per tensor like the
            planes. fp16 changed the test PSNR by 1e-4 dB or less on the DaReNeRF-S runs measured (D-NeRF
            twister, LLFF shelf); 8 bits by up to 0.014 dB there (its error follows each tensor's range), so it
            is not the default.
    """

    bits: int = 8
    lowpass_bits: int | None = 6
    highpass_bits: int | None = 5
    values_codec: codec.Codec = "lzma"
    network_bits: int = 16

    def bits_of(self, role: str) -> int:
        """Bits of a quantised tensor of the given :class:`CoefficientSpec` role (``network``: 8-bit networks)."""
        if role == "network":
            return self.network_bits
        chosen = {"lowpass": self.lowpass_bits, "highpass": self.highpass_bits}.get(role)
        return self.bits if chosen is None else chosen

    def __post_init__(self) -> None:
        for name in ("bits", "lowpass_bits", "highpass_bits"):
            value = getattr(self, name)
            if value is not None and not 1 <= value <= 16:
                raise ValueError(f"{name} must be in 1..16, got {value}")
        if self.network_bits not in NETWORK_BITS:
            raise ValueError(f"network_bits must be one of {', '.join(map(str, NETWORK_BITS))}, "
                             f"got {self.network_bits}")
        if self.values_codec not in codec.CODECS:
            raise ValueError(f"values_codec must be one of {', '.join(codec.CODECS)}, got {self.values_codec!r}")


@dataclasses.dataclass(frozen=True)
class ExportSummary:
    """What a written model file holds.

    Attributes:
        path: the file (None when encoded in memory only).
        file_bytes: its size.
        dense_bytes: fp32 bytes of the finished model's parameters, mask logits not counted
            (``results.model_bytes_dense``, ``utils.sizes.dense_model_bytes``).
        coefficients: coefficients of the plane parameterisation (lowpass + highpass, or texels).
        kept: coefficients stored (all of them unless masked).
        masked: whether the planes carry DaReNeRF-S masks.
        section_bytes: stored bytes per section.
        decoded_bytes: bytes per section before entropy coding (``values``: the codes, 1 byte per kept
            coefficient at 8 bits).
    """

    path: Path | None
    file_bytes: int
    dense_bytes: int
    coefficients: int
    kept: int
    masked: bool
    section_bytes: dict[str, int]
    decoded_bytes: dict[str, int]

    @property
    def kept_fraction(self) -> float:
        """Kept / all coefficients (an unmasked lowpass counts as fully kept)."""
        return self.kept / max(self.coefficients, 1)


@dataclasses.dataclass
class ModelFile:
    """A decoded model file: its header and the full state dict it rebuilds (CPU tensors)."""

    path: Path
    header: dict[str, Any]
    state: dict[str, torch.Tensor]


# ----------------------------------------------------------------------------------------------- which tensors
def find_plane_param(model: nn.Module, attr: str = "planes") -> tuple[str, PlaneParam] | None:
    """The field's 2-D plane parameterisation and its state-dict prefix (``field.planes``), or None.

    It is the ``planes`` attribute of a module (``PlaneField.planes``); ``attr="lines"`` finds the dense 1-D
    lines of a static scene's VM factorisation (``PlaneField.lines``) instead.
    """
    for name, module in model.named_modules():
        planes = module._modules.get(attr)
        if isinstance(planes, PlaneParam):
            return (f"{name}.{attr}" if name else attr), planes
    return None


def coefficient_specs(model: nn.Module) -> list[CoefficientSpec]:
    """The quantised grid tensors of ``model``: the DaRe lowpass / highpass coefficients with their masks, or, for
    any other plane parameterisation (dense texels), all of its floating-point parameters, unmasked; then the
    dense lines of a static scene, unmasked (role ``lines``)."""
    specs = []
    found = find_plane_param(model)
    prefix, planes = found if found is not None else ("", None)
    if isinstance(planes, DarePlanes):
        for key in planes.state_dict():
            group, _, rest = key.partition(".")
            if group not in ("lowpass", "highpass"):
                continue
            has_mask = getattr(planes, f"{group}_mask") is not None
            specs.append(CoefficientSpec(f"{prefix}.{key}", f"{prefix}.{group}_mask.{rest}" if has_mask else None,
                                         role=group))
    elif planes is not None:
        for key, p in planes.named_parameters():
            if p.is_floating_point():
                specs.append(CoefficientSpec(f"{prefix}.{key}", None, role="texels"))
    lines = find_plane_param(model, "lines")
    if lines is not None:
        specs += [CoefficientSpec(f"{lines[0]}.{key}", None, role="lines")
                  for key, p in lines[1].named_parameters() if p.is_floating_point()]
    return specs


def network_keys(model: nn.Module) -> set[str]:
    """State-dict keys of the networks: the floating-point parameters that are neither grid values
    (:func:`coefficient_specs`) nor mask logits."""
    specs = coefficient_specs(model)
    skip = {s.key for s in specs} | {s.mask_key for s in specs if s.mask_key is not None}
    return {k for k, p in model.named_parameters() if p.is_floating_point() and k not in skip}


def best_bit_order(t: np.ndarray) -> tuple[int, ...]:
    """The axis order in which the bit-packed boolean array ``t`` compresses best (C order for 1-D, > 4-D and
    arrays of under 4096 elements, where the few bytes an order could save do not pay for trying them)."""
    if t.ndim not in _ORDER_AXES or t.size < 4096:
        return tuple(range(t.ndim))
    sizes = {order: len(lzma.compress(codec.pack_bits(t.transpose(order)), preset=_ORDER_PRESET))
             for order in itertools.permutations(range(t.ndim))}
    return min(sizes, key=lambda order: (sizes[order], order))


def _fp16_holds(arr: np.ndarray) -> bool:
    """Whether converting ``arr`` to fp16 keeps every value finite (|value| <= 65504)."""
    with np.errstate(over="ignore"):
        return bool((np.isfinite(arr.astype(np.float16)) | ~np.isfinite(arr)).all())


# ----------------------------------------------------------------------------------------------- writing
def encode_model(model: nn.Module, method: str = "", step: int = 0,
                 options: ExportOptions = ExportOptions()) -> tuple[bytes, dict[str, Any]]:
    """Encode ``model`` into the bytes of a model file.

    Args:
        model: the model (its ``state_dict`` is what is stored).
        method: method name recorded in the header (checked on load).
        step: training step recorded in the header.
        options: bit depths and the codec of the codes.

    Returns:
        The file's bytes and its header.
    """
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    specs = {s.key: s for s in coefficient_specs(model)}
    mask_keys = {s.mask_key for s in specs.values() if s.mask_key is not None}
    networks = network_keys(model)
    codecs = {**SECTION_CODECS, "values": options.values_codec}
    streams: dict[str, bytearray] = {name: bytearray() for name in codecs}
    tensors: list[dict[str, Any]] = []
    from darenerf_plugin.utils.progress import track

    for key, t in track(list(state.items()), "encode model tensors"):
        if key in mask_keys:
            continue  # stored as the bit mask of its coefficient tensor
        entry: dict[str, Any] = {"key": key, "shape": list(t.shape)}
        if key in specs or (key in networks and options.network_bits == 8):
            spec = specs.get(key)
            values = t.numpy().astype(np.float32, copy=False).ravel()
            keep = None if spec is None or spec.mask_key is None else (state[spec.mask_key].numpy().ravel() >= 0)
            kept = values if keep is None else values[keep]
            q = codec.quantize(kept, options.bits_of("network" if spec is None else spec.role))
            entry.update(kind="quantized", bits=q.bits, minimum=q.minimum, scale=q.scale, count=int(kept.size),
                         offset=len(streams["values"]))
            streams["values"] += q.codes.tobytes()  # uint8, or little-endian uint16 (codec.code_dtype)
            entry["mask"] = None
            if keep is not None:
                entry["mask"] = {"key": spec.mask_key, "offset": len(streams["bits"])}
                streams["bits"] += codec.pack_bits(keep)
        elif t.dtype == torch.bool:
            arr = t.numpy()
            order = best_bit_order(arr)
            entry.update(kind="bool", offset=len(streams["bits"]), order=list(order))
            streams["bits"] += codec.pack_bits(arr.transpose(order))
        else:
            arr = t.contiguous().numpy()
            if key in networks and options.network_bits == 16 and arr.dtype == np.float32 and _fp16_holds(arr):
                arr = arr.astype(np.float16)
            name = arr.dtype.name
            if name not in _DTYPES:
                raise ValueError(f"{key}: dtype {t.dtype} cannot be stored")
            entry.update(kind="raw", dtype=name, offset=len(streams["raw"]))
            streams["raw"] += arr.astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()
        tensors.append(entry)
    sections, payload = [], []
    for name, data in streams.items():
        stored = codec.compress(bytes(data), codecs[name])
        sections.append({"name": name, "codec": codecs[name], "length": len(stored),
                         "decoded_length": len(data), "crc32": zlib.crc32(stored)})
        payload.append(stored)
    found = find_plane_param(model)
    header = {"format": FORMAT, "version": VERSION, "producer": f"darenerf {__version__}", "method": method,
              "step": int(step), "planes": type(found[1]).__name__ if found else None,
              "sections": sections, "tensors": tensors}
    head = json.dumps(header, separators=(",", ":"), allow_nan=False).encode("utf-8")
    return PREAMBLE.pack(MAGIC, VERSION, len(head), zlib.crc32(head)) + head + b"".join(payload), header


def summarize(model: nn.Module, data: bytes, header: dict[str, Any], path: Path | None = None) -> ExportSummary:
    """The :class:`ExportSummary` of the encoded ``data`` / ``header`` of ``model`` (``path``: where it lives, if
    written)."""
    planes = {s.key for s in coefficient_specs(model) if s.plane}
    coeffs = [e for e in header["tensors"] if e["kind"] == "quantized" and e["key"] in planes]
    return ExportSummary(
        path=path, file_bytes=len(data), dense_bytes=dense_model_bytes(model),
        coefficients=sum(math.prod(e["shape"]) for e in coeffs), kept=sum(e["count"] for e in coeffs),
        masked=any(e["mask"] is not None for e in coeffs),
        section_bytes={s["name"]: s["length"] for s in header["sections"]},
        decoded_bytes={s["name"]: s["decoded_length"] for s in header["sections"]})


def write_model_file(model: nn.Module, path: Path, method: str = "", step: int = 0,
                     options: ExportOptions = ExportOptions()) -> ExportSummary:
    """Encode ``model`` (see :func:`encode_model`) and write it atomically to ``path``."""
    data, header = encode_model(model, method=method, step=step, options=options)
    path = Path(path)
    atomic_write(path, lambda fh: fh.write(data))
    return summarize(model, data, header, path)


# ----------------------------------------------------------------------------------------------- reading
def decode_model(data: bytes, source: str = "<bytes>") -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Decode the bytes of a model file into its header and state dict.

    Raises:
        ConfigError: naming ``source``, for a file that is not a model file, of another version, truncated,
            corrupt or inconsistent.
    """
    try:
        return _decode(memoryview(data))
    except (codec.CodecError, ValueError, KeyError, TypeError, IndexError, struct.error) as exc:
        detail = (str(exc).strip().splitlines() or [""])[0]
        raise ConfigError(f"{source}: corrupt or unreadable darenerf model file ({type(exc).__name__}: {detail})"
                          ) from None


def _decode(data: memoryview) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    if len(data) < PREAMBLE.size or bytes(data[:len(MAGIC)]) != MAGIC:
        raise codec.CodecError("not a darenerf model file (bad magic number)")
    _, version, hlen, hcrc = PREAMBLE.unpack(data[:PREAMBLE.size])
    if version not in READABLE_VERSIONS:
        raise codec.CodecError(f"format version {version} is not supported (this darenerf reads versions "
                               f"{', '.join(map(str, READABLE_VERSIONS))})")
    body = PREAMBLE.size + hlen
    if len(data) < body:
        raise codec.CodecError(f"truncated: the header needs {body} bytes, the file has {len(data)}")
    head = bytes(data[PREAMBLE.size:body])
    if zlib.crc32(head) != hcrc:
        raise codec.CodecError("header CRC mismatch")
    header = json.loads(head.decode("utf-8"))
    if not isinstance(header, dict) or header.get("format") != FORMAT or header.get("version") != version:
        raise codec.CodecError(f"header is not a darenerf-model version {version} header")
    _check_header(header)
    expected = body + sum(int(s["length"]) for s in header["sections"])
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "trailing bytes"
        raise codec.CodecError(f"{what}: expected {expected} bytes, the file has {len(data)}")
    sections: dict[str, bytes] = {}
    pos = body
    for s in header["sections"]:
        stored = data[pos: pos + int(s["length"])]
        pos += int(s["length"])
        if zlib.crc32(stored) != s["crc32"]:
            raise codec.CodecError(f"section {s['name']!r} CRC mismatch")
        sections[s["name"]] = codec.decompress(stored, s["codec"], int(s["decoded_length"]))
    used = {name: 0 for name in sections}
    state: dict[str, torch.Tensor] = {}
    for e in header["tensors"]:
        shape = [int(n) for n in e["shape"]]
        numel = math.prod(shape)
        if e["kind"] == "raw":
            dtype = np.dtype(_DTYPES[e["dtype"]]).newbyteorder("<")
            raw = _slice(sections, used, "raw", e, numel * dtype.itemsize)
            state[e["key"]] = torch.from_numpy(np.frombuffer(raw, dtype=dtype).astype(dtype.newbyteorder("="))
                                               .reshape(shape))  # astype copies: writable, native order
        elif e["kind"] == "bool":
            order = e.get("order", list(range(len(shape))))  # version 1: C order
            bits = codec.unpack_bits(_slice(sections, used, "bits", e, (numel + 7) // 8), numel)
            bits = bits.reshape([shape[a] for a in order]).transpose(np.argsort(order))
            state[e["key"]] = torch.from_numpy(np.ascontiguousarray(bits))
        else:
            state.update(_decode_quantized(e, shape, numel, sections, used))
    for name, n in used.items():
        if n != len(sections[name]):
            raise codec.CodecError(f"section {name!r} holds {len(sections[name])} bytes, the entries use {n}")
    return header, state


def _is_int(v: Any, low: int = 0) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= low


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_header(header: dict[str, Any]) -> None:
    """The header's structure, field by field, before any of it is used (a header is CRC-checked, so this catches
    files written wrongly or edited by hand; the message names the entry and the field)."""
    sections, tensors = header.get("sections"), header.get("tensors")
    if not isinstance(sections, list) or not isinstance(tensors, list):
        raise codec.CodecError("header: 'sections' and 'tensors' must be lists")
    names = set()
    for i, s in enumerate(sections):
        where = f"header section {i}"
        if not isinstance(s, dict):
            raise codec.CodecError(f"{where} is not an object")
        if not isinstance(s.get("name"), str) or s["name"] in names:
            raise codec.CodecError(f"{where}: 'name' must be a string not used by another section")
        names.add(s["name"])
        if not isinstance(s.get("codec"), str):
            raise codec.CodecError(f"{where} ({s['name']}): 'codec' must be a string")
        for field in ("length", "decoded_length", "crc32"):
            if not _is_int(s.get(field)):
                raise codec.CodecError(f"{where} ({s['name']}): {field!r} must be a non-negative integer")
    keys = set()
    for i, e in enumerate(tensors):
        where = f"header tensor {i}"
        if not isinstance(e, dict):
            raise codec.CodecError(f"{where} is not an object")
        key = e.get("key")
        if not isinstance(key, str) or not key or key in keys:
            raise codec.CodecError(f"{where}: 'key' must be a non-empty string not used by another tensor")
        keys.add(key)
        where = f"{key}"
        if e.get("kind") not in _KINDS:
            raise codec.CodecError(f"{where}: unknown entry kind {e.get('kind')!r}")
        shape = e.get("shape")
        if not isinstance(shape, list) or not all(_is_int(n) for n in shape):
            raise codec.CodecError(f"{where}: 'shape' must be a list of non-negative integers, got {shape!r}")
        if not _is_int(e.get("offset")):
            raise codec.CodecError(f"{where}: 'offset' must be a non-negative integer")
        if e["kind"] == "raw" and e.get("dtype") not in _DTYPES:
            raise codec.CodecError(f"{where}: unknown dtype {e.get('dtype')!r}")
        if e["kind"] == "bool" and "order" in e and not (
                isinstance(e["order"], list) and sorted(e["order"]) == list(range(len(shape)))):
            raise codec.CodecError(f"{where}: order {e['order']!r} is not a permutation of {len(shape)} axes")
        if e["kind"] == "quantized":
            if not _is_int(e.get("bits"), 1) or e["bits"] > 16:
                raise codec.CodecError(f"{where}: 'bits' must be an integer in 1..16, got {e.get('bits')!r}")
            if not _is_int(e.get("count")):
                raise codec.CodecError(f"{where}: 'count' must be a non-negative integer")
            if not (_is_number(e.get("minimum")) and _is_number(e.get("scale")) and e["scale"] >= 0):
                raise codec.CodecError(f"{where}: 'minimum' and 'scale' must be finite numbers (scale >= 0)")
            mask = e.get("mask")
            if mask is not None and not (isinstance(mask, dict) and isinstance(mask.get("key"), str)
                                         and mask["key"] and _is_int(mask.get("offset"))):
                raise codec.CodecError(f"{where}: 'mask' must be null or an object with a 'key' and an 'offset'")


def _slice(sections: dict[str, bytes], used: dict[str, int], name: str, where: dict[str, Any], n: int) -> bytes:
    """``n`` bytes of section ``name`` at ``where["offset"]``, checked to lie inside the section."""
    off = int(where["offset"])
    if off < 0 or off + n > len(sections[name]):
        raise codec.CodecError(f"{where.get('key', '?')}: bytes {off}..{off + n} lie outside section {name!r} "
                               f"({len(sections[name])} bytes)")
    used[name] += n
    return sections[name][off: off + n]


def _decode_quantized(e: dict[str, Any], shape: list[int], numel: int, sections: dict[str, bytes],
                      used: dict[str, int]) -> dict[str, torch.Tensor]:
    dtype = codec.code_dtype(int(e["bits"]))
    count = int(e["count"])
    if not 0 <= count <= numel:
        raise codec.CodecError(f"{e['key']}: {count} stored codes for {numel} coefficients")
    codes = np.frombuffer(_slice(sections, used, "values", e, count * dtype.itemsize), dtype=dtype)
    if codes.size and int(codes.max()) >= 1 << int(e["bits"]):
        raise codec.CodecError(f"{e['key']}: a code exceeds {e['bits']} bits")
    values = codec.dequantize(codes, float(e["minimum"]), float(e["scale"]))
    out: dict[str, torch.Tensor] = {}
    if e["mask"] is None:
        if count != numel:
            raise codec.CodecError(f"{e['key']}: unmasked tensor stores {count} of {numel} coefficients")
        full = values
    else:
        keep = codec.unpack_bits(_slice(sections, used, "bits", e["mask"], (numel + 7) // 8), numel)
        if int(keep.sum()) != count:
            raise codec.CodecError(f"{e['key']}: the mask keeps {int(keep.sum())} coefficients, {count} are stored")
        full = np.zeros(numel, np.float32)
        full[keep] = values
        out[e["mask"]["key"]] = torch.from_numpy(np.where(keep, _MASK_LOGIT, -_MASK_LOGIT).astype(np.float32)
                                                 .reshape(shape))
    out[e["key"]] = torch.from_numpy(full.reshape(shape))
    return out


def read_model_file(path: Path) -> ModelFile:
    """Read and decode a model file (no pickle: JSON, ``np.frombuffer`` and the codecs of :mod:`codec`).

    Raises:
        ConfigError: naming the file, if it is missing, unreadable, truncated or corrupt.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read model file ({exc.strerror or exc})") from None
    header, state = decode_model(data, source=str(path))
    return ModelFile(path, header, state)


def load_model_file(model: nn.Module, path: Path, method: str | None = None) -> ModelFile:
    """Overwrite ``model``'s parameters and buffers with those of the model file at ``path``.

    Parameters whose shapes differ (grown planes, cropped grids) are resized first, as for checkpoints
    (:func:`load_model_state`); every key of the model must be in the file and vice versa.

    Args:
        model: a model built from the run's config (e.g. ``load_run(run).pipeline.model``).
        path: the model file.
        method: if given, the method name the file must record.

    Raises:
        ConfigError: naming the file, if it cannot be decoded or does not match the model.
    """
    mf = read_model_file(path)
    if method is not None and mf.header.get("method") not in ("", method):
        raise ConfigError(f"{path}: holds a {mf.header.get('method')!r} model, the run is {method!r}")
    try:
        load_model_state(model, mf.state)
    except CheckpointError as exc:
        raise ConfigError(f"{path}: {exc.problem}") from None
    return mf
