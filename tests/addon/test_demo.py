"""F12 on the demo scene (demo_files/build_demo.py: the seal on a floor, a mirror, a glass sphere, a sun and an
area light) through the engine as installed in Blender, at a small resolution."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import splatray as sr

from addon_helpers import PROJECT, SPLATS, psnr, read_exr_layers

BUILD = PROJECT / "demo_files" / "build_demo.py"
WORLD = np.array([0.35, 0.42, 0.55], np.float32)  # the demo world's colour (strength 1)


@pytest.fixture(scope="module")
def demo_blend(tmp_path_factory):
    if not BUILD.is_file():
        pytest.skip("demo_files/build_demo.py is missing")
    out = tmp_path_factory.mktemp("demo") / "demo.blend"
    environment = dict(os.environ, SPLATRAY_ADDON=str(PROJECT))
    run = subprocess.run([sys.executable, str(BUILD), str(SPLATS / "seal.splat"), str(out)], cwd=PROJECT,
                         env=environment, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return out


def test_f12_renders_the_demo_scene(addon, demo_blend, tmp_path):
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(demo_blend))
    scene = bpy.context.scene
    assert scene.render.engine == "SPLATRAY" and not scene.render.film_transparent
    scene.render.resolution_percentage = 12  # 96 x 54
    scene.splatray.samples = 2
    scene.splatray.use_denoising = False  # compared with the engine's image as it is
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    scene.render.image_settings.color_depth = "32"
    scene.view_layers[0].use_pass_z = True
    scene.render.filepath = str(tmp_path / "demo.exr")
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    layers = read_exr_layers(tmp_path / "demo.exr")
    combined = layers["Combined"]
    assert combined.shape == (54, 96, 4) and np.isfinite(combined).all()
    assert np.all(combined[..., 3] == 1)  # an opaque film: the world everywhere behind

    # What F12 rendered is the engine's image of the synced scene.
    depsgraph = bpy.context.evaluated_depsgraph_get()
    synced = addon.sync.SceneSync().sync(depsgraph)
    assert synced.stats["gaussian_objects"] == 1 and synced.stats["meshes"] == 3 and synced.stats["lights"] == 2
    assert synced.scene.gaussian_count == len(sr.load(SPLATS / "seal.splat"))
    camera = addon.sync.sync_camera(scene.camera.evaluated_get(depsgraph), scene.render,
                                    addon.sync.frame_window(scene.render))
    options = scene.splatray.engine_settings(film_transparent=False)
    expected = sr.render(synced.scene, camera, **options)  # the options carry the scene's seed
    assert psnr(combined, expected.rgba) >= 45
    # The pieces are there: sky of the world's colour where nothing is hit, the floor and the seal in front.
    depth = layers["Depth"][..., 0]
    sky = depth >= 1e9
    assert 0.02 < sky.mean() < 0.6
    np.testing.assert_allclose(np.median(combined[sky][:, :3], axis=0), WORLD, atol=0.02)
    assert (depth < 20).mean() > 0.4 and combined[..., :3].std() > 0.05
