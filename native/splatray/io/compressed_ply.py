"""PlayCanvas / SuperSplat "compressed PLY".

Element `chunk`: per 256 consecutive splats, the float bounds min_/max_ x y z, min_/max_scale_ x y z (log
scales) and optionally min_/max_ r g b. Element `vertex`: four uint32 per splat, each a fixed-point value
within its chunk's bounds:
  packed_position  x 11 bits | y 10 bits | z 11 bits (high to low)
  packed_scale     the same layout, between the log-scale bounds
  packed_rotation  2 bits naming the largest of rot_0..3 (w,x,y,z), then the other three in order, 10 bits
                   each, in -1/sqrt(2)..1/sqrt(2); the largest is rebuilt as positive
  packed_color     r g b opacity, 8 bits each; r g b are the band-0 colour (between the chunk's colour bounds
                   when present), opacity is activated
Optional element `sh`: uchar f_rest_0..M-1 (channel-major as in a 3DGS PLY), v -> ((v + 0.5)/256 - 0.5) * 8,
with 0 and 255 mapped to the ends of the range, -4 and 4. Axes are those of the 3DGS scene it was made from (RDF).
"""

from __future__ import annotations

import numpy as np
import plyfile

from ..cloud import SH_C0, GaussianCloud, morton_order, sh_coefficient_count
from .encodings import exp_f32, quaternions_from_smallest_three, smallest_three
from .files import write_atomically
from .ply_parsing import columns, element, property_names
from .errors import SplatFileError

CHUNK_SIZE = 256
_AXES = ("x", "y", "z")
_BOUNDS = tuple(f"{side}_{axis}" for side in ("min", "max") for axis in _AXES)
_SCALE_BOUNDS = tuple(f"{side}_scale_{axis}" for side in ("min", "max") for axis in _AXES)
_COLOR_BOUNDS = tuple(f"{side}_{channel}" for side in ("min", "max") for channel in "rgb")
_PACKED = ("packed_position", "packed_rotation", "packed_scale", "packed_color")
# (shift, bits) of the fields of each packed word, high bits first.
_FIELDS_11_10_11 = ((21, 11), (11, 10), (0, 11))
_FIELDS_8888 = ((24, 8), (16, 8), (8, 8), (0, 8))
_FIELDS_ROTATION = ((20, 10), (10, 10), (0, 10))
_SH_RANGE = 8.0


def is_compressed(ply: plyfile.PlyData) -> bool:
    """Whether the file uses the compressed layout (recognised by its chunk element or packed properties)."""
    vertex = next((e for e in ply.elements if e.name == "vertex"), None)
    return _has_element(ply, "chunk") or (vertex is not None and "packed_position" in property_names(vertex))


def decode(ply: plyfile.PlyData, source: str) -> GaussianCloud:
    chunks = element(ply, "chunk", source)
    vertex = element(ply, "vertex", source)
    n = vertex.count
    expected_chunks = -(-n // CHUNK_SIZE)
    if chunks.count != expected_chunks:
        raise SplatFileError(source, f"element 'chunk': {chunks.count} rows, but {n} vertices need "
                         f"{expected_chunks} chunks of {CHUNK_SIZE}")
    position, rotation, scale, color = columns(vertex, _PACKED, source, dtype=np.uint32).T
    # Each splat's bounds: its chunk's row, repeated.
    owner = np.arange(n) // CHUNK_SIZE
    bounds = columns(chunks, _BOUNDS, source, dtype=np.float64)[owner]
    scale_bounds = columns(chunks, _SCALE_BOUNDS, source, dtype=np.float64)[owner]

    rgba = _unorm_fields(color, _FIELDS_8888)
    rgb = rgba[:, :3]
    if "min_r" in property_names(chunks):
        rgb = _lerp(columns(chunks, _COLOR_BOUNDS, source, dtype=np.float64)[owner], rgb)
    sh = ((rgb - 0.5) / SH_C0).astype(np.float32)[:, None, :]
    if _has_element(ply, "sh"):
        sh = np.concatenate([sh, _decode_sh(element(ply, "sh", source), n, source)], axis=1)
    return GaussianCloud(_lerp(bounds, _unorm_fields(position, _FIELDS_11_10_11)),
                         exp_f32(_lerp(scale_bounds, _unorm_fields(scale, _FIELDS_11_10_11))),
                         _unpack_rotations(rotation), rgba[:, 3], sh, source=source)


def _has_element(ply: plyfile.PlyData, name: str) -> bool:
    return any(e.name == name for e in ply.elements)


def _unorm_fields(words: np.ndarray, fields) -> np.ndarray:
    """The (shift, bits) bit fields of uint32 `words`, each as a fraction 0..1: float64 (N, len(fields))."""
    return np.stack([((words >> shift) & ((1 << bits) - 1)) / ((1 << bits) - 1) for shift, bits in fields], axis=1)


def _lerp(bounds: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per column, min + t (max - min), for bounds (N, 2C) laid out as C minima then C maxima."""
    low, high = np.split(bounds, 2, axis=1)
    return low * (1 - t) + high * t


def _unpack_rotations(words: np.ndarray) -> np.ndarray:
    smaller = (_unorm_fields(words, _FIELDS_ROTATION) - 0.5) * np.sqrt(2)
    return quaternions_from_smallest_three((words >> 30).astype(np.intp), smaller)


def _decode_sh(sh_element: plyfile.PlyElement, n: int, source: str) -> np.ndarray:
    """The band 1.. coefficients (N, K-1, 3) from the `sh` element's channel-major bytes (f_rest_0..M-1, as in a
    3DGS PLY): the bytes are reordered first, so that the table lookup writes the coefficients in place."""
    if sh_element.count != n:
        raise SplatFileError(source, f"element 'sh': {sh_element.count} rows, expected one per vertex ({n})")
    count = len(sh_element.properties)
    if count not in {3 * (sh_coefficient_count(d) - 1) for d in (1, 2, 3)}:
        raise SplatFileError(source, f"element 'sh': {count} properties; expected 9, 24 or 45 (SH degree 1..3)")
    codes = np.arange(256)
    unit = np.where(codes == 0, 0.0, np.where(codes == 255, 1.0, (codes + 0.5) / 256))
    values = ((unit - 0.5) * _SH_RANGE).astype(np.float32)
    codes = columns(sh_element, [f"f_rest_{i}" for i in range(count)], source, dtype=np.uint8)
    return values[codes.reshape(n, 3, count // 3).transpose(0, 2, 1)]


def write_compressed_ply(cloud: GaussianCloud, path) -> None:
    """Write the cloud as a compressed PLY, atomically. The Gaussians are stored in Morton order (as PlayCanvas
    writes them), so that each chunk of 256 is compact in space and its bounds are tight: the file's Gaussian i is
    the cloud's `morton_order(cloud.means)[i]`."""
    cloud = cloud.subset(morton_order(cloud.means))
    n = len(cloud)
    count = -(-n // CHUNK_SIZE)
    padded = count * CHUNK_SIZE

    def chunked(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-chunk minima and maxima (chunks, C) of `values` (N, C), and each value's fraction within them."""
        filled = np.concatenate([values, np.repeat(values[-1:], padded - n, axis=0)]) if n else values
        blocks = filled.reshape(count, CHUNK_SIZE, values.shape[1])
        low, high = blocks.min(1), blocks.max(1)
        span = np.where(high > low, high - low, 1.0)
        owner = np.arange(n) // CHUNK_SIZE
        return np.hstack([low, high]), (values - low[owner]) / span[owner]

    position_bounds, position = chunked(cloud.means.astype(np.float64))
    scale_bounds, scale = chunked(np.log(cloud.scales.astype(np.float64)))
    color_bounds, color = chunked(0.5 + SH_C0 * cloud.sh[:, 0, :].astype(np.float64))
    rgba = np.hstack([color, cloud.opacities[:, None].astype(np.float64)])
    chunks = np.hstack([position_bounds, scale_bounds, color_bounds]).astype(np.float32)

    vertex = np.empty(n, [(name, "<u4") for name in _PACKED])
    vertex["packed_position"] = _pack_unorm(position, _FIELDS_11_10_11)
    vertex["packed_scale"] = _pack_unorm(scale, _FIELDS_11_10_11)
    vertex["packed_color"] = _pack_unorm(rgba, _FIELDS_8888)
    vertex["packed_rotation"] = _pack_rotations(cloud.rotations)
    elements = [plyfile.PlyElement.describe(np.ascontiguousarray(chunks).view(
                    [(name, "<f4") for name in _BOUNDS + _SCALE_BOUNDS + _COLOR_BOUNDS])[:, 0], "chunk"),
                plyfile.PlyElement.describe(vertex, "vertex")]
    if cloud.sh_degree:
        rest = cloud.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * (cloud.sh.shape[1] - 1)).astype(np.float64)
        quantised = np.clip(np.floor((rest / _SH_RANGE + 0.5) * 256), 0, 255).astype(np.uint8)
        elements.append(plyfile.PlyElement.describe(np.ascontiguousarray(quantised).view(
            [(f"f_rest_{i}", "u1") for i in range(rest.shape[1])])[:, 0], "sh"))
    write_atomically(path, plyfile.PlyData(elements, byte_order="<").write)


def _pack_unorm(fractions: np.ndarray, fields) -> np.ndarray:
    """uint32 words holding each column of `fractions` (0..1) rounded to its field's bits."""
    words = np.zeros(len(fractions), np.uint32)
    for column, (shift, bits) in enumerate(fields):
        top = (1 << bits) - 1
        words |= np.clip(np.round(fractions[:, column] * top), 0, top).astype(np.uint32) << shift
    return words


def _pack_rotations(rotations: np.ndarray) -> np.ndarray:
    largest, others = smallest_three(rotations)
    return (largest.astype(np.uint32) << 30) | _pack_unorm(others / np.sqrt(2) + 0.5, _FIELDS_ROTATION)
