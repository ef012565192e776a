"""The optimiser's view of a Gaussian cloud: unconstrained parameters, and the cloud they activate to."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..cloud import GaussianCloud

# The parameter arrays, in a fixed order (checkpoints, the optimiser and the gradients all use it).
PARAMETER_NAMES = ("means", "log_scales", "rotations", "opacity_logits", "sh")


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1 / (1 + np.exp(-x))


def logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 1e-6, 1 - 1e-6)
    return np.log(p / (1 - p))


@dataclass
class GaussianParameters:
    """means (N,3), log_scales (N,3), rotations (N,4) w,x,y,z any length, opacity_logits (N,), sh (N,K,3).

    Activation: scales = exp(log_scales), rotations normalised, opacities = sigmoid(opacity_logits).
    """

    means: np.ndarray
    log_scales: np.ndarray
    rotations: np.ndarray
    opacity_logits: np.ndarray
    sh: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, np.ascontiguousarray(getattr(self, f.name), dtype=np.float32))

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return int(round(np.sqrt(self.sh.shape[1]))) - 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in PARAMETER_NAMES}

    def replaced(self, **arrays) -> "GaussianParameters":
        return GaussianParameters(**{**self.arrays(), **arrays})

    def subset(self, index) -> "GaussianParameters":
        return GaussianParameters(**{name: a[index] for name, a in self.arrays().items()})

    def concatenated(self, other: "GaussianParameters") -> "GaussianParameters":
        return GaussianParameters(**{name: np.concatenate([a, getattr(other, name)])
                                     for name, a in self.arrays().items()})

    def is_finite(self) -> bool:
        return all(np.isfinite(a).all() for a in self.arrays().values())

    def activated_rotations(self) -> np.ndarray:
        norm = np.linalg.norm(self.rotations.astype(np.float64), axis=1, keepdims=True)
        return (self.rotations / np.maximum(norm, 1e-30)).astype(np.float32)

    def scales(self) -> np.ndarray:
        return np.exp(self.log_scales)

    def opacities(self) -> np.ndarray:
        return sigmoid(self.opacity_logits.astype(np.float64)).astype(np.float32)

    def to_cloud(self, source: str = "<training>") -> GaussianCloud:
        return GaussianCloud(self.means, self.scales(), self.activated_rotations(), self.opacities(), self.sh,
                             source=source)
