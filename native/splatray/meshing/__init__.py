"""Splats to a textured mesh: `mesh_cloud(cloud)` -> TexturedMesh, `save_mesh(mesh, path)` (.glb, .obj + .mtl +
.png, .ply with vertex colours). docs/meshing.md says how and how well.

Stages: the cloud's median depth from views all around it fused into a TSDF, marching cubes and the large
components (surface.py); decimation (fast-simplification); UVs (xatlas) and the texture baked from the splats
(texture.py); the file (export.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_TEXTURE = 16384
MIN_TRIANGLES = 100
STAGES = ("views", "surface", "decimate", "unwrap", "bake")
MESH_SUFFIXES = (".glb", ".obj", ".ply")
# What needs scikit-image, scipy, trimesh and xatlas loads on first use (PEP 562), so that importing the settings
# (the CLI's parser, the add-on's operator) costs nothing.
_LAZY = {"mesh_cloud": "pipeline", "TexturedMesh": "pipeline", "save_mesh": "export"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class MeshSettings:
    """voxel: the TSDF's voxel size (scene units); None: the cloud's extent / resolution.
    views: median-depth renders around the cloud. truncation: the TSDF's band, in voxels (wider fills out thin
    parts and the silhouette, and rounds edges more: docs/meshing.md). triangles: the most the mesh keeps. texture: its size (square).
    padding: texels between two charts. min_component: a piece whose area is under this share of the largest
    piece's is a floater and dropped. method: the render method of the depth and texture rays."""

    voxel: float | None = None
    resolution: int = 192
    views: int = 48
    truncation: float = 2.0
    triangles: int = 200_000
    texture: int = 2048
    padding: int = 4
    min_component: float = 0.05
    method: str = "kbuffer"

    def __post_init__(self) -> None:
        if self.voxel is not None and not (np.isfinite(self.voxel) and self.voxel > 0):
            raise ValueError(f"mesh: voxel {self.voxel} must be a positive size")
        if not 8 <= self.resolution <= 2048:
            raise ValueError(f"mesh: resolution {self.resolution} must be in [8, 2048] voxels")
        if self.views < 6:
            raise ValueError(f"mesh: views {self.views} must be at least 6")
        if not 1 <= self.truncation <= 64:
            raise ValueError(f"mesh: truncation {self.truncation} must be in [1, 64] voxels")
        if self.triangles < MIN_TRIANGLES:
            raise ValueError(f"mesh: triangles {self.triangles} must be at least {MIN_TRIANGLES}")
        if not 16 <= self.texture <= MAX_TEXTURE:
            raise ValueError(f"mesh: texture {self.texture} must be in [16, {MAX_TEXTURE}] texels")
        if not 0 <= self.padding <= 64:
            raise ValueError(f"mesh: padding {self.padding} must be in [0, 64] texels")
        if not 0 <= self.min_component <= 1:
            raise ValueError(f"mesh: min_component {self.min_component} must be in [0, 1]")
