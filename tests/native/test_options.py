"""Options declared once: the train command's flags come from TrainConfig's rows (TRAIN_OPTIONS), the render
command's from the engine's settings table (SETTINGS). Their defaults are the tables', every row reaches the
value it names, the older spellings still work, and the command line the add-on builds reads back as it was."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest

import splatray as sr
from splatray.cli import main
from splatray.imageio import read_image
from splatray.settings import SETTINGS, add_arguments, command_line, given_values
from splatray.train.cli import _config, training_arguments
from splatray.train.sweep import parse_train
from splatray.train.trainer import SH_DC_RATES, TRAIN_OPTIONS, TrainConfig


def train_config(*flags: str) -> TrainConfig:
    return _config(parse_train(["train", "DATA", "--out", "OUT", *flags]))


def other_value(s):
    """A value of the setting `s` that is not its default and that its table accepts."""
    if s.type is bool:
        return not s.default
    if s.choices:
        return next(choice for choice in s.choices if choice != s.default)
    if s.size > 1:
        return tuple(0.25 * (i + 1) for i in range(s.size))
    if s.default is None:
        return s.type(2)
    if s.maximum is not None:  # within the range: one below the top (sh_degree 2), half of it (weights)
        return s.type(s.maximum - 1) if s.type is int else s.type(s.maximum / 2)
    return s.default + 3 if s.type is int else s.default * 1.5 + 1.5


def test_the_train_commands_defaults_are_train_configs():
    """No flag given: TrainConfig's defaults, every one (the colours' rate recorded as the method's own)."""
    config = train_config()
    assert config.lr_sh_dc == SH_DC_RATES[config.method]
    assert dataclasses.replace(config, lr_sh_dc=None) == TrainConfig()
    assert train_config("--method", "volume").lr_sh_dc == SH_DC_RATES["volume"]


def test_every_train_config_field_is_a_flag_that_sets_it():
    fields = {f.name for f in dataclasses.fields(TrainConfig)} - {"render"}  # render: RenderSettings overrides
    assert {entry.field for entry in TRAIN_OPTIONS.values()} == fields
    for name, entry in TRAIN_OPTIONS.items():
        value = other_value(entry.setting)
        config = train_config(*training_arguments({name: value}))
        expected = value * entry.scale if entry.scale != 1 else value
        assert getattr(config, entry.field) == pytest.approx(expected), name
        assert getattr(config, entry.field) != getattr(TrainConfig(), entry.field), name


def test_todays_spellings_still_work():
    assert train_config("--patch", "24").patch_size == train_config("--patch-size", "24").patch_size == 24
    assert train_config("--checkpoint-every", "7").checkpoint_interval == 7
    assert train_config("--max-minutes", "1.5").max_seconds == 90.0  # minutes on the command line, seconds kept
    assert train_config("--max-minutes", "0").max_seconds is None     # 0: no limit
    assert train_config("--lr-scale", "2").lr_rotations == 2 * TrainConfig().lr_rotations


def test_the_tables_ranges_are_enforced():
    with pytest.raises(ValueError, match="sh_degree 4 must be at most 3"):
        train_config("--sh-degree", "4")
    with pytest.raises(ValueError, match="budget 0 must be at least 1"):
        TrainConfig(budget=0)
    with pytest.raises(ValueError, match="max_seconds -60.0 must be at least 0"):
        train_config("--max-minutes", "-1")
    with pytest.raises(ValueError, match="method 'exact' is not one of"):
        TrainConfig(method="exact")  # not differentiable


@pytest.mark.parametrize("table", ["train", "render"])
def test_a_command_line_reads_back_as_the_values_it_was_made_from(table):
    """command_line is add_arguments read backwards, for every kind of row: numbers, a colour, choices, switches."""
    rows = {name: entry.setting for name, entry in TRAIN_OPTIONS.items()} if table == "train" else SETTINGS
    parser = argparse.ArgumentParser()
    add_arguments(parser, rows.values())
    values = {name: other_value(s) for name, s in rows.items()}
    parsed = given_values(parser.parse_args(command_line(rows, values)), rows.values())
    assert {name: tuple(v) if isinstance(v, list) else v for name, v in parsed.items()} == values
    assert given_values(parser.parse_args([]), rows.values()) == {}  # nothing given: the table's defaults rule
    assert command_line(rows, {"threads": None}) == []  # None: not given


def test_every_render_setting_is_a_render_flag():
    parser = argparse.ArgumentParser()
    subparsers = parser.add_subparsers()
    from splatray.cli import _add_render_parser
    _add_render_parser(subparsers)
    flags = {option for action in subparsers.choices["render"]._actions for option in action.option_strings}
    assert {"--" + name.replace("_", "-") for name in SETTINGS} <= flags
    assert {"--no-caustics-reflective", "--no-transparent-background"} <= flags  # switches both ways


@pytest.fixture(scope="module")
def blob(tmp_path_factory):
    rng = np.random.default_rng(3)
    n = 60
    cloud = sr.GaussianCloud(means=rng.normal(0, 0.4, (n, 3)).astype(np.float32),
                             scales=np.full((n, 3), 0.12, np.float32),
                             rotations=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
                             opacities=np.full(n, 0.6, np.float32),
                             sh=rng.uniform(-1, 1, (n, 1, 3)).astype(np.float32))
    path = tmp_path_factory.mktemp("blob") / "blob.ply"
    sr.save(cloud, path)
    return sr.load(path), path


def test_a_render_setting_the_cli_did_not_list_reaches_the_render(blob, tmp_path):
    """--bound-scale and --density-scale were not render flags before the CLI was derived from the table."""
    cloud, path = blob
    camera = sr.Camera.framing(cloud.means, 40, 30, 50)
    for flags, settings in ((["--bound-scale", "0.4"], dict(bound_scale=0.4)),
                            (["--method", "volume", "--density-scale", "0.3"],
                             dict(method="volume", density_scale=0.3))):
        out = tmp_path / "view.exr"
        assert main(["render", str(path), "--out", str(out), "--width", "40", "--height", "30", "--quiet",
                     "--no-denoising", *flags]) == 0
        pixels = read_image(out)[..., :4]
        expected = sr.render(cloud, camera, **settings).rgba
        assert np.abs(pixels - expected).max() < 1e-6, flags
        default = sr.render(cloud, camera, method=settings.get("method", "kbuffer")).rgba
        assert np.abs(pixels - default).max() > 0.05, flags  # the setting changed the image


def test_a_bad_render_setting_is_reported(blob, tmp_path, capsys):
    _, path = blob
    assert main(["render", str(path), "--out", str(tmp_path / "x.exr"), "--k", "0", "--quiet"]) == 1
    assert "k" in capsys.readouterr().err and not (tmp_path / "x.exr").exists()
