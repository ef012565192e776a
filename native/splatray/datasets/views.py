"""Posed views, how a dataset's views are split into training and held-out views, and the check that every
camera sees the scene: what every dataset format shares (a leaf module: it imports no loader)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera

TEST_EVERY = 8  # the 3DGS / mip-NeRF 360 convention: every 8th view is a test view


@dataclass
class View:
    name: str
    camera: Camera
    image: np.ndarray  # (H,W,3) float32, composited over the dataset's background
    mask: np.ndarray | None = None  # (H,W) float32 in 0..1: the pixels trained on (0: ignored), or all
    # The image had an alpha channel and is composited over the background (as views made in code are); a
    # photo without one shows its whole, unbounded scene, and the trainer composites nothing under it.
    has_alpha: bool = True


def split_views(views: list[View], test_every: int) -> tuple[list[View], list[View], str]:
    """Every test_every-th view (index % test_every == 0) held out. With test_every 0, or fewer views than
    test_every, none is held out and the training views are also the test views."""
    if test_every <= 0 or len(views) < max(2, test_every):
        return views, views, "train"
    test = [v for i, v in enumerate(views) if i % test_every == 0]
    train = [v for i, v in enumerate(views) if i % test_every != 0]
    return train, test, "test"


# --- checks -------------------------------------------------------------------------------------------------

def _camera_space(view: View, points: np.ndarray) -> np.ndarray:
    """Points in the view's camera space (Blender axes: in front means z < 0)."""
    m = view.camera.matrix
    rotation = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0)
    return (points - m[:3, 3]) @ rotation


def _image_plane(view: View, local: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-space points on the image plane at distance 1, centred on the image (x right, y up), and depth."""
    camera = view.camera
    half_x, half_y = camera.image_plane_half_extent()
    scale = 2 * max(half_x, half_y)
    depth = -local[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        px = local[:, 0] / depth - camera.shift_x * scale
        py = local[:, 1] / depth - camera.shift_y * scale
    return px, py, depth


def _in_view(view: View, local: np.ndarray) -> np.ndarray:
    """Which camera-space points (in front) project inside the view's image."""
    half_x, half_y = view.camera.image_plane_half_extent()
    px, py, depth = _image_plane(view, local)
    return (depth > 0) & (np.abs(px) <= half_x) & (np.abs(py) <= half_y)


def in_view(view: View, points: np.ndarray) -> np.ndarray:
    """Which world-space points are in front of the view's camera and project inside its image."""
    return _in_view(view, _camera_space(view, points))


def pixel_coordinates(view: View, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where world-space points project in the view's image (continuous pixel coordinates, the top-left corner
    at 0, 0) and which of them are in front of the camera and inside the image."""
    local = _camera_space(view, points)
    half_x, half_y = view.camera.image_plane_half_extent()
    px, py, _ = _image_plane(view, local)
    u = (px / half_x + 1) / 2 * view.camera.width
    v = (1 - py / half_y) / 2 * view.camera.height
    return u, v, _in_view(view, local)


def check_views_face_scene(views: list[View], points: np.ndarray | None, source, names=None) -> None:
    """ValueError naming the view of a camera that cannot see the scene.

    With points: a camera with every point behind it, or none inside its field of view. Without: a camera
    with the point the cameras' optical axes converge on behind it (checked only when the axes do converge,
    i.e. not for forward-facing captures with parallel cameras).
    """
    names = names or [v.name for v in views]
    if points is not None and len(points):
        for view, name in zip(views, names):
            local = _camera_space(view, points)
            if not np.any(local[:, 2] < 0):
                raise ValueError(f"{source}: {name}: all {len(points)} points are behind the camera (a wrong "
                                 "pose or axis convention?)")
            if not np.any(_in_view(view, local)):
                raise ValueError(f"{source}: {name}: the camera looks away from the scene: none of the "
                                 f"{len(points)} points is in its field of view")
        return
    if len(views) < 2:
        return
    origins = np.array([v.camera.position for v in views])
    axes = np.array([-v.camera.matrix[:3, 2] / np.linalg.norm(v.camera.matrix[:3, 2]) for v in views])
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    moments = np.einsum("nij,nj->ni", projectors, origins)
    system, rhs = projectors.sum(0), moments.sum(0)
    for i, (view, name) in enumerate(zip(views, names)):
        # What the other cameras look at (this one left out, so that it cannot drag the point behind itself).
        own = (projectors[i], moments[i]) if len(views) >= 3 else (0, 0)
        a, b = system - own[0], rhs - own[1]
        if np.linalg.eigvalsh(a)[0] < 0.05 * (len(views) - (len(views) >= 3)):
            continue  # (nearly) parallel axes: a forward-facing capture, no point they converge on
        centre = np.linalg.solve(a, b)
        if not _camera_space(view, centre[None])[0, 2] < 0:
            raise ValueError(f"{source}: {name}: the camera looks away from the scene: the point the other "
                             "cameras look at is behind it")
