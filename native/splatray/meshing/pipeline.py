"""The stages of `mesh_cloud` (see the package's doc)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import fast_simplification
import numpy as np
import trimesh

from ..render import RenderCancelled, render
from . import STAGES, MeshSettings, surface, texture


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
