"""Niantic SPZ: versions 2 and 3 (one gzip stream, or the same bytes uncompressed) and version 4 (a plain header,
then one zstd stream per attribute). All integers little endian.

Versions 2-3, gzip of: a 16-byte header (u32 magic 0x5053474e "NGSP", u32 version, u32 numPoints, u8 shDegree,
u8 fractionalBits, u8 flags, u8 reserved), then the attributes of all points, one attribute after the other.
Uncompressed, a file is those bytes as they are (it starts with "NGSP", as version 4 does; the version tells them
apart).
Version 4: a 32-byte header (magic, version, numPoints, shDegree, fractionalBits, flags as above, u8
numStreams, u32 tocByteOffset, 12 reserved bytes), optional vendor extensions up to tocByteOffset, a table of
contents of numStreams (u64 compressed size, u64 uncompressed size), then the zstd streams back to back, one
per non-empty attribute.

Attributes, in order, per point:
  positions  3 x 24-bit signed fixed point with fractionalBits fraction bits
  alphas     u8 opacity * 255
  colors     3 x u8: f_dc * 0.15 * 255 + 127.5
  scales     3 x u8: (log scale + 10) * 16
  rotations  version 2: x y z as u8 (q + 1) * 127.5 of the unit quaternion with w >= 0, w rebuilt;
             version 3+: "smallest three" in 32 bits: 2 bits naming the largest of x y z w, then the other
             three in order, 10 bits each (sign bit, then 9 bits of magnitude / (1/sqrt 2))
  sh         (K-1) x 3 u8 (coefficient-major, colour inner): (v - 128) / 128

SPZ stores RUB axes (x right, y up, z back: OpenGL). The reader returns the 3DGS PLY convention, RDF (x right,
y down, z forward), as every splatray loader does: a 180-degree turn about x, with the SH rotated with it.
Vendor extensions are skipped, and the antialiasing flag is ignored (it concerns rasterised rendering).
"""

from __future__ import annotations

import gzip
import math
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard

from ..cloud import GaussianCloud, sh_coefficient_count
from ..sh import sh_rotation_matrices
from .encodings import exp_f32, quaternions_from_smallest_three, smallest_three
from .files import write_atomically
from .errors import SplatFileError

MAGIC = 0x5053474E
GZIP_MAGIC = b"\x1f\x8b"
NGSP_MAGIC = MAGIC.to_bytes(4, "little")
LEGACY_VERSIONS = (2, 3)
NGSP_VERSIONS = (4,)
COLOR_SCALE = 0.15

_LEGACY_HEADER = struct.Struct("<3I4B")
_NGSP_HEADER = struct.Struct("<3I4BI12x")
_TOC_ENTRY = struct.Struct("<2Q")
# Deflate expands at most about 1032-fold; a count needing more than that many bytes per compressed byte lies.
_DEFLATE_MAX_RATIO = 1032
_STREAM_PIECE = 1 << 24


@dataclass(frozen=True)
class _Header:
    version: int
    count: int
    sh_degree: int
    fractional_bits: int

    def attribute_sizes(self) -> dict[str, int]:
        """Bytes of each attribute for all points, in file order."""
        per_point = {"positions": 9, "alphas": 1, "colors": 3, "scales": 3,
                     "rotations": 3 if self.version == 2 else 4,
                     "sh": 3 * (sh_coefficient_count(self.sh_degree) - 1)}
        return {name: self.count * size for name, size in per_point.items()}


def read_spz(path, source: str) -> GaussianCloud:
    """The Gaussians of an SPZ file, in RDF axes, not yet sanitized."""
    return decode_spz(Path(path).read_bytes(), source)


def decode_spz(data: bytes, source: str) -> GaussianCloud:
    """The Gaussians of SPZ bytes (a file, or a glTF buffer view), in RDF axes, not yet sanitized."""
    if data[:2] == GZIP_MAGIC:
        header, attributes = _read_gzip(data, source)
    elif data[:4] == NGSP_MAGIC:
        version = int.from_bytes(data[4:8], "little")
        header, attributes = (_read_uncompressed if version in LEGACY_VERSIONS else _read_ngsp)(data, source)
    else:
        raise SplatFileError(source, f"wrong magic bytes {data[:4].hex()}: an SPZ file is a gzip stream (1f8b) "
                         "or starts with 'NGSP'")
    return _unpack(header, attributes, source)


class _HalfTurn:
    """The 180-degree turn about the x or the z axis, applied exactly: every position, quaternion component and SH
    coefficient keeps or flips its sign (each real SH basis function is even or odd under it), nothing rounds."""

    # Per axis: the quaternion (w, x, y, z) of a Gaussian's rotation R after the turn T, T R = (axis as a pure
    # quaternion) q, as a permutation and signs of q's components.
    _QUATERNIONS = {0: ([1, 0, 3, 2], [-1, 1, -1, 1]), 2: ([3, 2, 1, 0], [-1, -1, 1, 1])}

    def __init__(self, axis: int):
        self.axes = np.where(np.arange(3) == axis, 1, -1).astype(np.float32)
        self.order, signs = self._QUATERNIONS[axis]
        self.quaternion_signs = np.float32(signs)
        self.sh_signs = np.concatenate([[1.0]] + [np.round(np.diag(m)) for m in sh_rotation_matrices(
            np.diag(self.axes.astype(np.float64)), 3)]).astype(np.float32)

    def rotations(self, rotations: np.ndarray) -> np.ndarray:
        return rotations[:, self.order] * self.quaternion_signs

    def __call__(self, cloud: GaussianCloud) -> GaussianCloud:
        return GaussianCloud(cloud.means * self.axes, cloud.scales, self.rotations(cloud.rotations), cloud.opacities,
                             cloud.sh * self.sh_signs[:cloud.sh.shape[1], None], source=cloud.source)


# RUB <-> RDF (SPZ's and glTF's axes <-> the 3DGS PLY's) is the turn about x; RDF <-> LUF (the axes in which an SPZ
# stream inside glTF is unpacked, KHR_gaussian_splatting_compression_spz_2) the turn about z. Each is its own inverse.
_ABOUT_X = _HalfTurn(0)
turn_rub_rdf = _ABOUT_X
turn_rdf_luf = _HalfTurn(2)


def _read_gzip(data: bytes, source: str) -> tuple[_Header, dict[str, bytes]]:
    # Decompressed incrementally: the header first, then only what its count needs, which deflate's largest
    # ratio must allow, so that no count allocates more than the file could hold.
    stream = zlib.decompressobj(wbits=16 + zlib.MAX_WBITS)
    try:
        head = stream.decompress(data, _LEGACY_HEADER.size)
        if len(head) < _LEGACY_HEADER.size:
            raise SplatFileError(source, f"header: the stream holds {len(head)} bytes, the header needs "
                                         f"{_LEGACY_HEADER.size} (truncated)")
        magic, version, count, sh_degree, fractional_bits, _flags, _reserved = _LEGACY_HEADER.unpack_from(head)
        header = _checked_header(magic, version, LEGACY_VERSIONS, count, sh_degree, fractional_bits, source)
        sizes = header.attribute_sizes()
        needed = sum(sizes.values())
        if needed > _DEFLATE_MAX_RATIO * len(data):
            raise SplatFileError(source, f"header field 'numPoints': {count} points need {needed} bytes, more "
                                         f"than {len(data)} compressed bytes can hold (corrupt)")
        payload = stream.decompress(stream.unconsumed_tail, needed) if needed else b""
    except zlib.error as error:
        raise SplatFileError(source, f"gzip stream is truncated or corrupt ({error})") from None
    if len(payload) < needed:
        raise SplatFileError(source, f"header field 'numPoints': {count} points need {needed} bytes of "
                                     f"attributes, the stream holds {len(payload)} (truncated, or the count is wrong)")
    return header, _split(payload, sizes)


def _read_uncompressed(data: bytes, source: str) -> tuple[_Header, dict[str, bytes]]:
    """Versions 2-3 without the gzip stream: the same header and attributes, stored as they are."""
    if len(data) < _LEGACY_HEADER.size:
        raise SplatFileError(source, f"header: the file holds {len(data)} bytes, the header needs "
                                     f"{_LEGACY_HEADER.size} (truncated)")
    magic, version, count, sh_degree, fractional_bits, _flags, _reserved = _LEGACY_HEADER.unpack_from(data)
    header = _checked_header(magic, version, LEGACY_VERSIONS, count, sh_degree, fractional_bits, source)
    sizes = header.attribute_sizes()
    payload = memoryview(data)[_LEGACY_HEADER.size:]
    if len(payload) < sum(sizes.values()):
        raise SplatFileError(source, f"header field 'numPoints': {count} points need {sum(sizes.values())} bytes "
                                     f"of attributes, the file holds {len(payload)} after its header (truncated, or "
                                     "the count is wrong)")
    return header, _split(payload, sizes)


def _split(payload, sizes: dict[str, int]) -> dict[str, bytes]:
    """The attributes of versions 2-3, one after the other; any bytes after them are vendor extensions (not read)."""
    attributes, offset = {}, 0
    for name, size in sizes.items():
        attributes[name] = payload[offset:offset + size]
        offset += size
    return attributes


def _read_ngsp(data: bytes, source: str) -> tuple[_Header, dict[str, bytes | bytearray]]:
    if len(data) < _NGSP_HEADER.size:
        raise SplatFileError(source, f"header: the file holds {len(data)} bytes, the header needs "
                         f"{_NGSP_HEADER.size} (truncated)")
    (magic, version, count, sh_degree, fractional_bits, _flags, stream_count,
     toc_offset) = _NGSP_HEADER.unpack_from(data)
    header = _checked_header(magic, version, NGSP_VERSIONS, count, sh_degree, fractional_bits, source)
    sizes = header.attribute_sizes()
    streamed = [name for name, size in sizes.items() if size]
    if stream_count != len(streamed):
        raise SplatFileError(source, f"header field 'numStreams': {stream_count}, expected {len(streamed)} "
                         f"(one per non-empty attribute: {', '.join(streamed)})")
    toc_end = toc_offset + stream_count * _TOC_ENTRY.size
    if toc_offset < _NGSP_HEADER.size or toc_end > len(data):
        raise SplatFileError(source, f"header field 'tocByteOffset': {toc_offset} puts the table of contents "
                         f"outside the file ({len(data)} bytes) or inside the header (truncated, or corrupt)")
    attributes = {name: b"" for name in sizes}
    offset = toc_end
    for i, name in enumerate(streamed):
        compressed, uncompressed = _TOC_ENTRY.unpack_from(data, toc_offset + i * _TOC_ENTRY.size)
        if uncompressed != sizes[name]:
            raise SplatFileError(source, f"stream '{name}': the table of contents gives {uncompressed} bytes, "
                             f"{count} points need {sizes[name]} (the header count or the table is wrong)")
        if offset + compressed > len(data):
            raise SplatFileError(source, f"stream '{name}': ends at byte {offset + compressed}, past the end of the "
                             f"file ({len(data)} bytes): truncated")
        attributes[name] = _unzstd(data[offset:offset + compressed], sizes[name], source, f"stream '{name}'")
        offset += compressed
    return header, attributes


def _checked_header(magic, version, versions, count, sh_degree, fractional_bits, source) -> _Header:
    if magic != MAGIC:
        raise SplatFileError(source, f"header field 'magic': 0x{magic:08x}, expected 0x{MAGIC:08x} ('NGSP')")
    if version not in versions:
        supported = "2, 3" if versions == LEGACY_VERSIONS else "2 and 3 uncompressed, 4 with zstd streams"
        raise SplatFileError(source, f"header field 'version': {version} is not supported in "
                                     f"{'a gzip' if versions == LEGACY_VERSIONS else 'an NGSP'} SPZ "
                                     f"(supported: {supported})")
    if sh_degree > 3:
        raise SplatFileError(source, f"header field 'shDegree': {sh_degree} is not supported (0..3)")
    return _Header(version, count, sh_degree, fractional_bits)


def _unzstd(chunk: bytes, size: int, source: str, where: str) -> bytearray:
    # A stream reader's output grows with what the data really holds, so a lying size allocates nothing.
    try:
        out = bytearray()
        with zstandard.ZstdDecompressor().stream_reader(chunk) as reader:
            while len(out) < size:
                piece = reader.read(min(size - len(out), _STREAM_PIECE))
                if not piece:
                    break
                out += piece
    except zstandard.ZstdError as error:
        raise SplatFileError(source, f"{where}: zstd data is truncated or corrupt ({error})") from None
    if len(out) != size:
        raise SplatFileError(source, f"{where}: decompresses to {len(out)} bytes, expected {size}")
    return out


def _unpack(header: _Header, attributes: dict[str, bytes], source: str) -> GaussianCloud:
    """The decoded attributes, turned from the file's RUB axes to RDF as they are decoded (turn_rub_rdf's sign
    flips, exact at any precision, so no second pass). Each byte attribute decodes through a 256-entry table
    (computed in float64, rounded once to float32), but for SH bands 1.., +-(code - 128) / 128, which float32
    computes exactly and faster than a lookup."""
    n = header.count
    codes = np.arange(256)
    dc = ((codes / 255.0 - 0.5) / COLOR_SCALE).astype(np.float32)
    count = sh_coefficient_count(header.sh_degree)
    # Bands 1.. in a contiguous array of their own, then joined to band 0: in place inside the (N, K, 3) array, the
    # same arithmetic takes twice as long (1 M Gaussians at SH 3: 0.78 s against 0.43 s).
    rest = np.frombuffer(attributes["sh"], np.uint8).reshape(n, count - 1, 3).astype(np.float32)
    rest -= 128.0
    rest *= _ABOUT_X.sh_signs[1:count, None] / 128.0  # band 0 keeps its sign
    sh = np.concatenate([dc[np.frombuffer(attributes["colors"], np.uint8).reshape(n, 1, 3)], rest], axis=1)
    return GaussianCloud(
        _fixed_point_positions(attributes["positions"], n, header.fractional_bits) * _ABOUT_X.axes,
        exp_f32(codes / 16.0 - 10.0)[np.frombuffer(attributes["scales"], np.uint8).reshape(n, 3)],
        _ABOUT_X.rotations(_rotations(attributes["rotations"], n, header.version)),
        (codes / 255.0).astype(np.float32)[np.frombuffer(attributes["alphas"], np.uint8)],
        sh, source=source)


def _fixed_point_positions(raw: bytes, n: int, fractional_bits: int) -> np.ndarray:
    b = np.frombuffer(raw, np.uint8).reshape(n, 3, 3).astype(np.int32)
    value = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)
    value = np.where(value & 0x800000, value - (1 << 24), value)
    return value * 2.0 ** -fractional_bits


def _rotations(raw: bytes, n: int, version: int) -> np.ndarray:
    """Quaternions (N,4) as (w,x,y,z); SPZ orders its components x y z w."""
    if version == 2:
        xyz = np.frombuffer(raw, np.uint8).reshape(n, 3) / 127.5 - 1
        w = np.sqrt(np.maximum(0.0, 1 - (xyz * xyz).sum(axis=1)))
        return np.concatenate([w[:, None], xyz], axis=1)
    words = np.frombuffer(raw, "<u4").astype(np.uint32)
    fields = np.stack([(words >> shift) & 0x3FF for shift in (20, 10, 0)], axis=1)
    magnitude = (fields & 0x1FF) / 0x1FF * np.sqrt(0.5)
    smaller = np.where(fields & 0x200, -magnitude, magnitude)
    xyzw = quaternions_from_smallest_three((words >> 30).astype(np.intp), smaller)
    return xyzw[:, [3, 0, 1, 2]]


# ------------------------------------------------------------------------------------------------- writing

WRITTEN_VERSIONS = (3, 4)
DEFAULT_FRACTIONAL_BITS = 12
# Niantic's defaults: band 1 keeps 5 of the 8 bits, bands 2-3 keep 4.
DEFAULT_SH1_BITS, DEFAULT_SH_REST_BITS = 5, 4


def write_spz(cloud: GaussianCloud, path, *, version: int = 4, fractional_bits: int = DEFAULT_FRACTIONAL_BITS,
              sh1_bits: int = DEFAULT_SH1_BITS, sh_rest_bits: int = DEFAULT_SH_REST_BITS) -> None:
    """Write the cloud as SPZ (version 4, or 3), atomically."""
    data = encode_spz(cloud, os.fspath(path), version=version, fractional_bits=fractional_bits,
                      sh1_bits=sh1_bits, sh_rest_bits=sh_rest_bits)
    write_atomically(path, lambda stream: stream.write(data))


def encode_spz(cloud: GaussianCloud, target: str, *, version: int = 4,
               fractional_bits: int = DEFAULT_FRACTIONAL_BITS, sh1_bits: int = DEFAULT_SH1_BITS,
               sh_rest_bits: int = DEFAULT_SH_REST_BITS) -> bytes:
    """SPZ bytes of an RDF cloud; `target` names the file in errors."""
    if version not in WRITTEN_VERSIONS:
        raise SplatFileError(target, f"SPZ version {version} cannot be written (writes {WRITTEN_VERSIONS})")
    if not 0 <= fractional_bits <= 23:
        raise SplatFileError(target, f"fractional bits {fractional_bits} outside 0..23")
    for name, bits in (("sh1_bits", sh1_bits), ("sh_rest_bits", sh_rest_bits)):
        if not 1 <= bits <= 8:
            raise SplatFileError(target, f"{name} {bits} outside 1..8")
    rub = turn_rub_rdf(cloud)
    n = len(rub)
    fixed = np.round(rub.means.astype(np.float64) * 2.0 ** fractional_bits)
    limit = 2 ** 23
    if n and np.abs(fixed).max() >= limit:
        raise SplatFileError(target, f"field 'means': positions beyond +-{limit / 2 ** fractional_bits:g} do not "
                                     f"fit SPZ's 24-bit fixed point with {fractional_bits} fractional bits "
                                     "(fewer fractional bits reach farther)")
    word = fixed.astype(np.int64) & 0xFFFFFF
    positions = np.stack([word & 0xFF, (word >> 8) & 0xFF, word >> 16], axis=-1).astype(np.uint8)
    alphas = _u8(rub.opacities * 255.0)
    colors = _u8(rub.sh[:, 0, :] * (COLOR_SCALE * 255.0) + 127.5)
    scales = _u8((np.log(rub.scales.astype(np.float64)) + 10.0) * 16.0)
    rotations = _smallest_three_words(rub.rotations)
    coefficient_bits = np.where(np.arange(rub.sh.shape[1] - 1) < 3, sh1_bits, sh_rest_bits)[None, :, None]
    bucket = 1 << (8 - coefficient_bits)  # divides 128, so the buckets' levels include 128 (zero)
    quantised = np.round(rub.sh[:, 1:, :].astype(np.float64) * 128.0 / bucket) * bucket + 128.0
    sh = np.clip(quantised, 0, 255).astype(np.uint8)
    attributes = [a.tobytes() for a in (positions, alphas, colors, scales, rotations, sh)]
    fields = (MAGIC, version, n, rub.sh_degree, fractional_bits, 0)
    if version == 3:
        return gzip.compress(_LEGACY_HEADER.pack(*fields, 0) + b"".join(attributes), compresslevel=6)
    streams = [(zstandard.ZstdCompressor(level=3).compress(a), len(a)) for a in attributes if a]
    toc = b"".join(_TOC_ENTRY.pack(len(c), size) for c, size in streams)
    return _NGSP_HEADER.pack(*fields, len(streams), _NGSP_HEADER.size) + toc + b"".join(c for c, _ in streams)


def _u8(values) -> np.ndarray:
    return np.clip(np.round(values), 0, 255).astype(np.uint8)


def _smallest_three_words(rotations: np.ndarray) -> np.ndarray:
    """Version 3+ rotation words: the index of the largest of x y z w in the top 2 bits, then each other
    component as a sign bit and 9 bits of magnitude / (1/sqrt 2), in x y z w order."""
    largest, others = smallest_three(rotations[:, [1, 2, 3, 0]])
    words = largest.astype(np.uint32)
    for column in range(3):
        magnitude = np.minimum(np.round(np.abs(others[:, column]) / math.sqrt(0.5) * 0x1FF), 0x1FF)
        words = words << 10 | (others[:, column] < 0).astype(np.uint32) << 9 | magnitude.astype(np.uint32)
    return words.astype("<u4")
