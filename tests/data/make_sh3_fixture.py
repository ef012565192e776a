"""Writes tests/data/splats/sh3_generated.ply: a seeded SH-degree-3 scene in the canonical 3DGS PLY layout.

It stands in for a trained SH-3 file (the shared one is non-commercial and may not be copied): 9,080 Gaussians
with large coordinates, mostly faint opacities and every f_rest coefficient set, so the readers, the writer and
the SH rotation see all 62 properties. Run it again to rebuild the file; the seed makes it the same bytes.
"""

from pathlib import Path

import numpy as np
import plyfile

COUNT = 9080
OUT = Path(__file__).resolve().parent / "splats" / "sh3_generated.ply"


def main() -> None:
    rng = np.random.default_rng(7000)
    columns = {}
    means = rng.normal((20.0, -26.0, 330.0), (150.0, 120.0, 250.0), (COUNT, 3))
    for axis, name in enumerate("xyz"):
        columns[name] = means[:, axis]
    for name in ("nx", "ny", "nz"):
        columns[name] = np.zeros(COUNT)
    dc = rng.normal(0.3, 0.8, (COUNT, 3))
    for channel in range(3):
        columns[f"f_dc_{channel}"] = dc[:, channel]
    rest = rng.normal(0.0, 0.05, (COUNT, 45))  # channel-major: 15 R, then 15 G, then 15 B
    for index in range(45):
        columns[f"f_rest_{index}"] = rest[:, index]
    columns["opacity"] = rng.normal(-2.7, 1.6, COUNT)  # logits: median opacity about 0.06
    log_scales = rng.normal(2.8, 1.2, (COUNT, 3))
    for axis in range(3):
        columns[f"scale_{axis}"] = log_scales[:, axis]
    rotations = rng.normal(0.0, 0.5, (COUNT, 4)) + (0.5, 0.0, 0.0, 0.0)  # unnormalised, as trainers leave them
    for index in range(4):
        columns[f"rot_{index}"] = rotations[:, index]
    vertices = np.empty(COUNT, [(name, "<f4") for name in columns])
    for name, values in columns.items():
        vertices[name] = values
    plyfile.PlyData([plyfile.PlyElement.describe(vertices, "vertex")]).write(str(OUT))


if __name__ == "__main__":
    main()
