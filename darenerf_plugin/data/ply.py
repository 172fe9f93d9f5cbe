"""The vertex positions of a PLY point cloud (the sparse points ns-process-data and darenerf-process write).

Only what a scene box needs is read: the x, y, z of the ``vertex`` element, from ASCII or binary PLY. Everything
the file declares is checked against what it holds before anything is allocated, so a damaged file is a
:class:`~darenerf_plugin.errors.DataError` naming the file and the header line, element or vertex at fault.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from darenerf_plugin.errors import DataError

# PLY's scalar types (both spellings of the spec) as numpy types
SCALAR_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
                "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
                "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
BYTE_ORDERS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
# a line holding only end_header (writers differ in trailing blanks and line endings)
_END_HEADER = re.compile(rb"^end_header[ \t\r]*$", re.MULTILINE)


@dataclasses.dataclass(frozen=True)
class PlyElement:
    """One ``element`` of a PLY header: its name, instance count, properties (name, numpy type; type None for a
    list or an unknown type) and the header line that declared it."""

    name: str
    count: int
    properties: tuple[tuple[str, str | None], ...]
    line: int


def split_ply(raw: bytes, path: Path, field: str) -> tuple[list[str], bytes]:
    """The header lines (from ``ply`` to ``end_header`` excluded) and the body that follows them."""
    if not raw.startswith(b"ply"):
        raise DataError(path, field, "not a PLY file (it does not start with 'ply')")
    end = _END_HEADER.search(raw)
    if end is None:
        raise DataError(path, "header", "no end_header line (not a PLY file, or a truncated header)")
    if end.end() == len(raw):  # '$' matched the end of the file, not a newline
        raise DataError(path, "header", "the file ends at end_header: no newline and no vertex data after it "
                                        "(truncated file?)")
    return raw[: end.start()].decode("ascii", "replace").splitlines(), raw[end.end() + 1:]


def parse_header(lines: list[str], path: Path) -> tuple[str, list[PlyElement]]:
    """The format (``ascii`` / ``binary_*``) and the elements of a header (line 1 is ``ply``)."""
    fmt, elements = None, []
    name, count, props, decl = None, 0, [], 0
    for n, line in enumerate(lines[1:], start=2):
        parts = line.split()
        where = f"header line {n}"
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            if len(parts) != 3 or parts[1] not in BYTE_ORDERS:
                raise DataError(path, where, f"unsupported format {' '.join(parts[1:])!r} (ascii, "
                                             "binary_little_endian or binary_big_endian 1.0 are read)")
            fmt = parts[1]
        elif parts[0] == "element":
            if len(parts) != 3:
                raise DataError(path, where, f"expected 'element <name> <count>', got {line.strip()!r}")
            if not parts[2].isdigit():
                raise DataError(path, where, f"element {parts[1]} count {parts[2]!r} is not a non-negative "
                                             "integer")
            if name is not None:
                elements.append(PlyElement(name, count, tuple(props), decl))
            name, count, props, decl = parts[1], int(parts[2]), [], n
        elif parts[0] == "property":
            if name is None:
                raise DataError(path, where, "property before any element")
            if len(parts) >= 2 and parts[1] == "list":
                if len(parts) != 5:
                    raise DataError(path, where, f"expected 'property list <count type> <type> <name>', got "
                                                 f"{line.strip()!r}")
                props.append((parts[4], None))
            elif len(parts) == 3:
                props.append((parts[2], SCALAR_TYPES.get(parts[1])))
            else:
                raise DataError(path, where, f"expected 'property <type> <name>', got {line.strip()!r}")
        else:
            raise DataError(path, where, f"unknown header keyword {parts[0]!r}")
    if name is not None:
        elements.append(PlyElement(name, count, tuple(props), decl))
    if fmt is None:
        raise DataError(path, "header", "no format line")
    return fmt, elements


def vertex_element(elements: list[PlyElement], path: Path) -> PlyElement:
    """The vertex element, checked to be readable: first in the body, scalar properties, x, y and z."""
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise DataError(path, "header", "no 'element vertex' line")
    before = [e.name for e in elements[: elements.index(vertex)] if e.count > 0]
    if before:  # its data would start after theirs, whose size (list properties) is only known by reading them
        raise DataError(path, f"header line {vertex.line}", f"element vertex follows element {before[0]}: only a "
                                                            "PLY whose vertices come first is read")
    for prop, dtype in vertex.properties:
        if dtype is None:
            raise DataError(path, "element vertex", f"property {prop} is a list or of an unknown type (vertices "
                                                    f"need scalar properties: {', '.join(SCALAR_TYPES)})")
    names = [p for p, _ in vertex.properties]
    missing = [k for k in "xyz" if k not in names]
    if missing:
        raise DataError(path, "element vertex", f"no {', '.join(missing)} property (vertices need x, y, z)")
    return vertex


def ascii_vertices(body: bytes, vertex: PlyElement, first_line: int, path: Path) -> np.ndarray:
    """(count, 3) x, y, z of an ASCII body whose first line is line ``first_line`` of the file."""
    rows = body.decode("ascii", "replace").splitlines()
    if len(rows) < vertex.count:
        raise DataError(path, "element vertex", f"{vertex.count} vertices declared but the file holds "
                                                f"{len(rows)} lines of data (truncated file?)")
    names = [p for p, _ in vertex.properties]
    cols = [names.index(k) for k in "xyz"]
    out = np.empty((vertex.count, 3), np.float64)
    for k in range(vertex.count):
        values = rows[k].split()
        where = f"line {first_line + k}, vertex {k}"
        if len(values) != len(names):
            raise DataError(path, where, f"{len(values)} values for the {len(names)} vertex properties")
        for j, c in enumerate(cols):
            try:
                out[k, j] = float(values[c])
            except ValueError:
                raise DataError(path, where, f"{names[c]} = {values[c]!r} is not a number") from None
    return out


def binary_vertices(body: bytes, vertex: PlyElement, byte_order: str, path: Path) -> np.ndarray:
    """(count, 3) x, y, z of a binary body (its size checked against the header before it is read)."""
    dtype = np.dtype([(p, byte_order + t) for p, t in vertex.properties])  # type: ignore[operator]
    need = vertex.count * dtype.itemsize
    if len(body) < need:
        raise DataError(path, "element vertex", f"{vertex.count} vertices of {dtype.itemsize} bytes need "
                                                f"{need} bytes but the file holds {len(body)} after its header "
                                                "(truncated file?)")
    rec = np.frombuffer(body, dtype=dtype, count=vertex.count)
    return np.stack([rec[k].astype(np.float64) for k in "xyz"], -1).reshape(-1, 3)


def read_ply_points(path: Path, field: str) -> np.ndarray:
    """The finite x, y, z (N, 3) of the vertices of the PLY file ``path`` (named by ``field`` of its dataset)."""
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise DataError(path, field, "file is missing") from None
    except OSError as exc:
        raise DataError(path, field, f"cannot read ({exc.strerror or exc})") from None
    lines, body = split_ply(raw, path, field)
    fmt, elements = parse_header(lines, path)
    vertex = vertex_element(elements, path)
    if fmt == "ascii":
        pts = ascii_vertices(body, vertex, len(lines) + 2, path)
    else:
        pts = binary_vertices(body, vertex, BYTE_ORDERS[fmt], path)  # type: ignore[arg-type]
    return pts[np.all(np.isfinite(pts), axis=1)]
