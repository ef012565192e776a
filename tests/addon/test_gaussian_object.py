"""Gaussian clouds as Blender objects: import, attributes in the .blend, edit mode, crop, prune, export."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import splatray as sr
from splatray.transform import BLENDER_TO_RDF, RDF_TO_BLENDER, transform_cloud

from addon_helpers import SPLATS, LayoutRecorder

SPLAT_FILES = sorted(p.name for p in SPLATS.glob("*") if p.suffix in {".ply", ".splat", ".spz"})
FIELDS = ("means", "scales", "rotations", "opacities", "sh")


def assert_clouds_close(a, b, atol=2e-6, rtol=2e-5):
    assert len(a) == len(b)
    for field in FIELDS:
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape, field
        if field == "rotations":  # q and -q are the same rotation
            x = x * np.where(np.sum(x * y, axis=1) < 0, -1, 1)[:, None]
        np.testing.assert_allclose(x, y, atol=atol, rtol=rtol, err_msg=field)


def assert_clouds_equal(a, b):
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


def import_splats(bpy, path, **options):
    """Splatray's importer, as a mesh cloud (the representation of this module's tests; test_native_splats.py has
    the native one) unless told otherwise."""
    options.setdefault("representation", "MESH")
    assert bpy.ops.splatray.import_splats(filepath=str(path), **options) == {"FINISHED"}
    return bpy.context.active_object


def test_every_file_is_listed():
    assert len(SPLAT_FILES) >= 5, SPLAT_FILES


@pytest.mark.parametrize("name", SPLAT_FILES)
def test_import_converts_to_blender_axes(bpy_scene, addon, name):
    import bpy
    path = SPLATS / name
    obj = import_splats(bpy, path)
    expected = transform_cloud(sr.load(path), RDF_TO_BLENDER)
    assert obj.type == "MESH" and obj.data.splatray.is_gaussians and obj.data.splatray.file_axes == "RDF"
    assert obj.name in bpy_scene.objects
    assert_clouds_close(addon.gaussian_object.read_cloud(obj.data), expected)
    colour = np.empty(len(obj.data.vertices) * 4, np.float32)
    obj.data.attributes["color"].data.foreach_get("color", colour)
    np.testing.assert_allclose(colour.reshape(-1, 4)[:, :3], expected.colors, atol=1e-6)


@pytest.mark.parametrize("name", ["scene.ksplat", "scene_spz.glb"])
def test_import_of_formats_written_here(bpy_scene, addon, tmp_path, name):
    """The formats with no file in the test data: a .ksplat from the tests' encoder, a glb with an SPZ stream;
    the importer's filter, drop handler and menu list the suffix (from splatray's FORMATS)."""
    import bpy
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "native"))
    from io_fixtures import encode_ksplat
    cloud = sr.load(SPLATS / "sh3_generated.ply").subset(np.arange(300))
    path = tmp_path / name
    if path.suffix == ".ksplat":
        path.write_bytes(encode_ksplat(cloud.with_sh_degree(2), 1)[0])
    else:
        sr.save(cloud, path, compress="spz")
    obj = import_splats(bpy, path)
    assert_clouds_close(addon.gaussian_object.read_cloud(obj.data), transform_cloud(sr.load(path), RDF_TO_BLENDER))
    io_splats = addon.operators.io_splats
    assert f"*{path.suffix}" in io_splats.FILE_GLOB.split(";")
    assert path.suffix in io_splats.SPLATRAY_FH_splats.bl_file_extensions.split(";")
    assert path.suffix in io_splats.formats.menu_label()


def test_import_keeping_file_axes_is_bit_exact(bpy_scene, addon):
    import bpy
    path = SPLATS / "sh3_generated.ply"
    obj = import_splats(bpy, path, file_axes="BLENDER")
    cloud = addon.gaussian_object.read_cloud(obj.data)
    assert cloud.sh_degree == 3
    assert_clouds_equal(cloud, sr.load(path))


def test_gaussians_survive_save_and_reload(bpy_scene, addon, tmp_path):
    import bpy
    obj = import_splats(bpy, SPLATS / "donut.ply")
    before = addon.gaussian_object.read_cloud(obj.data)
    blend = tmp_path / "cloud.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert "donut" not in bpy.data.meshes
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    mesh = bpy.data.meshes["donut"]
    assert mesh.splatray.is_gaussians and mesh.splatray.file_axes == "RDF"
    assert {a.data_type for a in mesh.attributes if a.name in ("scale", "rotation", "opacity")} == \
        {"FLOAT_VECTOR", "QUATERNION", "FLOAT"}
    assert_clouds_equal(addon.gaussian_object.read_cloud(mesh), before)


@pytest.mark.parametrize("content", [b"", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                     b"end_header\n1\n", b"not a splat file at all"])
def test_bad_file_reports_an_error_and_changes_nothing(bpy_scene, tmp_path, content):
    import bpy
    import_splats(bpy, SPLATS / "seal.splat")

    def state():
        return (set(bpy.data.objects.keys()), set(bpy.data.meshes.keys()), set(bpy.data.pointclouds.keys()),
                bpy.context.active_object.name)
    before = state()
    bad = tmp_path / "bad.ply"
    bad.write_bytes(content)
    for representation in ("AUTO", "MESH"):  # native splats where Blender has them, and mesh clouds
        with pytest.raises(RuntimeError, match="bad.ply"):
            bpy.ops.splatray.import_splats(filepath=str(bad), representation=representation)
    with pytest.raises(RuntimeError, match="No such file"):
        bpy.ops.splatray.import_splats(filepath=str(tmp_path / "missing.spz"))
    assert state() == before


def test_a_bad_file_among_several_imports_none(bpy_scene, tmp_path):
    import shutil
    import bpy
    shutil.copy(SPLATS / "donut.ply", tmp_path / "donut.ply")
    (tmp_path / "bad.splat").write_bytes(b"\x00" * 31)  # not a whole 32-byte record
    with pytest.raises(RuntimeError, match="bad.splat"):
        bpy.ops.splatray.import_splats(directory=str(tmp_path) + "/",
                                       files=[{"name": "donut.ply"}, {"name": "bad.splat"}])
    assert len(bpy.data.meshes) == len(bpy.data.pointclouds) == len(bpy.data.objects) == 0
    assert bpy.ops.splatray.import_splats(directory=str(tmp_path) + "/", files=[{"name": "donut.ply"}]) == \
        {"FINISHED"}
    assert len(bpy.data.objects) == 1


def test_edit_mode_delete_removes_those_gaussians(bpy_scene, addon):
    import bmesh
    import bpy
    obj = import_splats(bpy, SPLATS / "donut.ply")
    before = addon.gaussian_object.read_cloud(obj.data)
    doomed = np.arange(0, len(before), 7)
    bpy.ops.object.mode_set(mode="EDIT")
    edit = bmesh.from_edit_mesh(obj.data)
    edit.verts.ensure_lookup_table()
    chosen = set(doomed.tolist())
    for vertex in edit.verts:
        vertex.select_set(vertex.index in chosen)
    bmesh.update_edit_mesh(obj.data)
    bpy.ops.mesh.delete(type="VERT")
    bpy.ops.object.mode_set(mode="OBJECT")
    keep = np.ones(len(before), bool)
    keep[doomed] = False
    assert_clouds_equal(addon.gaussian_object.read_cloud(obj.data), before.subset(keep))


def test_crop_to_box_and_sphere(bpy_scene, addon):
    import bpy
    obj = import_splats(bpy, SPLATS / "seal.splat")
    obj.location = (0.3, -0.2, 0.1)
    before = addon.gaussian_object.read_cloud(obj.data)
    world = before.means.astype(np.float64) + np.array(obj.location, np.float64)
    centre, size = np.array([0.2, 0.0, 0.0]), np.array([0.8, 0.6, 1.0])
    assert bpy.ops.splatray.crop(shape="BOX", use_object=False, center=centre, size=size) == {"FINISHED"}
    inside = (np.abs(world - centre) / (size / 2)).max(1) <= 1
    assert 0 < inside.sum() < len(before)
    assert_clouds_equal(addon.gaussian_object.read_cloud(obj.data), before.subset(inside))

    # A sphere given by a scaled empty: an ellipsoid in world space; invert keeps the outside.
    cropped = addon.gaussian_object.read_cloud(obj.data)
    empty = bpy.data.objects.new("region", None)
    empty.empty_display_type = "SPHERE"
    bpy_scene.collection.objects.link(empty)
    empty.location, empty.scale = (0.3, 0.0, 0.1), (0.2, 0.4, 0.3)
    empty.select_set(True)
    bpy.context.view_layer.update()
    assert bpy.ops.splatray.crop(shape="SPHERE", use_object=True, invert=True) == {"FINISHED"}
    local = (cropped.means.astype(np.float64) + np.array(obj.location) - np.array(empty.location)) \
        / np.array(empty.scale)
    outside = np.linalg.norm(local, axis=1) > 1
    assert 0 < outside.sum() < len(cropped)
    assert_clouds_equal(addon.gaussian_object.read_cloud(obj.data), cropped.subset(outside))


def test_prune_by_opacity_and_size(bpy_scene, addon):
    import bpy
    obj = import_splats(bpy, SPLATS / "seal.splat")
    before = addon.gaussian_object.read_cloud(obj.data)
    assert bpy.ops.splatray.prune(min_opacity=0.3, max_size=0.05) == {"FINISHED"}
    keep = (before.opacities >= 0.3) & (before.scales.max(1) <= 0.05)
    assert 0 < keep.sum() < len(before)
    assert_clouds_equal(addon.gaussian_object.read_cloud(obj.data), before.subset(keep))


def test_export_import_round_trip(bpy_scene, addon, tmp_path):
    import bpy
    source = SPLATS / "sh3_generated.ply"
    import_splats(bpy, source)
    first = tmp_path / "first.ply"
    assert bpy.ops.splatray.export_splats(filepath=str(first)) == {"FINISHED"}
    # Written back in the file's own axes.
    assert_clouds_close(sr.load(first), sr.load(source))
    reimported = import_splats(bpy, first)
    original = bpy.data.objects["sh3_generated"]
    assert_clouds_close(addon.gaussian_object.read_cloud(reimported.data),
                        addon.gaussian_object.read_cloud(original.data))
    # Keeping the file's axes, the round trip is bit for bit.
    for obj in bpy.data.objects:
        obj.select_set(False)
    import_splats(bpy, source, file_axes="BLENDER")
    second = tmp_path / "second.ply"
    assert bpy.ops.splatray.export_splats(filepath=str(second)) == {"FINISHED"}
    assert_clouds_equal(sr.load(second), sr.load(source))


def test_export_bakes_the_object_transform(bpy_scene, addon, tmp_path):
    import bpy
    source = SPLATS / "donut.ply"
    obj = import_splats(bpy, source)
    obj.location, obj.rotation_euler, obj.scale = (1, -2, 0.5), (0.3, -0.7, 1.1), (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()
    out = tmp_path / "moved.ply"
    assert bpy.ops.splatray.export_splats(filepath=str(out)) == {"FINISHED"}
    world = np.array(obj.matrix_world, dtype=np.float64)
    expected = transform_cloud(sr.load(source), BLENDER_TO_RDF @ world @ RDF_TO_BLENDER)
    assert_clouds_close(sr.load(out), expected, atol=1e-5)
    # Non-uniform scale goes through the engine's general decomposition.
    obj.scale = (1.0, 3.0, 0.5)
    bpy.context.view_layer.update()
    assert bpy.ops.splatray.export_splats(filepath=str(out)) == {"FINISHED"}
    world = np.array(obj.matrix_world, dtype=np.float64)
    expected = transform_cloud(sr.load(source), BLENDER_TO_RDF @ world @ RDF_TO_BLENDER)
    assert_clouds_close(sr.load(out), expected, atol=1e-5)


def test_apply_transform_to_gaussians(bpy_scene, addon):
    import bpy
    obj = import_splats(bpy, SPLATS / "donut.ply")
    before = addon.gaussian_object.read_cloud(obj.data)
    obj.rotation_euler = (0.2, 0.4, -0.5)
    obj.location = (1, 2, 3)
    bpy.context.view_layer.update()
    world = np.array(obj.matrix_world, dtype=np.float64)
    assert bpy.ops.splatray.apply_transform() == {"FINISHED"}
    assert np.allclose(np.array(obj.matrix_world), np.eye(4))
    assert_clouds_close(addon.gaussian_object.read_cloud(obj.data), transform_cloud(before, world), atol=1e-5)


def test_import_and_sync_of_a_million_gaussians(bpy_scene, addon, tmp_path):
    """1 M Gaussians import whole, and moving the object re-syncs without reading or rebuilding the cloud.

    How fast (the issue's 5 s import and 1 s sync floors) is measured by bench/bench_blender.py, not here."""
    import bpy
    rng = np.random.default_rng(1)
    n = 1_000_000
    q = rng.normal(size=(n, 4))
    cloud = sr.GaussianCloud(rng.normal(size=(n, 3)), np.exp(rng.normal(-4, 0.5, (n, 3))), q / np.linalg.norm(
        q, axis=1, keepdims=True), rng.uniform(0.05, 1, n), rng.normal(0, 0.3, (n, 16, 3)))
    path = tmp_path / "million.ply"
    sr.save(cloud, path)
    obj = import_splats(bpy, path)
    assert len(obj.data.vertices) == n

    addon.sync.CLOUDS.clear()
    reads = addon.sync.CLOUDS.reads
    cold = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    assert addon.sync.CLOUDS.reads == reads + 1
    obj.location.x += 1
    moved = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    assert addon.sync.CLOUDS.reads == reads + 1, "a move must not read the cloud again"
    assert cold.scene.gaussian_count == moved.scene.gaussian_count == n


def test_the_viewport_shows_the_points_in_their_colours(bpy_scene, addon):
    """Solid mode draws faces, not loose vertices: the display modifier puts a coloured tetrahedron on each
    Gaussian, keeps `color` as the active colour attribute, and stays out of renders and Edit Mode."""
    import bpy
    obj = import_splats(bpy, SPLATS / "donut.ply")
    go = addon.gaussian_object
    modifier = obj.modifiers[go.DISPLAY_MODIFIER]
    assert modifier.type == "NODES" and not modifier.show_render and not modifier.show_in_editmode
    n = len(obj.data.vertices)
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    assert len(evaluated.polygons) == 4 * n and len(evaluated.vertices) == 4 * n + 1
    assert evaluated.color_attributes.active_color_name == "color"
    colors = np.empty(len(evaluated.vertices) * 4, np.float32)
    evaluated.attributes["color"].data.foreach_get("color", colors)
    expected = np.empty(n * 4, np.float32)
    obj.data.attributes["color"].data.foreach_get("color", expected)
    # The cloud's first vertex (which carries the mesh's active colour through the join), then the tetrahedra,
    # four vertices per Gaussian, in the cloud's order.
    np.testing.assert_array_equal(colors[:4], expected[:4])
    np.testing.assert_allclose(colors[4:].reshape(n, 4, 4), np.repeat(expected.reshape(n, 1, 4), 4, 1))
    # Sized by the Gaussian's scale and placed on its centre.
    positions = np.empty(len(evaluated.vertices) * 3, np.float32)
    evaluated.attributes["position"].data.foreach_get("vector", positions)
    centres = addon.gaussian_object.read_cloud(obj.data).means
    offsets = positions[3:].reshape(n, 4, 3) - centres[:, None, :]
    scales = addon.gaussian_object.read_cloud(obj.data).scales.max(1)
    assert np.all(np.linalg.norm(offsets, axis=2).max(1) <= 1.5 * scales + 1e-6)
    # A large cloud shows a random subset (Ratio), and the setting can show all of it.
    go.set_display_input(modifier, "Ratio", 0.25)
    obj.data.update()
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    assert 0.2 * n < len(evaluated.polygons) / 4 < 0.3 * n
    # The Gaussians themselves are untouched: the render still reads all of them.
    synced = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    assert synced.scene.gaussian_count == n


def test_the_gaussians_panel_shows_the_display_settings(bpy_scene, addon):
    from types import SimpleNamespace
    import bpy
    obj = import_splats(bpy, SPLATS / "donut.ply")
    context = SimpleNamespace(object=obj, scene=bpy_scene)
    panel = addon.ui.SPLATRAY_PT_gaussians
    assert panel.poll(context)
    drawn = []
    panel.draw(SimpleNamespace(layout=LayoutRecorder(drawn)), context)
    modifier = obj.modifiers[addon.gaussian_object.DISPLAY_MODIFIER]
    inputs = addon.gaussian_object.display_inputs(modifier)
    assert [name for name, _, _ in inputs] == ["Size", "Ratio"]
    assert all(any(data == owner and name == prop for data, name in drawn) for _, owner, prop in inputs)
