"""splatray.RenderSettings, derived from the engine's one table of render settings (RENDER_SETTINGS in
native/src/render/settings.h): names, types, defaults, ranges, labels and descriptions all come from there."""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import NamedTuple

from . import _core


class Setting(NamedTuple):
    """One row of the engine's settings table, as Python sees it."""

    name: str
    default: object           # int, float, bool, or for an enum the member's name
    minimum: float | None     # inclusive; None where unbounded or an enum
    maximum: float | None
    label: str
    description: str
    type: type                # int, float, bool or str
    choices: tuple[str, ...]  # the enum's member names, else ()
    native_enum: type | None  # the engine's enum, for the choices


def _setting(name, default, minimum, maximum, label, description) -> Setting:
    if isinstance(default, enum.Enum):
        enum_type = type(default)
        return Setting(name, default.name, None, None, label, description, str, tuple(enum_type.__members__),
                       enum_type)
    bound = lambda x: None if math.isinf(x) else type(default)(x)  # noqa: E731
    return Setting(name, default, bound(minimum), bound(maximum), label, description, type(default), (), None)


SETTINGS: dict[str, Setting] = {row[0]: _setting(*row) for row in _core.RENDER_SETTINGS}
METHODS = SETTINGS["method"].choices
SH_VIEWS = SETTINGS["sh_view"].choices


def _validate(self) -> None:
    self.native()


def _native(self) -> _core.RenderSettings:
    """The engine's settings; raises ValueError ("render: ...") for a value outside its range or of a wrong kind."""
    native = _core.RenderSettings()
    for setting in SETTINGS.values():
        value = getattr(self, setting.name)
        if setting.native_enum is not None:
            if value not in setting.choices:
                raise ValueError(f"render: {setting.name} '{value}' is not one of {setting.choices}")
            value = setting.native_enum.__members__[value]
        try:
            setattr(native, setting.name, value)
        except TypeError as error:  # a negative seed, a string for a number, ...
            raise ValueError(f"render: {setting.name} = {value!r} is not a valid {setting.type.__name__}") from error
    try:
        _core.validate_settings(native)
    except ValueError as error:
        raise ValueError(f"render: {error}") from None
    return native


RenderSettings = dataclasses.make_dataclass(
    "RenderSettings",
    [(s.name, s.type, dataclasses.field(default=s.default, metadata={"setting": s})) for s in SETTINGS.values()],
    frozen=True,
    namespace={"__post_init__": _validate, "native": _native, "__module__": __name__,
               "__doc__": "Every knob of a render, validated on construction; the defaults are 3DGS-compatible. "
                          "Fields, defaults and ranges: SETTINGS (docs/rendering_model.md)."})
