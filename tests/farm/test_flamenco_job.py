"""The Flamenco 3 job type farm/flamenco/splatray_render.js, compiled under Node with a stand-in for the Manager's
job-type globals (flamenco_stub.js records the tasks and commands it authors)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
JOB_TYPE = HERE.parents[1] / "farm" / "flamenco" / "splatray_render.js"
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="Node.js is not installed (apt-get install nodejs)")

SETTINGS = {"frames": "1-10", "chunk_size": 4, "render_output_root": "/shared/render",
            "render_output_path": "/shared/render/shot/######", "blendfile": "/shared/jobs/shot.flamenco.blend",
            "format": "PNG", "image_file_extension": ".png", "fps": 24, "has_previews": False, "scene": "Scene",
            "make_preview_video": True}


def compile_job(tmp_path, **changes) -> dict:
    settings = tmp_path / "settings.json"
    settings.write_text(json.dumps({**SETTINGS, **changes}))
    run = subprocess.run([NODE, str(HERE / "flamenco_stub.js"), str(JOB_TYPE), str(settings)], capture_output=True,
                         text=True, timeout=30)
    result = json.loads(run.stdout)
    assert (run.returncode == 0) == ("error" not in result), run.stderr
    return result


def render_commands(result) -> list[list[str]]:
    commands = []
    for task in result["tasks"]:
        if task["type"] == "blender":
            (command,) = task["commands"]
            assert command["type"] == "blender-render"
            parameters = command["parameters"]
            assert parameters["exe"] == "{blender}" and parameters["exeArgs"] == "{blenderArgs}"
            assert parameters["blendfile"] == SETTINGS["blendfile"]
            commands.append(parameters["args"])
    return commands


def test_frame_chunks_become_splatray_renders(tmp_path):
    result = compile_job(tmp_path)
    assert result["label"] == "Splatray Render"
    assert {"frames", "chunk_size", "blendfile", "format", "render_output_path"} <= set(result["setting_keys"])
    names = [task["name"] for task in result["tasks"]]
    assert names == ["render-1-4", "render-5-8", "render-9-10", "preview-video"]
    expected = ["--scene", "Scene", "-E", "SPLATRAY", "-o", "/shared/render/shot/######", "-F", "PNG", "-f"]
    assert render_commands(result) == [expected + ["1..4"], expected + ["5..8"], expected + ["9..10"]]

    video = result["tasks"][-1]
    assert video["type"] == "ffmpeg" and video["dependencies"] == names[:3]  # after every frame is rendered
    (command,) = video["commands"]
    assert command["type"] == "frames-to-video"
    parameters = command["parameters"]
    assert parameters["inputGlob"] == "/shared/render/shot/*.png" and parameters["fps"] == 24
    assert parameters["outputFile"] == "/shared/render/shot/shot-1-10.mp4"


def test_scattered_frames_and_one_frame_chunks(tmp_path):
    result = compile_job(tmp_path, frames="3, 5-7, 20", chunk_size=1)
    assert [args[-1] for args in render_commands(result)] == ["3", "5", "6", "7", "20"]
    result = compile_job(tmp_path, frames="1-3,8", chunk_size=4)
    assert [args[-1] for args in render_commands(result)] == ["1..3,8"]


def test_exr_frames_get_a_video_only_from_previews(tmp_path):
    result = compile_job(tmp_path, format="OPEN_EXR_MULTILAYER", image_file_extension=".exr")
    assert [task["type"] for task in result["tasks"]] == ["blender"] * 3  # FFmpeg cannot read EXR
    assert any("no preview video" in line for line in result["log"])
    result = compile_job(tmp_path, format="OPEN_EXR_MULTILAYER", image_file_extension=".exr", has_previews=True)
    assert result["tasks"][-1]["commands"][0]["parameters"]["inputGlob"] == "/shared/render/shot/*.jpg"
    result = compile_job(tmp_path, make_preview_video=False)
    assert [task["type"] for task in result["tasks"]] == ["blender"] * 3


def test_a_bad_chunk_size_is_refused(tmp_path):
    assert "chunk_size" in compile_job(tmp_path, chunk_size=0)["error"]
