"""sr.render(): one entry point for every render method, over a cloud or a Scene."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import _core
from .camera import Camera
from .cloud import GaussianCloud
from .scene import Scene
from .settings import METHODS, SH_VIEWS, RenderSettings  # noqa: F401 (re-exported)


class RenderCancelled(Exception):
    """The progress callback asked the render to stop."""


@dataclass
class Image:
    rgba: np.ndarray     # (H,W,4) float32, linear, premultiplied over transparent black
    depth: np.ndarray    # (H,W) float32, alpha-weighted distance along the camera ray, inf where empty
    hits: np.ndarray     # (H,W) int32, Gaussians composited on the camera rays (summed over samples)
    normal: np.ndarray   # (H,W,3) float32, shading normal of the first surface (0 where none)
    albedo: np.ndarray   # (H,W,3) float32, colour of the first visible matter, Gaussians and surfaces
    samples: np.ndarray  # (H,W) int32, samples taken (adaptive sampling stops some pixels early)
    gaussian_alpha: np.ndarray    # (H,W) float32, the Gaussians' alpha in front of the first surface
    surface_coverage: np.ndarray  # (H,W) float32, the share of camera rays that reach an opaque surface
    stats: dict = field(default_factory=dict)

    @property
    def alpha(self) -> np.ndarray:
        return self.rgba[..., 3]


def _native_camera(camera: Camera) -> _core.Camera:
    c = _core.Camera()
    c.set_camera_to_world(camera.matrix.astype(np.float32))
    c.width, c.height = camera.width, camera.height
    c.orthographic = camera.projection == "orthographic"
    c.half_x, c.half_y = camera.image_plane_half_extent()
    shift_scale = 2 * max(c.half_x, c.half_y)
    c.offset_x, c.offset_y = camera.shift_x * shift_scale, camera.shift_y * shift_scale
    c.aperture_radius, c.focus_distance = camera.aperture_radius, camera.focus_distance
    c.clip_start, c.clip_end = camera.clip_start, camera.clip_end
    return c


def render(target: GaussianCloud | Scene, camera: Camera, method: str = "kbuffer", progress=None,
           **settings) -> Image:
    """Renders a cloud or a Scene through `camera`.

    progress: optional callable(fraction_done) called as tiles finish; returning False cancels the render
    (RenderCancelled is raised). Settings: see RenderSettings.
    """
    options = RenderSettings(method=method, **settings)
    if isinstance(target, GaussianCloud):
        scene = Scene()
        scene.add_cloud(target)
    elif isinstance(target, Scene):
        scene = target
    else:
        raise TypeError(f"render: expected a GaussianCloud or a Scene, got {type(target).__name__}")
    start = time.perf_counter()
    scene._native.prepare(options.alpha_min, options.bound_scale)
    built = time.perf_counter()

    native_camera, native_settings = _native_camera(camera), options.native()
    h, w = camera.height, camera.width
    image = Image(np.zeros((h, w, 4), np.float32), np.full((h, w), np.inf, np.float32), np.zeros((h, w), np.int32),
                  np.zeros((h, w, 3), np.float32), np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.int32),
                  np.zeros((h, w), np.float32), np.zeros((h, w), np.float32))
    totals = {"rays": 0, "composited": 0, "traversals": 0}
    tiles = native_camera.tile_count
    # Without a callback one call does it all; with one, chunks small enough for a responsive bar and cancel.
    chunk = tiles if progress is None else max(1, tiles // 64)
    for begin in range(0, tiles, chunk):
        end = min(tiles, begin + chunk)
        stats = _core.render_tiles(scene._native, native_camera, native_settings, image.rgba, image.depth,
                                   image.hits, image.normal, image.albedo, image.samples, image.gaussian_alpha,
                                   image.surface_coverage, begin, end)
        for key in totals:
            totals[key] += stats[key]
        if progress is not None and progress(end / tiles) is False:
            raise RenderCancelled(f"render cancelled after {end} of {tiles} tiles")
    done = time.perf_counter()
    image.stats = dict(totals, seconds=done - built, build_seconds=built - start, gaussians=scene.gaussian_count,
                       method=method)
    return image
