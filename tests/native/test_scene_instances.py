"""splatray.Scene's instances: prebuilt Gaussian sets placed as they are, and instances moved after a render (only
the BVH's top level is rebuilt) rendering what a scene built with the new matrices renders."""

from __future__ import annotations

import numpy as np
import pytest

import splatray as sr

from scene_fixtures import plane

SIZE = 48


@pytest.fixture(scope="module")
def seal(data_dir) -> sr.GaussianCloud:
    return sr.load(data_dir / "splats" / "seal.splat").sanitized()


def translation(x, y, z, scale: float = 1.0) -> np.ndarray:
    m = np.diag([scale, scale, scale, 1.0])
    m[:3, 3] = x, y, z
    return m


def camera(cloud) -> sr.Camera:
    return sr.Camera.framing(cloud.means, SIZE, SIZE)


def test_a_prebuilt_set_is_placed_and_stored_once(seal):
    gaussians = sr.gaussian_set(seal)
    scene = sr.Scene()
    first = scene.add_cloud(gaussians, translation(0.2, 0, 0), name="left")
    second = scene.add_cloud(gaussians, translation(-0.2, 0, 0))
    assert (first, second) == (0, 1) and scene.names == {0: "left", 1: "cloud"}
    assert scene.instance_count == 2 and scene.gaussian_count == len(seal)
    reference = sr.Scene()
    reference.add_cloud(seal, translation(0.2, 0, 0))
    reference.add_cloud(seal, translation(-0.2, 0, 0))
    view = camera(seal)
    np.testing.assert_array_equal(sr.render(scene, view).rgba, sr.render(reference, view).rgba)


def mixed_scene(cloud, cloud_matrix, floor_matrix, lit: bool) -> sr.Scene:
    """The cloud above a floor that shadows it (lit) and that reflects it, under a point light."""
    scene = sr.Scene()
    scene.add_cloud(cloud, cloud_matrix, lit=lit)
    vertices, triangles, normals, uvs = plane(size=(6.0, 6.0), normal_axis="y")
    scene.add_material(sr.Material(base_color=(0.6, 0.6, 0.6), metallic=1.0, roughness=0.1))
    facing_up = np.diag([1.0, -1.0, -1.0, 1.0])  # RDF's up is -y: the plane's normal turned to face the cloud
    scene.add_mesh(vertices, triangles, normals=normals, matrix=floor_matrix @ facing_up,
                   material_ids=np.zeros(len(triangles)))
    scene.add_light(sr.Light.point((0.0, -3.0, -2.0), power=400.0))
    return scene


@pytest.mark.parametrize("lit", [False, True], ids=["unlit", "lit"])
def test_moved_instances_render_as_a_scene_built_there(seal, lit):
    extent = np.ptp(seal.means, axis=0).max()
    view = camera(seal)
    start = (translation(0, 0, 0), translation(0, 0.6 * extent, 0))
    end = (translation(0.1 * extent, -0.05 * extent, 0, 1.2), translation(0, 0.5 * extent, 0.1 * extent))
    scene = mixed_scene(seal, *start, lit)
    before = sr.render(scene, view, spp=4, seed=3)
    for instance, matrix in enumerate(end):
        scene.set_matrix(instance, matrix)
    moved = sr.render(scene, view, spp=4, seed=3)
    built = sr.render(mixed_scene(seal, *end, lit), view, spp=4, seed=3)
    np.testing.assert_allclose(moved.rgba, built.rgba, atol=1e-5)
    np.testing.assert_allclose(moved.depth, built.depth, rtol=1e-5)
    assert np.abs(moved.rgba - before.rgba).max() > 0.1  # the move is seen


def test_set_matrix_rejects_what_it_cannot_place(seal):
    scene = sr.Scene()
    scene.add_cloud(seal, name="seal")
    view = camera(seal)
    before = sr.render(scene, view).rgba
    with pytest.raises(ValueError, match="no instance 1"):
        scene.set_matrix(1, np.eye(4))
    with pytest.raises(ValueError, match="instance 'seal': matrix is singular"):
        scene.set_matrix(0, np.diag([1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="instance 'seal': matrix must be a finite 4x4"):
        scene.set_matrix(0, np.full((4, 4), np.nan))
    np.testing.assert_array_equal(sr.render(scene, view).rgba, before)


def test_a_cloud_in_two_colour_spaces_is_two_prototypes_and_a_set_has_one(seal):
    """A cloud placed as sRGB and as linear is stored twice and renders differently; a prebuilt set is one
    prototype, so placing it in the other colour space is refused rather than silently re-reading the first."""
    scene = sr.Scene()
    scene.add_cloud(seal, translation(0.2, 0, 0))
    scene.add_cloud(seal, translation(-0.2, 0, 0), color_space="linear")
    assert scene.gaussian_count == 2 * len(seal)
    view = camera(seal)
    srgb, linear = sr.Scene(), sr.Scene()
    srgb.add_cloud(seal)
    linear.add_cloud(seal, color_space="linear")
    assert not np.allclose(sr.render(srgb, view).rgba, sr.render(linear, view).rgba)
    gaussians = sr.gaussian_set(seal)
    placed = sr.Scene()
    placed.add_cloud(gaussians, name="seal")
    with pytest.raises(ValueError, match="seal: already placed as srgb"):
        placed.add_cloud(gaussians, name="seal", color_space="linear")
