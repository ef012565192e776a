"""Blender 5.3's native Gaussian splats (PointCloud type 'GAUSSIAN_SPLAT') both ways: what Blender's own importer
makes renders in SPLATRAY as the engine renders the file, Splatray's importer makes what Blender's makes, and
both representations convert into each other. Skipped on Blender without native splats (before 5.3)."""

from __future__ import annotations

import numpy as np
import pytest

import splatray as sr
from splatray.transform import RDF_TO_BLENDER, transform_cloud

from addon_helpers import SPLATS, framing_camera, psnr, render_layers

WIDTH, HEIGHT = 64, 48
MIN_PSNR = 45.0
FILES = ["donut.ply", "sh3_generated.ply"]  # SH degree 0 and 3


@pytest.fixture
def go(bpy_scene, addon):
    import bpy
    if not addon.gaussian_object.native_splats_supported():
        pytest.skip(f"native Gaussian splats need Blender 5.3 or later (this is bpy {bpy.app.version_string})")
    return addon.gaussian_object


def blender_import(bpy, name: str):
    """File > Import > PLY, Blender's own importer."""
    assert bpy.ops.wm.ply_import(filepath=str(SPLATS / name)) == {"FINISHED"}
    return bpy.context.active_object


def assert_same_gaussians(actual: sr.GaussianCloud, expected: sr.GaussianCloud, atol: float = 1e-6):
    assert len(actual) == len(expected) and actual.sh.shape == expected.sh.shape
    np.testing.assert_allclose(actual.means, expected.means, atol=max(atol, 1e-6) * 10)
    np.testing.assert_allclose(actual.scales, expected.scales, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(actual.rotations * expected.rotations, axis=1)), 1, atol=1e-5)
    np.testing.assert_allclose(actual.opacities, expected.opacities, atol=1e-6)
    np.testing.assert_allclose(actual.sh, expected.sh, atol=atol)


@pytest.mark.parametrize("name", FILES)
def test_blenders_importer_makes_what_splatray_loads(go, name):
    """The layout, checked on Blender's own output: position, linear scales, (w,x,y,z) rotations, band 0 and the
    activated opacity in radiance:base, higher SH coefficients one per radiance:sh_k, in the file's axes."""
    import bpy
    obj = blender_import(bpy, name)
    assert obj.type == "POINTCLOUD" and obj.data.type == "GAUSSIAN_SPLAT" and go.is_gaussian_object(obj)
    np.testing.assert_array_equal(np.array(obj.matrix_world), np.eye(4))
    assert obj.data.splatray.file_axes == "BLENDER"  # nothing converted
    assert_same_gaussians(go.read_cloud(obj.data), sr.load(SPLATS / name))


def test_splatray_import_makes_native_splats_as_blender_does(go):
    import bpy
    name = "sh3_generated.ply"
    theirs = blender_import(bpy, name).data
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / name), file_axes="BLENDER") == {"FINISHED"}
    ours = bpy.context.active_object
    assert ours.type == "POINTCLOUD" and ours.data.type == "GAUSSIAN_SPLAT"
    assert go.DISPLAY_MODIFIER not in ours.modifiers  # Blender draws native splats itself
    layout = {(a.name, a.data_type) for a in theirs.attributes if not a.name.startswith(".")}
    assert {(a.name, a.data_type) for a in ours.data.attributes if not a.name.startswith(".")} == layout
    for name_, data_type in layout:
        field, width, _ = go._TYPE_FIELDS[data_type]
        values = [np.empty(len(theirs.points) * width, np.float32) for _ in range(2)]
        theirs.attributes[name_].data.foreach_get(field, values[0])
        ours.data.attributes[name_].data.foreach_get(field, values[1])
        np.testing.assert_allclose(values[1], values[0], atol=1e-6, err_msg=name_)
    # The default converts the file's 3DGS axes to Blender's Z up, SH rotated too.
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / name)) == {"FINISHED"}
    converted = bpy.context.active_object
    assert converted.data.splatray.file_axes == "RDF"
    assert_same_gaussians(go.read_cloud(converted.data), transform_cloud(sr.load(SPLATS / name), RDF_TO_BLENDER),
                          atol=2e-6)


def place(obj, location=(0.3, -0.2, 0.5), rotation=(0.4, -0.3, 1.1), scale=1.5):
    import bpy
    obj.location, obj.rotation_euler, obj.scale = location, rotation, (scale, scale, scale)
    bpy.context.view_layer.update()
    return np.array(obj.matrix_world, dtype=np.float64)


def world_points(cloud, matrix) -> np.ndarray:
    return cloud.means @ matrix[:3, :3].T + matrix[:3, 3]


@pytest.mark.parametrize("name", FILES)
def test_a_blender_imported_ply_renders_with_its_trained_colours(go, bpy_scene, tmp_path, name):
    """F12 of what Blender's importer made, moved, against the engine rendering splatray.load of the file with
    the same transform; the depth, alpha and Gaussian-mask passes too."""
    import bpy
    obj = blender_import(bpy, name)
    matrix = place(obj)
    cloud = sr.load(SPLATS / name).sanitized()
    _, camera = framing_camera(bpy, bpy_scene, world_points(cloud, matrix), WIDTH, HEIGHT)
    view_layer = bpy_scene.view_layers[0]
    view_layer.use_pass_z = True
    view_layer.splatray.use_pass_alpha = view_layer.splatray.use_pass_gaussian_mask = True
    layers = render_layers(bpy, bpy_scene, tmp_path / "frame.exr")
    scene = sr.Scene()
    scene.add_cloud(cloud, matrix)
    expected = sr.render(scene, camera)
    assert expected.rgba[..., 3].max() > 0.9 and expected.rgba[..., 3].min() < 0.01  # in view, with background
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR
    # Blender's importer activates scales and opacities itself: they differ from splatray.load's by float32 rounding.
    np.testing.assert_allclose(layers["Alpha"][..., 0], expected.rgba[..., 3], atol=1e-4)
    np.testing.assert_allclose(layers["Gaussian Mask"][..., 0], expected.gaussian_alpha, atol=1e-4)
    seen = np.isfinite(expected.depth)
    assert (layers["Depth"][..., 0][~seen] == 1e10).all() and seen.sum() > 100


def geometry_nodes_instancer(bpy, scene, source, points):
    """A mesh object whose geometry nodes put `source`'s geometry (Object Info, as geometry) on each of `points`."""
    mesh = bpy.data.meshes.new("points")
    mesh.from_pydata([tuple(p) for p in points], [], [])
    instancer = bpy.data.objects.new("instancer", mesh)
    scene.collection.objects.link(instancer)
    group = bpy.data.node_groups.new("instance splats", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    given, output = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    info = nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = source
    on_points = nodes.new("GeometryNodeInstanceOnPoints")
    links.new(given.outputs["Geometry"], on_points.inputs["Points"])
    links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
    links.new(on_points.outputs["Instances"], output.inputs["Geometry"])
    instancer.modifiers.new("instances", "NODES").node_group = group
    return instancer


def test_linked_duplicates_and_geometry_node_instances(go, bpy_scene, tmp_path):
    import bpy
    name = "donut.ply"
    obj = blender_import(bpy, name)
    twin = obj.copy()  # a linked duplicate: one point cloud
    bpy_scene.collection.objects.link(twin)
    first, second = place(obj, location=(-0.3, 0, 0), scale=2.0), place(twin, location=(0.3, 0.1, 0.1), scale=2.0)
    offsets = np.array([[0.0, 0.0, 0.45], [0.0, 0.0, -0.45]])
    geometry_nodes_instancer(bpy, bpy_scene, obj, offsets)
    bpy.context.view_layer.update()
    synced = bpy.context.evaluated_depsgraph_get()
    result = __import__("sys").modules["splatray_addon.addon"].sync.SceneSync().sync(synced)
    assert result.stats["gaussian_objects"] == 4
    cloud = sr.load(SPLATS / name).sanitized()
    assert result.scene.gaussian_count <= 2 * len(cloud)  # the duplicates share their set
    # Object Info in its original space: each instance is the cloud's own geometry moved to its point.
    matrices = [first, second] + [np.eye(4) + np.pad(offset[:, None], ((0, 1), (3, 0))) for offset in offsets]
    reference = sr.Scene()
    for matrix in matrices:
        reference.add_cloud(cloud, matrix)
    points = np.concatenate([world_points(cloud, m) for m in matrices])
    _, camera = framing_camera(bpy, bpy_scene, points, WIDTH, HEIGHT)
    layers = render_layers(bpy, bpy_scene, tmp_path / "instances.exr")
    expected = sr.render(reference, camera)
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR
    alone = sr.Scene()
    for matrix in matrices[:2]:
        alone.add_cloud(cloud, matrix)
    assert psnr(layers["Combined"], sr.render(alone, camera).rgba) < 35  # the instances are in the picture


def test_deleting_in_edit_mode_deletes_gaussians(go, bpy_scene, tmp_path):
    import bpy
    name = "sh3_generated.ply"
    obj = blender_import(bpy, name)
    cloud = sr.load(SPLATS / name)
    _, camera = framing_camera(bpy, bpy_scene, cloud.means, WIDTH, HEIGHT)
    assert render_layers(bpy, bpy_scene, tmp_path / "before.exr")["Combined"][..., 3].max() > 0.9  # now cached
    selection = obj.data.attributes.get(".selection") or obj.data.attributes.new(".selection", "BOOLEAN", "POINT")
    chosen = np.zeros(len(cloud), bool)
    chosen[: len(cloud) // 2] = True
    selection.data.foreach_set("value", chosen)
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.pointcloud.delete() == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    kept = cloud.subset(np.flatnonzero(~chosen))
    assert_same_gaussians(go.read_cloud(obj.data), kept)
    layers = render_layers(bpy, bpy_scene, tmp_path / "after.exr")
    scene = sr.Scene()
    scene.add_cloud(kept.sanitized())
    assert psnr(layers["Combined"], sr.render(scene, camera).rgba) >= MIN_PSNR


def test_conversion_between_representations_keeps_the_gaussians(go, bpy_scene):
    import bpy
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "sh3_generated.ply"), representation="MESH") == \
        {"FINISHED"}
    obj = bpy.context.active_object
    twin = obj.copy()
    bpy_scene.collection.objects.link(twin)
    twin.location = (1.0, 2.0, 3.0)
    name, twin_name = obj.name, twin.name
    before = go.read_cloud(obj.data)
    assert obj.type == "MESH" and go.DISPLAY_MODIFIER in obj.modifiers
    assert bpy.ops.splatray.convert_splats(representation="NATIVE") == {"FINISHED"}
    obj, twin = bpy.data.objects[name], bpy.data.objects[twin_name]
    assert obj.type == twin.type == "POINTCLOUD" and twin.data == obj.data and go.DISPLAY_MODIFIER not in obj.modifiers
    assert tuple(twin.location) == (1.0, 2.0, 3.0) and bpy.context.active_object == obj and obj.select_get()
    assert obj.data.splatray.file_axes == "RDF" and len(bpy.data.meshes) == 0
    assert_same_gaussians(go.read_cloud(obj.data), before)
    assert bpy.ops.splatray.convert_splats(representation="MESH") == {"FINISHED"}
    obj = bpy.data.objects[name]
    assert obj.type == "MESH" and go.DISPLAY_MODIFIER in obj.modifiers and len(bpy.data.pointclouds) == 0
    assert_same_gaussians(go.read_cloud(obj.data), before)


def test_a_blend_saved_with_mesh_clouds_still_renders(go, bpy_scene, tmp_path):
    import bpy
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "donut.ply"), representation="MESH") == \
        {"FINISHED"}
    obj = bpy.context.active_object
    matrix = place(obj)
    cloud = go.read_cloud(obj.data).sanitized()
    framing_camera(bpy, bpy_scene, world_points(cloud, matrix), WIDTH, HEIGHT)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "mesh_clouds.blend"))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "mesh_clouds.blend"))
    scene = bpy.context.scene
    assert bpy.data.objects["donut"].type == "MESH"
    camera = np.array(scene.camera.matrix_world, dtype=np.float64)
    layers = render_layers(bpy, scene, tmp_path / "reopened.exr")
    reference = sr.Scene()
    reference.add_cloud(cloud, matrix)
    expected = sr.render(reference, sr.Camera(camera, WIDTH, HEIGHT, fov_x_deg=40.0, clip_start=0.01, clip_end=1e5))
    assert expected.rgba[..., 3].max() > 0.9
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR


def test_export_of_blender_imported_splats_bakes_the_transform(go, tmp_path):
    """What Blender 5.3 cannot do: its PLY exporter writes no splats. Splatray writes them in the file's own axes
    (Blender's importer kept them), the object transform baked in and the SH rotated."""
    import bpy
    name = "sh3_generated.ply"
    obj = blender_import(bpy, name)
    out = tmp_path / "unmoved.ply"
    assert bpy.ops.splatray.export_splats(filepath=str(out)) == {"FINISHED"}
    assert_same_gaussians(sr.load(out), sr.load(SPLATS / name))
    matrix = place(obj)
    assert bpy.ops.splatray.export_splats(filepath=str(out)) == {"FINISHED"}
    assert_same_gaussians(sr.load(out), transform_cloud(sr.load(SPLATS / name), matrix), atol=2e-6)


def test_apply_transform_crop_and_prune_on_blender_imported_splats(go):
    """Blender's own Apply Transform moves only the centres; Splatray's turns and scales the Gaussians and their
    SH. Crop and prune keep every attribute of the Gaussians they keep."""
    import bpy
    obj = blender_import(bpy, "sh3_generated.ply")
    before = go.read_cloud(obj.data)
    matrix = place(obj)
    assert bpy.ops.splatray.apply_transform() == {"FINISHED"}
    np.testing.assert_array_equal(np.array(obj.matrix_world), np.eye(4))
    baked = transform_cloud(before, matrix)
    assert_same_gaussians(go.read_cloud(obj.data), baked, atol=2e-6)
    assert obj.data.type == "GAUSSIAN_SPLAT"
    centre = np.median(baked.means, axis=0)
    radius = float(np.median(np.linalg.norm(baked.means - centre, axis=1)))
    assert bpy.ops.splatray.crop(shape="SPHERE", use_object=False, center=centre, radius=radius) == {"FINISHED"}
    inside = np.linalg.norm(baked.means - centre, axis=1) <= radius
    cropped = go.read_cloud(obj.data)
    assert_same_gaussians(cropped, baked.subset(np.flatnonzero(inside)), atol=2e-6)
    assert bpy.ops.splatray.prune(min_opacity=0.1) == {"FINISHED"}
    keep = cropped.opacities >= 0.1
    assert 0 < keep.sum() < len(cropped)
    assert_same_gaussians(go.read_cloud(obj.data), cropped.subset(np.flatnonzero(keep)))


@pytest.mark.parametrize("degree", [1, 2])
def test_every_sh_degree_both_ways(go, tmp_path, degree):
    """SH degrees 1 and 2 (3 and 8 radiance:sh_k attributes): Blender's importer of a PLY of that degree makes what
    splatray.load reads, and Splatray writes native splats that read back the same."""
    import bpy
    cloud = sr.load(SPLATS / "sh3_generated.ply").with_sh_degree(degree)
    path = tmp_path / f"degree{degree}.ply"
    sr.save(cloud, path)
    assert bpy.ops.wm.ply_import(filepath=str(path)) == {"FINISHED"}
    theirs = bpy.context.active_object.data
    assert sum(a.name.startswith(go.NATIVE_SH_PREFIX) for a in theirs.attributes) == (degree + 1) ** 2 - 1
    assert go.sh_coefficient_count(theirs) == (degree + 1) ** 2
    assert_same_gaussians(go.read_cloud(theirs), sr.load(path))
    ours = go.new_gaussian_data(sr.load(path), "ours", "BLENDER", native=True)
    assert_same_gaussians(go.read_cloud(ours), sr.load(path))


def test_splats_that_geometry_nodes_output(go, bpy_scene, tmp_path):
    """A mesh object whose geometry nodes output splats (Object Info of a splat object, moved by Set Position):
    what they output renders, read again when the nodes change."""
    import bpy
    name = "donut.ply"
    source = blender_import(bpy, name)
    source.hide_render = True
    host = bpy.data.objects.new("host", bpy.data.meshes.new("host"))
    bpy_scene.collection.objects.link(host)
    group = bpy.data.node_groups.new("moved splats", "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    info, move = group.nodes.new("GeometryNodeObjectInfo"), group.nodes.new("GeometryNodeSetPosition")
    info.inputs["Object"].default_value = source
    move.inputs["Offset"].default_value = (0.0, 0.0, 0.5)
    group.links.new(info.outputs["Geometry"], move.inputs["Geometry"])
    group.links.new(move.outputs["Geometry"], group.nodes.new("NodeGroupOutput").inputs["Geometry"])
    host.modifiers.new("splats", "NODES").node_group = group
    cloud = sr.load(SPLATS / name).sanitized()
    offset = np.eye(4)
    offset[2, 3] = 0.5
    _, camera = framing_camera(bpy, bpy_scene, world_points(cloud, offset), WIDTH, HEIGHT)
    reference = sr.Scene()
    reference.add_cloud(cloud, offset)
    layers = render_layers(bpy, bpy_scene, tmp_path / "nodes.exr")
    expected = sr.render(reference, camera)
    assert expected.rgba[..., 3].max() > 0.9
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR
    move.inputs["Offset"].default_value = (0.0, 0.0, 0.6)
    moved = render_layers(bpy, bpy_scene, tmp_path / "moved.exr")["Combined"]
    assert psnr(moved, layers["Combined"]) < 35
