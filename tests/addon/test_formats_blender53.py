"""An independent reader of Splatray's output: Blender 5.3's own Gaussian-splat importers (bpy.ops.wm.spz_import,
bpy.ops.wm.ply_import) read the SPZ and PLY files that splatray writes into the same Gaussians splatray reads.

Blender 5.3 only (the 5.3 leg, .venv-py313); Blender 5.0 has no splat importers and skips this file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import bpy

if "spz_import" not in dir(bpy.ops.wm):
    pytest.skip(f"Blender {bpy.app.version_string} has no Gaussian-splat importers (Blender 5.3 has)",
                allow_module_level=True)

import splatray as sr  # noqa: E402
from splatray.transform import RDF_TO_BLENDER, quaternions_to_matrices, transform_cloud  # noqa: E402

SPLATS = Path(__file__).resolve().parents[1] / "data" / "splats"


def imported(operator, path: Path) -> dict:
    """The Gaussian attributes of the point cloud Blender's importer makes of `path`."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert getattr(bpy.ops.wm, operator)(filepath=str(path)) == {"FINISHED"}
    (obj,) = bpy.data.objects
    points = obj.data
    assert points.type == "GAUSSIAN_SPLAT"

    def attribute(name: str, width: int) -> np.ndarray:
        data = points.attributes[name]
        values = np.zeros(len(points.points) * width, np.float32)
        data.data.foreach_get("value" if data.data_type == "QUATERNION" else "vector", values)
        return values.reshape(-1, width)
    rest = [attribute(f"radiance:sh_{k}", 3) for k in range(15) if f"radiance:sh_{k}" in points.attributes]
    base = attribute("radiance:base", 4)
    return {"means": attribute("position", 3), "scales": attribute("scale", 3),
            "rotations": attribute("rotation", 4), "dc": base[:, :3], "opacities": base[:, 3],
            "rest": np.stack(rest, axis=1) if rest else np.zeros((len(base), 0, 3))}


def covariances(means_unused, scales, rotations) -> np.ndarray:
    r = quaternions_to_matrices(np.asarray(rotations, np.float64))
    return r * np.asarray(scales, np.float64)[:, None, :] ** 2 @ r.transpose(0, 2, 1)


def assert_same_gaussians(theirs: dict, ours: sr.GaussianCloud, atol: float):
    np.testing.assert_allclose(theirs["means"], ours.means, atol=atol, rtol=1e-6)
    np.testing.assert_allclose(theirs["scales"], ours.scales, rtol=1e-5)
    np.testing.assert_allclose(theirs["opacities"], ours.opacities, atol=1e-6)
    np.testing.assert_allclose(theirs["dc"], ours.sh[:, 0], atol=1e-5)
    np.testing.assert_allclose(theirs["rest"], ours.sh[:, 1:], atol=1e-4)
    cov_theirs = covariances(None, theirs["scales"], theirs["rotations"])
    cov_ours = covariances(None, ours.scales, ours.rotations)
    scale = np.abs(cov_ours).max((1, 2))
    assert (np.abs(cov_theirs - cov_ours).max((1, 2)) <= 1e-4 * scale).all()


@pytest.fixture(scope="module")
def cloud():
    """The SH-3 fixture, inside SPZ's ranges (positions within +-2048, SH within +-1)."""
    source = sr.load(SPLATS / "sh3_generated.ply").subset(np.arange(2000))
    return sr.GaussianCloud(np.clip(source.means, -1000, 1000), source.scales, source.rotations,
                            source.opacities, np.clip(source.sh, -0.99, 0.99), source="fixture")


def test_blender_reads_splatray_ply_as_splatray_does(cloud, tmp_path):
    path = tmp_path / "scene.ply"
    sr.save(cloud, path)
    # Blender keeps a PLY's own axes.
    assert_same_gaussians(imported("ply_import", path), sr.load(path), atol=0)


@pytest.mark.parametrize("version", [3, 4])
def test_blender_reads_splatray_spz_as_splatray_does(cloud, tmp_path, version):
    path = tmp_path / "scene.spz"
    sr.save(cloud, path, version=version)
    # Blender brings SPZ into its Z-up axes: the same turn as splatray's RDF -> Blender.
    ours = transform_cloud(sr.load(path), RDF_TO_BLENDER)
    assert_same_gaussians(imported("spz_import", path), ours, atol=1e-4)
