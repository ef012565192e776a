"""splatray.transform and splatray.sh: affine transforms baked into clouds, SH evaluation and rotation."""

from __future__ import annotations

import numpy as np
import pytest

from splatray.cloud import SH_C0, GaussianCloud
from splatray.io import load
from splatray.sh import SH_C1, eval_sh, rotate_sh, sh_basis, sh_rotation_matrices
from splatray.transform import (BLENDER_TO_RDF, RDF_TO_BLENDER, matrices_to_quaternions, quaternions_to_matrices,
                                transform_cloud)


@pytest.fixture(scope="module")
def cloud(data_dir) -> GaussianCloud:
    """Real SH degree-3 Gaussians, a few hundred of them."""
    return load(data_dir / "splats" / "sh3_generated.ply").subset(np.arange(0, 9080, 23))


def random_rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def affine(linear, translation=(0, 0, 0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = linear, translation
    return m


def unit_directions(count: int, seed: int) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def covariances(c: GaussianCloud) -> np.ndarray:
    half = quaternions_to_matrices(c.rotations) * c.scales.astype(np.float64)[:, None, :]
    return half @ np.swapaxes(half, 1, 2)


def assert_same_covariances(actual, expected, rtol=1e-5):
    scale = np.abs(expected).max(axis=(1, 2), keepdims=True)
    assert (np.abs(actual - expected) <= rtol * scale).all()


SHEAR_AND_STRETCH = np.array([[2.0, 0.3, -0.1], [0.0, 0.5, 0.4], [0.2, 0.0, 1.5]])


# ---------------------------------------------------------------------------------------------- SH

def test_basis_is_orthonormal_on_the_sphere():
    """The constants are the real SH normalisation: the Gram matrix over the sphere is the identity."""
    dirs = unit_directions(400_000, seed=1)
    basis = sh_basis(3, dirs)
    gram = basis.T @ basis * (4 * np.pi / len(dirs))
    np.testing.assert_allclose(gram, np.eye(16), atol=0.02)


def test_basis_signs_follow_the_3dgs_convention():
    x, y, z = np.eye(3)
    np.testing.assert_allclose(sh_basis(1, z)[1:], [0, SH_C1, 0])
    np.testing.assert_allclose(sh_basis(1, x)[1:], [0, 0, -SH_C1])
    np.testing.assert_allclose(sh_basis(1, y)[1:], [-SH_C1, 0, 0])


def test_eval_sh_is_the_raw_sum():
    sh = np.zeros((2, 4, 3))
    sh[:, 0] = [1.0, -2.0, 0.5]
    sh[1, 2] = [1.0, 0.0, 0.0]
    colour = eval_sh(sh, [[0, 0, 2.0], [0, 0, 5.0]])
    np.testing.assert_allclose(colour[0], SH_C0 * sh[0, 0])
    np.testing.assert_allclose(colour[1], SH_C0 * sh[1, 0] + [SH_C1, 0, 0])


def test_band_matrices_are_orthogonal():
    for matrix in sh_rotation_matrices(random_rotation(5), 3):
        np.testing.assert_allclose(matrix @ matrix.T, np.eye(len(matrix)), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotated_sh_seen_from_rotated_direction(cloud, seed):
    """After rotating by R, the colour seen along R d is the colour seen along d before."""
    rotation = random_rotation(seed)
    dirs = unit_directions(len(cloud), seed + 10)
    rotated = rotate_sh(cloud.sh, rotation)
    np.testing.assert_allclose(eval_sh(rotated, dirs @ rotation.T), eval_sh(cloud.sh, dirs), atol=2e-6)


def test_sh_rotation_rejects_non_orthogonal_matrices(cloud):
    with pytest.raises(ValueError, match="not orthogonal"):
        rotate_sh(cloud.sh, SHEAR_AND_STRETCH)


# ---------------------------------------------------------------------------------------------- quaternions

def test_quaternion_matrix_round_trip():
    q = np.random.default_rng(4).normal(size=(1000, 4))
    q[:4] = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [1e-9, 1, 1, 0]]  # 180-degree turns
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = matrices_to_quaternions(quaternions_to_matrices(q))
    np.testing.assert_allclose(np.abs(np.sum(back * q, axis=1)), 1, atol=1e-12)
    assert (back[:, 0] >= 0).all()


# ---------------------------------------------------------------------------------------------- transform_cloud

@pytest.mark.parametrize("linear", [random_rotation(7) * 2.5, SHEAR_AND_STRETCH, np.diag([-1.0, 1, 1]) * 0.5,
                                    SHEAR_AND_STRETCH @ np.diag([1.0, -1, 1])],
                         ids=["scaled-rotation", "shear", "mirror", "sheared-mirror"])
def test_means_and_covariances_are_mapped(cloud, linear):
    translation = np.array([0.5, -3.0, 7.0])
    moved = transform_cloud(cloud, affine(linear, translation))
    np.testing.assert_allclose(moved.means, cloud.means @ linear.T + translation, rtol=1e-6, atol=1e-4)
    assert_same_covariances(covariances(moved), linear @ covariances(cloud) @ linear.T)
    np.testing.assert_allclose(np.linalg.det(quaternions_to_matrices(moved.rotations)), 1, atol=1e-6)
    np.testing.assert_array_equal(moved.opacities, cloud.opacities)


@pytest.mark.parametrize("linear", [random_rotation(5) * 1.5, SHEAR_AND_STRETCH, np.diag([1.0, -1, 1])],
                         ids=["scaled-rotation", "shear", "mirror"])
def test_sh_follow_the_orthogonal_factor(cloud, linear):
    """The colour field turns (or mirrors) with Q of A = Q P: seen along Q d after, as along d before."""
    u, _, vt = np.linalg.svd(linear)
    orthogonal = u @ vt
    moved = transform_cloud(cloud, affine(linear))
    dirs = unit_directions(len(cloud), 3)
    np.testing.assert_allclose(eval_sh(moved.sh, dirs @ orthogonal.T), eval_sh(cloud.sh, dirs), atol=2e-6)


def test_similarity_composes_each_frame_with_the_rotation(cloud):
    """A rotation times a uniform scale (an axis conversion after an object transform) turns each Gaussian's
    frame by the rotation and multiplies its scales, axes kept in order."""
    rotation = random_rotation(11)
    moved = transform_cloud(cloud, affine(rotation * 1.5, [1.0, 2.0, 3.0]) @ RDF_TO_BLENDER)
    turned = rotation @ RDF_TO_BLENDER[:3, :3]
    expected = turned @ quaternions_to_matrices(cloud.rotations)
    np.testing.assert_allclose(quaternions_to_matrices(moved.rotations), expected, atol=1e-6)
    np.testing.assert_allclose(moved.scales, cloud.scales * 1.5, rtol=1e-6)
    assert (moved.rotations[:, 0] >= 0).all()


def test_rdf_to_blender_axes():
    """Blender (X, Y, Z) = (x, z, -y): RDF's down (+y) is Blender's -Z, its forward (+z) Blender's +Y."""
    np.testing.assert_array_equal(RDF_TO_BLENDER[:3, :3] @ [0, 1, 0], [0, 0, -1])
    np.testing.assert_array_equal(RDF_TO_BLENDER[:3, :3] @ [0, 0, 1], [0, 1, 0])
    np.testing.assert_array_equal(RDF_TO_BLENDER @ BLENDER_TO_RDF, np.eye(4))
    with pytest.raises(ValueError):
        RDF_TO_BLENDER[0, 0] = 2


def assert_same_cloud(actual: GaussianCloud, expected: GaussianCloud):
    np.testing.assert_allclose(actual.means, expected.means, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(actual.scales, expected.scales, rtol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(actual.rotations * expected.rotations.astype(np.float64), axis=1)), 1,
                               atol=1e-6)
    np.testing.assert_allclose(actual.sh, expected.sh, atol=2e-6)
    np.testing.assert_array_equal(actual.opacities, expected.opacities)


def test_rdf_to_blender_and_back_is_identity(cloud):
    there = transform_cloud(cloud, RDF_TO_BLENDER)
    np.testing.assert_allclose(there.means, cloud.means @ RDF_TO_BLENDER[:3, :3].T, atol=1e-4)
    assert_same_cloud(transform_cloud(there, BLENDER_TO_RDF), cloud)


@pytest.mark.parametrize("seed", [0, 1])
def test_rotation_applied_then_undone_is_identity(cloud, seed):
    forward = affine(random_rotation(seed) * 1.7, [1.0, 2.0, -3.0])
    assert_same_cloud(transform_cloud(transform_cloud(cloud, forward), np.linalg.inv(forward)), cloud)


def test_general_affine_applied_then_undone_is_identity_up_to_frame(cloud):
    """After a shear the frames are re-decomposed (axes may be reordered), so compare covariances."""
    forward = affine(SHEAR_AND_STRETCH, [0.1, 0.2, 0.3])
    back = transform_cloud(transform_cloud(cloud, forward), np.linalg.inv(forward))
    np.testing.assert_allclose(back.means, cloud.means, rtol=1e-6, atol=1e-4)
    assert_same_covariances(covariances(back), covariances(cloud))
    np.testing.assert_allclose(back.sh, cloud.sh, atol=2e-6)


@pytest.mark.parametrize("matrix, message", [
    (np.eye(3), r"shape \(3, 3\), expected \(4,4\)"),
    (affine(np.diag([1.0, np.nan, 1])), "non-finite"),
    (affine(np.diag([1.0, 0.0, 1])), "singular"),
    (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0.5, 1]]), "not affine"),
])
def test_invalid_matrices_are_rejected(cloud, matrix, message):
    with pytest.raises(ValueError, match=r"sh3_generated\.ply: transform matrix .*" + message):
        transform_cloud(cloud, matrix)
