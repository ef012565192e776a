"""Cameras in Blender's convention: camera space is +X right, +Y up, looking down -Z.

Pixel (0,0) is the top-left pixel; with one sample per pixel, rays pass through pixel centres.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from . import _core

PROJECTIONS = ("perspective", "orthographic")
MAX_COORDINATE = _core.MAX_COORDINATE  # the ray tracer's reach: every ray starts within +-this on each axis


class FramingWarning(UserWarning):
    """Camera.framing found nothing it could frame and looks at the origin instead."""


def look_at_matrix(eye, target, up) -> np.ndarray:
    """Camera-to-world 4x4 matrix of a camera at `eye` looking at `target` with `up` roughly up."""
    eye, target, up = (np.asarray(v, dtype=np.float64).reshape(3) for v in (eye, target, up))
    forward = target - eye
    if not np.linalg.norm(forward) > 0:
        raise ValueError("Camera.look_at: eye and target coincide")
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if not np.linalg.norm(right) > 1e-9:
        raise ValueError("Camera.look_at: up is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -forward, eye
    return m


@dataclass(frozen=True)
class Camera:
    """A pinhole, orthographic or thin-lens camera.

    matrix: camera-to-world (4,4). fov_x_deg: horizontal field of view (perspective).
    ortho_width: width of the view in metres (orthographic). shift_x/shift_y: lens shift as a fraction of the
    larger image dimension (Blender's convention). aperture_radius > 0 with focus_distance gives depth of field.
    clip_start/clip_end bound every camera ray.
    rays: a camera of given rays (from_rays), (height * width, 8) float32: origin, unit direction, near, far per
    pixel, row-major from the top-left; the fields above are then unused.
    """

    matrix: np.ndarray
    width: int
    height: int
    fov_x_deg: float = 50.0
    projection: str = "perspective"
    ortho_width: float = 1.0
    shift_x: float = 0.0
    shift_y: float = 0.0
    aperture_radius: float = 0.0
    focus_distance: float = 1.0
    clip_start: float = 0.0
    clip_end: float = math.inf
    rays: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = np.array(self.matrix, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise ValueError(f"Camera: matrix must be a finite 4x4 matrix, got shape {m.shape}")
        object.__setattr__(self, "matrix", m)
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"Camera: resolution {self.width}x{self.height} must be at least 1x1")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if self.projection not in PROJECTIONS:
            raise ValueError(f"Camera: projection '{self.projection}' is not one of {PROJECTIONS}")
        if self.projection == "perspective" and not 0 < self.fov_x_deg < 180:
            raise ValueError(f"Camera: fov_x_deg {self.fov_x_deg} must be in (0, 180)")
        if self.projection == "orthographic" and not self.ortho_width > 0:
            raise ValueError(f"Camera: ortho_width {self.ortho_width} must be positive")
        if self.aperture_radius < 0 or (self.aperture_radius > 0 and not self.focus_distance > 0):
            raise ValueError("Camera: depth of field needs aperture_radius >= 0 and focus_distance > 0")
        if self.rays is not None:
            rays = np.ascontiguousarray(self.rays, dtype=np.float32)
            if rays.shape != (self.width * self.height, 8):
                raise ValueError(f"Camera: rays must be ({self.width * self.height}, 8), got {rays.shape}")
            object.__setattr__(self, "rays", rays)
        if not 0 <= self.clip_start < self.clip_end:
            raise ValueError(f"Camera: clip range [{self.clip_start}, {self.clip_end}] is empty")
        self.native()  # what the ray tracer cannot take (rays starting beyond MAX_COORDINATE, ...) fails here

    def native(self) -> _core.Camera:
        """The engine's camera; raises ValueError where the ray tracer cannot take it."""
        c = _core.Camera()
        c.set_camera_to_world(self.matrix.astype(np.float32))
        c.width, c.height = self.width, self.height
        c.orthographic = self.projection == "orthographic"
        c.half_x, c.half_y = self.image_plane_half_extent()
        shift_scale = 2 * max(c.half_x, c.half_y)
        c.offset_x, c.offset_y = self.shift_x * shift_scale, self.shift_y * shift_scale
        c.aperture_radius, c.focus_distance = self.aperture_radius, self.focus_distance
        c.clip_start, c.clip_end = self.clip_start, self.clip_end
        try:
            if self.rays is not None:
                c.set_rays(self.rays)
            c.validate()
        except ValueError as error:
            raise ValueError(f"Camera: {error}") from None
        return c

    @classmethod
    def look_at(cls, eye, target, up, fov_x_deg: float, width: int, height: int, **options) -> "Camera":
        return cls(look_at_matrix(eye, target, up), width, height, fov_x_deg=fov_x_deg, **options)

    @classmethod
    def from_rays(cls, origins, directions, near=0.0, far=math.inf) -> "Camera":
        """A camera whose pixel (row, column) traces one given ray: origins and directions (H,W,3) (directions are
        normalised), near and far (H,W) or scalars, the distances along it where the ray begins and ends."""
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions, dtype=np.float64)
        if origins.ndim != 3 or origins.shape[-1] != 3 or directions.shape != origins.shape:
            raise ValueError(f"Camera.from_rays: origins and directions must both be (H,W,3), got {origins.shape} "
                             f"and {directions.shape}")
        length = np.linalg.norm(directions, axis=-1, keepdims=True)
        if not (np.isfinite(length) & (length > 0)).all():
            raise ValueError("Camera.from_rays: every direction must be finite and not zero")
        height, width = origins.shape[:2]
        rays = np.empty((height, width, 8), np.float32)
        rays[..., :3], rays[..., 3:6] = origins, directions / length
        rays[..., 6], rays[..., 7] = near, far
        return cls(np.eye(4), width, height, rays=rays.reshape(-1, 8))

    @classmethod
    def orthographic(cls, eye, target, up, ortho_width: float, width: int, height: int, **options) -> "Camera":
        return cls(look_at_matrix(eye, target, up), width, height, projection="orthographic",
                   ortho_width=ortho_width, **options)

    @classmethod
    def framing(cls, points, width: int, height: int, fov_x_deg: float = 50.0, view_direction=(0, 0.35, 1),
                up=(0, -1, 0), margin: float = 1.1) -> "Camera":
        """A perspective camera looking along `view_direction` at the bulk of `points` (2nd-98th percentile box
        of those within the ray tracer's reach, MAX_COORDINATE).

        The defaults suit the 3DGS convention (y down, z forward): a view from slightly above, facing +z. Where no
        point can be framed (none, none within reach, or a box so large that the camera would stand beyond
        reach), it looks at the origin from (0, 0, -1), with a FramingWarning unless there were no points.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        direction = np.asarray(view_direction, dtype=np.float64)
        direction = direction / np.linalg.norm(direction)
        default = lambda: cls.look_at((0, 0, -1), (0, 0, 0), up, fov_x_deg, width, height)  # noqa: E731
        within = points[(np.abs(points) <= MAX_COORDINATE).all(1)]  # False for NaN too
        if len(within) == 0:
            if len(points):
                warnings.warn(f"Camera.framing: none of {len(points)} points lies within +-{MAX_COORDINATE:g}: "
                              "framing the origin instead", FramingWarning, stacklevel=2)
            return default()
        lower, upper = np.percentile(within, [2, 98], axis=0)
        centre, radius = (lower + upper) / 2, max(float(np.linalg.norm(upper - lower)) / 2, 1e-6)
        half_fov = math.atan(math.tan(math.radians(fov_x_deg) / 2) * min(1.0, height / width))
        distance = margin * radius / math.sin(half_fov)
        try:
            return cls.look_at(centre - distance * direction, centre, up, fov_x_deg, width, height)
        except ValueError as error:
            warnings.warn(f"Camera.framing: the bulk of the points ({lower} to {upper}) cannot be framed ({error}): "
                          "framing the origin instead", FramingWarning, stacklevel=2)
            return default()

    @property
    def position(self) -> np.ndarray:
        return self.matrix[:3, 3].copy()

    def with_resolution(self, width: int, height: int) -> "Camera":
        return replace(self, width=width, height=height)

    def image_plane_half_extent(self) -> tuple[float, float]:
        """Half width and half height of the image at distance 1 (perspective) or in metres (orthographic)."""
        aspect = self.height / self.width
        half_x = math.tan(math.radians(self.fov_x_deg) / 2) if self.projection == "perspective" else self.ortho_width / 2
        return half_x, half_x * aspect

    def pixel_rays(self, offsets=None) -> tuple[np.ndarray, np.ndarray]:
        """Origins and unit directions (H,W,3) of the pinhole / orthographic rays (no lens sampling).

        offsets: sub-pixel position in [0,1)^2 of the sample, (0.5, 0.5) by default (pixel centres).
        This is the definition the native ray generator implements; tests use it as their reference.
        """
        if self.rays is not None:
            rays = self.rays.reshape(self.height, self.width, 8).astype(np.float64)
            return rays[..., :3], rays[..., 3:6]
        ox, oy = (0.5, 0.5) if offsets is None else offsets
        half_x, half_y = self.image_plane_half_extent()
        shift_scale = 2 * max(half_x, half_y)
        i = (np.arange(self.width) + ox) / self.width
        j = (np.arange(self.height) + oy) / self.height
        px = (2 * i - 1) * half_x + self.shift_x * shift_scale
        py = (1 - 2 * j) * half_y + self.shift_y * shift_scale
        px, py = np.meshgrid(px, py)
        rot, eye = self.matrix[:3, :3], self.matrix[:3, 3]
        if self.projection == "perspective":
            d = np.stack([px, py, -np.ones_like(px)], -1) @ rot.T
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            o = np.broadcast_to(eye, d.shape).copy()
        else:
            o = eye + np.stack([px, py, np.zeros_like(px)], -1) @ rot.T
            d = np.broadcast_to(-rot[:, 2] / np.linalg.norm(rot[:, 2]), o.shape).copy()
        return o, d
