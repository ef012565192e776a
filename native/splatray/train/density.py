"""Densification and pruning: where the image needs more Gaussians, and which ones it does not need.

The densification statistic is RayGaussX's perspective-aware criterion: per view, the norm of the loss
gradient on a Gaussian's mean times its distance to the camera over the focal length (in pixels), i.e. the
gradient for a displacement of one pixel on screen. A raw world-space gradient would starve distant regions,
whose Gaussians move little on screen per unit of world space. It is averaged over the views that saw the
Gaussian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from .parameters import GaussianParameters, logit

SPLIT_CHILDREN = 2
SPLIT_SCALE_DIVISOR = 1.6  # children of a split are this much smaller (as 3DGS)


@dataclass
class DensityConfig:
    gradient_threshold: float
    clone_max_scale: float      # fraction of the scene extent: smaller Gaussians are cloned, larger ones split
    prune_opacity: float
    prune_max_scale: float      # fraction of the scene extent
    budget: int


def focal_length_pixels(camera: Camera) -> float:
    half_x, _ = camera.image_plane_half_extent()
    return camera.width / (2 * half_x)


class DensityStatistics:
    """Per Gaussian: summed perspective-scaled mean-gradient norms, and the number of views that saw it."""

    def __init__(self, count: int):
        self.gradient_sum = np.zeros(count, np.float64)
        self.views_seen = np.zeros(count, np.int64)

    def add_view(self, camera: Camera, means: np.ndarray, mean_gradients: np.ndarray, weights: np.ndarray) -> None:
        seen = weights > 0
        distance = np.linalg.norm(means[seen] - camera.position[None], axis=1)
        norm = np.linalg.norm(mean_gradients[seen].astype(np.float64), axis=1)
        self.gradient_sum[seen] += norm * distance / focal_length_pixels(camera)
        self.views_seen[seen] += 1

    def mean_gradient(self) -> np.ndarray:
        return self.gradient_sum / np.maximum(self.views_seen, 1)

    def select(self, index) -> None:
        self.gradient_sum, self.views_seen = self.gradient_sum[index], self.views_seen[index]

    def reset(self, count: int) -> None:
        self.__init__(count)


def _rotation_matrices(unit_quaternions: np.ndarray) -> np.ndarray:
    w, x, y, z = unit_quaternions.astype(np.float64).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _split_children(parameters: GaussianParameters, rng: np.random.Generator) -> GaussianParameters:
    """SPLIT_CHILDREN Gaussians per parent, placed by sampling the parent, each SPLIT_SCALE_DIVISOR smaller."""
    scales = parameters.scales().astype(np.float64)
    rotations = _rotation_matrices(parameters.activated_rotations())
    children = []
    for _ in range(SPLIT_CHILDREN):
        offsets = np.einsum("nij,nj->ni", rotations, rng.normal(size=scales.shape) * scales)
        children.append(parameters.replaced(means=parameters.means + offsets,
                                            log_scales=parameters.log_scales - math.log(SPLIT_SCALE_DIVISOR)))
    out = children[0]
    for child in children[1:]:
        out = out.concatenated(child)
    return out


@dataclass
class DensityChange:
    """How the Gaussians changed: keep `kept` (indices, in order), then append `added` new ones."""

    kept: np.ndarray
    added: GaussianParameters
    cloned: int
    split: int
    pruned: int


def apparent_scales(parameters: GaussianParameters, centre: np.ndarray, extent: float) -> np.ndarray:
    """Each Gaussian's largest scale as the size thresholds see it: as it is within `extent` of `centre`, and
    shrunk by extent / distance beyond (the scale of a contracted scene, as mip-NeRF 360's contraction maps the
    far field; a Gaussian's size there matters by the angle it spans). A bounded scene is unaffected; a far
    background is neither split for being large nor pruned as oversized."""
    distance = np.linalg.norm(parameters.means.astype(np.float64) - centre, axis=1)
    return parameters.scales().max(1) * (extent / np.maximum(distance, extent))


def densify_and_prune(parameters: GaussianParameters, statistics: DensityStatistics, config: DensityConfig,
                      centre: np.ndarray, extent: float, visible: np.ndarray,
                      rng: np.random.Generator) -> DensityChange:
    """Clones small Gaussians and splits large ones whose statistic exceeds the threshold, within the budget
    (the strongest first), then prunes transparent, oversized (apparent_scales) and invisible Gaussians (in no
    training view's field of view; `visible` says which are), and split parents.

    A Gaussian no training patch happened to cover is kept: on a large photo a 64-pixel patch covers a small
    share of it, and pruning what recent patches missed emptied real captures (a cloud of 7,188 fell to 623)."""
    n = len(parameters)
    max_scale = apparent_scales(parameters, centre, extent)
    strength = statistics.mean_gradient()
    eligible = np.flatnonzero(strength >= config.gradient_threshold)
    # Cloning adds one Gaussian, splitting adds one net (two children replace the parent).
    room = max(0, config.budget - n)
    candidates = np.zeros(n, bool)
    candidates[eligible[np.argsort(-strength[eligible], kind="stable")][:room]] = True
    small = max_scale <= config.clone_max_scale * extent
    clone, split = candidates & small, candidates & ~small

    prune = ((parameters.opacities() < config.prune_opacity) | (max_scale > config.prune_max_scale * extent)
             | ~visible)
    remove = prune | split
    added = parameters.subset(np.flatnonzero(clone)).concatenated(_split_children(parameters.subset(split), rng))
    return DensityChange(kept=np.flatnonzero(~remove), added=added, cloned=int(clone.sum()),
                         split=int(split.sum()), pruned=int((prune & ~split).sum()))


def reset_opacities(parameters: GaussianParameters, ceiling: float) -> None:
    """Lowers every opacity to at most `ceiling` (3DGS's periodic reset: floaters must prove themselves again)."""
    parameters.opacity_logits[...] = np.minimum(parameters.opacity_logits, logit(np.float64(ceiling)))
