"""Baking affine transforms into Gaussian clouds, and the axis conventions between files and Blender.

Every loader in splatray.io returns the 3DGS PLY convention, "RDF": x right, y down, z forward (the OpenCV /
COLMAP camera axes that scenes trained from COLMAP poses live in). Blender is z up: RDF_TO_BLENDER maps RDF
points to Blender's (X, Y, Z) = (x, z, -y), a proper rotation of 90 degrees about x.
"""

from __future__ import annotations

import numpy as np

from .cloud import GaussianCloud
from .sh import rotate_sh


def _constant(rows) -> np.ndarray:
    matrix = np.array(rows, dtype=np.float64)
    matrix.setflags(write=False)
    return matrix


RDF_TO_BLENDER = _constant([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
BLENDER_TO_RDF = _constant(RDF_TO_BLENDER.T)

# Relative tolerance below which a linear map counts as a rotation (or reflection) times a uniform scale; it is
# loose enough for float32 matrices such as Blender's matrix_world.
_SIMILARITY_TOLERANCE = 1e-6
# Flips the first axis of a Gaussian's frame: it commutes with the diagonal scale matrix, so it turns an
# improper frame into a proper one without changing the covariance.
_FLIP_FIRST_AXIS = np.diag([-1.0, 1.0, 1.0])


def quaternions_to_matrices(quaternions) -> np.ndarray:
    """Rotation matrices (N,3,3) float64 from quaternions (N,4) (w,x,y,z), normalised first."""
    q = np.asarray(quaternions, dtype=np.float64)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


def matrices_to_quaternions(matrices) -> np.ndarray:
    """Unit quaternions (N,4) (w,x,y,z) float64 with w >= 0 from proper rotation matrices (N,3,3).

    Shepperd's method: each row is computed from whichever of w, x, y, z is largest, so it stays accurate
    for every rotation (the trace-only formula loses precision near 180 degrees).
    """
    m = np.asarray(matrices, dtype=np.float64)
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    # Row k of `candidates` is 4*q_k*q scaled: its component k is 4*q_k^2, the largest when q_k is.
    candidates = np.stack([
        np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], axis=-1),
        np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
        np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], axis=-1),
        np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], axis=-1),
    ], axis=1)
    diagonal = np.einsum("nkk->nk", candidates)
    best = candidates[np.arange(len(m)), np.argmax(diagonal, axis=1)]
    q = best / np.linalg.norm(best, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def transform_cloud(cloud: GaussianCloud, matrix) -> GaussianCloud:
    """The cloud with the affine `matrix` (4x4, acting on column vectors) baked into its Gaussians.

    Means are mapped by the matrix. Each covariance becomes A S A^T (A the linear part) and is re-decomposed
    into scales and a right-handed unit quaternion (w,x,y,z): directly when A is a rotation or reflection times
    a uniform scale, by a float64 eigen-decomposition otherwise. The view-dependent colour is carried by the
    orthogonal factor Q of the polar decomposition A = Q P, so the colour seen along Q d afterwards is the colour
    seen along d before. Reflections (det A < 0) are handled: the SH are reflected and the frames kept proper.
    """
    linear, translation = _affine_parts(matrix, cloud.source)
    orthogonal, stretch = _polar_decomposition(linear)
    scales = np.asarray(cloud.scales, dtype=np.float64)
    uniform = np.trace(stretch) / 3
    if np.abs(stretch - uniform * np.eye(3)).max() > _SIMILARITY_TOLERANCE * uniform:
        frames, new_scales = _decompose_covariances(linear @ quaternions_to_matrices(cloud.rotations)
                                                    * scales[:, None, :])
        new_rotations = matrices_to_quaternions(frames)
    elif np.linalg.det(orthogonal) > 0:
        # A rotation times a uniform scale (axis conversions, rigid object transforms): the rotation composed
        # with each Gaussian's quaternion, with no per-Gaussian matrix (several times faster on 1 M Gaussians).
        new_rotations = _rotate_quaternions(cloud.rotations, orthogonal)
        new_scales = scales * uniform
    else:
        frames = orthogonal @ quaternions_to_matrices(cloud.rotations) @ _FLIP_FIRST_AXIS
        new_rotations = matrices_to_quaternions(frames)
        new_scales = scales * uniform

    means = np.asarray(cloud.means, dtype=np.float64) @ linear.T + translation
    return GaussianCloud(means, new_scales, new_rotations, cloud.opacities, rotate_sh(cloud.sh, orthogonal),
                         source=cloud.source)


def _rotate_quaternions(quaternions, rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (N,4) (w,x,y,z), w >= 0, of the frames `rotation` @ frame: r * q for each q."""
    w, x, y, z = matrices_to_quaternions(rotation[None])[0]
    left = np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])  # r * q as a matrix
    q = np.asarray(quaternions, dtype=np.float64) @ left.T
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def _affine_parts(matrix, source: str) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{source}: transform matrix has shape {m.shape}, expected (4,4)")
    if not np.isfinite(m).all():
        raise ValueError(f"{source}: transform matrix has non-finite entries")
    if not np.array_equal(m[3], [0, 0, 0, 1]):
        raise ValueError(f"{source}: transform matrix is not affine: its last row is {m[3].tolist()}, "
                         "expected [0, 0, 0, 1]")
    linear = m[:3, :3]
    if abs(np.linalg.det(linear)) <= 1e-12 * max(np.abs(linear).max(), 1e-300) ** 3:
        raise ValueError(f"{source}: transform matrix is singular (its 3x3 part has determinant 0)")
    return linear, m[:3, 3]


def _polar_decomposition(linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = Q P with Q orthogonal (det Q = sign det A) and P symmetric positive definite."""
    u, sigma, vt = np.linalg.svd(linear)
    return u @ vt, vt.T @ np.diag(sigma) @ vt


def _decompose_covariances(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Proper frames (N,3,3) and scales (N,3) of the covariances half @ half^T."""
    values, vectors = np.linalg.eigh(half @ np.swapaxes(half, 1, 2))
    # eigh returns an arbitrary handedness: flip the last axis where it is left-handed.
    vectors[:, :, 2] *= np.sign(np.linalg.det(vectors))[:, None]
    # Round-off can make the eigenvalues of a flat Gaussian slightly negative.
    return vectors, np.sqrt(np.maximum(values, 0))
