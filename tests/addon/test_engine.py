"""The SPLATRAY render engine against the engine's direct render of the same scene (sr.render)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import splatray as sr
Scene = sr.Scene

import addon_helpers
from addon_helpers import SPLATS, LayoutRecorder, psnr, read_exr_layers

WIDTH, HEIGHT = 64, 48
MIN_PSNR = 45.0


def add_cloud(bpy, name="seal.splat"):
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / name)) == {"FINISHED"}
    return bpy.context.active_object


def add_camera(bpy, scene, **placement):
    return addon_helpers.add_camera(bpy, scene, size=(WIDTH, HEIGHT), **placement)


def render(bpy, scene, path, **layers):
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_exr_layers(path)


def camera_matrix(camera) -> np.ndarray:
    return np.array(camera.matrix_world, dtype=np.float64)


def reference_scene(addon, objects) -> Scene:
    scene = Scene()
    clouds = {}
    for obj in objects:
        cloud = clouds.setdefault(obj.data.name, addon.gaussian_object.read_cloud(obj.data))
        scene.add_cloud(cloud, np.array(obj.matrix_world, dtype=np.float32))
    return scene


def test_final_render_matches_the_engine(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    bpy_scene.view_layers[0].use_pass_z = True
    bpy_scene.view_layers[0].splatray.use_pass_alpha = True
    layers = render(bpy, bpy_scene, tmp_path / "frame.exr")

    # Blender's default camera: 36 mm sensor fitted to the width, 50 mm lens.
    fov = math.degrees(2 * math.atan(18 / 50))
    reference_camera = sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100)
    expected = sr.render(reference_scene(addon, [obj]), reference_camera)
    assert expected.rgba[..., 3].max() > 0.9 and expected.rgba[..., 3].min() < 0.01  # the seal is in view
    combined = layers["Combined"]
    assert combined.shape == (HEIGHT, WIDTH, 4)
    assert psnr(combined, expected.rgba) >= MIN_PSNR
    np.testing.assert_allclose(layers["Alpha"][..., 0], expected.rgba[..., 3], atol=1e-5)

    # Depth: distance along the view axis, 1e10 where nothing is seen.
    _, directions = reference_camera.pixel_rays()
    cosines = directions @ -camera_matrix(camera)[:3, 2]
    depth = layers["Depth"][..., 0]
    seen = np.isfinite(expected.depth)
    assert seen.sum() > 100 and (~seen).sum() > 100
    np.testing.assert_allclose(depth[seen], (expected.depth * cosines)[seen], rtol=1e-4)
    assert np.all(depth[~seen] == 1e10)


def test_transforms_and_linked_duplicates(bpy_scene, addon, tmp_path):
    import bpy
    first = add_cloud(bpy, "donut.ply")
    second = first.copy()  # a linked duplicate: same mesh
    bpy_scene.collection.objects.link(second)
    first.location, first.scale = (-0.6, 0, 0), (4, 4, 4)
    second.location, second.rotation_euler, second.scale = (0.7, 0.2, 0.1), (0.3, 0.5, 1.2), (3, 5, 2)
    camera = add_camera(bpy, bpy_scene, location=(0, -4, 1), target=(0, 0, 0))
    bpy.context.view_layer.update()
    synced = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    assert synced.stats["gaussian_objects"] == 2
    assert synced.scene.gaussian_count == addon.gaussian_object.point_count(first.data)  # stored once
    assert synced.scene.instance_count == 2

    layers = render(bpy, bpy_scene, tmp_path / "pair.exr")
    fov = math.degrees(2 * math.atan(18 / 50))
    expected = sr.render(reference_scene(addon, [first, second]),
                         sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100))
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR
    # Each instance really contributes (not one drawn twice): the left and right halves both see Gaussians.
    assert expected.rgba[:, : WIDTH // 2, 3].max() > 0.5 and expected.rgba[:, WIDTH // 2:, 3].max() > 0.5


def test_moving_an_object_reuses_the_cloud_and_editing_it_does_not(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    add_camera(bpy, bpy_scene)
    cache = addon.sync.CLOUDS
    reads = cache.reads
    first = render(bpy, bpy_scene, tmp_path / "a.exr")["Combined"]
    assert cache.reads == reads + 1
    obj.location.x += 0.3
    moved = render(bpy, bpy_scene, tmp_path / "b.exr")["Combined"]
    assert cache.reads == reads + 1  # nothing re-read
    assert np.abs(moved - first).max() > 0.1  # but it did move
    # A geometry edit (opacity halved) is seen by the next render.
    cloud = addon.gaussian_object.read_cloud(obj.data)
    cloud.opacities *= 0.5
    addon.gaussian_object.write_cloud(obj.data, cloud)
    faded = render(bpy, bpy_scene, tmp_path / "c.exr")["Combined"]
    assert cache.reads == reads + 2
    assert faded[..., 3].mean() < moved[..., 3].mean() - 0.02


def test_camera_settings(bpy_scene, addon, tmp_path):
    """Orthographic with vertical sensor fit and lens shift, a portrait frame, 50 % resolution."""
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    data = camera.data
    data.type, data.ortho_scale, data.sensor_fit = "ORTHO", 1.8, "VERTICAL"
    data.shift_x, data.shift_y, data.clip_start, data.clip_end = 0.1, -0.05, 0.5, 50
    bpy_scene.render.resolution_x, bpy_scene.render.resolution_y = 80, 120
    bpy_scene.render.resolution_percentage = 50
    layers = render(bpy, bpy_scene, tmp_path / "ortho.exr")
    assert layers["Combined"].shape == (60, 40, 4)
    # Vertical fit: ortho_scale is the frame's height, and the shift unit too.
    height_m, width_m = 1.8, 1.8 * 40 / 60
    reference = sr.Camera(camera_matrix(camera), 40, 60, projection="orthographic", ortho_width=width_m,
                          shift_x=0.1 * height_m / max(width_m, height_m), shift_y=-0.05 * height_m / height_m,
                          clip_start=0.5, clip_end=50)
    expected = sr.render(reference_scene(addon, [obj]), reference)
    assert expected.rgba[..., 3].max() > 0.5
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR

    # Perspective, vertical fit, shift: the fitted sensor height spans the frame's height.
    data.type, data.lens, data.sensor_height, data.shift_x = "PERSP", 35, 24, 0.2
    layers = render(bpy, bpy_scene, tmp_path / "persp.exr")
    half_y = 12 / 35
    half_x = half_y * 40 / 60
    reference = sr.Camera(camera_matrix(camera), 40, 60, fov_x_deg=math.degrees(2 * math.atan(half_x)),
                          shift_x=0.2 * (2 * half_y) / (2 * half_y), shift_y=-0.05, clip_start=0.5, clip_end=50)
    expected = sr.render(reference_scene(addon, [obj]), reference)
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR


def test_render_border_renders_that_part_of_the_frame(bpy_scene, addon, tmp_path):
    import bpy
    add_cloud(bpy)
    add_camera(bpy, bpy_scene)
    full = render(bpy, bpy_scene, tmp_path / "full.exr")["Combined"]
    r = bpy_scene.render
    r.use_border, r.use_crop_to_border = True, False
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.2, 0.7, 0.3, 0.9
    bordered = render(bpy, bpy_scene, tmp_path / "border.exr")["Combined"]
    assert bordered.shape == full.shape
    # Blender's rounding: x 12..44, y (from the bottom) 14..43, i.e. rows 48-43=5 .. 48-14=34 from the top.
    x0, x1, top, bottom = int(0.2 * WIDTH), int(0.7 * WIDTH), HEIGHT - int(0.9 * HEIGHT), HEIGHT - int(0.3 * HEIGHT)
    inside = (slice(top, bottom), slice(x0, x1))
    assert full[inside][..., 3].max() > 0.5
    assert psnr(bordered[inside], full[inside]) >= MIN_PSNR
    outside = np.ones(full.shape[:2], bool)
    outside[inside] = False
    assert np.all(bordered[outside] == 0)


def test_depth_of_field_and_samples(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    camera.data.dof.use_dof, camera.data.dof.aperture_fstop, camera.data.dof.focus_distance = True, 0.5, 2.0
    bpy_scene.splatray.samples = 4
    layers = render(bpy, bpy_scene, tmp_path / "dof.exr")
    fov = math.degrees(2 * math.atan(18 / 50))
    reference = sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100,
                          aperture_radius=0.05 / (2 * 0.5), focus_distance=2.0)
    expected = sr.render(reference_scene(addon, [obj]), reference, spp=4)
    sharp = sr.render(reference_scene(addon, [obj]), reference.__class__(
        camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100), spp=4)
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR
    assert psnr(layers["Combined"], sharp.rgba) < 40  # the blur is really there


def test_opaque_film_shows_the_world_colour(bpy_scene, addon, tmp_path):
    import bpy
    add_cloud(bpy)
    add_camera(bpy, bpy_scene)
    transparent = render(bpy, bpy_scene, tmp_path / "transparent.exr")["Combined"]
    world = bpy.data.worlds.new("World")  # Blender 5 worlds always use nodes: a Background node
    background = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (0.1, 0.15, 0.2, 1)
    background.inputs["Strength"].default_value = 2.0
    bpy_scene.world = world
    bpy_scene.render.film_transparent = False
    opaque = render(bpy, bpy_scene, tmp_path / "opaque.exr")["Combined"]
    assert np.all(opaque[..., 3] == 1)
    expected = transparent[..., :3] + (1 - transparent[..., 3:]) * np.array([0.2, 0.3, 0.4], np.float32)
    np.testing.assert_allclose(opaque[..., :3], expected, atol=1e-5)


def test_three_frame_animation(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    poses = {1: ((0, 0, 0), 0.0), 2: ((0.3, 0, 0.1), 0.4), 3: ((-0.2, 0.2, 0), 0.9)}
    for frame, (location, angle) in poses.items():
        obj.location, obj.rotation_euler = location, (0, 0, angle)
        obj.keyframe_insert("location", frame=frame)
        obj.keyframe_insert("rotation_euler", frame=frame)
    bpy_scene.frame_start, bpy_scene.frame_end = 1, 3
    bpy_scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    fov = math.degrees(2 * math.atan(18 / 50))
    reference_camera = sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100)
    frames = []
    for frame in poses:
        bpy_scene.frame_set(frame)
        expected = sr.render(reference_scene(addon, [obj]), reference_camera)
        layers = read_exr_layers(tmp_path / f"anim_{frame:04d}.exr")
        assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR, frame
        frames.append(layers["Combined"])
    assert np.abs(frames[0] - frames[1]).max() > 0.1 and np.abs(frames[1] - frames[2]).max() > 0.1


def test_a_render_error_fails_the_render(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    add_camera(bpy, bpy_scene)
    obj.data.attributes.remove(obj.data.attributes["rotation"])
    bpy_scene.render.filepath = str(tmp_path / "broken.exr")
    with pytest.raises(RuntimeError, match="rotation"):
        bpy.ops.render.render(write_still=True)


def test_engine_settings_reach_the_engine(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    settings = bpy_scene.splatray
    settings.method, settings.alpha_min, settings.transmittance_min = "exact", 0.2, 0.3
    layers = render(bpy, bpy_scene, tmp_path / "settings.exr")
    fov = math.degrees(2 * math.atan(18 / 50))
    reference_camera = sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100)
    expected = sr.render(reference_scene(addon, [obj]), reference_camera, method="exact", alpha_min=0.2,
                         transmittance_min=0.3)
    default = sr.render(reference_scene(addon, [obj]), reference_camera)
    assert psnr(layers["Combined"], expected.rgba) >= MIN_PSNR
    assert psnr(layers["Combined"], default.rgba) < 40


class FakeEngine:
    """Stands in for the RenderEngine to watch progress and cancel (test_break is always False headless)."""

    camera_override = None

    def __init__(self, break_after: int) -> None:
        self.break_after, self.polls, self.progress, self.stats, self.results = break_after, 0, [], [], 0

    def test_break(self) -> bool:
        self.polls += 1
        return self.polls > self.break_after

    def update_progress(self, fraction):
        self.progress.append(fraction)

    def update_stats(self, stats, info):
        self.stats.append(info)

    def report(self, kind, message):
        raise AssertionError(message)

    def begin_result(self, *args):
        self.results += 1
        raise AssertionError("a cancelled render delivers no result")


def test_progress_is_reported_and_test_break_cancels(bpy_scene, addon):
    import bpy
    add_cloud(bpy)
    add_camera(bpy, bpy_scene)
    bpy_scene.render.resolution_x, bpy_scene.render.resolution_y = 256, 256  # several tiles
    depsgraph = bpy.context.evaluated_depsgraph_get()
    engine = FakeEngine(break_after=3)
    with pytest.raises(addon.engine.Cancelled):
        addon.engine.render_frame(engine, depsgraph)
    assert engine.results == 0
    assert 0 < len(engine.progress) < 64 and engine.progress == sorted(engine.progress) and engine.progress[-1] < 1
    assert any("Rendering" in s for s in engine.stats) and any("Gaussians" in s for s in engine.stats)


def test_a_mesh_in_front_hides_the_gaussians(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    without = render(bpy, bpy_scene, tmp_path / "without.exr")["Combined"]
    # A quad between the camera and the left half of the seal, with a red Principled material.
    vertices = np.array([(-1.0, -1.5, -1.0), (0.0, -1.5, -1.0), (0.0, -1.5, 1.5), (-1.0, -1.5, 1.5)], np.float32)
    mesh = bpy.data.meshes.new("quad")
    mesh.from_pydata(vertices.tolist(), [], [(0, 1, 2, 3)])
    material = bpy.data.materials.new("red")
    principled = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    principled.inputs["Base Color"].default_value = (0.8, 0.1, 0.1, 1)
    principled.inputs["Emission Color"].default_value = (1, 0.2, 0.2, 1)
    principled.inputs["Emission Strength"].default_value = 1.0
    mesh.materials.append(material)
    quad = bpy.data.objects.new("quad", mesh)
    bpy_scene.collection.objects.link(quad)
    layers = render(bpy, bpy_scene, tmp_path / "with.exr")
    combined = layers["Combined"]
    covered = np.abs(combined - without).max(-1) > 0.05
    assert 0.1 < covered.mean() < 0.9
    # The same scene built directly: the quad as two triangles with its material.
    scene = reference_scene(addon, [obj])
    red = scene.add_material(sr.Material(base_color=(0.8, 0.1, 0.1), emission=(1, 0.2, 0.2)))
    scene.add_mesh(vertices, [(0, 1, 2), (0, 2, 3)], normals=np.tile([0, -1, 0], (4, 1)), material_ids=[red, red])
    fov = math.degrees(2 * math.atan(18 / 50))
    expected = sr.render(scene, sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1,
                                          clip_end=100))
    assert psnr(combined, expected.rgba) >= MIN_PSNR


def test_lights_reach_the_engine(bpy_scene, addon, tmp_path):
    import bpy
    camera = add_camera(bpy, bpy_scene)
    vertices = np.array([(-2.0, 1.0, -1.5), (2.0, 1.0, -1.5), (2.0, 1.0, 2.0), (-2.0, 1.0, 2.0)], np.float32)
    mesh = bpy.data.meshes.new("wall")
    mesh.from_pydata(vertices.tolist(), [], [(0, 1, 2, 3)])
    bpy_scene.collection.objects.link(bpy.data.objects.new("wall", mesh))
    light = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", "POINT"))
    light.data.energy, light.data.shadow_soft_size = 200.0, 0.0
    light.location = (0.5, 0.0, 0.8)
    bpy_scene.collection.objects.link(light)
    bpy_scene.splatray.samples = 4
    lit = render(bpy, bpy_scene, tmp_path / "lit.exr")["Combined"]
    assert lit[..., :3].max() > 0.05
    scene = sr.Scene()
    material = scene.add_material(sr.Material())
    normal = np.cross(vertices[1] - vertices[0], vertices[2] - vertices[0])
    normal /= np.linalg.norm(normal)
    scene.add_mesh(vertices, [(0, 1, 2), (0, 2, 3)], normals=np.tile(normal, (4, 1)), material_ids=[material] * 2)
    scene.add_light(sr.Light.point((0.5, 0.0, 0.8), 200.0))
    fov = math.degrees(2 * math.atan(18 / 50))
    expected = sr.render(scene, sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1,
                                          clip_end=100), spp=4)
    assert psnr(lit, expected.rgba) >= MIN_PSNR
    light.data.energy = 50.0
    dimmer = render(bpy, bpy_scene, tmp_path / "dim.exr")["Combined"]
    np.testing.assert_allclose(dimmer[..., :3], lit[..., :3] / 4, atol=2e-3)


def equirect_image(path, width=256, height=128):
    """An environment image whose colour changes quickly with the direction (so a flat stand-in cannot pass)."""
    import OpenImageIO as oiio
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    pixels = np.zeros((height, width, 3), np.float32)
    pixels[..., 0] = 0.5 + 0.5 * np.sin(40 * u)[None, :]
    pixels[..., 1] = 0.5 + 0.5 * np.cos(30 * v)[:, None]
    pixels[..., 2] = 0.3
    output = oiio.ImageOutput.create(str(path))
    output.open(str(path), oiio.ImageSpec(width, height, 3, oiio.FLOAT))
    output.write_image(pixels)
    output.close()
    return path


def hdri_world(bpy, path, strength=1.5):
    world = bpy.data.worlds.new("HDRI")
    tree = world.node_tree
    background = next(n for n in tree.nodes if n.type == "BACKGROUND")
    texture = tree.nodes.new("ShaderNodeTexEnvironment")
    texture.image = bpy.data.images.load(str(path))
    tree.links.new(texture.outputs["Color"], background.inputs["Color"])
    background.inputs["Strength"].default_value = strength
    return world


def test_opaque_film_shows_an_environment_image(bpy_scene, addon, tmp_path):
    """Camera rays that escape see the HDRI itself (the engine's transparent_background=False), not its mean."""
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    hdri = equirect_image(tmp_path / "sky.exr")
    bpy_scene.world = hdri_world(bpy, hdri, strength=1.5)
    bpy_scene.render.film_transparent = False
    combined = render(bpy, bpy_scene, tmp_path / "hdri.exr")["Combined"]
    scene = reference_scene(addon, [obj])
    scene.world = sr.World(hdri=str(hdri), strength=1.5)
    fov = math.degrees(2 * math.atan(18 / 50))
    reference_camera = sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100)
    expected = sr.render(scene, reference_camera, transparent_background=False)
    assert np.all(combined[..., 3] == 1)
    assert psnr(combined, expected.rgba) >= MIN_PSNR
    # The background is the image, not a flat colour: it varies across the frame where nothing is in front.
    empty = sr.render(reference_scene(addon, [obj]), reference_camera).rgba[..., 3] < 1e-3
    assert empty.sum() > 200 and combined[empty][:, :3].std(0).max() > 0.1
    # Transparent film: the same world lights the scene, but the camera does not see it.
    bpy_scene.render.film_transparent = True
    transparent = render(bpy, bpy_scene, tmp_path / "transparent.exr")["Combined"]
    assert np.all(transparent[empty] == 0)


def add_quad(bpy, scene, vertices, name="quad", material=None):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in vertices], [], [(0, 1, 2, 3)])
    if material is not None:
        mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


# A quad behind the seal's lower half (the camera looks along +y): the seal is in front of part of it.
BACK_WALL = np.array([(-2.0, 1.0, -1.5), (2.0, 1.0, -1.5), (2.0, 1.0, 0.1), (-2.0, 1.0, 0.1)], np.float32)


def test_normal_pass(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    add_quad(bpy, bpy_scene, BACK_WALL, "wall")
    bpy_scene.view_layers[0].use_pass_normal = True
    layers = render(bpy, bpy_scene, tmp_path / "normal.exr")
    normal = layers["Normal"]
    assert normal.shape == (HEIGHT, WIDTH, 3)
    scene = reference_scene(addon, [obj])
    material = scene.add_material(sr.Material())
    face_normal = np.cross(BACK_WALL[1] - BACK_WALL[0], BACK_WALL[2] - BACK_WALL[0])
    face_normal /= np.linalg.norm(face_normal)
    scene.add_mesh(BACK_WALL, [(0, 1, 2), (0, 2, 3)], normals=np.tile(face_normal, (4, 1)), material_ids=[material] * 2)
    fov = math.degrees(2 * math.atan(18 / 50))
    expected = sr.render(scene, sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1,
                                          clip_end=100))
    np.testing.assert_allclose(normal, expected.normal, atol=1e-5)
    wall = np.linalg.norm(normal, axis=-1) > 0.99
    assert 0.1 < wall.mean() < 0.8  # the wall, where the seal does not hide it (an opaque splat ends the ray)
    np.testing.assert_allclose(normal[wall], np.broadcast_to(face_normal, normal[wall].shape), atol=1e-4)
    assert np.all(normal[:5] == 0)  # the top rows see no surface


def test_gaussian_and_mesh_masks(bpy_scene, addon, tmp_path):
    """Gaussian Mask: the Gaussians' alpha in front of the first surface; Mesh Mask: the surface coverage."""
    import bpy
    obj = add_cloud(bpy)
    camera = add_camera(bpy, bpy_scene)
    add_quad(bpy, bpy_scene, BACK_WALL, "wall")
    view_layer = bpy_scene.view_layers[0]
    view_layer.splatray.use_pass_gaussian_mask = view_layer.splatray.use_pass_mesh_mask = True
    view_layer.splatray.use_pass_alpha = True
    bpy_scene.render.film_transparent = False
    layers = render(bpy, bpy_scene, tmp_path / "masks.exr")
    gaussians, surfaces, alpha = layers["Gaussian Mask"][..., 0], layers["Mesh Mask"][..., 0], layers["Alpha"][..., 0]
    seal_only = reference_scene(addon, [obj])
    fov = math.degrees(2 * math.atan(18 / 50))
    reference_camera = sr.Camera(camera_matrix(camera), WIDTH, HEIGHT, fov_x_deg=fov, clip_start=0.1, clip_end=100)
    seal_alpha = sr.render(seal_only, reference_camera).rgba[..., 3]
    upper = slice(0, HEIGHT // 3)  # above the wall: the Gaussian mask is the seal's own alpha, no surface
    np.testing.assert_allclose(gaussians[upper], seal_alpha[upper], atol=1e-4)
    assert np.all(surfaces[upper] == 0)
    assert surfaces[-3:].min() == 1  # the wall covers the bottom rows
    assert gaussians.max() > 0.9 and (surfaces * (1 - gaussians)).max() > 0.9
    np.testing.assert_allclose(alpha, surfaces + (1 - surfaces) * gaussians, atol=1e-5)
    assert alpha.min() < 0.05  # an opaque film still gets the coverage, not 1 everywhere


def light_path_scene(bpy, bpy_scene):
    """A mirror behind the seal that shows a lit card behind the camera: the card is only seen by a glossy bounce
    (with no glossy bounce the last ray only gathers emission, and the card emits nothing)."""
    mirror = bpy.data.materials.new("mirror")
    bsdf = next(n for n in mirror.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Metallic"].default_value, bsdf.inputs["Roughness"].default_value = 1.0, 0.0
    add_quad(bpy, bpy_scene, [(-3.0, 1.0, -2.0), (3.0, 1.0, -2.0), (3.0, 1.0, 3.0), (-3.0, 1.0, 3.0)], "mirror",
             mirror)
    add_quad(bpy, bpy_scene, [(-4.0, -4.0, -3.0), (-4.0, -4.0, 4.0), (4.0, -4.0, 4.0), (4.0, -4.0, -3.0)], "card")
    light = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", "POINT"))
    light.data.energy = 300.0
    light.location = (0.5, -2.5, 1.5)
    bpy_scene.collection.objects.link(light)
    bpy_scene.render.film_transparent = False


def test_light_paths_sampling_and_method_reach_the_engine(bpy_scene, addon, tmp_path):
    import bpy
    obj = add_cloud(bpy)
    add_camera(bpy, bpy_scene)
    light_path_scene(bpy, bpy_scene)
    settings = bpy_scene.splatray
    default = render(bpy, bpy_scene, tmp_path / "default.exr")["Combined"]
    settings.glossy_bounces = 0  # the mirror no longer shows the card
    no_glossy = render(bpy, bpy_scene, tmp_path / "no_glossy.exr")["Combined"]
    assert psnr(no_glossy, default) < 35
    options = settings.engine_settings(film_transparent=False)
    assert options["glossy_bounces"] == 0 and options["transparent_background"] is False
    synced = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    camera = addon.sync.sync_camera(bpy_scene.camera, bpy_scene.render, addon.sync.frame_window(bpy_scene.render))
    expected = sr.render(synced.scene, camera, **options)
    assert psnr(no_glossy, expected.rgba) >= MIN_PSNR

    settings.glossy_bounces = 4
    settings.method, settings.samples = "stochastic", 16
    settings.use_adaptive_sampling, settings.adaptive_threshold, settings.adaptive_min_samples = True, 0.2, 8
    settings.max_bounces = 2
    stochastic = render(bpy, bpy_scene, tmp_path / "stochastic.exr")["Combined"]
    options = settings.engine_settings(film_transparent=False)
    assert options["method"] == "stochastic" and options["adaptive_threshold"] == pytest.approx(0.2)
    assert options["adaptive_min_samples"] == 8 and options["max_bounces"] == 2 and options["spp"] == 16
    synced = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get())
    expected = sr.render(synced.scene, camera, **options)
    assert expected.samples.min() < 16  # adaptive sampling stopped some pixels early
    assert psnr(stochastic, expected.rgba) >= MIN_PSNR
    assert psnr(stochastic, default) < 45  # a different image: the settings were not ignored


def test_render_settings_panels_show_every_setting(bpy_scene, addon):
    from types import SimpleNamespace
    import bpy
    ui = addon.ui
    context = SimpleNamespace(scene=bpy_scene, view_layer=bpy_scene.view_layers[0], engine="SPLATRAY")
    drawn = []
    for panel in (ui.SPLATRAY_PT_render, ui.SPLATRAY_PT_light_paths, ui.SPLATRAY_PT_denoising,
                  ui.SPLATRAY_PT_render_advanced, ui.SPLATRAY_PT_passes):
        assert panel.poll(context)
        panel.draw(SimpleNamespace(layout=LayoutRecorder(drawn)), context)
    shown = {name for data, name in drawn}
    settings = {p.identifier for p in bpy_scene.splatray.bl_rna.properties if p.identifier not in ("rna_type", "name")}
    assert settings <= shown, settings - shown
    assert {"film_transparent", "use_pass_normal", "use_pass_z", "use_pass_alpha", "use_pass_gaussian_mask",
            "use_pass_mesh_mask"} <= shown
    methods = {item.identifier for item in bpy_scene.splatray.bl_rna.properties["method"].enum_items}
    from splatray.render import METHODS
    assert methods == set(METHODS)


def test_mask_passes_from_the_engine_outputs(bpy_scene, addon, monkeypatch):
    """How the masks become passes, with the engine's outputs stood in for: registered when asked for, written
    as they are, and the Alpha of an opaque film made from them."""
    from types import SimpleNamespace
    engine = addon.engine
    view_layer = bpy_scene.view_layers[0]
    view_layer.splatray.use_pass_gaussian_mask = view_layer.splatray.use_pass_mesh_mask = True
    names = [p[0] for p in engine.extra_passes(view_layer)]
    assert "Gaussian Mask" in names and "Mesh Mask" in names
    view_layer.splatray.use_pass_gaussian_mask = False
    assert "Gaussian Mask" not in [p[0] for p in engine.extra_passes(view_layer)]
    rng = np.random.default_rng(0)
    h, w = 6, 8
    gaussian_alpha = rng.uniform(0, 1, (h, w)).astype(np.float32)
    surface_coverage = (rng.uniform(0, 1, (h, w)) > 0.5).astype(np.float32)
    rgba = np.ones((h, w, 4), np.float32)
    image = SimpleNamespace(rgba=rgba, depth=np.full((h, w), np.inf, np.float32), normal=np.zeros((h, w, 3)),
                            gaussian_alpha=gaussian_alpha, surface_coverage=surface_coverage)
    camera = sr.Camera(np.eye(4), w, h, fov_x_deg=40)
    opaque = engine.render_passes(camera, image, film_transparent=False)
    np.testing.assert_array_equal(opaque["Gaussian Mask"], gaussian_alpha)
    np.testing.assert_array_equal(opaque["Mesh Mask"], surface_coverage)
    np.testing.assert_allclose(opaque["Alpha"], surface_coverage + (1 - surface_coverage) * gaussian_alpha)
    assert opaque["Alpha"].min() < 0.5  # not the Combined's alpha, which is 1 with an opaque film
    transparent = engine.render_passes(camera, image, film_transparent=True)
    np.testing.assert_array_equal(transparent["Alpha"], rgba[..., 3])


FAR_CAMERA_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
import bpy
from addon_helpers import load_addon
load_addon().register()
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.engine = "SPLATRAY"
scene.render.resolution_x, scene.render.resolution_y = 16, 12
bpy.ops.splatray.import_splats(filepath={splat!r})
camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
scene.collection.objects.link(camera)
scene.camera = camera
camera.location = (0.0, -1e19, 0.0)
camera.rotation_euler = (1.5708, 0.0, 0.0)
try:
    bpy.ops.render.render()
except RuntimeError as error:
    print("REPORTED:", error)
camera.location = (0.0, -3.0, 0.0)
bpy.ops.render.render()
print("STILL RUNNING")
"""


def test_a_render_that_cannot_run_reports_why_and_leaves_blender_running(tmp_path):
    """A camera absurdly far away (beyond what Embree can trace): the render fails with the engine's reason and
    Blender renders the next frame. In a child process, so that an abort fails this test rather than pytest."""
    import subprocess
    import sys
    from pathlib import Path
    script = FAR_CAMERA_SCRIPT.format(tests=str(Path(__file__).parent), splat=str(SPLATS / "donut.ply"))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    reported = [line for line in done.stdout.splitlines() if line.startswith("REPORTED:")]
    assert len(reported) == 1 and "Splatray" in reported[0] and "camera" in reported[0].lower(), done.stdout[-2000:]
    assert "STILL RUNNING" in done.stdout
