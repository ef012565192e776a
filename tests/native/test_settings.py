"""The render settings are declared once (native/src/render/settings.h): the engine's struct, its validation and
splatray.RenderSettings agree on names, defaults and ranges, and the ranges are enforced (Blender's properties:
tests/addon/test_render_properties.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest

import splatray as sr
from splatray import _core
from splatray.settings import SETTINGS


PAIRS = {"alpha_min": "alpha_max", "alpha_max": "alpha_min", "volume_step_min": "volume_step_max",
         "volume_step_max": "volume_step_min"}  # each setting's partner in an ordered pair


def numeric_settings():
    return [s for s in SETTINGS.values() if not s.choices and s.type is not bool]


def test_python_fields_are_the_engines_with_its_defaults():
    native = _core.RenderSettings()
    fields = dataclasses.fields(sr.RenderSettings)
    assert [f.name for f in fields] == list(SETTINGS)
    assert len(fields) == len(_core.RENDER_SETTINGS) > 20
    python = sr.RenderSettings()
    for f in fields:
        engine_default = getattr(native, f.name)
        value = getattr(python, f.name)
        if SETTINGS[f.name].choices:
            assert value == engine_default.name, f.name
        else:
            assert type(value) is SETTINGS[f.name].type and value == pytest.approx(engine_default), f.name
    assert python.native().k == native.k and python.native().method == native.method


def test_enums_come_from_the_engine():
    assert sr.METHODS == tuple(_core.Method.__members__) == ("kbuffer", "exact", "stochastic", "volume")
    assert SETTINGS["sh_view"].choices == tuple(_core.ShView.__members__)
    with pytest.raises(ValueError, match="render: method 'raster' is not one of"):
        sr.RenderSettings(method="raster")


@pytest.mark.parametrize("setting", numeric_settings(), ids=lambda s: s.name)
def test_every_range_is_enforced_at_both_ends(setting):
    partner = PAIRS.get(setting.name)
    for bound, direction in ((setting.minimum, -1), (setting.maximum, 1)):
        if bound is None:
            continue
        ordered = {partner: bound} if partner else {}  # the pair's other end there too, so that the bound is valid
        assert getattr(sr.RenderSettings(**ordered, **{setting.name: bound}), setting.name) == bound
        outside = bound + direction * (1 if setting.type is int else max(1e-3 * abs(bound), 1e-9))
        with pytest.raises(ValueError, match=f"render: {setting.name}"):
            sr.RenderSettings(**ordered, **{setting.name: outside})
    if setting.type is float:
        with pytest.raises(ValueError, match=f"render: {setting.name} must be in"):
            sr.RenderSettings(**{setting.name: math.nan})


def test_pairs_are_ordered_and_kinds_checked():
    with pytest.raises(ValueError, match="need alpha_min <= alpha_max"):
        sr.RenderSettings(alpha_min=0.5, alpha_max=0.4)
    with pytest.raises(ValueError, match="need volume_step_min <= volume_step_max"):
        sr.RenderSettings(volume_step_min=0.3, volume_step_max=0.2)
    with pytest.raises(ValueError, match="render: seed = -1 is not a valid int"):
        sr.RenderSettings(seed=-1)
    with pytest.raises(ValueError, match="render: k = 'many' is not a valid int"):
        sr.RenderSettings(k="many")


def test_the_engine_validates_what_it_is_given_directly():
    """render_tiles validates the native struct too, for callers that bypass splatray.RenderSettings."""
    native = _core.RenderSettings()
    native.k = 0
    with pytest.raises(ValueError, match=r"k must be in \[1, 4096\], got 0"):
        _core.validate_settings(native)


def test_light_kinds_come_from_the_engine():
    assert tuple(_core.LightKind.__members__) == ("point", "spot", "sun", "area")
    with pytest.raises(ValueError, match="kind 'laser' is not one of point, spot, sun, area"):
        sr.Scene().add_light(sr.Light("laser"))
