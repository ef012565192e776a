"""antimatter15 .splat: no header, 32 bytes per splat, little endian.

  position   3 x float32
  scale      3 x float32, linear
  color      4 x uint8: r g b, and opacity a (activated: a/255); f_dc = (c/255 - 0.5) / SH_C0
  rotation   4 x uint8: w x y z, each (q - 128) / 128

SH degree 0. Axes are those of the 3DGS scene it was converted from (RDF).
"""

from __future__ import annotations

import os

import numpy as np

from ..cloud import GaussianCloud
from .errors import SplatFileError

RECORD = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("color", "u1", 4), ("rotation", "u1", 4)])


def read_splat(path, source: str) -> GaussianCloud:
    size = os.path.getsize(path)
    if size == 0:
        raise SplatFileError(source, f"the file is empty (a .splat holds {RECORD.itemsize} bytes per splat)")
    if size % RECORD.itemsize:
        raise SplatFileError(source, f"size {size} bytes is not a multiple of the {RECORD.itemsize}-byte splat "
                         f"record (truncated by {size % RECORD.itemsize} bytes, or not a .splat)")
    records = np.fromfile(path, dtype=RECORD)
    color = records["color"] / 255.0
    return GaussianCloud.from_colors(records["position"], records["scale"], (records["rotation"] - 128.0) / 128.0,
                                     color[:, 3], color[:, :3], source=source)
