"""splatray.RenderSettings, derived from the engine's one table of render settings (RENDER_SETTINGS in
native/src/render/settings.h): names, types, defaults, ranges, labels and descriptions all come from there.

The same rows describe other tables of options declared in Python: a dataclass whose fields are declared with
`option()` (TrainConfig) is one through `options_of()`. From rows, `add_arguments` makes the command-line flags and
`command_line` the arguments that set given values; the add-on makes its properties from them (addon/properties.py)."""

from __future__ import annotations

import argparse
import dataclasses
import enum
import math
import typing
from typing import Iterable, Mapping, NamedTuple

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
    size: int = 1             # values it holds (a colour: 3)
    aliases: tuple[str, ...] = ()  # older names of its command-line flag, still accepted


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


# --- tables of options declared in Python --------------------------------------------------------------------


class Option(NamedTuple):
    """A dataclass field declared with option(): the Setting it is presented as, and how it maps to the field."""

    setting: Setting  # as presented: its name is the command-line flag's (--name) and the Blender property's
    field: str        # the field it sets (the setting's name, unless it is presented in another unit)
    scale: float      # the field's value is the presented one times this (minutes presented, seconds stored)
    shown: bool       # the Blender add-on offers it

    def field_value(self, value):
        return value if value is None or self.scale == 1 else value * self.scale


def option(default, label: str, description: str, minimum: float | None = None, maximum: float | None = None, *,
           choices: tuple[str, ...] = (), aliases: tuple[str, ...] = (), shown: bool = False,
           name: str | None = None, scale: float = 1) -> dataclasses.Field:
    """A dataclass field that is a row of its class's table of options (options_of): a label and a description,
    an inclusive range, choices; the older names its flag keeps (aliases); whether the add-on shows it; and, for a
    field presented in another unit, the presented name and the scale (field = presented * scale)."""
    return dataclasses.field(default=default, metadata={"option": dict(
        label=label, description=description, minimum=minimum, maximum=maximum, choices=tuple(choices),
        aliases=tuple(aliases), shown=shown, name=name, scale=scale)})


def _value_type(hint) -> tuple[type, int]:
    """(type, size) of a field's annotation: int, float | None (float, 1), tuple[float, float, float] (float, 3)."""
    arguments = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is tuple:
        return arguments[0], len(arguments)
    if arguments:  # an optional value
        return arguments[0], 1
    return hint, 1


def options_of(cls) -> dict[str, Option]:
    """The options of a dataclass declared with option(), by presented name, in the order of its fields; a field
    declared otherwise is not an option."""
    hints = typing.get_type_hints(cls)
    options = {}
    for f in dataclasses.fields(cls):
        meta = f.metadata.get("option")
        if meta is None:
            continue
        kind, size = _value_type(hints[f.name])
        name, scale = meta["name"] or f.name, meta["scale"]
        default = f.default if f.default is None or scale == 1 else f.default / scale
        setting = Setting(name, default, meta["minimum"], meta["maximum"], meta["label"], meta["description"],
                          kind, meta["choices"], None, size, meta["aliases"])
        options[name] = Option(setting, f.name, scale, meta["shown"])
    return options


def field_values(options: Mapping[str, Option], values: Mapping[str, object]) -> dict:
    """The dataclass's keyword arguments for presented values {name: value}."""
    return {options[name].field: options[name].field_value(value) for name, value in values.items()}


# --- command lines ---------------------------------------------------------------------------------------------


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_arguments(parser, settings: Iterable[Setting]) -> None:
    """One flag per setting (--name, and --alias for each older name): its type, choices, number of values and a
    help of its description and default. A flag not given leaves its name unset in the parsed arguments
    (argparse.SUPPRESS: given_values), so that the defaults are the table's own."""
    for s in settings:
        shown = lambda value: f"{value:.6g}" if isinstance(value, float) else str(value)  # noqa: E731 (float32s)
        default = "none" if s.default is None else " ".join(map(shown, s.default if s.size > 1 else [s.default]))
        text = f"{s.description} (default {default})".replace("%", "%%")
        options = dict(dest=s.name, default=argparse.SUPPRESS, help=text)
        if s.type is bool:
            options["action"] = argparse.BooleanOptionalAction
        else:
            options.update(type=s.type, choices=s.choices or None, nargs=s.size if s.size > 1 else None)
            if not s.choices:
                metavar = "N" if s.type is int else "X"
                options["metavar"] = (metavar,) * s.size if s.size > 1 else metavar
        parser.add_argument(flag(s.name), *map(flag, s.aliases), **options)


def given_values(args, settings: Iterable[Setting]) -> dict:
    """{name: value} of the settings whose flags the command line gave."""
    return {s.name: getattr(args, s.name) for s in settings if hasattr(args, s.name)}


def command_line(settings: Mapping[str, Setting], values: Mapping[str, object]) -> list[str]:
    """The arguments that set `values` ({name: value}; None left out): add_arguments' flags read backwards."""
    arguments = []
    for name, value in values.items():
        if value is None:
            continue
        if settings[name].type is bool:
            arguments.append(flag(name) if value else "--no-" + flag(name)[2:])
        else:
            arguments += [flag(name), *map(str, value if settings[name].size > 1 else [value])]
    return arguments
