"""Headless batch rendering: python -m splatray.blender render scene.blend --frames 1-2 --out DIR."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from addon_helpers import PROJECT, SPLATS, add_camera, engine_render, read_exr_layers

LAUNCHER = PROJECT / "native" / "splatray" / "blender.py"


def launcher_command(*args) -> list[str]:
    """`python -m splatray.blender ARGS` as users run it (runpy imports the splatray package, and with it the engine,
    before the launcher: under bpy 5.3 that order once broke it), with this checkout's add-on."""
    return ["env", f"SPLATRAY_ADDON={PROJECT}", sys.executable, "-m", "splatray.blender", *args]


def test_parse_frames(addon):
    batch = addon.batch
    assert batch.parse_frames("1-3,7,2") == [1, 2, 3, 7]
    assert batch.parse_frames("-2--1") == [-2, -1]
    with pytest.raises(ValueError, match="5-x"):
        batch.parse_frames("5-x")


def test_batch_render_of_a_blend_file(bpy_scene, addon, tmp_path):
    import bpy
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "donut.ply")) == {"FINISHED"}
    obj = bpy.context.active_object
    obj.scale = (4, 4, 4)
    obj.keyframe_insert("location", frame=1)
    obj.location.x = 0.3
    obj.keyframe_insert("location", frame=2)
    add_camera(bpy, bpy_scene, location=(0, -3, 0.5), target=(0, 0, 0), size=(32, 24))
    bpy_scene.render.engine = "CYCLES"  # the launcher switches it to SPLATRAY
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    run = subprocess.run(launcher_command("render", str(blend), "--frames", "1-2", "--out", str(tmp_path / "out"),
                                          "--format", "EXR"), capture_output=True, text=True, timeout=120,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    # Nothing of the engine outlives the interpreter (nanobind lists what does at exit, as "leaked").
    assert "leaked" not in run.stderr, run.stderr[-3000:]
    frames = [read_exr_layers(tmp_path / "out" / f"scene_{f:04d}.exr")["Combined"] for f in (1, 2)]
    assert frames[0].shape == (24, 32, 4) and frames[0][..., 3].max() > 0.5
    assert np.abs(frames[0] - frames[1]).max() > 0.05  # the animation was evaluated per frame
    for frame, written in zip((1, 2), frames):  # each file is the engine's image of its frame
        bpy_scene.frame_set(frame)
        expected = engine_render(addon, bpy_scene).rgba
        np.testing.assert_allclose(written, expected, rtol=0, atol=1e-6, err_msg=f"frame {frame}")


def test_launcher_without_bpy_says_so(tmp_path):
    code = ("import sys, runpy; sys.modules['bpy'] = None; "
            f"runpy.run_path({str(LAUNCHER)!r}, run_name='__main__')")
    run = subprocess.run([sys.executable, "-c", code, "render", "x.blend", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "bpy" in run.stderr and "pip install bpy" in run.stderr


def test_launcher_reports_a_missing_file(tmp_path):
    run = subprocess.run(launcher_command("render", str(tmp_path / "missing.blend"), "--out", str(tmp_path)),
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1
    assert "missing.blend" in run.stderr
