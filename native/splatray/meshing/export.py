"""Writing a TexturedMesh (trimesh's exporters), each file atomically: .glb (the texture inside), .obj with its
.mtl and .png beside it, .ply with the texture's colour at each vertex."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from ..io.files import write_atomically
from . import MESH_SUFFIXES


def textured(mesh, material) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_normals=mesh.normals, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=mesh.uvs, material=material))


def vertex_colours(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The welded mesh (a vertex per source vertex) with each vertex's texel colour (bilinear), RGBA uint8."""
    size = mesh.texture.shape[0]
    count = int(mesh.source.max()) + 1
    uv = np.zeros((count, 2), np.float32)
    uv[mesh.source] = mesh.uvs
    x = np.clip(uv[:, 0] * size - 0.5, 0, size - 1)
    y = np.clip((1 - uv[:, 1]) * size - 0.5, 0, size - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, size - 1), np.minimum(y0 + 1, size - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    t = mesh.texture.astype(np.float32)
    rgb = (t[y0, x0] * (1 - fx) * (1 - fy) + t[y0, x1] * fx * (1 - fy) + t[y1, x0] * (1 - fx) * fy
           + t[y1, x1] * fx * fy)
    vertices = np.zeros((count, 3), np.float32)
    vertices[mesh.source] = mesh.vertices
    colours = np.concatenate([np.round(rgb), np.full((count, 1), 255)], 1).astype(np.uint8)
    return vertices, mesh.source[mesh.faces], colours


def save_mesh(mesh, path) -> list[Path]:
    """Writes `mesh` to `path` by its suffix (MESH_SUFFIXES); returns the files written."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"{path}: cannot write '{suffix}' meshes: use one of {', '.join(MESH_SUFFIXES)}")
    image = Image.fromarray(mesh.texture)
    if suffix == ".glb":
        material = trimesh.visual.material.PBRMaterial(baseColorTexture=image, metallicFactor=0.0,
                                                       roughnessFactor=1.0, name="splats")
        files = {path.name: textured(mesh, material).export(file_type="glb")}
    elif suffix == ".ply":
        vertices, faces, colours = vertex_colours(mesh)
        files = {path.name: trimesh.Trimesh(vertices, faces, vertex_colors=colours, process=False)
                 .export(file_type="ply")}
    else:  # the texture is the colour itself: white diffuse, no ambient or specular term
        material = trimesh.visual.material.SimpleMaterial(image=image, diffuse=(255, 255, 255, 255),
                                                          ambient=(0, 0, 0, 255), specular=(0, 0, 0, 255),
                                                          name=path.stem)
        text, files = trimesh.exchange.obj.export_obj(textured(mesh, material), include_texture=True,
                                                      return_texture=True, mtl_name=path.stem + ".mtl", header=None)
        files = {**files, path.name: text.encode()}  # the .obj that names the others is written last
    written = []
    try:
        for name, data in files.items():
            target = path.with_name(name)
            write_atomically(target, lambda stream, data=data: stream.write(data))
            written.append(target)
    except BaseException:
        for target in written:
            target.unlink(missing_ok=True)
        raise
    return written
