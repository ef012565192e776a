"""The extension zip (scripts/build_extension.sh, `make extension`) installs into Blender and renders: into this
leg's Blender (bpy 5.0.1 under Python 3.11, bpy 5.3.1 under Python 3.13) and into the oldest Blender the manifest
names (blender_version_min, through the Python that make test passes as SPLATRAY_OLDEST_BLENDER_PYTHON).

Skipped when dist/splatray-*.zip has not been built. Each install runs in a subprocess with its own Blender user
directory and imports the engine from the wheel the zip installed (not from this virtual environment).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import textwrap
import tomllib
import zipfile

import numpy as np
import pytest

import splatray as sr
from splatray.transform import RDF_TO_BLENDER, transform_cloud

from addon_helpers import PROJECT, SPLATS, psnr, read_exr_layers

ZIPS = sorted((PROJECT / "dist").glob("splatray-*.zip"), key=lambda p: p.stat().st_mtime)
# The Pythons of the Blenders the zip is for: 4.2 to 5.0 (3.11), 5.1 and later (3.13).
PYTHON_TAGS = ("cp311", "cp313")
OLDEST_BLENDER_PYTHON = os.environ.get("SPLATRAY_OLDEST_BLENDER_PYTHON")
WIDTH, HEIGHT = 48, 36

SCRIPT = textwrap.dedent("""
    import json, sys
    import bpy
    from mathutils import Vector
    import importlib.machinery
    zip_path, out, splat, width, height = sys.argv[1:6]
    python = "python%d.%d" % sys.version_info[:2]
    site = bpy.utils.user_resource("EXTENSIONS", path=f".local/lib/{python}/site-packages")

    class ExtensionEngineOnly:
        # As in a real Blender, whose Python has no engine: `splatray` comes only from the zip's wheel (the
        # add-on imports it as soon as it is enabled), never from this test environment.
        def find_spec(self, name, path=None, target=None):
            if name != "splatray":
                return None
            spec = importlib.machinery.PathFinder.find_spec(name, [site])
            if spec is None:
                raise ModuleNotFoundError(f"splatray is not in the extension's wheels ({site})")
            return spec

    sys.meta_path.insert(0, ExtensionEngineOnly())
    assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                    enable_on_install=True) == {"FINISHED"}
    import splatray
    assert splatray.__file__.startswith(site), splatray.__file__
    for obj in list(bpy.data.objects):  # (factory settings would disable the extension again)
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    scene.render.engine = "SPLATRAY"
    scene.render.film_transparent = True
    scene.render.resolution_x, scene.render.resolution_y = int(width), int(height)
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):  # Blender 5 chooses multilayer EXR through the media type
        settings.media_type = "MULTI_LAYER_IMAGE"
    else:
        settings.file_format = "OPEN_EXR_MULTILAYER"
    settings.color_depth = "32"
    assert bpy.ops.splatray.import_splats(filepath=splat) == {"FINISHED"}
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    camera.location = (0.0, -3.2, 0.7)
    camera.rotation_euler = (Vector((0, 0, 0.1)) - camera.location).to_track_quat("-Z", "Y").to_euler()
    bpy.context.view_layer.update()
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)
    addon = sys.modules["bl_ext.user_default.splatray.addon"]
    print("RESULT " + json.dumps({"engine": splatray.__file__, "addon": addon.__file__,
                                  "blender": list(bpy.app.version),
                                  "camera": [list(r) for r in camera.matrix_world]}))
    if bpy.app.version < (5, 0, 0):
        # Blender 4.2 as a Python module dies with SIGSEGV while the interpreter shuts down, after everything
        # above has run (seen with bpy 4.2.23; 5.0 and 5.3 exit cleanly): the render is what is tested here.
        import os
        sys.stdout.flush()
        os._exit(0)
""")

needs_zip = pytest.mark.skipif(not ZIPS, reason="the extension zip is not built (scripts/build_extension.sh)")


def zip_manifest() -> dict:
    with zipfile.ZipFile(ZIPS[-1]) as z:
        return tomllib.loads(z.read("blender_manifest.toml").decode())


def install_and_render(python: str, tmp_path) -> dict:
    """Installs the newest zip into the Blender that `python` imports as bpy, renders the seal at F12 and checks
    the frame against the engine here; returns what the Blender reported."""
    out = tmp_path / "frame.exr"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender"))
    run = subprocess.run([python, "-c", SCRIPT, str(ZIPS[-1]), str(out), str(SPLATS / "seal.splat"), str(WIDTH),
                          str(HEIGHT)],
                         env=env, capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    result = json.loads(run.stdout.split("RESULT ", 1)[1].splitlines()[0])
    assert str(tmp_path / "blender") in result["engine"] and str(tmp_path / "blender") in result["addon"]
    layers = read_exr_layers(out)
    cloud = transform_cloud(sr.load(SPLATS / "seal.splat"), RDF_TO_BLENDER)
    camera = sr.Camera(np.array(result["camera"]), WIDTH, HEIGHT, fov_x_deg=math.degrees(2 * math.atan(18 / 50)),
                       clip_start=0.1, clip_end=1000)
    expected = sr.render(cloud, camera)
    assert expected.rgba[..., 3].max() > 0.5
    assert psnr(layers["Combined"], expected.rgba) >= 45
    return result


@needs_zip
def test_the_zip_carries_the_engine_and_every_dependency_for_each_python():
    wheels = [name.rsplit("/", 1)[-1] for name in zip_manifest()["wheels"]]
    pins = (PROJECT / "requirements-extension.txt").read_text()
    packages = ["splatray"] + re.findall(r"(?m)^([A-Za-z0-9_.-]+)==", pins)
    for package in packages:
        distribution = re.sub(r"[-_.]+", "_", package).lower()
        own = [w.split("-") for w in wheels if w.split("-")[0].lower() == distribution]
        for tag in PYTHON_TAGS:
            # a wheel's python tag names the interpreters it runs on: cp313, or py3 for pure Python; with the
            # stable ABI (abi3), cp311 names every CPython from 3.11 on
            assert any(tag in parts[2].split(".") or parts[2] == "py3"
                       or (parts[3] == "abi3" and int(parts[2][2:]) <= int(tag[2:])) for parts in own), \
                (package, tag, wheels)


@needs_zip
def test_the_built_extension_installs_and_renders(tmp_path):
    import bpy
    result = install_and_render(sys.executable, tmp_path)
    assert result["blender"] == list(bpy.app.version)


@needs_zip
@pytest.mark.skipif(not OLDEST_BLENDER_PYTHON, reason="make test sets SPLATRAY_OLDEST_BLENDER_PYTHON (the Python "
                                                      "of .venv-blender42, Blender 4.2 LTS as a module)")
def test_the_extension_installs_and_renders_in_the_oldest_blender_it_names(tmp_path):
    minimum = [int(part) for part in zip_manifest()["blender_version_min"].split(".")]
    result = install_and_render(OLDEST_BLENDER_PYTHON, tmp_path)
    # the oldest release series the manifest admits, and within it a release the manifest admits
    assert result["blender"][:2] == minimum[:2] and result["blender"] >= minimum, (result["blender"], minimum)
