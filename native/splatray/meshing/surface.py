"""The surface of a cloud: median depths rendered from views all around it, fused into a truncated signed distance
field (TSDF), then marching cubes (scikit-image); small components are dropped as floaters."""

from __future__ import annotations

import math

import numpy as np
import trimesh
from scipy.ndimage import minimum_filter
from skimage.measure import marching_cubes

from ..camera import Camera
from ..scene import Scene

VIEW_FOV_DEG = 40.0
DEPTH_JUMP_VOXELS = 3.0  # a pixel this much deeper than one of its 8 neighbours lies at a depth edge


class Grid:
    """An axis-aligned grid of cubic voxels: `origin` is the centre of voxel (0, 0, 0)."""

    def __init__(self, low, high, voxel: float) -> None:
        self.voxel = float(voxel)
        self.shape = tuple(int(n) for n in np.maximum(np.ceil((np.asarray(high) - low) / voxel), 2).astype(int) + 1)
        self.origin = np.asarray(low, np.float64)


def bounds(cloud) -> tuple[np.ndarray, np.ndarray]:
    """The box of the cloud's bulk: the 0.5-99.5th percentiles of the centres of its visible Gaussians (opacity
    0.1 or more), so that a few far floaters do not stretch it."""
    visible = cloud.means[cloud.opacities >= 0.1]
    points = visible if len(visible) else cloud.means
    return np.percentile(points, 0.5, axis=0), np.percentile(points, 99.5, axis=0)


def fusion_grid(cloud, voxel: float | None, resolution: int) -> Grid:
    low, high = bounds(cloud)
    extent = float(np.max(high - low))
    if not extent > 0:
        raise ValueError("mesh: the cloud's Gaussians all lie at one point: there is no surface to find")
    voxel = voxel or extent / resolution
    margin = 0.05 * extent + 3 * voxel
    return Grid(low - margin, high + margin, voxel)


def view_cameras(grid: Grid, count: int) -> list[Camera]:
    """`count` cameras on a sphere around the grid (a Fibonacci lattice), each framing all of it, with pixels about
    a voxel wide at its centre."""
    high = grid.origin + (np.asarray(grid.shape) - 1) * grid.voxel
    centre, radius = (grid.origin + high) / 2, float(np.linalg.norm(high - grid.origin)) / 2
    half_fov = math.radians(VIEW_FOV_DEG) / 2
    distance = radius / math.sin(half_fov)
    pixels = int(np.clip(math.ceil(2 * distance * math.tan(half_fov) / grid.voxel), 64, 1024))
    cameras = []
    for i in range(count):
        z = 1 - 2 * (i + 0.5) / count
        phi = i * math.pi * (3 - math.sqrt(5))
        direction = np.array([math.sqrt(1 - z * z) * math.cos(phi), math.sqrt(1 - z * z) * math.sin(phi), z])
        up = (0, 0, 1) if abs(z) < 0.9 else (0, 1, 0)
        cameras.append(Camera.look_at(centre + distance * direction, centre, up, VIEW_FOV_DEG, pixels, pixels))
    return cameras


def integrate(tsdf: np.ndarray, weight: np.ndarray, grid: Grid, camera: Camera, depth: np.ndarray,
              truncation_voxels: float) -> None:
    """Fuses one view's median depth (distance along each pixel's ray; inf where the ray met nothing) into the
    running means `tsdf` (grid.shape, truncated to [-1, 1], positive outside) and their `weight`s, in place, one
    slab of constant x at a time (camera coordinates are affine in the voxel's index). A voxel further than
    `truncation_voxels` behind a view's depth learns nothing from it."""
    truncation = truncation_voxels * grid.voxel
    rotation = camera.matrix[:3, :3]
    half_x, half_y = camera.image_plane_half_extent()
    step = (grid.voxel * rotation).astype(np.float32)  # camera-space step of one voxel along each grid axis (rows)
    nx, ny, nz = grid.shape
    corner = ((grid.origin - camera.matrix[:3, 3]) @ rotation).astype(np.float32)
    plane = corner + np.arange(ny, dtype=np.float32)[:, None, None] * step[1] \
        + np.arange(nz, dtype=np.float32)[None, :, None] * step[2]
    for i in range(nx):
        local = plane + i * step[0]  # camera space: +X right, +Y up, looking down -Z
        ahead = -local[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            column = np.floor((local[..., 0] / ahead / half_x + 1) * (camera.width / 2))
            row = np.floor((1 - local[..., 1] / ahead / half_y) * (camera.height / 2))
        seen = (ahead > 0) & (column >= 0) & (column < camera.width) & (row >= 0) & (row < camera.height)
        observed = depth[np.where(seen, row, 0).astype(np.intp), np.where(seen, column, 0).astype(np.intp)]
        distance = observed - np.sqrt((local * local).sum(-1))
        update = seen & (distance >= -truncation)  # further behind (or NaN), the view says nothing of the voxel
        value = np.minimum(distance / truncation, 1)
        w = weight[i]
        tsdf[i] = np.where(update, (tsdf[i] * w + value) / (w + 1), tsdf[i])
        w += update


def extract(tsdf: np.ndarray, weight: np.ndarray, grid: Grid, min_component: float) -> trimesh.Trimesh:
    """Marching cubes at the TSDF's zero; a voxel no view saw counts as inside (it may be matter). Components whose
    area is under `min_component` of the largest one's are dropped."""
    field = np.where(weight > 0, tsdf, -1.0)
    field = np.pad(field, 1, constant_values=1.0)  # closes a surface that reaches the grid's side
    if not (field.min() < 0 < field.max()):
        raise ValueError(f"mesh: no surface at voxel size {grid.voxel:.4g}: every voxel is "
                         f"{'empty' if field.min() >= 0 else 'inside'}")
    vertices, faces, _, _ = marching_cubes(-field, level=0.0, spacing=(grid.voxel,) * 3, allow_degenerate=False)
    faces = faces[:, ::-1]  # scikit-image winds them inward for a field that is positive inside
    vertices += grid.origin - grid.voxel  # the pad moved the grid by one voxel
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pieces = mesh.split(only_watertight=False)
    if len(pieces) > 1:
        areas = np.array([piece.area for piece in pieces])
        mesh = trimesh.util.concatenate([p for p, a in zip(pieces, areas) if a >= min_component * areas.max()])
    return mesh


def fuse(cloud, color_space: str, grid: Grid, views: int, truncation_voxels: float, render,
         progress) -> tuple[np.ndarray, np.ndarray]:
    """The TSDF of the cloud from `views` median-depth renders; progress(fraction) after each."""
    scene = Scene()
    scene.add_cloud(cloud, color_space=color_space)
    tsdf = np.ones(grid.shape, np.float32)
    weight = np.zeros(grid.shape, np.float32)
    cameras = view_cameras(grid, views)
    for i, camera in enumerate(cameras):
        depth = render(scene, camera, outputs=("median_depth",)).median_depth
        # Each voxel reads its nearest pixel: one on the far side of a depth edge (empty beside a silhouette, or
        # on a surface behind another part), whose ray just missed the surface that crosses the voxel, would carve
        # it away. Such pixels say nothing (NaN); views where the voxel lies well clear of the edge carve it if it
        # is empty (docs/meshing.md: on lego, silhouette IoU 0.953 against 0.940 with empty pixels alone).
        depth[depth > minimum_filter(depth, size=3) + DEPTH_JUMP_VOXELS * grid.voxel] = np.nan
        integrate(tsdf, weight, grid, camera, depth, truncation_voxels)
        progress((i + 1) / len(cameras))
    return tsdf, weight
