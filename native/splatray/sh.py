"""Real spherical harmonics in the convention of the 3DGS reference code, degrees 0-3.

Coefficients are stored as in GaussianCloud.sh, (..., K, 3) with K = (degree+1)^2: index 0 is the band-0 (DC)
term, then band 1 (3 terms), band 2 (5 terms), band 3 (7 terms), each in the 3DGS order and sign convention
(band 1 is -C1*y, C1*z, -C1*x). A Gaussian's colour seen along the unit view direction d (from the eye towards
the Gaussian) is max(0, 0.5 + eval_sh(sh, d)).
"""

from __future__ import annotations

import numpy as np

from .cloud import SH_C0, sh_degree_for_count

SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)

MAX_SH_DEGREE = 3


def sh_basis(degree: int, dirs) -> np.ndarray:
    """The (degree+1)^2 basis functions at unit directions `dirs` (..., 3), float64, shape (..., K)."""
    if not 0 <= degree <= MAX_SH_DEGREE:
        raise ValueError(f"SH degree {degree} is not in 0..{MAX_SH_DEGREE}")
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    terms = [np.full_like(x, SH_C0)]
    if degree >= 1:
        terms += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        terms += [SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy),
                  SH_C2[3] * x * z, SH_C2[4] * (xx - yy)]
    if degree >= 3:
        terms += [SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z, SH_C3[2] * y * (4 * zz - xx - yy),
                  SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
                  SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy)]
    return np.stack(terms, axis=-1)


def eval_sh(sh, dirs) -> np.ndarray:
    """The raw SH sum per colour channel, float64 (..., 3): no +0.5 offset and no clamp.

    `sh` is (..., K, 3) and `dirs` (..., 3) view directions (normalised here); leading axes broadcast.
    The colour the renderer shows is max(0, 0.5 + eval_sh(sh, dirs)).
    """
    sh = np.asarray(sh, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    basis = sh_basis(sh_degree_for_count(sh.shape[-2]), d)
    return np.einsum("...k,...kc->...c", basis, sh)


def _fibonacci_sphere(count: int) -> np.ndarray:
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    r = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# Well-spread directions for fitting band rotation matrices: many more than the 7 unknowns per row of band 3,
# so the least-squares system is well conditioned.
_FIT_DIRECTIONS = _fibonacci_sphere(64)


def band_slice(band: int) -> slice:
    """The coefficient indices of SH band `band` (0..3)."""
    return slice(band * band, (band + 1) * (band + 1))


def sh_rotation_matrices(rotation, degree: int) -> list[np.ndarray]:
    """Per band l = 1..degree, the (2l+1)x(2l+1) float64 matrix T with rotated coefficients = T @ coefficients.

    `rotation` is an orthogonal 3x3 matrix Q (a reflection is allowed: each band is closed under O(3)). The
    rotated function f' satisfies f'(Q d) = f(d), found exactly (to float64 rounding) by least squares on the
    basis evaluated at fixed directions.
    """
    q = _orthogonal_matrix(rotation)
    basis = sh_basis(degree, _FIT_DIRECTIONS)
    # f'(d) = f(Q^T d): rows are Q^T d_i, i.e. d_i @ Q.
    basis_back = sh_basis(degree, _FIT_DIRECTIONS @ q)
    matrices = []
    for band in range(1, degree + 1):
        cols = band_slice(band)
        # basis_back = basis @ T, so f(Q^T d) = basis(d) @ T @ c: the rotated coefficients are T @ c.
        matrix, *_ = np.linalg.lstsq(basis[:, cols], basis_back[:, cols], rcond=None)
        matrices.append(matrix)
    return matrices


def rotate_sh(sh, rotation) -> np.ndarray:
    """SH coefficients (N, K, 3) of the colour field rotated by the orthogonal matrix `rotation`, float32."""
    sh = np.asarray(sh, dtype=np.float64)
    count, coefficient_count = sh.shape[0], sh.shape[1]
    mixing = np.eye(coefficient_count)
    for band, matrix in enumerate(sh_rotation_matrices(rotation, sh_degree_for_count(coefficient_count)), start=1):
        cols = band_slice(band)
        mixing[cols, cols] = matrix
    # Every band in one matrix product over all Gaussians (a per-band einsum is some 20 times slower): rows are
    # (coefficient, channel) pairs, so each coefficient k of the output is sum_j mixing[k, j] sh[j].
    flat = sh.reshape(count, 3 * coefficient_count) @ np.kron(mixing.T, np.eye(3))
    return flat.reshape(sh.shape).astype(np.float32)


def _orthogonal_matrix(rotation) -> np.ndarray:
    q = np.asarray(rotation, dtype=np.float64)
    if q.shape != (3, 3) or not np.isfinite(q).all():
        raise ValueError(f"SH rotation: expected a finite 3x3 matrix, got shape {q.shape}")
    if not np.allclose(q @ q.T, np.eye(3), atol=1e-6):
        raise ValueError("SH rotation: the matrix is not orthogonal (SH can only be rotated or reflected)")
    return q
