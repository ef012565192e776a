"""Photos as the dataset formats share them: reading (EXIF orientation, alpha), masks, compositing and whole-number
downscaling on load (3DGS's `-r`), done on the image and its Lens together so that the camera stays exact."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .lens import IdealCameras, Lens
from .views import View

MASK_EXTENSIONS = (".png",)
# The longest side photos are trained at unless a resolution is asked for (3DGS's default: larger images are
# reduced to it). Patches of a fixed size cover a smaller share of a larger photo per step, so a time budget
# trains a full-size phone photo for a fraction of an epoch (issue 28's capture: 17.1 dB at 1080x1920, 20.8
# dB at a quarter of it in the same 10 minutes).
MAX_LONG_SIDE = 1600


def downscale_factor(resolution: int | None, width: int, height: int) -> int:
    """The whole-number factor a width x height photo is reduced by: `resolution` when given, else (None) the
    smallest that brings its longer side to MAX_LONG_SIDE or below."""
    if resolution is None:
        return max(1, math.ceil(max(width, height) / MAX_LONG_SIDE))
    return resolution


# EXIF orientation: how the stored pixels (rows, columns, channels) turn upright. Tag 5's first stored row is
# the image's left side read downwards (a transpose), 7's its right side read upwards (Pillow's exif_transpose
# agrees; OpenImageIO 3.0's reorient swaps these two, so it is not used).
UPRIGHT = {
    1: lambda a: a, 2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
    5: lambda a: a.transpose(1, 0, 2), 6: lambda a: np.rot90(a, -1), 7: lambda a: a[::-1, ::-1].transpose(1, 0, 2),
    8: lambda a: np.rot90(a, 1),
}


def _read_buffer(path: Path, orient: bool) -> np.ndarray:
    import OpenImageIO as oiio  # here, not at import: the add-on reads TrainConfig where Blender lacks it (4.2)

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    image = oiio.ImageInput.open(os.fspath(path), config)
    if image is None:
        raise ValueError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        orientation = image.spec().get_int_attribute("Orientation", 1)
        pixels = image.read_image(oiio.FLOAT)
    finally:
        image.close()
    if pixels is None or pixels.ndim != 3:
        raise ValueError(f"{path}: cannot read image: {oiio.geterror()}")
    return UPRIGHT.get(orientation, UPRIGHT[1])(pixels) if orient else pixels


def read_rgba(path: Path, orient: bool = True) -> tuple[np.ndarray, bool]:
    """(H,W,4) float32 with straight (unassociated) alpha, and whether the file has an alpha channel (opaque
    when it has none). With `orient`, the EXIF orientation is applied: the pixels as a viewer shows them."""
    pixels = _read_buffer(path, orient)
    if pixels.ndim != 3 or pixels.shape[2] not in (3, 4):
        raise ValueError(f"{path}: expected an RGB or RGBA image, got {pixels.shape[-1]} channels")
    has_alpha = pixels.shape[2] == 4
    if not has_alpha:
        pixels = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,), np.float32)], axis=2)
    return np.ascontiguousarray(pixels, dtype=np.float32), has_alpha


def read_mask(path: Path, size: tuple[int, int], orient: bool = True) -> np.ndarray:
    """(H,W) float32 in 0..1 (0: the pixel is not trained on), from the mask's first channel; ValueError when its
    size is not the image's (width, height)."""
    pixels = _read_buffer(path, orient)
    if pixels.shape[1::-1] != tuple(size):
        raise ValueError(f"{path}: mask is {pixels.shape[1]}x{pixels.shape[0]}, its image is {size[0]}x{size[1]}")
    return np.ascontiguousarray(np.clip(pixels[..., 0], 0, 1), dtype=np.float32)


def find_mask(folder: Path, image_name: str) -> Path | None:
    """COLMAP's convention: masks/<image name>.png (e.g. masks/DSC_0001.JPG.png), or masks/<stem>.png."""
    for candidate in (folder / (image_name + ext) for ext in MASK_EXTENSIONS):
        if candidate.is_file():
            return candidate
    stem = Path(image_name)
    for candidate in (folder / stem.with_suffix(ext) for ext in MASK_EXTENSIONS):
        if candidate.is_file():
            return candidate
    return None


def composite(rgba: np.ndarray, background: np.ndarray) -> np.ndarray:
    """The RGB image over `background` (an opaque photo is returned as it is)."""
    alpha = rgba[..., 3:]
    return np.ascontiguousarray(rgba[..., :3] * alpha + (1 - alpha) * background, np.float32)


def downscale(lens: Lens, image: np.ndarray, factor: int) -> tuple[Lens, np.ndarray]:
    """The image reduced `factor` times by averaging factor x factor blocks (3DGS's `-r`), and the lens of the
    result. The rows and columns that do not fill a block (at the right and bottom) are cropped, which leaves the
    principal point where it was in pixels; the camera therefore stays exact whatever the image size."""
    if factor == 1:
        return lens, image
    if not isinstance(factor, int) or factor < 1:
        raise ValueError(f"resolution: the downscale factor {factor!r} must be a whole number >= 1")
    width, height = lens.width // factor, lens.height // factor
    if width < 1 or height < 1:
        raise ValueError(f"resolution: a {lens.width}x{lens.height} image cannot be reduced {factor} times")
    channels = image.shape[2:]
    blocks = image[:height * factor, :width * factor].reshape(height, factor, width, factor, *channels)
    cropped = Lens(width * factor, height * factor, lens.fx, lens.fy, lens.cx, lens.cy, lens.model,
                   dict(lens.coefficients))
    return cropped.scaled(1 / factor, 1 / factor, width, height), np.ascontiguousarray(blocks.mean((1, 3)), np.float32)


def photo_view(name: str, lens: Lens, camera_to_world: np.ndarray, rgba: np.ndarray, has_alpha: bool,
               mask: np.ndarray | None, background: np.ndarray, ideal: IdealCameras,
               resolution: int | None = 1) -> View:
    """The View of one photo: composited over the background (when it has alpha), downscaled (`resolution`
    times; None: see downscale_factor), and resampled with its mask onto the lens's ideal pinhole camera
    (ValueError from the lens, unnamed)."""
    channels = composite(rgba, background)
    if mask is not None:
        channels = np.concatenate([channels, mask[..., None]], axis=2)
    lens, channels = downscale(lens, channels, downscale_factor(resolution, lens.width, lens.height))
    camera, channels = ideal.view(lens, camera_to_world, channels)
    return View(name, camera, np.ascontiguousarray(channels[..., :3], np.float32),
                None if mask is None else np.ascontiguousarray(channels[..., 3], np.float32), has_alpha)
