"""A differentiable render (kbuffer or volume): the engine's forward render, and its backward replay (native)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .. import _core
from ..camera import Camera
from ..render import RenderSettings, render
from ..scene import Scene
from .parameters import PARAMETER_NAMES, GaussianParameters

DIFFERENTIABLE_METHODS = ("kbuffer", "volume")


@dataclass
class Gradients:
    """dLoss/d(parameter), shaped as GaussianParameters; weights (N,): summed compositing weight per Gaussian."""

    means: np.ndarray
    log_scales: np.ndarray
    rotations: np.ndarray
    opacity_logits: np.ndarray
    sh: np.ndarray
    weights: np.ndarray

    @classmethod
    def zeros_like(cls, parameters: GaussianParameters) -> "Gradients":
        arrays = {name: np.zeros_like(a) for name, a in parameters.arrays().items()}
        return cls(**arrays, weights=np.zeros(len(parameters), np.float32))

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in PARAMETER_NAMES}


class DifferentiableRender:
    """One view of one parameter set: `forward()` the premultiplied RGBA, then `backward(d_rgba)` the gradients.

    The scene (GaussianSet and BVH) is built once per parameter set and shared by every view of it.
    """

    def __init__(self, parameters: GaussianParameters, settings: RenderSettings | None = None):
        self.parameters = parameters
        self.settings = settings or RenderSettings()
        if (self.settings.method not in DIFFERENTIABLE_METHODS or self.settings.spp != 1
                or self.settings.sh_view != "ray" or not self.settings.transparent_background):
            raise ValueError(f"training renders with one of {DIFFERENTIABLE_METHODS}, one ray per pixel centre, "
                             "sh_view 'ray' and a transparent background")
        self.scene = Scene(quick_build=True)  # rebuilt for every step's parameters
        # The backward pass indexes gradients by the engine's hit indices: the parameters' own order is kept. The
        # loss compares the composite itself with the photos, in their own encoding: no colour conversion.
        self.scene.add_cloud(parameters.to_cloud(), spatial_order=False, color_space="linear")
        self.scene.prepare(self.settings)  # the BVH, built once for every view of this parameter set
        self._native_settings = self.settings.native()

    def forward(self, camera: Camera) -> np.ndarray:
        return render(self.scene, camera, outputs=("rgba",), **asdict(self.settings)).rgba

    def backward(self, camera: Camera, rgba: np.ndarray, d_rgba: np.ndarray) -> Gradients:
        """Gradients for dLoss/dRGBA `d_rgba` (H,W,4) of the image `rgba` that forward(camera) returned."""
        p = self.parameters
        grads = Gradients.zeros_like(p)
        _core.backward(self.scene.prepare(self.settings), camera.native(), self._native_settings, p.means,
                       p.log_scales, p.rotations, p.opacity_logits, p.sh, rgba,
                       np.ascontiguousarray(d_rgba, dtype=np.float32), grads.means, grads.log_scales,
                       grads.rotations, grads.opacity_logits, grads.sh, grads.weights)
        return grads
