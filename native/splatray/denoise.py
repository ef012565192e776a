"""Denoising with OpenImageDenoise (the `pyoidn` package), guided by a render's albedo and normal images, with
Cycles' options: denoising_input_passes, denoising_prefilter, denoising_quality.

Only pixels whose camera rays reached a surface are noisy (path-traced light); the Gaussians in front of the first
surface are composited exactly, so splat-only pixels keep their value, and an image with none is returned as it is
(unless the stochastic method, noisy everywhere, made it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INPUT_PASSES = ("RGB", "RGB_ALBEDO", "RGB_ALBEDO_NORMAL")
PREFILTERS = ("NONE", "FAST", "ACCURATE")
QUALITIES = ("HIGH", "BALANCED", "FAST")


@dataclass(frozen=True)
class DenoiseSettings:
    """Cycles' denoising options and defaults (final renders; the viewport's are RGB_ALBEDO, FAST, BALANCED)."""

    input_passes: str = "RGB_ALBEDO_NORMAL"
    prefilter: str = "ACCURATE"
    quality: str = "HIGH"

    def __post_init__(self) -> None:
        for name, allowed in (("input_passes", INPUT_PASSES), ("prefilter", PREFILTERS), ("quality", QUALITIES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"denoise: {name} '{getattr(self, name)}' is not one of {allowed}")


def required_outputs(settings: DenoiseSettings) -> tuple[str, ...]:
    """The render outputs (splatray.render OUTPUTS) that denoise() reads with these settings."""
    guides = {"RGB": (), "RGB_ALBEDO": ("denoising_albedo",),
              "RGB_ALBEDO_NORMAL": ("denoising_albedo", "denoising_normal")}
    return ("rgba", "surface_coverage") + guides[settings.input_passes]


def noisy_pixels(image) -> np.ndarray:
    """(H,W) bool: the pixels that path tracing (or the stochastic method) made noisy."""
    if image.stats.get("method") == "stochastic":
        return np.ones(image.rgba.shape[:2], bool)
    return image.surface_coverage > 0


def denoise(image, settings: DenoiseSettings = DenoiseSettings()) -> np.ndarray:
    """The denoised premultiplied RGBA of a splatray.render Image (alpha kept); the noise-free pixels unchanged."""
    noisy = noisy_pixels(image)
    if not noisy.any():
        return image.rgba
    import pyoidn  # only when there is noise to remove: the library is large to load

    albedo = normal = None
    if settings.input_passes != "RGB":
        albedo = np.ascontiguousarray(np.clip(image.denoising_albedo, 0, 1), np.float32)
    if settings.input_passes == "RGB_ALBEDO_NORMAL":
        normal = np.ascontiguousarray(image.denoising_normal, np.float32)
    quality = settings.quality.lower()
    if settings.prefilter == "ACCURATE":
        # Cycles' Accurate: the guides are denoised on their own first, then taken as clean.
        albedo = None if albedo is None else _prefiltered(pyoidn, "albedo", albedo, quality)
        normal = None if normal is None else _prefiltered(pyoidn, "normal", normal, quality)
    color = np.ascontiguousarray(np.maximum(image.rgba[..., :3], 0), np.float32)
    # None takes the guides as clean, Fast lets the filter allow for their noise, Accurate has prefiltered them.
    clean_guides = albedo is not None and settings.prefilter != "FAST"
    denoised = pyoidn.denoise(color, albedo, normal, hdr=True, clean_aux=clean_guides, quality=quality)
    out = image.rgba.copy()
    out[..., :3] = np.where(noisy[..., None], denoised, image.rgba[..., :3])
    return out


def _prefiltered(pyoidn, name: str, guide: np.ndarray, quality: str) -> np.ndarray:
    """OIDN's prefiltering of an auxiliary image: an RT filter with the guide as its only input."""
    device = pyoidn.Device()
    device.commit()
    flt = pyoidn.Filter(device, pyoidn.OIDN_FILTER_TYPE_RT)
    try:
        output = np.empty_like(guide)
        flt.set_image(name, guide, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_image(pyoidn.OIDN_IMAGE_OUTPUT, output, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_quality(getattr(pyoidn, f"OIDN_QUALITY_{quality.upper()}"))
        flt.commit()
        flt.execute()
        error = device.get_error()
        if error:
            raise RuntimeError(f"denoise: prefiltering the {name} image failed: {error}")
        return output
    finally:
        flt.release()
        device.release()
