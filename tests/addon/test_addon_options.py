"""The add-on's training options and pass toggles follow from their tables: TrainConfig's rows
(splatray.train.trainer.TRAIN_OPTIONS) make one set of properties for the Optimize panel and the operators, with
TrainConfig's defaults, and the trainer's command line; engine.PASSES makes the view-layer toggles, the Passes
panel and the passes delivered."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

from addon_helpers import LayoutRecorder
from splatray.train.cli import _config
from splatray.train.sweep import parse_train
from splatray.train.trainer import TRAIN_OPTIONS, TrainConfig


def rna_of(bpy):
    """The property definitions of the panel's settings and of the two operators that start a run."""
    return {"panel": bpy.types.Scene.bl_rna.properties["splatray_optimize"].fixed_type.properties,
            "optimize": bpy.ops.splatray.optimize.get_rna_type().properties,
            "import_photos": bpy.ops.splatray.import_photos.get_rna_type().properties}


def test_the_addons_defaults_and_ranges_are_train_configs(addon, bpy_scene):
    import bpy
    shown = addon.properties.TRAINING_SHOWN
    assert {"iterations", "max_minutes", "budget", "sh_degree", "patch_size", "threads"} <= set(shown)
    defaults = TrainConfig()
    for owner, rna in rna_of(bpy).items():
        for name in shown:
            entry, prop = TRAIN_OPTIONS[name], rna[name]
            field_default = getattr(defaults, entry.field)
            if owner == "import_photos" and name == "max_minutes":
                assert prop.default == 10.0  # photos: a time limit by default
                continue
            # None (no limit) is 0 in Blender, which TrainConfig reads as none
            assert prop.default * entry.scale == (0 if field_default is None else field_default), (owner, name)
            assert (prop.name, prop.description) == (entry.setting.label, entry.setting.description), name
            if entry.setting.minimum is not None:
                assert prop.hard_min == entry.setting.minimum, (owner, name)
            if entry.setting.maximum is not None:
                assert prop.hard_max == entry.setting.maximum, (owner, name)


def test_the_panel_shows_the_settings_and_hands_them_to_the_operator(addon, bpy_scene):
    """One set: what the panel draws is what it copies onto the operator, which has each of them."""
    import bpy
    settings = bpy_scene.splatray_optimize
    settings.iterations, settings.patch_size, settings.max_minutes, settings.budget = 123, 24, 1.5, 5000
    drawn = []
    layout = LayoutRecorder(drawn)
    operator = SimpleNamespace()
    layout.operator = lambda *args, **kwargs: operator
    context = SimpleNamespace(scene=bpy_scene)
    addon.ui.SPLATRAY_PT_optimize.draw(SimpleNamespace(layout=layout), context)
    shown = [name for data, name in drawn if data == settings]
    assert shown == list(settings.SHOWN) and set(addon.properties.TRAINING_SHOWN) < set(shown)
    assert vars(operator) == {name: getattr(settings, name) for name in shown}
    optimize_rna = rna_of(bpy)["optimize"]
    assert all(name in optimize_rna for name in shown)


def test_the_trainers_command_line_carries_the_options(addon, bpy_scene):
    """The child's command line, read by the train command itself, gives the TrainConfig the panel says."""
    import bpy
    settings = bpy_scene.splatray_optimize
    settings.iterations, settings.patch_size, settings.max_minutes = 123, 24, 1.5
    settings.budget, settings.sh_degree, settings.threads = 5000, 1, 2
    command = addon.operators.optimize.splatray_command("DATA", "OUT", settings.training_options(), resume=True)
    assert command[command.index("-m") + 1:][:4] == ["splatray", "train", "DATA", "--out"]
    args = parse_train(command[command.index("train"):])
    assert args.resume and args.progress == "json"
    config = _config(args)
    expected = dataclasses.replace(TrainConfig(iterations=123, patch_size=24, max_seconds=90.0, budget=5000,
                                               sh_degree=1, threads=2), lr_sh_dc=config.lr_sh_dc)
    assert config == expected
    settings.max_minutes = 0.0
    command = addon.operators.optimize.splatray_command("DATA", "OUT", settings.training_options())
    assert _config(parse_train(command[command.index("train"):])).max_seconds is None  # 0: no limit


def test_every_pass_has_its_toggle_its_checkbox_and_its_delivery(addon, bpy_scene):
    engine = addon.engine
    view_layer = bpy_scene.view_layers[0]
    assert [p.name for p in engine.PASSES][:2] == ["Combined", "Depth"]
    ours = {p.identifier for p in view_layer.splatray.bl_rna.properties} - {"rna_type", "name"}
    assert ours == {p.toggle for p in engine.PASSES if p.ours}
    drawn = []
    context = SimpleNamespace(view_layer=view_layer, engine="SPLATRAY")
    addon.ui.SPLATRAY_PT_passes.draw(SimpleNamespace(layout=LayoutRecorder(drawn)), context)
    assert [(data, name) for data, name in drawn] == [(engine.toggle_owner(view_layer, p), p.toggle)
                                                      for p in engine.PASSES]
    for p in engine.PASSES:
        setattr(engine.toggle_owner(view_layer, p), p.toggle, False)
    assert engine.pass_outputs(view_layer) == ("rgba",) and engine.extra_passes(view_layer) == []  # Combined alone
    for p in engine.PASSES[1:]:
        owner = engine.toggle_owner(view_layer, p)
        setattr(owner, p.toggle, True)
        assert p.output in engine.pass_outputs(view_layer), p.name
        extra = [row[0] for row in engine.extra_passes(view_layer)]
        assert (p.name in extra) == (p.name not in engine.RESULT_PASSES), p.name
        setattr(owner, p.toggle, False)
