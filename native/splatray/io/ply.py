"""3DGS PLY: the layout the reference trainer writes, and the PlayCanvas compressed variant (by dispatch).

One `vertex` element with float properties x y z, f_dc_0..2, f_rest_0..M-1 (channel-major: all red
coefficients, then green, then blue; M = 0, 9, 24 or 45 for SH degree 0..3), opacity (logit), scale_0..2 (log)
and rot_0..3 (w,x,y,z, unnormalised). Normals and any other properties are ignored; properties may come in any
order, in any PLY encoding. Axes are the file's own, which for 3DGS is RDF (x right, y down, z forward).
"""

from __future__ import annotations

import re

import numpy as np
import plyfile

from ..cloud import GaussianCloud, sh_coefficient_count
from . import compressed_ply
from .encodings import exp_f32, log_f32, logit_f32, sigmoid_f32
from .files import write_atomically
from .ply_parsing import columns, element, parse_ply, property_names, sh_from_ply_columns
from .errors import SplatFileError

POSITION = ("x", "y", "z")
NORMAL = ("nx", "ny", "nz")
DC = ("f_dc_0", "f_dc_1", "f_dc_2")
SCALE = ("scale_0", "scale_1", "scale_2")
ROTATION = ("rot_0", "rot_1", "rot_2", "rot_3")
OPACITY = "opacity"

_F_REST = re.compile(r"f_rest_(\d+)$")


def read_ply(path, source: str) -> GaussianCloud:
    """The Gaussians of a 3DGS PLY or a PlayCanvas compressed PLY, not yet sanitized."""
    ply = parse_ply(path, source)
    if compressed_ply.is_compressed(ply):
        return compressed_ply.decode(ply, source)
    vertex = element(ply, "vertex", source)
    rest_names = _f_rest_names(vertex, source)
    # Each group of columns is read on its own: a strided view of the file where its properties are adjacent.
    means, dc, rest, opacity, log_scales, rotations = (
        columns(vertex, names, source) for names in (POSITION, DC, rest_names, (OPACITY,), SCALE, ROTATION))
    return GaussianCloud(means, exp_f32(log_scales), rotations, sigmoid_f32(opacity[:, 0]),
                         sh_from_ply_columns(dc, rest), source=source)


def _vertex_properties(rest_names, normals=()) -> tuple[str, ...]:
    """The vertex properties in the order the 3DGS reference trainer writes them."""
    return POSITION + tuple(normals) + DC + tuple(rest_names) + (OPACITY,) + SCALE + ROTATION


def _f_rest_names(vertex: plyfile.PlyElement, source: str) -> list[str]:
    indices = sorted(int(m.group(1)) for m in map(_F_REST.match, property_names(vertex)) if m)
    count = len(indices)
    if count not in {3 * (sh_coefficient_count(d) - 1) for d in range(4)}:
        raise SplatFileError(source, f"element 'vertex': {count} f_rest_* properties; expected 0, 9, 24 or 45 "
                         "(SH degree 0..3)")
    if indices != list(range(count)):
        missing = sorted(set(range(count)) - set(indices))
        raise SplatFileError(source, f"element 'vertex': property 'f_rest_{missing[0]}' is missing "
                         f"(f_rest_* must be numbered 0..{count - 1})")
    return [f"f_rest_{i}" for i in indices]


def write_ply(cloud: GaussianCloud, path) -> None:
    """Write the cloud as a binary little-endian 3DGS PLY (zero normals), atomically."""
    n = len(cloud)
    rest = cloud.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * (cloud.sh.shape[1] - 1))
    table = np.concatenate([cloud.means, np.zeros((n, 3), np.float32), cloud.sh[:, 0, :], rest,
                            logit_f32(cloud.opacities)[:, None], log_f32(cloud.scales), cloud.rotations], axis=1)
    names = _vertex_properties([f"f_rest_{i}" for i in range(rest.shape[1])], NORMAL)
    vertices = np.ascontiguousarray(table, dtype="<f4").view([(name, "<f4") for name in names])[:, 0]
    ply = plyfile.PlyData([plyfile.PlyElement.describe(vertices, "vertex")], byte_order="<")
    write_atomically(path, ply.write)

