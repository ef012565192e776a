"""The viewport's camera (from a region's view and window matrices) and its progressive render.

Drawing needs a window (the gpu module raises in background mode), so the parts before drawing are tested."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

import splatray as sr
Scene = sr.Scene

from addon_helpers import SPLATS


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_view_camera_matches_the_scene_camera(bpy_scene, addon, kind):
    """A camera view's window matrix is the camera's projection: both paths must give the same rays."""
    import bpy
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    bpy_scene.collection.objects.link(camera)
    camera.location, camera.rotation_euler = (1, -3, 2), (1.1, 0.1, 0.3)
    camera.data.type, camera.data.shift_x, camera.data.shift_y = kind, 0.15, -0.1
    bpy.context.view_layer.update()
    width, height = 40, 30
    projection = camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=width, y=height)
    region = SimpleNamespace(window_matrix=projection, view_matrix=camera.matrix_world.inverted(),
                             is_perspective=kind == "PERSP")
    from_view = addon.viewport.view_camera(region, width, height, camera.data.clip_start, camera.data.clip_end)
    bpy_scene.render.resolution_x, bpy_scene.render.resolution_y = width, height
    window = addon.sync.frame_window(bpy_scene.render)
    from_camera = addon.sync.sync_camera(camera, bpy_scene.render, window)
    for a, b in zip(from_view.pixel_rays(), from_camera.pixel_rays()):
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_progressive_render_ends_at_full_resolution(addon):
    cloud = sr.load(SPLATS / "donut.ply")
    scene = Scene()
    scene.add_cloud(cloud)
    scene.world = sr.World(color=(0.1, 0.2, 0.3))
    camera = sr.Camera.framing(cloud.means, 64, 48)
    job = addon.viewport.ProgressiveRender(scene, camera, {"spp": 1, "transparent_background": False})
    deadline = time.time() + 60
    while not job.done and time.time() < deadline:
        time.sleep(0.01)
    assert job.error is None and job.done
    rgba, level = job.latest
    assert level == 1 and rgba.shape == (48, 64, 4) and np.all(rgba[..., 3] == 1)
    expected = sr.render(scene, camera).rgba[::-1]
    np.testing.assert_allclose(rgba[..., :3], expected[..., :3] + (1 - expected[..., 3:]) * [0.1, 0.2, 0.3],
                               atol=1e-5)


def test_progressive_render_stops_when_asked(addon):
    """Stopped once its first level is drawn, the job ends before the full resolution, with that level's image."""
    cloud = sr.load(SPLATS / "seal.splat")
    scene = Scene()
    scene.add_cloud(cloud)
    camera = sr.Camera.framing(cloud.means, 1024, 1024)
    job = addon.viewport.ProgressiveRender(scene, camera, {"spp": 4})
    deadline = time.time() + 60
    while job.latest is None and not job.done and time.time() < deadline:
        time.sleep(0.001)
    job.stop()
    assert job.done and job.error is None
    assert job.latest is not None, "no level was finished"
    rgba, level = job.latest
    assert level > 1  # stopped before the full-resolution level
    expected = sr.render(scene, camera.with_resolution(1024 // level, 1024 // level), spp=4).rgba[::-1]
    np.testing.assert_allclose(rgba, expected, atol=1e-6)
