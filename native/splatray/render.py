"""sr.render(): one entry point for every render method, over a cloud or a Scene."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, fields

import numpy as np

from . import _core
from .camera import Camera
from .cloud import GaussianCloud
from .scene import Scene

METHODS = ("kbuffer", "exact", "stochastic", "volume")
SH_VIEWS = ("ray", "center")


class RenderCancelled(Exception):
    """The progress callback asked the render to stop."""


@dataclass(frozen=True)
class RenderSettings:
    """Every knob of a render; the defaults are 3DGS-compatible (see docs/rendering_model.md)."""

    method: str = "kbuffer"
    k: int = 256
    alpha_min: float = 1 / 255
    alpha_max: float = 0.99
    transmittance_min: float = 1e-4
    bound_scale: float = 1.0
    sh_view: str = "ray"
    spp: int = 1
    seed: int = 0
    threads: int = 0
    max_bounces: int = 12
    diffuse_bounces: int = 4
    glossy_bounces: int = 4
    transmission_bounces: int = 12
    transparent_bounces: int = 8
    russian_roulette_after: int = 3
    # Cycles' firefly remedies and defaults (docs/rendering_model.md, Fireflies).
    sample_clamp_direct: float = 0.0
    sample_clamp_indirect: float = 10.0
    blur_glossy: float = 1.0
    caustics_reflective: bool = True
    caustics_refractive: bool = True
    transparent_background: bool = True
    adaptive_threshold: float = 0.0
    adaptive_min_samples: int = 16
    # The volume method (docs/rendering_model.md): density scale and RayGaussX's step
    # min(max(t / volume_beta, volume_step_min) * T^(-1/3), volume_step_max), metres; the ablation switches.
    density_scale: float = 1.0
    volume_step_min: float = 0.002
    volume_step_max: float = 0.2
    volume_beta: float = 500.0
    volume_slab_steps: int = 8
    volume_adaptive_step: bool = True
    volume_skip_empty: bool = True

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"render: method '{self.method}' is not one of {METHODS}")
        if self.sh_view not in SH_VIEWS:
            raise ValueError(f"render: sh_view '{self.sh_view}' is not one of {SH_VIEWS}")
        for name in ("k", "spp"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"render: {name} must be at least 1, got {getattr(self, name)}")
        if not 0 < self.alpha_min <= self.alpha_max <= 1:
            raise ValueError(f"render: need 0 < alpha_min <= alpha_max <= 1, got {self.alpha_min}, {self.alpha_max}")
        if not 0 <= self.transmittance_min < 1:
            raise ValueError(f"render: transmittance_min {self.transmittance_min} must be in [0, 1)")
        if not self.bound_scale > 0:
            raise ValueError(f"render: bound_scale {self.bound_scale} must be positive")
        if self.threads < 0:
            raise ValueError(f"render: threads {self.threads} must be >= 0 (0 = all cores)")
        for name in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                     "transparent_bounces", "russian_roulette_after", "adaptive_min_samples"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"render: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("sample_clamp_direct", "sample_clamp_indirect", "blur_glossy"):
            if not 0 <= getattr(self, name) < np.inf:
                raise ValueError(f"render: {name} must be >= 0 (0: off), got {getattr(self, name)}")
        if not self.adaptive_threshold >= 0:
            raise ValueError(f"render: adaptive_threshold must be >= 0, got {self.adaptive_threshold}")
        if not 0 < self.volume_step_min <= self.volume_step_max < np.inf:
            raise ValueError(f"render: need 0 < volume_step_min <= volume_step_max, got {self.volume_step_min}, "
                             f"{self.volume_step_max}")
        if not 0 < self.volume_beta < np.inf:
            raise ValueError(f"render: volume_beta {self.volume_beta} must be positive")
        if int(self.volume_slab_steps) < 1:
            raise ValueError(f"render: volume_slab_steps must be at least 1, got {self.volume_slab_steps}")
        if not 0 <= self.density_scale < np.inf:
            raise ValueError(f"render: density_scale {self.density_scale} must be >= 0")

    def native(self) -> _core.RenderSettings:
        s = _core.RenderSettings()
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "method":
                value = getattr(_core.Method, value)
            elif f.name == "sh_view":
                value = getattr(_core.ShView, value)
            setattr(s, f.name, value)
        return s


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
