"""Helpers shared by the add-on tests (a module of its own: two conftest.py files cannot be imported by name)."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np

PROJECT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("SPLATRAY_DATA", PROJECT / "tests" / "data"))
SPLATS = DATA / "splats"
PACKAGE = "splatray_addon"


def load_addon(root: Path = PROJECT, name: str = PACKAGE):
    """Imports the add-on at `root` (its __init__.py re-exports addon.register) as package `name`."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, root / "__init__.py", submodule_search_locations=[str(root)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def read_exr_layers(path) -> dict:
    """{pass name: (H,W,C) float32, rows top-down} of a multilayer EXR written by Blender."""
    import OpenImageIO as oiio
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    layers, index = {}, 0
    try:
        while image.seek_subimage(index, 0):
            spec = image.spec()
            name = spec.channelnames[0].split(".")[-2]
            layers[name] = image.read_image(oiio.FLOAT).reshape(spec.height, spec.width, -1)
            index += 1
    finally:
        image.close()
    return layers


def psnr(a, b, peak: float = 1.0) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(peak ** 2 / mse)


class LayoutRecorder:
    """Stands in for a panel's layout: records every property drawn."""

    def __init__(self, drawn=None):
        self.drawn = drawn if drawn is not None else []
        self.use_property_split = self.use_property_decorate = self.active = self.enabled = True

    def prop(self, data, name, **_kwargs):
        self.drawn.append((data, name))

    def _child(self, *_args, **_kwargs):
        return LayoutRecorder(self.drawn)

    column = row = box = split = _child

    def label(self, **_kwargs):
        pass

    def operator(self, *_args, **_kwargs):
        from types import SimpleNamespace
        return SimpleNamespace()  # the operator's properties, which a panel may set


def add_camera(bpy, scene, location=(0.0, -3.2, 0.7), target=(0.0, 0.0, 0.1), size=None):
    """A Blender camera at `location` looking at `target` (its up toward +Z), made the scene's camera; `size`,
    if given, is the render's (width, height)."""
    from mathutils import Vector
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    camera.location = location
    camera.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    if size is not None:
        scene.render.resolution_x, scene.render.resolution_y = size
    return camera


def framing_camera(bpy, scene, points, width: int, height: int, view_direction=(0.3, 1.0, -0.4), up=(0, 0, 1)):
    """A Blender camera that sees `points` (world space) as splatray.Camera.framing frames them, and that
    splatray.Camera (the reference renders' camera; clip range Blender's default)."""
    import math

    import splatray as sr
    framed = sr.Camera.framing(points, width, height, fov_x_deg=40.0, view_direction=view_direction, up=up)
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    camera.data.sensor_fit = "HORIZONTAL"
    camera.data.lens = camera.data.sensor_width / 2 / math.tan(math.radians(40.0) / 2)
    camera.data.clip_start, camera.data.clip_end = 0.01, 1e5
    from mathutils import Matrix
    camera.matrix_world = Matrix(framed.matrix.tolist())
    scene.render.resolution_x, scene.render.resolution_y = width, height
    bpy.context.view_layer.update()
    matrix = np.array(camera.matrix_world, dtype=np.float64)
    return camera, sr.Camera(matrix, width, height, fov_x_deg=40.0, clip_start=0.01, clip_end=1e5)


def render_layers(bpy, scene, path) -> dict:
    """F12 of `scene` written to `path` (a multilayer EXR), read back."""
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_exr_layers(path)


def synced(addon, scene):
    """(the add-on's SceneSync result, splatray.Camera) of `scene` as F12 syncs them: the evaluated depsgraph of
    its current frame, its camera and frame window."""
    import bpy
    depsgraph = bpy.context.evaluated_depsgraph_get()
    result = addon.sync.SceneSync().sync(depsgraph)
    camera = addon.sync.sync_camera(scene.camera.evaluated_get(depsgraph), scene.render,
                                    addon.sync.frame_window(scene.render))
    return result, camera


def engine_render(addon, scene, **overrides):
    """splatray.render of `scene` as the add-on syncs it, with its render options (their seed included) and
    `overrides` applied to them: what F12 renders before denoising."""
    import splatray as sr
    result, camera = synced(addon, scene)
    options = scene.splatray.engine_settings(film_transparent=scene.render.film_transparent)
    options.update(overrides)
    return sr.render(result.scene, camera, **options)
