"""COLMAP sparse models: cameras, images and points3D, as text (.txt) or binary (.bin), and the images.

The file formats are COLMAP's (src/colmap/scene/reconstruction_io.cc): text files of whitespace-separated
fields with '#' comment lines, images.txt with two lines per image (the pose, then its 2D points); binary files
little-endian, counts as uint64. A COLMAP pose maps world to camera, X_cam = R(q) X_world + t, in a camera
that looks down +Z with +Y down; it becomes a Blender-convention camera-to-world matrix (looking down -Z, +Y
up) in COLMAP's world, which is left as it is (the trained PLY is in it, as every 3DGS PLY trained from
COLMAP is). Lenses with distortion are undistorted by resampling (see lens.py).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .lens import IdealCameras, Lens
from .photos import find_mask, photo_view, read_mask, read_rgba
from .views import View, check_views_face_scene

# model id: (name, parameter count); COLMAP's numbering.
CAMERA_MODELS = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5), 4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5), 8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12), 11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
MODEL_IDS = {name: model_id for model_id, (name, _) in CAMERA_MODELS.items()}
SUPPORTED_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "OPENCV_FISHEYE",
                    "FULL_OPENCV", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE")
# Blender camera axes from COLMAP's: x stays, y and z flip.
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


@dataclass
class ColmapCamera:
    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass
class ColmapImage:
    image_id: int
    qvec: np.ndarray   # w, x, y, z (world to camera)
    tvec: np.ndarray
    camera_id: int
    name: str


@dataclass
class ColmapScene:
    views: list[View]
    points: np.ndarray   # (N,3) float64
    colors: np.ndarray   # (N,3) float32 in 0..1


# --- text ---------------------------------------------------------------------------------------------------

def _data_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of every line that is not a comment; blank lines kept (images.txt needs them)."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (is it a binary model named .txt?)") from None
    return [(n, line.strip()) for n, line in enumerate(text.splitlines(), 1) if not line.lstrip().startswith("#")]


def _numbers(path: Path, n: int, fields: list[str], names: tuple[str, ...], kind=float) -> list:
    values = []
    for field, name in zip(fields, names):
        try:
            value = kind(field)
        except ValueError:
            raise ValueError(f"{path}: line {n}: {name} '{field}' is not {'an integer' if kind is int else 'a number'}") from None
        if kind is float and not math.isfinite(value):
            raise ValueError(f"{path}: line {n}: {name} is {field}")
        values.append(value)
    return values


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cameras = {}
    for n, line in _data_lines(path):
        if not line:
            continue
        fields = line.split()
        if len(fields) < 4:
            raise ValueError(f"{path}: line {n}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got '{line}'")
        camera_id, width, height = _numbers(path, n, [fields[0], fields[2], fields[3]],
                                            ("CAMERA_ID", "WIDTH", "HEIGHT"), int)
        model = fields[1]
        if model not in MODEL_IDS:
            raise ValueError(f"{path}: line {n}: MODEL '{model}' is not a COLMAP camera model")
        count = CAMERA_MODELS[MODEL_IDS[model]][1]
        if len(fields) - 4 != count:
            raise ValueError(f"{path}: line {n}: camera model {model} has {count} PARAMS, got {len(fields) - 4}")
        params = _numbers(path, n, fields[4:], tuple(f"PARAMS[{i}]" for i in range(count)))
        _add_camera(cameras, ColmapCamera(camera_id, model, width, height, tuple(params)), path, f"line {n}")
    return cameras


def read_images_text(path: Path) -> list[ColmapImage]:
    images, lines, i = [], _data_lines(path), 0
    while i < len(lines):
        n, line = lines[i]
        if not line:   # a stray blank line where an image line is expected
            i += 1
            continue
        fields = line.split(maxsplit=9)
        if len(fields) < 10:
            raise ValueError(f"{path}: line {n}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got "
                             f"'{line}'")
        image_id, camera_id = _numbers(path, n, [fields[0], fields[8]], ("IMAGE_ID", "CAMERA_ID"), int)
        pose = _numbers(path, n, fields[1:8], ("QW", "QX", "QY", "QZ", "TX", "TY", "TZ"))
        images.append(_image(image_id, pose, camera_id, fields[9], path, f"line {n}"))
        i += 2  # the next line holds the image's 2D points (POINTS2D[] as X Y POINT3D_ID), unused here
    return images


def read_points3d_text(path: Path) -> tuple[np.ndarray, np.ndarray]:
    xyz, rgb = [], []
    for n, line in _data_lines(path):
        if not line:
            continue
        fields = line.split()
        if len(fields) < 8 or (len(fields) - 8) % 2:
            raise ValueError(f"{path}: line {n}: expected POINT3D_ID X Y Z R G B ERROR TRACK[] (pairs of IMAGE_ID "
                             f"POINT2D_IDX), got '{line[:80]}'")
        xyz.append(_numbers(path, n, fields[1:4], ("X", "Y", "Z")))
        colour = _numbers(path, n, fields[4:7], ("R", "G", "B"), int)
        if not all(0 <= c <= 255 for c in colour):
            raise ValueError(f"{path}: line {n}: R G B {colour} are not in 0..255")
        rgb.append(colour)
    return np.array(xyz, np.float64).reshape(-1, 3), np.array(rgb, np.float32).reshape(-1, 3) / 255


# --- binary -------------------------------------------------------------------------------------------------

class _Binary:
    """Reads little-endian fields from a file's bytes; a short read names the file, the field and the offset."""

    def __init__(self, path: Path):
        self.path, self.data, self.offset = path, path.read_bytes(), 0

    def read(self, fmt: str, field: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        if self.offset + size > len(self.data):
            raise ValueError(f"{self.path}: truncated: {field} needs {size} bytes at byte {self.offset}, the file "
                             f"has {len(self.data)}")
        values = struct.unpack_from("<" + fmt, self.data, self.offset)
        self.offset += size
        return values

    def skip(self, size: int, field: str) -> None:
        if self.offset + size > len(self.data):
            raise ValueError(f"{self.path}: truncated: {field} needs {size} bytes at byte {self.offset}, the file "
                             f"has {len(self.data)}")
        self.offset += size

    def string(self, field: str) -> str:
        end = self.data.find(b"\0", self.offset)
        if end < 0:
            raise ValueError(f"{self.path}: truncated: {field} (a NUL-terminated string) at byte {self.offset} "
                             "has no end")
        try:
            text = self.data[self.offset:end].decode()
        except UnicodeDecodeError:
            raise ValueError(f"{self.path}: {field} at byte {self.offset} is not UTF-8 text") from None
        self.offset = end + 1
        return text

    def finish(self) -> None:
        if self.offset != len(self.data):
            raise ValueError(f"{self.path}: {len(self.data) - self.offset} bytes left over after the last record "
                             "(a corrupt file, or counts that do not match)")


def read_cameras_binary(path: Path) -> dict[int, ColmapCamera]:
    reader, cameras = _Binary(path), {}
    (count,) = reader.read("Q", "the camera count")
    for index in range(count):
        where = f"camera {index}"
        camera_id, model_id, width, height = reader.read("iiQQ", f"{where}: CAMERA_ID, MODEL_ID, WIDTH, HEIGHT")
        if model_id not in CAMERA_MODELS:
            raise ValueError(f"{path}: {where}: MODEL_ID {model_id} is not a COLMAP camera model")
        model, n = CAMERA_MODELS[model_id]
        params = reader.read(f"{n}d", f"{where}: {n} PARAMS of {model}")
        if not all(math.isfinite(p) for p in params):
            raise ValueError(f"{path}: {where}: PARAMS {params} are not finite")
        _add_camera(cameras, ColmapCamera(camera_id, model, width, height, params), path, where)
    reader.finish()
    return cameras


def read_images_binary(path: Path) -> list[ColmapImage]:
    reader, images = _Binary(path), []
    (count,) = reader.read("Q", "the image count")
    for index in range(count):
        where = f"image {index}"
        (image_id,) = reader.read("I", f"{where}: IMAGE_ID")
        pose = reader.read("7d", f"{where}: QVEC and TVEC")
        (camera_id,) = reader.read("I", f"{where}: CAMERA_ID")
        name = reader.string(f"{where}: NAME")
        (points,) = reader.read("Q", f"{where}: the POINTS2D count")
        reader.skip(24 * points, f"{where}: {points} POINTS2D")
        images.append(_image(image_id, pose, camera_id, name, path, where))
    reader.finish()
    return images


def read_points3d_binary(path: Path) -> tuple[np.ndarray, np.ndarray]:
    reader = _Binary(path)
    (count,) = reader.read("Q", "the point count")
    if count * 43 > len(reader.data):
        raise ValueError(f"{path}: truncated: {count} points need at least {count * 43} bytes, the file has "
                         f"{len(reader.data)}")
    xyz, rgb = np.empty((count, 3), np.float64), np.empty((count, 3), np.float32)
    for index in range(count):
        values = reader.read("Q3d3BdQ", f"point {index}: POINT3D_ID, XYZ, RGB, ERROR, the track length")
        xyz[index], rgb[index] = values[1:4], values[4:7]
        reader.skip(8 * values[8], f"point {index}: a track of {values[8]} elements")
    reader.finish()
    if not np.isfinite(xyz).all():
        raise ValueError(f"{path}: point {int(np.flatnonzero(~np.isfinite(xyz).all(1))[0])}: XYZ is not finite")
    return xyz, rgb / 255


# --- shared -------------------------------------------------------------------------------------------------

def _add_camera(cameras: dict, camera: ColmapCamera, path: Path, where: str) -> None:
    if camera.camera_id in cameras:
        raise ValueError(f"{path}: {where}: CAMERA_ID {camera.camera_id} appears twice")
    if camera.width < 1 or camera.height < 1:
        raise ValueError(f"{path}: {where}: WIDTH x HEIGHT {camera.width}x{camera.height} is empty")
    cameras[camera.camera_id] = camera


def _image(image_id, pose, camera_id, name, path: Path, where: str) -> ColmapImage:
    qvec, tvec = np.array(pose[:4], np.float64), np.array(pose[4:7], np.float64)
    if not (np.isfinite(qvec).all() and np.isfinite(tvec).all()):
        raise ValueError(f"{path}: {where}: image '{name}': QVEC / TVEC are not finite")
    norm = np.linalg.norm(qvec)
    if not norm > 1e-8:
        raise ValueError(f"{path}: {where}: image '{name}': QVEC is zero (not a rotation)")
    if not name.strip():
        raise ValueError(f"{path}: {where}: NAME is empty")
    return ColmapImage(int(image_id), qvec / norm, tvec, int(camera_id), name.strip())


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def camera_to_world(image: ColmapImage) -> np.ndarray:
    """The Blender-convention camera-to-world matrix of a COLMAP world-to-camera pose."""
    rotation = quaternion_to_matrix(image.qvec)
    matrix = np.eye(4)
    matrix[:3, :3] = rotation.T @ FLIP_YZ
    matrix[:3, 3] = -rotation.T @ image.tvec
    return matrix


def lens_of(camera: ColmapCamera, path: Path) -> Lens:
    """The Lens of a COLMAP camera; ValueError for the models that are not supported."""
    p, model = camera.params, camera.model
    where = f"{path}: CAMERA_ID {camera.camera_id}"
    if model not in SUPPORTED_MODELS:
        raise ValueError(f"{where}: camera model {model} is not supported (supported: {', '.join(SUPPORTED_MODELS)}"
                         "); undistort the images with `colmap image_undistorter` first")
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE"):
        fx = fy = p[0]
        cx, cy, rest = p[1], p[2], p[3:]
    else:
        fx, fy, cx, cy, rest = p[0], p[1], p[2], p[3], p[4:]
    kind, names = {
        "SIMPLE_PINHOLE": ("pinhole", ()), "PINHOLE": ("pinhole", ()),
        "SIMPLE_RADIAL": ("opencv", ("k1",)), "RADIAL": ("opencv", ("k1", "k2")),
        "OPENCV": ("opencv", ("k1", "k2", "p1", "p2")),
        "FULL_OPENCV": ("full_opencv", ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")),
        "OPENCV_FISHEYE": ("fisheye", ("k1", "k2", "k3", "k4")),
        "SIMPLE_RADIAL_FISHEYE": ("fisheye", ("k1",)), "RADIAL_FISHEYE": ("fisheye", ("k1", "k2")),
    }[model]
    try:
        return Lens(camera.width, camera.height, fx, fy, cx, cy, kind, dict(zip(names, rest)))
    except ValueError as error:
        raise ValueError(f"{where} ({model}): {error}") from None


def _image_lens(lens: Lens, width: int, height: int) -> Lens | None:
    """The lens for an image of width x height: the camera's, or scaled when the image is the camera's size
    divided by a whole number (COLMAP's images_2/, images_4/ ... folders), else None."""
    if (width, height) == (lens.width, lens.height):
        return lens
    factor = round(lens.width / width)
    if factor >= 2 and all(size in (math.floor(full / factor), math.ceil(full / factor))
                           for size, full in ((width, lens.width), (height, lens.height))):
        return lens.scaled(width / lens.width, height / lens.height, width, height)
    return None


def colmap_model_folder(folder: Path) -> Path | None:
    for candidate in (folder / "sparse" / "0", folder / "sparse", folder):
        if any((candidate / f"cameras.{ext}").is_file() for ext in ("txt", "bin")):
            return candidate
    return None


def _model_files(model: Path) -> dict[str, Path]:
    extension = "bin" if (model / "cameras.bin").is_file() else "txt"
    files = {name: model / f"{name}.{extension}" for name in ("cameras", "images", "points3D")}
    for name, path in files.items():
        if not path.is_file():
            raise ValueError(f"{path}: no such file (a COLMAP sparse model has cameras, images and points3D, "
                             f"here as .{extension})")
    return files


def read_model(model: Path) -> tuple[dict[int, ColmapCamera], list[ColmapImage], np.ndarray, np.ndarray, dict]:
    """Cameras, images, point positions and colours of the sparse model in folder `model`, and its files."""
    files = _model_files(model)
    binary = files["cameras"].suffix == ".bin"
    cameras = (read_cameras_binary if binary else read_cameras_text)(files["cameras"])
    images = (read_images_binary if binary else read_images_text)(files["images"])
    points, colors = (read_points3d_binary if binary else read_points3d_text)(files["points3D"])
    if not cameras:
        raise ValueError(f"{files['cameras']}: no cameras")
    if not images:
        raise ValueError(f"{files['images']}: no images")
    seen = set()
    for image in images:
        if image.image_id in seen:
            raise ValueError(f"{files['images']}: IMAGE_ID {image.image_id} appears twice")
        seen.add(image.image_id)
        if image.camera_id not in cameras:
            raise ValueError(f"{files['images']}: image '{image.name}' (IMAGE_ID {image.image_id}): CAMERA_ID "
                             f"{image.camera_id} is not in {files['cameras'].name}")
    return cameras, images, points, colors, files


def load_colmap(folder, images: str | None = None, background=(1.0, 1.0, 1.0),
                max_views: int | None = None, resolution: int | None = None) -> ColmapScene:
    """The views (sorted by image name, undistorted onto ideal pinhole cameras) and the points of the COLMAP
    model in `folder` (sparse/0/, sparse/ or the folder itself); images from folder/`images` (default
    'images', or the folder itself when it has no images/), masks from folder/masks/ where it has one (COLMAP's
    names: masks/<image name>.png), each reduced `resolution` times (None: photos longer than
    MAX_LONG_SIDE pixels are reduced to it, by a whole number).

    A photo's EXIF orientation is applied, unless the camera's size is the stored pixels' and not the oriented
    ones' (the reconstruction was then made from the stored pixels)."""
    folder = Path(folder)
    model = colmap_model_folder(folder)
    if model is None:
        raise ValueError(f"{folder}: no COLMAP model (cameras.txt or cameras.bin in sparse/0/, sparse/ or the "
                         "folder)")
    cameras, records, points, colors, files = read_model(model)
    if images is not None:
        image_folder = folder / images
    else:
        image_folder = folder / "images" if (folder / "images").is_dir() else folder
    if not image_folder.is_dir():
        raise ValueError(f"{image_folder}: no such image folder")
    background = np.asarray(background, np.float32).reshape(3)
    mask_folder = folder / "masks"
    lenses = {camera_id: lens_of(camera, files["cameras"]) for camera_id, camera in cameras.items()}
    ideal = IdealCameras()
    views, records = [], sorted(records, key=lambda r: r.name)[:max_views]
    for record in records:
        where = f"{files['images']}: image '{record.name}' (IMAGE_ID {record.image_id})"
        path = image_folder / record.name
        if not path.is_file():
            raise ValueError(f"{where}: {path} not found")
        rgba, has_alpha = read_rgba(path)
        lens = _image_lens(lenses[record.camera_id], rgba.shape[1], rgba.shape[0])
        oriented = True
        if lens is None:
            stored, has_alpha = read_rgba(path, orient=False)
            lens = _image_lens(lenses[record.camera_id], stored.shape[1], stored.shape[0])
            if lens is not None:
                rgba, oriented = stored, False
        camera = cameras[record.camera_id]
        if lens is None:
            raise ValueError(f"{path}: image is {rgba.shape[1]}x{rgba.shape[0]}, its camera (CAMERA_ID "
                             f"{record.camera_id} in {files['cameras'].name}) is {camera.width}x{camera.height} "
                             "(nor that divided by a whole number)")
        mask_path = find_mask(mask_folder, record.name) if mask_folder.is_dir() else None
        mask = None if mask_path is None else read_mask(mask_path, (lens.width, lens.height), oriented)
        try:
            views.append(photo_view(record.name, lens, camera_to_world(record), rgba, has_alpha, mask, background,
                                    ideal, resolution))
        except ValueError as error:
            raise ValueError(f"{files['cameras']}: CAMERA_ID {record.camera_id} ({camera.model}): {error}") from None
    names = [f"image '{r.name}' (IMAGE_ID {r.image_id})" for r in records]
    check_views_face_scene(views, points, files["images"], names)
    return ColmapScene(views, points, colors.astype(np.float32))
