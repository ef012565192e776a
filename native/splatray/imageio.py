"""Writing rendered images: EXR (linear RGBA + Z) and display formats (sRGB, alpha unpremultiplied)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io.files import atomic_path

# OpenImageIO is imported where an image is read or written: Blender 4.2 has no OpenImageIO, and the modules that
# import this one for its transfer curves (splatray.scene) must load there.

LINEAR_FORMATS = (".exr",)
DISPLAY_FORMATS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1) undone. In numpy, not OpenImageIO's colorconvert: inside Blender 5.3
    that reads Blender's OCIO config, which its OpenColorIO cannot load, and returns an empty image."""
    values = np.asarray(values, np.float32)
    return np.where(values <= 0.04045, values / 12.92, ((np.maximum(values, 0) + 0.055) / 1.055) ** 2.4) \
        .astype(np.float32)


def linear_to_srgb(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1), for values in [0, 1] (see srgb_to_linear)."""
    values = np.asarray(values, np.float32)
    return np.where(values <= 0.0031308, 12.92 * values, 1.055 * np.maximum(values, 0) ** (1 / 2.4) - 0.055) \
        .astype(np.float32)


def write_image(path, rgba: np.ndarray, depth: np.ndarray | None = None) -> None:
    """Writes a premultiplied linear RGBA image (and, for EXR, its depth as Z), atomically.

    EXR keeps scene-referred values; the display formats get the sRGB transfer curve, 8 bits.
    """
    import OpenImageIO as oiio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in LINEAR_FORMATS + DISPLAY_FORMATS:
        raise ValueError(f"{os.fspath(path)}: cannot write '{suffix}' images: use one of "
                         f"{', '.join(LINEAR_FORMATS + DISPLAY_FORMATS)}")
    height, width = rgba.shape[:2]
    if suffix in LINEAR_FORMATS:
        channels = [rgba] if depth is None else [rgba, depth[..., None]]
        pixels = np.ascontiguousarray(np.concatenate(channels, axis=-1), dtype=np.float32)
        spec = oiio.ImageSpec(width, height, pixels.shape[-1], "float")
        spec.channelnames = ("R", "G", "B", "A", "Z")[: pixels.shape[-1]]
        if depth is not None:
            spec.z_channel = 4
    else:
        linear = oiio.ImageBuf(np.ascontiguousarray(rgba, dtype=np.float32))
        display = oiio.ImageBufAlgo.colorconvert(linear, "linear", "sRGB", unpremult=True)
        pixels = np.clip(display.get_pixels(oiio.FLOAT), 0, 1)
        spec = oiio.ImageSpec(width, height, 4, "uint8")
    with atomic_path(path) as temporary:
        out = oiio.ImageOutput.create(suffix.lstrip("."))
        if out is None or not out.open(os.fspath(temporary), spec):
            raise OSError(f"{os.fspath(path)}: cannot write: {oiio.geterror()}")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise OSError(f"{os.fspath(path)}: cannot write: {out.geterror()}")


def read_image(path) -> np.ndarray:
    """The pixels of an image file as float32 (H,W,C), as stored (no colour conversion)."""
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(os.fspath(path))
    if image is None:
        raise ValueError(f"{os.fspath(path)}: cannot read image: {oiio.geterror()}")
    try:
        return image.read_image(oiio.FLOAT)
    finally:
        image.close()
