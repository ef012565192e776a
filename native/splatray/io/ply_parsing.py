"""Reading PLY files with plyfile, and fetching elements and properties with errors that name them."""

from __future__ import annotations

import os

import numpy as np
import plyfile

from .errors import SplatFileError

# A header longer than this is not a splat file's (3DGS headers are about 1.5 KB).
MAX_HEADER_BYTES = 1 << 20
# Row counts above this are refused before anything is allocated (2^40 rows would be terabytes).
MAX_ROWS = 1 << 40
_TYPE_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
               "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def parse_ply(path, source: str) -> plyfile.PlyData:
    """All elements of the PLY file, any encoding (binary little/big endian, ASCII).

    The header is checked first (text, unique names, counts that the file's size can hold), so that no
    declared count allocates more than the file could fill. Binary files are memory-mapped copy-on-write: the
    source file is never written.
    """
    _check_header(path, source)
    try:
        return plyfile.PlyData.read(path, mmap="c")
    except plyfile.PlyElementParseError as error:
        raise SplatFileError(source, _describe_element_error(error)) from None
    except plyfile.PlyHeaderParseError as error:
        where = f"PLY header line {error.line}" if error.line else "PLY header"
        raise SplatFileError(source, f"{where}: {error.message}") from None
    except (ValueError, TypeError, OverflowError, MemoryError) as error:
        raise SplatFileError(source, f"PLY data: {error}") from None


def _check_header(path, source: str) -> None:
    with open(path, "rb") as stream:
        head = stream.read(MAX_HEADER_BYTES)
    end = head.find(b"end_header")
    if end < 0:
        raise SplatFileError(source, "PLY header: no 'end_header' line in the first "
                                     f"{MAX_HEADER_BYTES} bytes (truncated, or not a PLY)")
    try:
        lines = head[:end].decode("ascii").splitlines()
    except UnicodeDecodeError as error:
        line = head[:error.start].count(b"\n") + 1
        raise SplatFileError(source, f"PLY header line {line}: byte 0x{head[error.start]:02x} is not ASCII") from None
    data_bytes = os.path.getsize(path) - (head.index(b"\n", end) + 1 if b"\n" in head[end:] else len(head))
    text = any(line.split()[:2] == ["format", "ascii"] for line in lines)
    elements: dict[str, list] = {}
    current = None
    for number, line in enumerate(lines, 1):
        words = line.split()
        if words[:1] == ["element"] and len(words) == 3:
            name, count = words[1], _count(words[2], source, number)
            if name in elements:
                raise SplatFileError(source, f"PLY header line {number}: element '{name}' is declared twice")
            current = elements[name] = [count, set(), 0]
        elif words[:1] == ["property"] and current is not None and len(words) >= 3:
            name = words[-1]
            if name in current[1]:
                raise SplatFileError(source, f"PLY header line {number}: property '{name}' is declared twice "
                                             "in one element")
            current[1].add(name)
            # A list takes at least its count's bytes.
            current[2] += _TYPE_SIZES.get(words[2] if words[1] == "list" else words[1], 1)
    # The least each row can take: two characters per value in ASCII ("0 "), the scalars' bytes in binary.
    needed = sum(count * (2 * len(names) if text else row_bytes) for count, names, row_bytes in elements.values())
    if needed > data_bytes:
        name, (count, *_) = max(elements.items(), key=lambda item: item[1][0])
        raise SplatFileError(source, f"element '{name}': the header declares {count} rows, which need at least "
                                     f"{needed} bytes of data; the file holds {data_bytes} (truncated, or the "
                                     "count is wrong)")


def _count(word: str, source: str, line: int) -> int:
    try:
        count = int(word)
    except ValueError:
        raise SplatFileError(source, f"PLY header line {line}: element count '{word}' is not an integer") from None
    if not 0 <= count <= MAX_ROWS:
        raise SplatFileError(source, f"PLY header line {line}: element count {count} is outside 0..{MAX_ROWS}")
    return count


def _describe_element_error(error: plyfile.PlyElementParseError) -> str:
    element = error.element
    if error.message == "early end-of-file":
        return (f"element '{element.name}': the header declares {element.count} rows but the data "
                f"ends after {error.row} (file truncated, or the header count is wrong)")
    where = f"element '{element.name}'" if element is not None else "PLY data"
    if error.row is not None:
        where += f", row {error.row}"
    if error.prop is not None:
        where += f", property '{error.prop.name}'"
    return f"{where}: {error.message}"


def element(ply: plyfile.PlyData, name: str, source: str) -> plyfile.PlyElement:
    for candidate in ply.elements:
        if candidate.name == name:
            return candidate
    present = ", ".join(f"'{e.name}'" for e in ply.elements) or "none"
    raise SplatFileError(source, f"element '{name}' is missing (elements present: {present})")


def property_names(element: plyfile.PlyElement) -> list[str]:
    return [p.name for p in element.properties]


def columns(element: plyfile.PlyElement, names, source: str, dtype=np.float32) -> np.ndarray:
    """The named scalar properties of `element` as one (N, len(names)) array of `dtype`.

    Where the properties are adjacent columns of `dtype` in a binary file of one property type (the usual 3DGS
    PLY), the result is a strided view of the memory-mapped rows, copied by whoever consumes it: one pass over
    the file instead of one per property."""
    available = {p.name: p for p in element.properties}
    for name in names:
        if name not in available:
            raise SplatFileError(source, f"element '{element.name}': property '{name}' is missing")
        if isinstance(available[name], plyfile.PlyListProperty):
            raise SplatFileError(source, f"element '{element.name}': property '{name}' is a list, expected a scalar")
    data = element.data
    field_types = {data.dtype.fields[name][0] for name in data.dtype.names}
    if len(field_types) == 1 and data.dtype.itemsize == len(data.dtype.names) * next(iter(field_types)).itemsize:
        field = next(iter(field_types))
        matrix = np.ascontiguousarray(data).view(field).reshape(element.count, len(data.dtype.names))
        position = {name: i for i, name in enumerate(data.dtype.names)}
        indices = [position[name] for name in names]
        start = indices[0] if indices else 0
        if field == dtype and indices == list(range(start, start + len(indices))):
            return matrix[:, start:start + len(indices)]
        return matrix[:, indices].astype(dtype, copy=False)
    out = np.empty((element.count, len(names)), dtype=dtype)
    for i, name in enumerate(names):
        out[:, i] = data[name]
    return out


def sh_from_ply_columns(dc: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """SH (N,K,3) from f_dc (N,3) and the channel-major f_rest columns (N, 3*(K-1)) of a 3DGS PLY, in one pass
    over each (both may be strided views of the file). Copied channel by channel: runs of K-1 values, which
    numpy copies faster than K-1 runs of 3."""
    n, k = len(dc), 1 + rest.shape[1] // 3
    sh = np.empty((n, k, 3), np.float32)
    sh[:, 0, :] = dc
    for channel in range(3):
        sh[:, 1:, channel] = rest[:, channel * (k - 1):(channel + 1) * (k - 1)]
    return sh
