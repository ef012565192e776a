"""The sync caches: mesh arrays are read again only when their geometry changed, Gaussian sets are built once."""

from __future__ import annotations

import numpy as np

from addon_helpers import SPLATS


def add_mesh_object(bpy, scene, name="box", location=(0, 0, 0)):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    obj = bpy.context.active_object
    obj.name = name
    return obj


def sync(addon, bpy):
    return addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())


def test_mesh_arrays_are_read_once_until_the_geometry_changes(bpy_scene, addon):
    import bpy
    meshes = addon.sync.MESHES
    meshes.clear()
    box = add_mesh_object(bpy, bpy_scene)
    twin = box.copy()  # a linked duplicate: one mesh, read once
    bpy_scene.collection.objects.link(twin)
    twin.location.x = 3
    reads = meshes.reads
    first = sync(addon, bpy)
    assert first.stats["meshes"] == 2 and meshes.reads == reads + 1
    box.location.z += 1  # moving re-reads nothing
    box.rotation_euler.x = 0.3
    sync(addon, bpy)
    assert meshes.reads == reads + 1
    # A geometry edit is seen at the next sync.
    co = np.empty(len(box.data.vertices) * 3, np.float32)
    box.data.vertices.foreach_get("co", co)
    box.data.vertices.foreach_set("co", co * 2)
    box.data.update()
    sync(addon, bpy)
    assert meshes.reads == reads + 2
    key = meshes.key(box.evaluated_get(bpy.context.evaluated_depsgraph_get()))[0]
    arrays = meshes._entries[key].arrays
    assert np.abs(arrays.positions).max() == 1.0  # the doubled cube (size 1: half-extent 0.5 -> 1)


def test_a_modified_mesh_is_cached_and_read_again_when_the_modifier_changes(bpy_scene, addon):
    import bpy
    meshes = addon.sync.MESHES
    obj = add_mesh_object(bpy, bpy_scene, "smooth")
    modifier = obj.modifiers.new("subsurf", "SUBSURF")
    modifier.levels = 1
    reads = meshes.reads
    sync(addon, bpy)
    obj.location.x += 1
    sync(addon, bpy)
    assert meshes.reads == reads + 1  # an evaluated result: a new datablock every evaluation, still cached
    modifier.levels = 2
    sync(addon, bpy)
    assert meshes.reads == reads + 2
    key = meshes.key(obj.evaluated_get(bpy.context.evaluated_depsgraph_get()))[0]
    assert len(meshes._entries[key].arrays.slots) == 6 * 16 * 2  # level 2: 16 quads a face, 2 triangles each


def test_an_animated_deformation_is_read_on_the_frames_where_it_moves(bpy_scene, addon):
    import bpy
    meshes = addon.sync.MESHES
    obj = add_mesh_object(bpy, bpy_scene, "morph")
    obj.shape_key_add(name="Basis")
    key = obj.shape_key_add(name="Up")
    for point in key.data:
        point.co.z += 1
    key.value = 0.0
    key.keyframe_insert("value", frame=1)
    key.keyframe_insert("value", frame=2)  # frames 1-2 still, then it moves
    key.value = 1.0
    key.keyframe_insert("value", frame=5)
    heights = []
    reads = []
    for frame in (1, 2, 5):
        bpy_scene.frame_set(frame)
        before = meshes.reads
        sync(addon, bpy)
        reads.append(meshes.reads - before)
        obj_eval = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        heights.append(float(meshes._entries[meshes.key(obj_eval)[0]].arrays.positions[:, 2].max()))
    assert reads[1] == 0 and reads[2] == 1  # frame 2 equals frame 1; frame 5 differs
    assert heights[0] == heights[1] == 0.5 and heights[2] == 1.5


def test_gaussian_sets_are_built_once_and_shared_by_every_sync(bpy_scene, addon):
    import bpy
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "donut.ply")) == {"FINISHED"}
    obj = bpy.context.active_object
    clouds = addon.sync.CLOUDS
    reads = clouds.reads
    first = sync(addon, bpy)
    entry = clouds.get(obj.data)
    obj.location.y += 2
    second = sync(addon, bpy)
    assert clouds.reads == reads + 1 and clouds.get(obj.data) is entry
    assert first.scene.gaussian_count == second.scene.gaussian_count == addon.gaussian_object.point_count(obj.data)
    # Two scenes share the engine's set: both still render (the first is not broken by the second).
    import splatray as sr
    camera = sr.Camera.framing(addon.gaussian_object.read_cloud(obj.data).means, 24, 16)
    assert sr.render(first.scene, camera).rgba[..., 3].max() > 0.5


def test_a_sync_after_a_move_moves_the_previous_scene(bpy_scene, addon):
    """What the viewport does: given the previous result, a sync where only matrices changed keeps its scene and
    moves the instances (rendering what a scene built there renders); any other change builds a new scene."""
    import bpy
    import splatray as sr
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "donut.ply")) == {"FINISHED"}
    donut = bpy.context.active_object
    box = add_mesh_object(bpy, bpy_scene, location=(0.5, 0.5, 0))
    bpy_scene.world = bpy.data.worlds.new("world")
    first = sync(addon, bpy)
    camera = sr.Camera.look_at((0, -4, 1), (0, 0, 0), (0, 0, 1), 40, 32, 24)
    before = sr.render(first.scene, camera).rgba
    donut.location.x += 0.3
    box.rotation_euler.z = 0.4
    moved = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get(), previous=first)
    assert moved.moved and moved.scene is first.scene and moved.scene.instance_count == 2
    built = sync(addon, bpy)
    assert not built.moved and built.scene is not first.scene
    after = sr.render(moved.scene, camera).rgba
    np.testing.assert_allclose(after, sr.render(built.scene, camera).rgba, atol=1e-5)
    assert np.abs(after - before).max() > 0.1
    # A new object (or a changed material, light or world) is not a move.
    add_mesh_object(bpy, bpy_scene, "second", location=(-1, 0, 0))
    again = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get(), previous=moved)
    assert not again.moved and again.scene is not moved.scene and again.scene.instance_count == 3
    background = next(n for n in bpy_scene.world.node_tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (0.2, 0.3, 0.4, 1)
    assert not addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get(), previous=again).moved
