"""GaussianCloud: the engine's in-memory form of a trained Gaussian scene.

Structure of arrays, contiguous float32 (see DESIGN.md, Conventions):
  means (N,3), scales (N,3) linear standard deviations, rotations (N,4) unit quaternions (w,x,y,z),
  opacities (N,) activated 0..1, sh (N,K,3) with K = (degree+1)^2.
Loaders convert file encodings (log scales, logits) once; the renderer never sees anything non-finite.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from . import _core

SH_C0 = 0.28209479177387814  # band-0 basis constant: colour = 0.5 + SH_C0 * f_dc

# Smallest linear scale kept: below it the covariance is numerically singular in float32.
MIN_SCALE = 1e-7


def sh_coefficient_count(degree: int) -> int:
    return (degree + 1) ** 2


def sh_degree_for_count(count: int, source: str = "sh") -> int:
    degree = math.isqrt(count) - 1
    if degree < 0 or degree > 3 or (degree + 1) ** 2 != count:
        raise ValueError(f"{source}: {count} SH coefficients per channel is not (degree+1)^2 for a degree 0..3")
    return degree


def morton_order(points: np.ndarray) -> np.ndarray:
    """The stable permutation that sorts `points` (N,3) along a 30-bit Morton curve of their bounding box: the
    order in which the engine stores a cloud's Gaussians (Scene.add_cloud's spatial_order)."""
    order = np.empty(len(points), np.uint32)
    _core.morton_order(np.ascontiguousarray(points, np.float32).reshape(-1, 3), order)
    return order


def _finite_rows(values: np.ndarray) -> np.ndarray:
    """Whether each row of `values` (N, ...) holds only finite values. A row's sum is finite when all its values
    are; only the rows whose sum is not (a non-finite value, or finite ones that overflow) are checked value by
    value: one pass and no (N, ...) temporary for a clean cloud."""
    rows = values.reshape(len(values), math.prod(values.shape[1:]))
    finite = np.isfinite(rows.sum(1))
    suspect = np.flatnonzero(~finite)
    finite[suspect] = np.isfinite(rows[suspect]).all(1)
    return finite


class DegenerateGaussiansWarning(UserWarning):
    """Some Gaussians were dropped or clamped because their values were unusable."""


@dataclass(eq=False)
class GaussianCloud:
    means: np.ndarray
    scales: np.ndarray
    rotations: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    source: str = "<memory>"

    def __post_init__(self) -> None:
        n = None
        for field, width in (("means", (3,)), ("scales", (3,)), ("rotations", (4,)), ("opacities", ())):
            value = np.ascontiguousarray(getattr(self, field), dtype=np.float32)
            if value.ndim != 1 + len(width) or value.shape[1:] != width:
                raise ValueError(f"{self.source}: field '{field}' has shape {value.shape}, expected (N,{','.join(map(str, width))})")
            n = len(value) if n is None else n
            if len(value) != n:
                raise ValueError(f"{self.source}: field '{field}' has {len(value)} rows, 'means' has {n}")
            setattr(self, field, value)
        sh = np.ascontiguousarray(self.sh, dtype=np.float32)
        if sh.ndim != 3 or sh.shape[0] != n or sh.shape[2] != 3:
            raise ValueError(f"{self.source}: field 'sh' has shape {sh.shape}, expected ({n},K,3)")
        sh_degree_for_count(sh.shape[1], f"{self.source}: field 'sh'")
        self.sh = sh

    @classmethod
    def from_colors(cls, means, scales, rotations, opacities, colors, source: str = "<memory>") -> "GaussianCloud":
        """A degree-0 cloud whose view-independent colour (linear RGB) is `colors` (N,3)."""
        colors = np.asarray(colors, dtype=np.float32)
        return cls(means, scales, rotations, opacities, ((colors - 0.5) / SH_C0)[:, None, :], source=source)

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        return sh_degree_for_count(self.sh.shape[1])

    @property
    def colors(self) -> np.ndarray:
        """View-independent (band-0) colour, linear RGB, clamped at 0."""
        return np.maximum(0.0, 0.5 + SH_C0 * self.sh[:, 0, :])

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.means, self.scales, self.rotations, self.opacities, self.sh))

    def subset(self, index) -> "GaussianCloud":
        """The Gaussians selected by a boolean mask or an index array, in that order."""
        return GaussianCloud(self.means[index], self.scales[index], self.rotations[index],
                             self.opacities[index], self.sh[index], source=self.source)

    def with_sh_degree(self, degree: int) -> "GaussianCloud":
        """The same Gaussians with SH truncated (or zero-padded) to `degree`."""
        k = sh_coefficient_count(degree)
        sh = np.zeros((len(self), k, 3), np.float32)
        keep = min(k, self.sh.shape[1])
        sh[:, :keep] = self.sh[:, :keep]
        return GaussianCloud(self.means, self.scales, self.rotations, self.opacities, sh, source=self.source)

    def sanitized(self) -> "GaussianCloud":
        """Drop Gaussians that cannot be rendered and clamp values that are merely out of range.

        Dropped: any non-finite value, a zero quaternion, or a position or scale beyond the ray tracer's reach
        (the non-physical outliers of a misread file: the engine refuses them, see _core.traceable). Clamped: scales
        below MIN_SCALE (zero or negative scales become MIN_SCALE), opacities outside 0..1. Quaternions are
        normalised. Each count is reported in one DegenerateGaussiansWarning naming the source.
        """
        finite = (_finite_rows(self.means) & _finite_rows(self.scales) & _finite_rows(self.rotations)
                  & _finite_rows(self.opacities) & _finite_rows(self.sh))
        qnorm = np.linalg.norm(self.rotations, axis=1)
        zero_quat = finite & ~(qnorm > 1e-12)
        traceable = np.empty(len(self), bool)
        _core.traceable(self.means, self.scales, traceable)
        out_of_reach = finite & ~zero_quat & ~traceable
        keep = finite & ~zero_quat & ~out_of_reach
        small_scales = keep & (self.scales < MIN_SCALE).any(1)
        bad_opacity = keep & ((self.opacities < 0) | (self.opacities > 1))

        problems = []
        if (~finite).any():
            problems.append(f"{int((~finite).sum())} with non-finite values dropped")
        if zero_quat.any():
            problems.append(f"{int(zero_quat.sum())} with a zero quaternion dropped")
        if out_of_reach.any():
            problems.append(f"{int(out_of_reach.sum())} with a position or scale beyond the ray tracer's reach "
                            f"(+-{_core.MAX_COORDINATE:g}) dropped")
        if small_scales.any():
            problems.append(f"{int(small_scales.sum())} with zero, negative or tiny scales clamped to {MIN_SCALE:g}")
        if bad_opacity.any():
            problems.append(f"{int(bad_opacity.sum())} with opacity outside 0..1 clamped")
        # Only rows that are not unit already are renormalised, so that a clean Gaussian keeps its exact bits.
        not_unit = keep & (np.abs(qnorm - 1) >= 1e-6)
        if not problems and not not_unit.any():
            return self
        if problems:
            warnings.warn(f"{self.source}: of {len(self)} Gaussians, " + "; ".join(problems),
                          DegenerateGaussiansWarning, stacklevel=2)
        rotations = self.rotations.copy()
        rotations[not_unit] /= qnorm[not_unit, None]
        return GaussianCloud(self.means[keep], np.maximum(self.scales[keep], MIN_SCALE), rotations[keep],
                             np.clip(self.opacities[keep], 0, 1), self.sh[keep], source=self.source)

    def __repr__(self) -> str:
        return f"GaussianCloud({len(self)} Gaussians, SH degree {self.sh_degree}, from {self.source})"
