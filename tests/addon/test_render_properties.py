"""Blender's render-setting properties follow from the engine's table (splatray.settings.SETTINGS) through the
add-on's explicit maps: names, labels, defaults and ranges agree, and the defaults render as the engine's."""

from __future__ import annotations

import pytest

import splatray as sr
from splatray.settings import SETTINGS


def rna_properties(bpy):
    return bpy.types.Scene.bl_rna.properties["splatray"].fixed_type.properties


def test_every_shown_setting_is_a_property_with_the_tables_values(addon, bpy_scene):
    import bpy
    properties = addon.properties
    rna = rna_properties(bpy)
    shown = [name for name in SETTINGS if name not in properties.NOT_SHOWN]
    assert set(properties.NOT_SHOWN) <= set(SETTINGS) and set(properties.RENAMED) <= set(SETTINGS)
    assert len(shown) == len(SETTINGS) - len(properties.NOT_SHOWN) > 20
    for name in shown:
        setting, prop = SETTINGS[name], rna[properties.RENAMED.get(name, name)]
        assert (prop.name, prop.description) == (setting.label, setting.description), name
        default = properties.DISPLAY.get(name, {}).get("default", setting.default)
        if setting.choices:
            assert [item.identifier for item in prop.enum_items] == list(setting.choices), name
            assert prop.default == default, name
            continue
        assert prop.default == pytest.approx(default), name
        if setting.type is bool:
            continue
        assert prop.hard_min == pytest.approx(setting.minimum), name
        maximum = setting.maximum if setting.maximum is not None else properties.BLENDER_INT_MAX
        if setting.type is int:
            maximum = min(maximum, properties.BLENDER_INT_MAX)
        if setting.maximum is not None or setting.type is int:
            assert prop.hard_max == pytest.approx(maximum), name
    # The one Blender-only default is a threshold the toggle (off) does not pass on.
    assert set(k for k, v in properties.DISPLAY.items() if "default" in v) == {"adaptive_threshold"}


def test_default_properties_render_with_the_engines_defaults(addon, bpy_scene):
    options = bpy_scene.splatray.engine_settings()
    assert sr.RenderSettings(**options) == sr.RenderSettings()
    assert bpy_scene.splatray.engine_settings(preview=True)["spp"] == bpy_scene.splatray.preview_samples


def test_a_changed_property_reaches_the_engine_under_its_rename(addon, bpy_scene):
    bpy_scene.splatray.samples = 7
    bpy_scene.splatray.volume_beta = 123.0
    bpy_scene.splatray.method = "volume"
    settings = sr.RenderSettings(**bpy_scene.splatray.engine_settings())
    assert (settings.spp, settings.volume_beta, settings.method) == (7, 123.0, "volume")
