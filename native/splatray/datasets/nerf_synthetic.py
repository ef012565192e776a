"""NeRF-synthetic datasets: transforms_{split}.json (camera_angle_x, frames of file_path + 4x4
camera-to-world transform_matrix in the OpenGL convention, which is Blender's) and RGBA images.

Images keep their own encoding (8-bit sRGB PNGs stay sRGB values, as every NeRF-synthetic benchmark trains
and scores them) and are composited over a chosen background once, here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..camera import Camera
from .photos import composite, read_rgba
from .views import View

IMAGE_EXTENSIONS = ("", ".png", ".exr", ".jpg", ".jpeg", ".tif", ".tiff")


def read_json_object(path: Path, missing_hint: str) -> dict:
    """The JSON object in `path`, or a ValueError naming the file and what is wrong with it."""
    if not path.is_file():
        raise ValueError(f"{path}: no such file ({missing_hint})")
    try:
        document = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not valid JSON: {error}") from None
    if not isinstance(document, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return document


def _read_transforms(path: Path) -> dict:
    document = read_json_object(path, "a NeRF-synthetic dataset has transforms_<split>.json")
    for field, kind in (("camera_angle_x", (int, float)), ("frames", list)):
        if not isinstance(document.get(field), kind):
            raise ValueError(f"{path}: field '{field}' is missing or not a {kind}")
    if not 0 < document["camera_angle_x"] < math.pi:
        raise ValueError(f"{path}: camera_angle_x {document['camera_angle_x']} is not in (0, pi)")
    if not document["frames"]:
        raise ValueError(f"{path}: 'frames' is empty")
    return document


def _frame_matrix(frame, path: Path, index: int) -> np.ndarray:
    try:
        matrix = np.asarray(frame["transform_matrix"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: frame {index}: 'transform_matrix' is missing or not numeric") from None
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise ValueError(f"{path}: frame {index}: 'transform_matrix' is not a finite 4x4 matrix")
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-6:
        raise ValueError(f"{path}: frame {index}: 'transform_matrix' is singular")
    return matrix


def _image_path(folder: Path, file_path: str, path: Path, index: int) -> Path:
    base = folder / file_path
    for extension in IMAGE_EXTENSIONS:
        candidate = base.with_name(base.name + extension)
        if candidate.is_file():
            return candidate
    raise ValueError(f"{path}: frame {index}: image '{file_path}' not found (tried {', '.join(e or 'no extension' for e in IMAGE_EXTENSIONS)})")


def load_nerf_synthetic(folder, split: str = "train", background=(1.0, 1.0, 1.0),
                        max_views: int | None = None) -> list[View]:
    """The views of `split`; every image must exist and all must share one size."""
    folder = Path(folder)
    path = folder / f"transforms_{split}.json"
    document = _read_transforms(path)
    fov_x = math.degrees(document["camera_angle_x"])
    background = np.asarray(background, np.float32).reshape(3)
    views, size = [], None
    for index, frame in enumerate(document["frames"][:max_views]):
        if not isinstance(frame, dict) or not isinstance(frame.get("file_path"), str):
            raise ValueError(f"{path}: frame {index}: 'file_path' is missing or not a string")
        matrix = _frame_matrix(frame, path, index)
        image_path = _image_path(folder, frame["file_path"], path, index)
        rgba, has_alpha = read_rgba(image_path)
        if size is None:
            size = rgba.shape[:2]
        elif rgba.shape[:2] != size:
            raise ValueError(f"{image_path}: image is {rgba.shape[1]}x{rgba.shape[0]}, the split's first image "
                             f"is {size[1]}x{size[0]}")
        camera = Camera(matrix, width=size[1], height=size[0], fov_x_deg=fov_x)
        views.append(View(Path(frame["file_path"]).name, camera, composite(rgba, background), has_alpha=has_alpha))
    return views
