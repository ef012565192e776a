"""Fixtures for the add-on tests: Blender as the bpy module, the add-on loaded from this checkout.

The tests are skipped when bpy is missing (pip install bpy==5.0.1).
"""

from __future__ import annotations

import sys

import pytest

pytest.importorskip("bpy", reason="the add-on tests need Blender as a module (pip install bpy==5.0.1)")

from addon_helpers import PACKAGE, load_addon  # noqa: E402


@pytest.fixture(scope="session")
def addon():
    import bpy
    package = load_addon()
    package.register()
    yield sys.modules[f"{PACKAGE}.addon"]
    package.unregister()


@pytest.fixture
def bpy_scene(addon):
    """An empty scene rendered by SPLATRAY, view transform Standard and no denoising (pixel values untouched)."""
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "SPLATRAY"
    scene.view_settings.view_transform = "Standard"
    scene.splatray.use_denoising = False
    scene.render.film_transparent = True
    scene.render.resolution_percentage = 100
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.exr_codec = "ZIP"
    addon.sync.CLOUDS.clear()
    return scene
