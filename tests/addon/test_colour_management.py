"""F12 of splat-only scenes through the add-on (Standard view, 8-bit PNG) shows the composite the splats were trained
to show, against the independent reference (tests/native/reference.py); the AgX warning and its operator; the
colour space of a cloud; the denoiser leaves splat-only renders untouched."""

from __future__ import annotations

import math
import sys

import numpy as np
import OpenImageIO as oiio
import pytest

import splatray as sr

from addon_helpers import PROJECT, SPLATS, LayoutRecorder, psnr

sys.path.insert(0, str(PROJECT / "tests" / "native"))
from reference import render_reference  # noqa: E402

DISPLAY_DB = 45.0
WIDTH, HEIGHT = 24, 18  # the reference is brute force
LENS = 50.0


def read_straight(path) -> np.ndarray:
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)  # as stored, colour not multiplied by alpha
    image = oiio.ImageInput.open(str(path), config)
    try:
        return image.read_image(oiio.FLOAT)
    finally:
        image.close()


def framed_scene(bpy, scene, name):
    """The cloud imported and a camera framing it; returns (object, sr.Camera of the same view)."""
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / name)) == {"FINISHED"}
    obj = bpy.context.active_object
    fov = math.degrees(2 * math.atan(18 / LENS))
    positions = obj.data.attributes["position"].data  # a mesh cloud's or a native splat cloud's
    cloud_means = np.empty(len(positions) * 3, np.float32)
    positions.foreach_get("vector", cloud_means)
    cloud_means = cloud_means.reshape(-1, 3).astype(np.float64)
    view = sr.Camera.framing(cloud_means, WIDTH, HEIGHT, fov, view_direction=(0.3, 1.0, -0.4), up=(0, 0, 1))
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.data.lens = LENS
    scene.collection.objects.link(camera)
    scene.camera = camera
    from mathutils import Matrix
    camera.matrix_world = Matrix(view.matrix.tolist())
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    return obj, sr.Camera(view.matrix, WIDTH, HEIGHT, fov_x_deg=fov, clip_start=camera.data.clip_start,
                          clip_end=camera.data.clip_end)


@pytest.mark.parametrize("name", ["seal.splat", "donut.ply", "guitar.compressed.ply"])
def test_f12_standard_view_shows_the_trained_composite(bpy_scene, addon, tmp_path, name):
    import bpy
    obj, camera = framed_scene(bpy, bpy_scene, name)
    bpy_scene.render.image_settings.media_type = "IMAGE"
    bpy_scene.render.image_settings.file_format = "PNG"
    bpy_scene.render.image_settings.color_mode = "RGBA"
    bpy_scene.render.image_settings.color_depth = "8"
    bpy_scene.render.filepath = str(tmp_path / "frame.png")
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    png = read_straight(tmp_path / "frame.png")
    composite = render_reference(addon.gaussian_object.read_cloud(obj.data), camera, color_space="linear").rgba
    assert composite[..., 3].mean() > 0.05 and (composite[..., 3] > 0.9).any(), f"{name}: the view must show it"
    db = psnr(png[..., :3] * png[..., 3:], np.clip(composite[..., :3], 0, 1))
    print(f"{name}: F12 PNG over black vs the exact composite {db:.2f} dB")
    assert db >= DISPLAY_DB, f"{name}: F12 over black vs the exact composite {db:.2f} dB, need {DISPLAY_DB}"


def test_a_linear_cloud_renders_its_composite_as_light(bpy_scene, addon, tmp_path):
    import bpy
    obj, camera = framed_scene(bpy, bpy_scene, "donut.ply")
    obj.data.splatray.color_space = "linear"
    bpy_scene.render.filepath = str(tmp_path / "frame.exr")
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    from addon_helpers import read_exr_layers
    combined = read_exr_layers(tmp_path / "frame.exr")["Combined"]
    expected = sr.Scene()
    expected.add_cloud(addon.gaussian_object.read_cloud(obj.data), color_space="linear")
    assert psnr(combined, sr.render(expected, camera).rgba) >= 60


def test_agx_warning_and_the_switch_to_standard(bpy_scene, addon):
    import bpy
    colour = addon.operators.colour
    bpy_scene.view_settings.view_transform = "AgX"
    assert colour.view_transform_warning(bpy_scene) is None  # no splats: nothing to say
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "seal.splat")) == {"FINISHED"}
    assert "AgX" in colour.view_transform_warning(bpy_scene)
    operators = []

    class Recorder(LayoutRecorder):
        def _child(self, *_args, **_kwargs):
            return Recorder(self.drawn)

        column = row = box = split = _child

        def operator(self, idname, **_kwargs):
            operators.append(idname)

    colour.draw_view_transform_warning(Recorder(), bpy_scene)
    assert operators == ["splatray.use_standard_view"]
    assert bpy.ops.splatray.use_standard_view() == {"FINISHED"}
    assert bpy_scene.view_settings.view_transform == "Standard"
    assert colour.view_transform_warning(bpy_scene) is None


def test_denoising_leaves_a_splat_only_render_untouched(bpy_scene, addon, tmp_path):
    import bpy
    from addon_helpers import read_exr_layers
    framed_scene(bpy, bpy_scene, "seal.splat")
    bpy_scene.splatray.samples = 4
    frames = {}
    for use in (True, False):
        bpy_scene.splatray.use_denoising = use
        bpy_scene.render.filepath = str(tmp_path / f"frame_{use}.exr")
        assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
        frames[use] = read_exr_layers(tmp_path / f"frame_{use}.exr")["Combined"]
    assert psnr(frames[True], frames[False]) >= DISPLAY_DB
