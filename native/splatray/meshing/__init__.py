"""Splats to a textured mesh: `mesh_cloud(cloud)` -> TexturedMesh, `save_mesh(mesh, path)` (.glb, .obj + .mtl +
.png, .ply with vertex colours). docs/meshing.md says how and how well.

Stages: the cloud's median depth from views all around it fused into a TSDF, marching cubes and the large
components (surface.py); decimation (fast-simplification); UVs (xatlas) and the texture baked from the splats
(texture.py); the file (export.py)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import fast_simplification
import numpy as np
import trimesh

from ..render import RenderCancelled, render
from . import surface, texture
from .export import MESH_SUFFIXES, save_mesh  # noqa: F401 (re-exported)

MAX_TEXTURE = 16384
MIN_TRIANGLES = 100
STAGES = ("views", "surface", "decimate", "unwrap", "bake")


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


@dataclass(frozen=True)
class TexturedMesh:
    """vertices (n,3), faces (m,3), normals (n,3), uvs (n,2) with v up, texture (s,s,3) uint8 sRGB; `source` maps
    each vertex to the welded vertex it copies (a UV seam splits one into several), for vertex colours."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    texture: np.ndarray
    source: np.ndarray
    voxel: float


Progress = Callable[[str, float], "bool | None"]


def mesh_cloud(cloud, settings: MeshSettings = MeshSettings(), color_space: str = "srgb",
               progress: Progress | None = None) -> TexturedMesh:
    """The textured mesh of `cloud`'s surface. progress(stage, fraction) is called through each of STAGES;
    returning False cancels (RenderCancelled)."""
    if len(cloud) == 0:
        raise ValueError("mesh: the cloud is empty")
    report = _Reporter(progress)
    # A render's own progress callback re-reports the stage's last fraction, so that a cancel reaches into it.
    def render_with(scene, camera, outputs):
        return render(scene, camera, method=settings.method, outputs=outputs, progress=lambda _: report.poll())

    grid = surface.fusion_grid(cloud, settings.voxel, settings.resolution)
    tsdf, weight = surface.fuse(cloud, color_space, grid, settings.views, settings.truncation, render_with,
                                report.stage("views"))
    report("surface", 0.0)
    welded = surface.extract(tsdf, weight, grid, settings.min_component)
    del tsdf, weight
    report("decimate", 0.0)
    if len(welded.faces) > settings.triangles:
        points, faces = fast_simplification.simplify(welded.vertices, welded.faces,
                                                     1 - settings.triangles / len(welded.faces))
        welded = trimesh.Trimesh(points, faces, process=False)
    report("unwrap", 0.0)
    normals = np.asarray(welded.vertex_normals, np.float32)
    source, faces, uvs = texture.unwrap(welded.vertices, welded.faces, normals, settings.texture, settings.padding)
    vertices = np.asarray(welded.vertices, np.float32)[source]
    image = texture.bake(cloud, color_space, vertices, normals[source], faces, uvs, settings.texture, grid.voxel,
                         render_with, report.stage("bake"))
    report("bake", 1.0)
    return TexturedMesh(vertices, faces, normals[source], uvs, image, source, grid.voxel)


class _Reporter:
    """Calls progress(stage, fraction); its False raises RenderCancelled."""

    def __init__(self, progress: Progress | None) -> None:
        self.progress, self.last = progress, (STAGES[0], 0.0)

    def __call__(self, stage: str, fraction: float) -> bool:
        self.last = (stage, fraction)
        if self.progress is not None and self.progress(stage, fraction) is False:
            raise RenderCancelled(f"mesh: cancelled at {stage}")
        return True

    def stage(self, stage: str):
        return lambda fraction: self(stage, fraction)

    def poll(self) -> bool:
        return self(*self.last)
