"""Materials: the Principled BSDF is read as it is; other shaders become the documented approximations, with one
warning per material and never an error."""

from __future__ import annotations

import math

import numpy as np
import pytest

import splatray as sr

from addon_helpers import add_camera, psnr, read_exr_layers

WIDTH, HEIGHT = 48, 32


def new_material(bpy, name, shader_type, node_tree=None, **inputs):
    """A material whose output is one shader node of `shader_type` with `inputs` set."""
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    for node in [n for n in tree.nodes if n.type != "OUTPUT_MATERIAL"]:
        tree.nodes.remove(node)
    output = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
    shader = tree.nodes.new(shader_type)
    if node_tree is not None:
        shader.node_tree = node_tree
    for key, value in inputs.items():
        shader.inputs[key].default_value = value
    tree.links.new(shader.outputs[0], output.inputs["Surface"])
    return material, shader


def mix_material(bpy, name, factor, first, second):
    """Mix Shader of two shader nodes (type, inputs) with `factor`."""
    material, mix = new_material(bpy, name, "ShaderNodeMixShader")
    mix.inputs[0].default_value = factor
    tree = material.node_tree
    for socket, (shader_type, inputs) in zip((mix.inputs[1], mix.inputs[2]), (first, second)):
        node = tree.nodes.new(shader_type)
        for key, value in inputs.items():
            node.inputs[key].default_value = value
        tree.links.new(node.outputs[0], socket)
    return material


def convert(addon, material):
    return addon.sync.principled_material(material)


def test_emission_shader_is_exact(bpy_scene, addon):
    import bpy
    material, _ = new_material(bpy, "lamp", "ShaderNodeEmission", Color=(1.0, 0.5, 0.25, 1), Strength=4.0)
    converted, warning = convert(addon, material)
    assert warning is None
    assert converted.emission == pytest.approx((4.0, 2.0, 1.0))
    assert converted.base_color == (0, 0, 0) and converted.specular == 0


def test_glass_bsdf_becomes_full_transmission(bpy_scene, addon):
    import bpy
    material, _ = new_material(bpy, "glass", "ShaderNodeBsdfGlass", Color=(0.9, 1.0, 0.8, 1), Roughness=0.1,
                               IOR=1.33)
    converted, warning = convert(addon, material)
    assert converted.transmission == 1 and converted.ior == pytest.approx(1.33)
    assert converted.roughness == pytest.approx(0.1) and converted.base_color == pytest.approx((0.9, 1.0, 0.8))
    assert warning is not None and "glass" in warning and "Glass BSDF" in warning


def test_mix_shader_blends_the_parameters(bpy_scene, addon):
    import bpy
    material = mix_material(bpy, "mixed", 0.25,
                            ("ShaderNodeBsdfPrincipled", {"Base Color": (1.0, 0.0, 0.0, 1), "Roughness": 0.2}),
                            ("ShaderNodeEmission", {"Color": (0.0, 1.0, 0.0, 1), "Strength": 2.0}))
    converted, warning = convert(addon, material)
    # Emission is mixed by the factor; the surface parameters by each side's weight (emission: black, opaque).
    assert converted.emission == pytest.approx((0.0, 0.5, 0.0))
    assert converted.base_color == pytest.approx((0.75, 0.0, 0.0))
    assert converted.roughness == pytest.approx(0.75 * 0.2 + 0.25 * 0.5)
    assert converted.specular == pytest.approx(0.75 * 0.5)
    assert warning.count("Mix Shader") == 1


def test_mix_with_transparent_is_alpha(bpy_scene, addon):
    import bpy
    material = mix_material(bpy, "cutout", 0.3,
                            ("ShaderNodeBsdfDiffuse", {"Color": (0.2, 0.4, 0.6, 1)}),
                            ("ShaderNodeBsdfTransparent", {}))
    converted, warning = convert(addon, material)
    assert converted.alpha == pytest.approx(0.7)
    assert converted.base_color == pytest.approx((0.2, 0.4, 0.6))  # the transparent side does not dilute it
    assert converted.specular == 0 and "Diffuse BSDF" in warning


def test_unsupported_nodes_fall_back_to_the_viewport_colour(bpy_scene, addon):
    import bpy
    group = bpy.data.node_groups.new("custom", "ShaderNodeTree")
    group.interface.new_socket("Shader", in_out="OUTPUT", socket_type="NodeSocketShader")
    material, _ = new_material(bpy, "grouped", "ShaderNodeGroup", node_tree=group)
    material.diffuse_color, material.metallic, material.roughness = (0.1, 0.2, 0.3, 1), 0.4, 0.6
    converted, warning = convert(addon, material)
    assert converted.base_color == pytest.approx((0.1, 0.2, 0.3)) and converted.metallic == pytest.approx(0.4)
    assert "viewport colour" in warning


def quad(bpy, scene, name, x0, material):
    mesh = bpy.data.meshes.new(name)
    vertices = [(x0, 0.0, -0.5), (x0 + 0.9, 0.0, -0.5), (x0 + 0.9, 0.0, 0.5), (x0, 0.0, 0.5)]
    mesh.from_pydata(vertices, [], [(0, 1, 2, 3)])
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj, np.array(vertices, np.float32)


def test_a_scene_of_approximated_materials_renders_with_one_warning_each(bpy_scene, addon, tmp_path):
    import bpy
    emission, _ = new_material(bpy, "emission", "ShaderNodeEmission", Color=(1.0, 0.6, 0.2, 1), Strength=1.5)
    glass, _ = new_material(bpy, "glass", "ShaderNodeBsdfGlass", IOR=1.45)
    mixed = mix_material(bpy, "mixed", 0.5,
                         ("ShaderNodeBsdfPrincipled", {"Base Color": (0.1, 0.1, 0.9, 1)}),
                         ("ShaderNodeEmission", {"Color": (0.3, 0.3, 0.3, 1), "Strength": 1.0}))
    objects = [quad(bpy, bpy_scene, "a", -1.4, emission), quad(bpy, bpy_scene, "b", -0.45, glass),
               quad(bpy, bpy_scene, "c", 0.5, mixed), quad(bpy, bpy_scene, "d", 1.45, mixed)]  # mixed used twice
    light = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    light.data.energy = 3.0
    bpy_scene.collection.objects.link(light)
    light.rotation_euler = (math.radians(-60), 0, 0)
    camera = add_camera(bpy, bpy_scene, location=(0.0, -4.0, 0.0), target=(0, 0, 0), size=(WIDTH, HEIGHT))
    bpy_scene.splatray.samples = 4
    bpy.context.view_layer.update()

    synced = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    assert synced.stats["meshes"] == 4
    assert sorted(w.split("'")[1] for w in synced.warnings) == ["glass", "mixed"]  # emission is exact

    bpy_scene.render.filepath = str(tmp_path / "materials.exr")
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    combined = read_exr_layers(tmp_path / "materials.exr")["Combined"]

    # The same scene built directly with the documented approximations.
    scene = sr.Scene()
    ids = [scene.add_material(sr.Material(base_color=(0, 0, 0), specular=0.0, emission=(1.5, 0.9, 0.3))),
           scene.add_material(sr.Material(base_color=(1, 1, 1), roughness=0.0, transmission=1.0, ior=1.45)),
           scene.add_material(sr.Material(base_color=(0.05, 0.05, 0.45), specular=0.25, roughness=0.5,
                                          emission=(0.15, 0.15, 0.15)))]
    for (obj, vertices), material in zip(objects, [ids[0], ids[1], ids[2], ids[2]]):
        scene.add_mesh(vertices, [(0, 1, 2), (0, 2, 3)], normals=np.tile([0.0, -1.0, 0.0], (4, 1)),
                       material_ids=[material] * 2)
    scene.add_light(sr.Light.sun(-np.array(light.matrix_world)[:3, 2], 3.0))
    reference_camera = sr.Camera(np.array(camera.matrix_world), WIDTH, HEIGHT,
                                 fov_x_deg=math.degrees(2 * math.atan(18 / 50)), clip_start=0.1, clip_end=100)
    expected = sr.render(scene, reference_camera, spp=4)
    assert psnr(combined, expected.rgba) >= 45
    # Each quad is distinct: the emissive one is orange, the mixed ones blue-ish grey.
    row = combined[HEIGHT // 2]
    assert row[:, 0].max() > 1.0 and row[:, 3].max() == 1
