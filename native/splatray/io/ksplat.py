""".ksplat, the format of mkkellogg's GaussianSplats3D (its SplatBuffer, version 0.1): compression levels 0, 1
and 2, SH degrees 0-2. No signature; all numbers little endian.

  file header, 4096 bytes: u8 versionMajor, u8 versionMinor, 2 unused, u32 maxSectionCount, u32 sectionCount,
      u32 maxSplatCount, u32 splatCount, u16 compressionLevel, 2 unused, f32 x 3 sceneCenter, f32 minSH, f32 maxSH
  a 1024-byte header per section (maxSectionCount of them): u32 splatCount, u32 maxSplatCount, u32 bucketSize,
      u32 bucketCount, f32 bucketBlockSize, u16 bucketStorageSizeBytes, 2 unused, u32 compressionScaleRange,
      u32 storageSizeBytes, u32 fullBucketCount, u32 partiallyFilledBucketCount, u16 shDegree
  the sections back to back: u32 length of each partially filled bucket, bucketCount bucket centres (3 x f32),
      then maxSplatCount splats

A splat: centre, scale (linear), rotation (w x y z), colour (4 x u8: r g b = (0.5 + SH_C0 f_dc) * 255, opacity *
255), then the SH bands 1-2 of each channel, band by band (band 1: r r r g g g b b b; band 2: 5 r, 5 g, 5 b).
  level 0: every number f32 (44 bytes at SH 0)
  level 1: centre 3 x u16, an offset from its bucket's centre: (u - range) * bucketBlockSize / 2 / range, range
           the section's compressionScaleRange (32767 where 0); scale, rotation and SH f16 (24 bytes at SH 0)
  level 2: as level 1, but SH u8: minSH + u / 255 * (maxSH - minSH) (-1.5 and 1.5 where 0)
Splats fill the full buckets first (bucketSize each), then the partially filled ones in order. The axes are the
source scene's, as converted from a 3DGS PLY (RDF).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from ..cloud import SH_C0, GaussianCloud, sh_coefficient_count
from .errors import SplatFileError

HEADER_BYTES, SECTION_HEADER_BYTES = 4096, 1024
LEVELS = (0, 1, 2)
MAX_SH_DEGREE = 2
DEFAULT_SCALE_RANGE = 32767  # compressionScaleRange of levels 1-2 when the header holds 0
DEFAULT_SH_RANGE = (-1.5, 1.5)  # minSH, maxSH when the header holds 0
_HEADER = struct.Struct("<2B2x4IH2x3f2f")
_SECTION = struct.Struct("<4IfH2x4IH")
_BUCKET_CENTRE_BYTES = 12


def _splat_dtype(level: int, sh_degree: int) -> np.dtype:
    real, half = "<f4", "<f2"
    fields = [("center", real if level == 0 else "<u2", 3), ("scale", real if level == 0 else half, 3),
              ("rotation", real if level == 0 else half, 4), ("color", "u1", 4)]
    rest = 3 * (sh_coefficient_count(sh_degree) - 1)
    if rest:
        fields.append(("sh", {0: real, 1: half, 2: "u1"}[level], rest))
    return np.dtype(fields)


def read_ksplat(path, source: str) -> GaussianCloud:
    """The Gaussians of a .ksplat file, in the file's axes (RDF), not yet sanitized."""
    data = Path(path).read_bytes()
    if len(data) < HEADER_BYTES:
        raise SplatFileError(source, f"header: the file holds {len(data)} bytes, the header needs {HEADER_BYTES} "
                                     "(truncated, or not a .ksplat)")
    (major, minor, section_count, _loaded_sections, splat_count, _loaded_splats, level,
     _cx, _cy, _cz, sh_min, sh_max) = _HEADER.unpack_from(data)
    if major != 0 or minor < 1:
        raise SplatFileError(source, f"header field 'version': {major}.{minor} is not supported (reads 0.1 and "
                                     "later 0.x)")
    if level not in LEVELS:
        raise SplatFileError(source, f"header field 'compressionLevel': {level} is not one of 0, 1, 2")
    sections_start = HEADER_BYTES + section_count * SECTION_HEADER_BYTES
    if sections_start > len(data):
        raise SplatFileError(source, f"header field 'maxSectionCount': {section_count} section headers need "
                                     f"{sections_start} bytes, the file holds {len(data)} (truncated, or corrupt)")
    sh_range = tuple(default if value == 0 or math.isnan(value) else value
                     for value, default in zip((sh_min, sh_max), DEFAULT_SH_RANGE))
    parts, offset = [], sections_start
    for index in range(section_count):
        part, offset = _section(data, index, level, sh_range, offset, source)
        parts.append(part)
    held = sum(len(part[0]) for part in parts)
    if held != splat_count:
        raise SplatFileError(source, f"header field 'maxSplatCount': {splat_count}, the sections hold {held} splats")
    if not parts:
        return GaussianCloud(np.zeros((0, 3), np.float32), np.ones((0, 3), np.float32),
                             np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros((0, 1, 3), np.float32),
                             source=source)
    coefficients = max(part[4].shape[1] for part in parts)
    means, scales, rotations, opacities = (np.concatenate([part[f] for part in parts]) for f in range(4))
    sh = np.concatenate([_padded(part[4], coefficients) for part in parts])
    return GaussianCloud(means, scales, rotations, opacities, sh, source=source)


def _padded(sh: np.ndarray, count: int) -> np.ndarray:
    """Sections of lower SH degrees padded with zero coefficients to the file's highest."""
    return np.pad(sh, ((0, 0), (0, count - sh.shape[1]), (0, 0)))


def _section(data: bytes, index: int, level: int, sh_range, offset: int, source: str):
    """The decoded arrays of section `index`, whose data starts at `offset`, and the offset after it."""
    where = f"section {index}"
    (_loaded, count, bucket_size, bucket_count, block_size, bucket_bytes, scale_range, _storage, full_buckets,
     partial_buckets, sh_degree) = _SECTION.unpack_from(data, HEADER_BYTES + index * SECTION_HEADER_BYTES)
    if sh_degree > MAX_SH_DEGREE:
        raise SplatFileError(source, f"{where} field 'shDegree': {sh_degree} is not supported (0..{MAX_SH_DEGREE})")
    if level >= 1 and bucket_bytes != _BUCKET_CENTRE_BYTES:
        raise SplatFileError(source, f"{where} field 'bucketStorageSizeBytes': {bucket_bytes}, expected "
                                     f"{_BUCKET_CENTRE_BYTES} (3 x f32)")
    if level >= 1 and full_buckets + partial_buckets != bucket_count:
        raise SplatFileError(source, f"{where} field 'bucketCount': {bucket_count}, but {full_buckets} full and "
                                     f"{partial_buckets} partially filled buckets")
    dtype = _splat_dtype(level, sh_degree)
    splats_start = offset + 4 * partial_buckets + bucket_bytes * bucket_count
    end = splats_start + count * dtype.itemsize
    if end > len(data):
        raise SplatFileError(source, f"{where}: {count} splats of {dtype.itemsize} bytes and {bucket_count} buckets "
                                     f"end at byte {end}, the file holds {len(data)} (truncated, or a count is wrong)")
    splats = np.frombuffer(data, dtype, count, splats_start)
    if level == 0:
        means = splats["center"].astype(np.float32)
    else:
        lengths = np.frombuffer(data, "<u4", partial_buckets, offset).astype(np.int64)
        sizes = np.concatenate([np.full(full_buckets, bucket_size, np.int64), lengths])
        if sizes.sum() != count:
            raise SplatFileError(source, f"{where}: its buckets hold {int(sizes.sum())} splats, its field "
                                         f"'maxSplatCount' says {count}")
        centres = np.frombuffer(data, "<f4", 3 * bucket_count, offset + 4 * partial_buckets).reshape(-1, 3)
        range_ = np.float64(scale_range or DEFAULT_SCALE_RANGE)
        with np.errstate(invalid="ignore", over="ignore"):  # a non-finite block size gives rows sanitizing drops
            means = ((splats["center"] - range_) * (np.float64(block_size) / 2 / range_)
                     + np.repeat(centres.astype(np.float64), sizes, axis=0)).astype(np.float32)
    rest = np.zeros((count, 0, 3), np.float32)
    if "sh" in dtype.names:
        raw = splats["sh"].astype(np.float64)
        if level == 2:
            raw = sh_range[0] + raw / 255.0 * (sh_range[1] - sh_range[0])
        bands = [raw[:, :9].reshape(count, 3, 3)] + ([raw[:, 9:].reshape(count, 3, 5)] if sh_degree == 2 else [])
        rest = np.concatenate([band.transpose(0, 2, 1) for band in bands], axis=1).astype(np.float32)
    color = splats["color"] / 255.0
    sh = np.concatenate([((color[:, :3] - 0.5) / SH_C0)[:, None, :].astype(np.float32), rest], axis=1)
    return (means, splats["scale"].astype(np.float32), splats["rotation"].astype(np.float32),
            color[:, 3].astype(np.float32), sh), end
