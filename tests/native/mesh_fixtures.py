"""Clouds of flat Gaussians laid on analytic surfaces (a sphere, a box), for the meshing tests."""

from __future__ import annotations

import numpy as np

from splatray.cloud import GaussianCloud


def _tangent_rotations(normals: np.ndarray) -> np.ndarray:
    """Unit quaternions (w,x,y,z) turning +Z onto each normal: a Gaussian flat in its local XY plane lies tangent."""
    z = np.array([0.0, 0.0, 1.0])
    q = np.concatenate([(1 + normals @ z)[:, None], np.cross(np.broadcast_to(z, normals.shape), normals)], axis=1)
    opposite = q[:, 0] < 1e-6
    q[opposite] = (0.0, 1.0, 0.0, 0.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def flat_cloud(points, normals, spacing: float, colors=None, opacity: float = 0.95) -> GaussianCloud:
    """Flat Gaussians at `points` tangent to `normals`, their width 0.6 times the points' `spacing` (so that they
    overlap, and overhang an edge little)."""
    n = len(points)
    scales = np.tile([0.6 * spacing, 0.6 * spacing, 0.01 * spacing], (n, 1))
    colors = np.full((n, 3), 0.6) if colors is None else colors
    return GaussianCloud.from_colors(points, scales, _tangent_rotations(normals), np.full(n, opacity), colors)


def sphere_points(count: int, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """A Fibonacci lattice on the sphere: points, normals and their spacing."""
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    phi = i * np.pi * (3 - np.sqrt(5))
    normals = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    return radius * normals, normals, radius * np.sqrt(4 * np.pi / count)


def box_points(per_side: int, half: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """A square lattice on each face of the cube [-half, half]^3: points, normals and their spacing."""
    spacing = 2 * half / per_side
    u = -half + spacing * (np.arange(per_side) + 0.5)
    a, b = (g.ravel() for g in np.meshgrid(u, u))
    points, normals = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((len(a), 3))
            others = [k for k in range(3) if k != axis]
            p[:, others[0]], p[:, others[1]], p[:, axis] = a, b, sign * half
            nrm = np.zeros_like(p)
            nrm[:, axis] = sign
            points.append(p)
            normals.append(nrm)
    return np.concatenate(points), np.concatenate(normals), spacing
