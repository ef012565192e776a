"""Splats to a textured mesh in Blender: the .glb that `python -m splatray mesh` writes imports with its UVs and
texture, and Object > Splats to Mesh makes a mesh object with a UV map and an image, keeping the cloud."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "native"))
from mesh_fixtures import flat_cloud, sphere_points  # noqa: E402

from addon_helpers import render_layers  # noqa: E402

COLOUR = np.array([200, 90, 40]) / 255


@pytest.fixture
def sphere():
    points, normals, spacing = sphere_points(1500)
    return flat_cloud(points, normals, spacing, colors=np.tile(COLOUR, (len(points), 1)))


def image_of(obj):
    material = obj.active_material
    node = next(n for n in material.node_tree.nodes if n.type == "TEX_IMAGE")
    return node.image


def mean_colour(image) -> np.ndarray:
    pixels = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(-1, 4)[:, :3].mean(0)


def srgb_decode(value):
    return np.where(value <= 0.04045, value / 12.92, ((value + 0.055) / 1.055) ** 2.4)


def test_the_glb_imports_with_its_uvs_and_texture_and_cycles_and_splatray_render_it(bpy_scene, sphere, tmp_path):
    import bpy
    from splatray.meshing import MeshSettings, mesh_cloud, save_mesh
    mesh = mesh_cloud(sphere, MeshSettings(resolution=32, views=8, triangles=500, texture=64))
    save_mesh(mesh, tmp_path / "sphere.glb")
    bpy.ops.import_scene.gltf(filepath=str(tmp_path / "sphere.glb"))
    obj = next(o for o in bpy.context.scene.objects if o.type == "MESH")
    assert len(obj.data.polygons) == len(mesh.faces) and len(obj.data.uv_layers) == 1
    image = image_of(obj)
    assert tuple(image.size) == (64, 64)
    # A byte image's pixels are its file's values: the sphere's one colour, sRGB-encoded, as Blender reads them.
    assert image.colorspace_settings.name == "sRGB"
    np.testing.assert_allclose(mean_colour(image), COLOUR, atol=0.01)

    # Cycles and Splatray, the imported material as it is (its image packed in the .blend), under a white world of
    # strength 1: a convex diffuse surface (glTF's roughness 1, metallic 0) then shines its base colour, give or
    # take the few percent of Principled's specular layer.
    world = bpy.data.worlds.new("white")
    bpy_scene.world = world
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (1, 1, 1, 1)
    background.inputs["Strength"].default_value = 1.0
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    bpy_scene.collection.objects.link(camera)
    bpy_scene.camera = camera
    camera.location, camera.rotation_euler = (0, -4, 0), (np.pi / 2, 0, 0)  # looking along +y at the sphere
    bpy_scene.render.resolution_x = bpy_scene.render.resolution_y = 24
    bpy_scene.cycles.device, bpy_scene.cycles.samples, bpy_scene.cycles.use_denoising = "CPU", 16, False
    for engine in ("CYCLES", "SPLATRAY"):
        bpy_scene.render.engine = engine
        combined = render_layers(bpy, bpy_scene, tmp_path / f"{engine}.exr")["Combined"]
        centre = combined[9:15, 9:15].reshape(-1, 4).mean(0)
        assert centre[3] == pytest.approx(1.0) and combined[0, 0, 3] == 0  # the sphere, and the empty corner
        np.testing.assert_allclose(centre[:3], srgb_decode(COLOUR), atol=0.03, err_msg=engine)


def test_the_operator_makes_a_textured_mesh_and_keeps_the_cloud(bpy_scene, addon, sphere):
    import bpy
    go = addon.gaussian_object
    cloud_object = go.new_gaussian_object(go.new_gaussian_data(sphere, "sphere", "BLENDER"), bpy_scene.collection)
    cloud_object.location = (1, 2, 3)
    bpy.context.view_layer.objects.active = cloud_object
    bpy.context.view_layer.update()
    assert bpy.ops.splatray.splats_to_mesh(resolution=32, triangles=500, texture=64) == {"FINISHED"}
    made = bpy.data.objects["sphere Mesh"]
    assert "sphere" in bpy_scene.objects and go.is_gaussian_object(bpy_scene.objects["sphere"])
    assert 100 <= len(made.data.polygons) <= 500 and made.data.uv_layers.active is not None
    uvs = np.empty(len(made.data.loops) * 2, np.float32)
    made.data.uv_layers.active.data.foreach_get("uv", uvs)
    assert uvs.min() >= 0 and uvs.max() <= 1 and np.ptp(uvs) > 0.5
    assert tuple(image_of(made).size) == (64, 64) and image_of(made).packed_file is not None
    assert image_of(made).colorspace_settings.name == "sRGB"
    np.testing.assert_allclose(mean_colour(image_of(made)), COLOUR, atol=0.01)
    np.testing.assert_allclose(np.array(made.matrix_world), np.array(cloud_object.matrix_world))
    # Its vertices lie on the sphere, placed like the cloud.
    corners = np.empty(len(made.data.vertices) * 3, np.float32)
    made.data.vertices.foreach_get("co", corners)
    assert np.abs(np.linalg.norm(corners.reshape(-1, 3), axis=1) - 1).max() < 0.1


def test_the_operator_reports_a_cloud_without_a_surface(bpy_scene, addon):
    import bpy
    go = addon.gaussian_object
    points, normals, spacing = sphere_points(500)
    faint = flat_cloud(points, normals, spacing, opacity=0.05)
    obj = go.new_gaussian_object(go.new_gaussian_data(faint, "faint", "BLENDER"), bpy_scene.collection)
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="no surface"):
        bpy.ops.splatray.splats_to_mesh(resolution=32, triangles=500, texture=64)
    assert [o.name for o in bpy_scene.objects] == ["faint"]
