"""instant-ngp datasets: one transforms.json with intrinsics, lens distortion and camera-to-world frames.

Intrinsics: fl_x / fl_y (or camera_angle_x / camera_angle_y), cx / cy (default: the image centre), w / h, all in
pixels, at the top level or overridden per frame. Distortion: k1, k2, p1, p2 (and k3) of OpenCV's model, or
k1..k4 of OpenCV's fisheye model when is_fisheye is true; a distorted lens is undistorted by resampling the
image (see lens.py). transform_matrix is camera-to-world in the OpenGL / Blender camera convention, as in
NeRF-synthetic; instant-ngp's `scale`, `offset` and `aabb_scale` only place the scene in its own unit cube and
are ignored. RGBA images are composited over the background.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import plyfile

from .lens import IdealCameras, Lens
from .nerf_synthetic import _frame_matrix, _image_path, read_json_object
from .photos import photo_view, read_mask, read_rgba
from .views import View, check_views_face_scene

INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y")
DISTORTION = ("k1", "k2", "k3", "k4", "p1", "p2")


def _read(path: Path) -> dict:
    document = read_json_object(path, "an instant-ngp dataset has transforms.json")
    if not isinstance(document.get("frames"), list) or not document["frames"]:
        raise ValueError(f"{path}: field 'frames' is missing, empty or not a list")
    return document


def _number(settings: dict, name: str, where: str, default=None):
    value = settings.get(name, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where}: field '{name}' is {value!r}, not a finite number")
    return float(value)


def lens_of(settings: dict, width: int, height: int, where: str) -> Lens:
    """The Lens of a frame's settings (top level merged with the frame's own), for an image of width x height."""
    w, h = _number(settings, "w", where), _number(settings, "h", where)
    if (w is not None and int(w) != width) or (h is not None and int(h) != height):
        said = "x".join("?" if value is None else f"{value:.0f}" for value in (w, h))
        raise ValueError(f"{where}: the image is {width}x{height}, fields 'w' x 'h' say {said}")
    fl_x, fl_y = _number(settings, "fl_x", where), _number(settings, "fl_y", where)
    angles = {}
    for name, size in (("camera_angle_x", width), ("camera_angle_y", height)):
        angle = _number(settings, name, where)
        if angle is not None and not 0 < angle < math.pi:
            raise ValueError(f"{where}: field '{name}' {angle} is not in (0, pi)")
        angles[name] = None if angle is None else size / (2 * math.tan(angle / 2))
    fl_x = fl_x if fl_x is not None else angles["camera_angle_x"]
    fl_y = fl_y if fl_y is not None else angles["camera_angle_y"]
    if fl_x is None and fl_y is None:
        raise ValueError(f"{where}: no focal length: fields 'fl_x' / 'fl_y' (or 'camera_angle_x') are missing")
    fl_x = fl_x if fl_x is not None else fl_y
    fl_y = fl_y if fl_y is not None else fl_x
    if not (fl_x > 0 and fl_y > 0):
        raise ValueError(f"{where}: focal lengths fl_x={fl_x}, fl_y={fl_y} must be positive")
    cx, cy = _number(settings, "cx", where, width / 2), _number(settings, "cy", where, height / 2)
    coefficients = {name: _number(settings, name, where) for name in DISTORTION}
    coefficients = {k: v for k, v in coefficients.items() if v}
    fisheye = bool(settings.get("is_fisheye", False))
    if fisheye and {"p1", "p2"} & set(coefficients):
        raise ValueError(f"{where}: a fisheye lens (is_fisheye) has k1..k4 only, not p1 / p2")
    if not fisheye and "k4" in coefficients:
        raise ValueError(f"{where}: field 'k4' belongs to the fisheye model; set is_fisheye or remove it")
    return Lens(width, height, fl_x, fl_y, cx, cy, "fisheye" if fisheye else "opencv" if coefficients else "pinhole",
                coefficients)


def transforms_path(path) -> Path:
    path = Path(path)
    return path / "transforms.json" if path.is_dir() else path


def load_points(path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """nerfstudio's `ply_file_path` (a point cloud in the frames' world, e.g. from `ns-process-data`): positions
    (N,3) float64 and colours (N,3) float32 in 0..1 (0.5 grey without colours), or (None, None) without one."""
    path = transforms_path(path)
    name = _read(path).get("ply_file_path")
    if name is None:
        return None, None
    if not isinstance(name, str):
        raise ValueError(f"{path}: field 'ply_file_path' is {name!r}, not a file name")
    ply_path = path.parent / name
    try:
        vertex = plyfile.PlyData.read(ply_path)["vertex"]
        points = np.stack([np.asarray(vertex[axis], np.float64) for axis in "xyz"], axis=1)
    except FileNotFoundError:
        raise ValueError(f"{path}: ply_file_path '{name}': no such file {ply_path}") from None
    except (KeyError, ValueError, plyfile.PlyParseError) as error:
        raise ValueError(f"{ply_path}: not a point cloud with vertex x, y, z ({error})") from None
    if not np.isfinite(points).all():
        raise ValueError(f"{ply_path}: vertex positions are not all finite")
    names = vertex.data.dtype.names
    if all(c in names for c in ("red", "green", "blue")):
        colors = np.stack([np.asarray(vertex[c], np.float32) for c in ("red", "green", "blue")], axis=1)
        colors /= 255.0 if vertex.data.dtype["red"].kind in "ui" else 1.0
    else:
        colors = np.full((len(points), 3), 0.5, np.float32)
    return points, colors


def load_instant_ngp(path, background=(1.0, 1.0, 1.0), max_views: int | None = None,
                     resolution: int | None = None) -> list[View]:
    """The frames of `path` (a transforms.json or the folder holding it), undistorted onto ideal pinholes,
    each with its mask where the frame names one (nerfstudio's `mask_path`), reduced `resolution` times (None: to
    at most MAX_LONG_SIDE pixels, see photos.downscale_factor)."""
    path = transforms_path(path)
    document = _read(path)
    folder = path.parent
    top = {k: v for k, v in document.items() if k in INTRINSICS + DISTORTION + ("is_fisheye",)}
    background = np.asarray(background, np.float32).reshape(3)
    ideal, views = IdealCameras(), []
    for index, frame in enumerate(document["frames"][:max_views]):
        where = f"{path}: frame {index}"
        if not isinstance(frame, dict) or not isinstance(frame.get("file_path"), str):
            raise ValueError(f"{where}: 'file_path' is missing or not a string")
        matrix = _frame_matrix(frame, path, index)
        # Blender camera axes with unit length (the engine expects a rigid camera; scale carries no meaning).
        matrix[:3, :3] /= np.linalg.norm(matrix[:3, :3], axis=0)
        image_path = _image_path(folder, frame["file_path"], path, index)
        rgba, has_alpha = read_rgba(image_path)
        settings = {**top, **{k: v for k, v in frame.items() if k in INTRINSICS + DISTORTION + ("is_fisheye",)}}
        try:
            lens = lens_of(settings, rgba.shape[1], rgba.shape[0], f"{where} ('{frame['file_path']}')")
        except ValueError as error:
            if str(error).startswith(where):
                raise
            raise ValueError(f"{where}: {error}") from None
        mask = None
        if frame.get("mask_path") is not None:
            if not isinstance(frame["mask_path"], str):
                raise ValueError(f"{where}: 'mask_path' is {frame['mask_path']!r}, not a file name")
            mask = read_mask(_image_path(folder, frame["mask_path"], path, index), (lens.width, lens.height))
        try:
            views.append(photo_view(Path(frame["file_path"]).name, lens, matrix, rgba, has_alpha, mask, background,
                                    ideal, resolution))
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None
    check_views_face_scene(views, None, path, [f"frame {i} ('{v.name}')" for i, v in enumerate(views)])
    return views
