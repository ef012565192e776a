"""UVs by xatlas, and the texture baked from the splats: each texel's ray comes from just outside the surface along
its normal and composites the cloud down to the surface (Camera.from_rays); gutters take the nearest texel's
colour, as Blender's bake margin does."""

from __future__ import annotations

import numpy as np
import xatlas
from scipy.ndimage import distance_transform_edt

from ..camera import Camera
from ..cloud import morton_order
from ..imageio import linear_to_srgb
from ..scene import Scene

OUTSIDE_VOXELS = 2.0  # a texel's ray starts this far outside the surface ...
INSIDE_VOXELS = 3.0   # ... and ends this far inside it
MIN_ALPHA = 0.05      # a texel whose ray met less than this is a gutter (filled from its neighbours)
RAYS_PER_BATCH = 1 << 20


BLOCK_TRIANGLES = 16_000  # xatlas's packing time grows faster than its charts: larger meshes are unwrapped in blocks
PACKING = 0.7             # the share of an atlas that xatlas's charts fill, to estimate their texel density


def unwrap(vertices, faces, normals, size: int, padding: int, block_triangles: int = BLOCK_TRIANGLES):
    """UVs (v up, OBJ's convention) in one size x size image with `padding` texels between charts: returns the
    vertex of the input each new vertex copies (n,), the new faces (m,3) and their UVs (n,2).

    A mesh of more than `block_triangles` is cut into k x k blocks of nearby triangles (Morton order of their
    centroids), each unwrapped by xatlas into its own tile of the image."""
    vertices, faces = np.asarray(vertices, np.float32), np.asarray(faces, np.int64)
    tiles = int(np.ceil(np.sqrt(len(faces) / block_triangles)))
    order = morton_order(vertices[faces].mean(1)) if tiles > 1 else np.arange(len(faces))
    tile = size // tiles
    sources, new_faces, all_uvs, offset = [], [], [], 0
    for index, block in enumerate(np.array_split(order, tiles * tiles)):
        used, local = np.unique(faces[block], return_inverse=True)
        source, block_faces, uvs = _unwrap_block(vertices[used], local.reshape(-1, 3), normals[used], tile, padding)
        row, column = divmod(index, tiles)
        pixels = uvs * (tile - 2) + 1 + np.array([column, row]) * tile  # a texel of margin at each tile's side
        sources.append(used[source])
        new_faces.append(block_faces + offset)
        all_uvs.append(pixels / size)
        offset += len(source)
    uvs = np.concatenate(all_uvs)
    uvs[:, 1] = 1 - uvs[:, 1]
    return np.concatenate(sources), np.concatenate(new_faces), uvs.astype(np.float32)


def _unwrap_block(vertices, faces, normals, size: int, padding: int):
    """xatlas's charts packed at the texel density estimated to fill a size x size tile, in one pass (asked for a
    resolution, xatlas searches for the density, packing many times); the UVs, in [0, 1] of the tile, are then
    scaled to fill it."""
    atlas = xatlas.Atlas()
    atlas.add_mesh(vertices, faces.astype(np.uint32), np.ascontiguousarray(normals, np.float32))
    area = 0.5 * np.linalg.norm(np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]],
                                         vertices[faces[:, 2]] - vertices[faces[:, 0]]), axis=1).sum()
    pack = xatlas.PackOptions()
    pack.padding, pack.bilinear, pack.blockAlign = padding, True, True
    pack.texels_per_unit = float(np.sqrt(PACKING * size * size / max(area, 1e-30)))
    atlas.generate(xatlas.ChartOptions(), pack)
    if atlas.atlas_count != 1:
        raise ValueError(f"mesh: xatlas made {atlas.atlas_count} atlases, not one")
    source, new_faces, uvs = atlas[0]
    uvs = uvs * (np.array([atlas.width, atlas.height]) / max(atlas.width, atlas.height))
    return source.astype(np.int64), new_faces.astype(np.int64), uvs


def texel_coordinates(uvs: np.ndarray, size: int) -> np.ndarray:
    """UVs (v up) -> continuous texel coordinates (column, row from the top) where texel centres are integers."""
    return np.stack([uvs[:, 0] * size - 0.5, (1 - uvs[:, 1]) * size - 0.5], -1)


def rasterize(corners: np.ndarray, size: int, reach: float = 1.0, block: int = 1 << 22):
    """The texels within `reach` texels of each triangle (so that bilinear lookups at a chart's border read its own
    colour): yields (texel index, triangle, barycentrics of the nearest point of the triangle (k,3), distance
    outside it in texels (k,)) in blocks.

    corners: (m,3,2) texel coordinates of the triangles' corners."""
    low = np.clip(np.ceil(corners.min(1) - reach), 0, size - 1).astype(np.int64)
    high = np.clip(np.floor(corners.max(1) + reach), 0, size - 1).astype(np.int64)
    span = np.maximum(high - low + 1, 0)
    counts = span[:, 0] * span[:, 1]
    begin = 0
    while begin < len(corners):
        end = begin + max(1, int(np.searchsorted(np.cumsum(counts[begin:]), block)))
        triangle = np.repeat(np.arange(begin, end), counts[begin:end])
        local = np.arange(len(triangle)) - np.repeat(np.cumsum(counts[begin:end]) - counts[begin:end], counts[begin:end])
        width = span[triangle, 0]
        texel = np.stack([low[triangle, 0] + local % width, low[triangle, 1] + local // width], -1).astype(np.float64)
        a, b, c = (corners[triangle, k] for k in range(3))
        # Signed distance (texels, positive inside) to each edge's line, opposite corners a, b, c.
        distances = []
        for p, q in ((b, c), (c, a), (a, b)):
            edge = q - p
            length = np.maximum(np.linalg.norm(edge, axis=1), 1e-12)
            distances.append(((texel[:, 0] - p[:, 0]) * edge[:, 1] - (texel[:, 1] - p[:, 1]) * edge[:, 0]) / length)
        signed = np.stack(distances, -1)
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        signed *= -np.sign(area)[:, None]  # the same sign inside whichever way the triangle winds
        outside = np.maximum(-signed.min(1), 0)
        keep = (outside <= reach) & (area != 0)
        # Barycentrics from the edge distances, clamped onto the triangle for a texel outside it.
        heights = np.abs(area)[:, None] / np.stack([np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1),
                                                    np.linalg.norm(b - a, axis=1)], -1).clip(1e-12)
        weights = np.clip(signed / heights.clip(1e-12), 0, None)
        weights /= weights.sum(1, keepdims=True).clip(1e-12)
        index = (texel[:, 1] * size + texel[:, 0]).astype(np.int64)
        yield index[keep], triangle[keep], weights[keep].astype(np.float32), outside[keep].astype(np.float32)
        begin = end


def nearest_triangles(texels, triangles, weights, outside):
    """One candidate per texel: the triangle it lies in, else the nearest."""
    order = np.lexsort((outside, texels))
    _, first = np.unique(texels[order], return_index=True)
    chosen = order[first]
    return texels[chosen], triangles[chosen], weights[chosen]


def bake(cloud, color_space: str, vertices, normals, faces, uvs, size: int, voxel: float, render, progress):
    """The (size, size, 3) uint8 sRGB texture: what the splats show at each texel's point of the surface."""
    scene = Scene()
    # An sRGB cloud's composite is the display value a photo shows: read it raw (placed as linear) and store it as
    # the sRGB texel; a linear cloud's composite is encoded below.
    scene.add_cloud(cloud, color_space="linear")
    corners = texel_coordinates(uvs, size)[faces]
    texels, triangles, weights = nearest_triangles(*(np.concatenate(parts) for parts in zip(*rasterize(corners, size))))
    colour = np.zeros((size * size, 3), np.float32)
    filled = np.zeros(size * size, bool)
    outside, inside = OUTSIDE_VOXELS * voxel, INSIDE_VOXELS * voxel
    batches = range(0, len(texels), RAYS_PER_BATCH)
    for done, begin in enumerate(batches):
        end = min(begin + RAYS_PER_BATCH, len(texels))
        tri, w = faces[triangles[begin:end]], weights[begin:end, :, None]
        points = (vertices[tri] * w).sum(1)
        normal = (normals[tri] * w).sum(1)
        # Where the vertex normals cancel (a degenerate corner), the triangle's own, else any direction.
        flat = np.linalg.norm(normal, axis=1) < 1e-6
        normal[flat] = np.cross(vertices[tri[flat, 1]] - vertices[tri[flat, 0]],
                                vertices[tri[flat, 2]] - vertices[tri[flat, 0]])
        normal[np.linalg.norm(normal, axis=1) < 1e-12] = (0.0, 0.0, 1.0)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        width = 1024  # the rays as an image of this width: the engine traces its pixels in 4 x 2 packets, in tiles
        rows = -(-len(points) // width)
        pad = rows * width - len(points)
        origins = np.concatenate([points + outside * normal, np.repeat(points[-1:] + outside * normal[-1:], pad, 0)])
        directions = np.concatenate([-normal, np.repeat(-normal[-1:], pad, 0)])
        camera = Camera.from_rays(origins.reshape(rows, width, 3), directions.reshape(rows, width, 3), 0.0,
                                  outside + inside)
        rgba = render(scene, camera, outputs=("rgba",)).rgba.reshape(-1, 4)[: len(points)]
        seen = rgba[:, 3] >= MIN_ALPHA
        index = texels[begin:end][seen]
        colour[index] = rgba[seen, :3] / rgba[seen, 3:]
        filled[index] = True
        progress((done + 1) / len(batches))
    if not filled.any():
        raise ValueError("mesh: no texel's ray met the splats: the surface lies away from them")
    # Gutters and texels the splats missed take the colour of the nearest baked texel.
    nearest = distance_transform_edt(~filled.reshape(size, size), return_distances=False, return_indices=True)
    image = colour.reshape(size, size, 3)[nearest[0], nearest[1]]
    if color_space == "linear":
        image = linear_to_srgb(np.clip(image, 0, 1))
    return np.clip(np.round(np.clip(image, 0, 1) * 255), 0, 255).astype(np.uint8)
