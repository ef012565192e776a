"""Real lenses to the engine's ideal camera: intrinsics, lens distortion, and undistortion by resampling.

The engine's Camera is an ideal pinhole with square pixels (a horizontal field of view plus a lens shift for the
principal point). A dataset camera with a distorting lens or with fx != fy is therefore turned into such a
camera once, at load time: its image is resampled (bilinear) onto an ideal pinhole camera of the same size whose
focal length is the smallest for which every output pixel sees the source image (no blank border), with the
same principal point. A camera that an ideal pinhole matches to within `PINHOLE_TOLERANCE_PX` pixels on its
whole border is used as that pinhole, without resampling.

Pixel coordinates follow COLMAP and instant-ngp: continuous, x right, y down, the top-left pixel's centre at
(0.5, 0.5). Normalised coordinates are (x, y) = ((u - cx) / fx, (v - cy) / fy) on the z = 1 plane of an
x-right, y-down, z-forward camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera

PINHOLE_TOLERANCE_PX = 0.05
# Distortion coefficient names by model (OpenCV's conventions; COLMAP and instant-ngp use the same ones).
MODELS = {
    "pinhole": (),
    "opencv": ("k1", "k2", "p1", "p2", "k3"),                    # radial polynomial + tangential
    "full_opencv": ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),  # rational radial + tangential
    "fisheye": ("k1", "k2", "k3", "k4"),                         # OpenCV fisheye (equidistant + polynomial)
}


@dataclass(frozen=True)
class Lens:
    """Intrinsics in pixels of a width x height image, and a distortion model with its coefficients."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "pinhole"
    coefficients: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"lens model '{self.model}' is not one of {', '.join(MODELS)}")
        unknown = set(self.coefficients) - set(MODELS[self.model])
        if unknown:
            raise ValueError(f"lens model '{self.model}' has no coefficients {sorted(unknown)}")
        values = [self.fx, self.fy, self.cx, self.cy, *self.coefficients.values()]
        if not all(math.isfinite(v) for v in values):
            raise ValueError("lens intrinsics and distortion coefficients must be finite")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths fx={self.fx}, fy={self.fy} must be positive")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size {self.width}x{self.height} must be at least 1x1")

    def k(self, name: str) -> float:
        return float(self.coefficients.get(name, 0.0))

    def scaled(self, sx: float, sy: float, width: int, height: int) -> "Lens":
        """The same lens for the image resized to width x height (sx, sy: new size over old)."""
        return Lens(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.model,
                    dict(self.coefficients))

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ideal normalised coordinates to distorted normalised coordinates (float64)."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        if self.model == "pinhole":
            return x, y
        if self.model == "fisheye":
            r = np.hypot(x, y)
            theta = np.arctan(r)
            t2 = theta * theta
            theta_d = theta * (1 + t2 * (self.k("k1") + t2 * (self.k("k2") + t2 * (self.k("k3") + t2 * self.k("k4")))))
            factor = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 1.0)
            return x * factor, y * factor
        r2 = x * x + y * y
        radial = 1 + r2 * (self.k("k1") + r2 * (self.k("k2") + r2 * self.k("k3")))
        if self.model == "full_opencv":
            radial = radial / (1 + r2 * (self.k("k4") + r2 * (self.k("k5") + r2 * self.k("k6"))))
        p1, p2 = self.k("p1"), self.k("p2")
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
        return xd, yd

    def source_pixels(self, u: np.ndarray, v: np.ndarray, focal: float) -> tuple[np.ndarray, np.ndarray]:
        """Where pixel (u, v) of the ideal camera (focal length `focal`, same principal point) is in this image."""
        xd, yd = self.distort((u - self.cx) / focal, (v - self.cy) / focal)
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def camera(self, camera_to_world: np.ndarray, focal: float) -> Camera:
        """The ideal pinhole Camera (Blender axes: camera_to_world looks down -Z, +Y up) of this image size."""
        size = max(self.width, self.height)
        return Camera(camera_to_world, self.width, self.height,
                      fov_x_deg=math.degrees(2 * math.atan(self.width / (2 * focal))),
                      shift_x=(self.width / 2 - self.cx) / size, shift_y=(self.cy - self.height / 2) / size)


def _border(width: int, height: int, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Continuous coordinates along the image's outer edge (pixel centres of the outermost rows and columns)."""
    xs = np.append(np.arange(0.5, width, step), width - 0.5)
    ys = np.append(np.arange(0.5, height, step), height - 0.5)
    u = np.concatenate([xs, xs, np.full_like(ys, 0.5), np.full_like(ys, width - 0.5)])
    v = np.concatenate([np.full_like(xs, 0.5), np.full_like(xs, height - 0.5), ys, ys])
    return u, v


def _covers(lens: Lens, focal: float) -> bool:
    """Whether every pixel of the ideal camera with this focal length maps into the source image (between its
    outermost pixel centres), through a distortion that is still one-to-one there (past its turning radius a
    polynomial folds back inwards)."""
    u, v = _border(lens.width, lens.height, step=max(1.0, max(lens.width, lens.height) / 1024))
    su, sv = lens.source_pixels(u, v, focal)
    # Inside the outermost pixel centres, where bilinear interpolation needs no clamping.
    if not (np.all(su >= 0.5) and np.all(su <= lens.width - 0.5) and np.all(sv >= 0.5)
            and np.all(sv <= lens.height - 0.5)):
        return False
    # Monotonic along rays from the principal point out to the border: the distorted radius keeps growing.
    t = np.linspace(0, 1, 64)[:, None]
    u, v = u[::16], v[::16]
    x, y = (u[None] - lens.cx) / focal * t, (v[None] - lens.cy) / focal * t
    xd, yd = lens.distort(x, y)
    return bool(np.all(np.diff(np.hypot(xd, yd), axis=0) > -1e-12))


def undistorted_focal(lens: Lens) -> tuple[float, bool]:
    """The ideal camera's focal length and whether the image needs resampling onto it."""
    mean = math.sqrt(lens.fx * lens.fy)
    u, v = _border(lens.width, lens.height, step=max(1.0, max(lens.width, lens.height) / 256))
    su, sv = lens.source_pixels(u, v, mean)
    if np.max(np.hypot(su - u, sv - v)) <= PINHOLE_TOLERANCE_PX:
        return mean, False
    low, high = 0.25 * max(lens.fx, lens.fy), 4.0 * max(lens.fx, lens.fy)
    if not _covers(lens, high):
        raise ValueError("the lens distortion is too strong to undistort onto a pinhole camera (the image would "
                         "have to be magnified more than 4 times)")
    if _covers(lens, low):
        return low, True
    for _ in range(40):
        middle = math.sqrt(low * high)
        low, high = (low, middle) if _covers(lens, middle) else (middle, high)
    return high, True


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Samples (H,W,C) `image` at continuous pixel coordinates (u right, v down; centres at +0.5), edges clamped."""
    height, width = image.shape[:2]
    x = np.clip(u - 0.5, 0, width - 1)
    y = np.clip(v - 0.5, 0, height - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), width - 2) if width > 1 else np.zeros(x.shape, np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), height - 2) if height > 1 else np.zeros(y.shape, np.int64)
    x1, y1 = np.minimum(x0 + 1, width - 1), np.minimum(y0 + 1, height - 1)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return (top * (1 - fy) + bottom * fy).astype(image.dtype)


def undistort(lens: Lens, image: np.ndarray, focal: float) -> np.ndarray:
    """The (H,W,C) image resampled onto the ideal pinhole camera with focal length `focal`."""
    u, v = np.meshgrid(np.arange(lens.width) + 0.5, np.arange(lens.height) + 0.5)
    su, sv = lens.source_pixels(u, v, focal)
    return np.ascontiguousarray(bilinear(image, su, sv))


class IdealCameras:
    """Per distinct lens: the ideal focal length, computed once (a COLMAP camera is shared by many images)."""

    def __init__(self):
        self._focal: dict[tuple, tuple[float, bool]] = {}

    def focal(self, lens: Lens) -> tuple[float, bool]:
        key = (lens.width, lens.height, lens.fx, lens.fy, lens.cx, lens.cy, lens.model,
               tuple(sorted(lens.coefficients.items())))
        if key not in self._focal:
            self._focal[key] = undistorted_focal(lens)
        return self._focal[key]

    def view(self, lens: Lens, camera_to_world: np.ndarray, image: np.ndarray) -> tuple[Camera, np.ndarray]:
        """The ideal camera and the image as that camera sees it."""
        focal, resample = self.focal(lens)
        return lens.camera(camera_to_world, focal), undistort(lens, image, focal) if resample else image
