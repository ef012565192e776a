"""Rendering across worker processes with Dask: python -m splatray.blender render ... --cluster local:N (real
processes: a LocalCluster started by the command, a worker killed with os.kill, an unreachable scheduler)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from addon_helpers import PROJECT, SPLATS, add_camera, psnr, read_exr_layers
from test_batch import launcher_command

pytest.importorskip("distributed", reason="the cluster tests need Dask distributed (requirements.txt)")
import psutil  # noqa: E402 - installed with distributed

BUILD = PROJECT / "demo_files" / "build_demo.py"


def render(blend, out, *args, timeout=240, check=True) -> subprocess.CompletedProcess:
    run = subprocess.run(launcher_command("render", str(blend), "--out", str(out), "--format", "EXR", *args),
                         capture_output=True, text=True, timeout=timeout, cwd=blend.parent)
    if check:
        assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return run


def combined(path) -> np.ndarray:
    """The Combined pass of a multilayer EXR (a single render) or the RGBA of an EXR (a merged --split frame)."""
    import OpenImageIO as oiio
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    spec = image.spec()
    names = tuple(spec.channelnames)
    pixels = image.read_image(0, 0, 0, 4, oiio.FLOAT).reshape(spec.height, spec.width, 4)
    image.close()
    if names[:4] == ("R", "G", "B", "A"):
        return pixels
    return read_exr_layers(path)["Combined"]


def hidden_files(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def demo(addon, tmp_path_factory):
    """The demo scene (the seal, a floor, a mirror, a glass sphere, lights) at 64 x 36, 4 samples, the seed
    animated (each frame's noise its own), undenoised."""
    import bpy
    folder = tmp_path_factory.mktemp("demo")
    built = folder / "built.blend"
    run = subprocess.run([sys.executable, str(BUILD), str(SPLATS / "seal.splat"), str(built)], cwd=PROJECT,
                         env=dict(os.environ, SPLATRAY_ADDON=str(PROJECT)), capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    bpy.ops.wm.open_mainfile(filepath=str(built))
    scene = bpy.context.scene
    scene.render.resolution_percentage = 8
    scene.splatray.samples = 4
    scene.splatray.use_denoising = False
    scene.splatray.use_animated_seed = True
    scene.view_settings.view_transform = "Standard"
    blend = folder / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend


@pytest.fixture(scope="module")
def splats_only(addon, tmp_path_factory):
    """The donut splat alone (kbuffer, 1 sample: deterministic) at 48 x 40; at frame 3 it is moved beyond what
    the ray tracer accepts, so that frame fails every time."""
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "SPLATRAY"
    scene.view_settings.view_transform = "Standard"
    scene.splatray.use_denoising = False
    assert bpy.ops.splatray.import_splats(filepath=str(SPLATS / "donut.ply")) == {"FINISHED"}
    obj = bpy.context.active_object
    obj.scale = (4, 4, 4)
    for frame, x in ((1, 0.0), (2, 0.2), (3, 1e19), (4, 0.4)):
        obj.location.x = x
        obj.keyframe_insert("location", frame=frame)
    add_camera(bpy, scene, location=(0, -3, 0.5), target=(0, 0, 0), size=(48, 40))
    scene.render.resolution_percentage = 100
    blend = tmp_path_factory.mktemp("splats") / "donut.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend


def test_two_workers_render_the_frames_of_one_process(demo, tmp_path):
    render(demo, tmp_path / "single", "--frames", "1-4")
    run = render(demo, tmp_path / "cluster", "--frames", "1-4", "--cluster", "local:2", "--chunk", "2")
    frames = []
    for frame in range(1, 5):
        name = f"demo_{frame:04d}.exr"
        alone, spread = combined(tmp_path / "single" / name), combined(tmp_path / "cluster" / name)
        assert alone.shape == (36, 64, 4) and np.isfinite(alone).all()
        np.testing.assert_array_equal(spread, alone)
        frames.append(alone)
        assert f"frame {frame}: " in run.stdout and "tcp://127.0.0.1:" in run.stdout  # which worker, how long
    assert np.abs(frames[0] - frames[1]).max() > 0  # each frame was rendered as itself (its own seed)
    assert hidden_files(tmp_path / "cluster") == []

    # --skip-existing renders only what is missing.
    (tmp_path / "cluster" / "demo_0002.exr").unlink()
    kept = (tmp_path / "cluster" / "demo_0003.exr").stat().st_mtime_ns
    run = render(demo, tmp_path / "cluster", "--frames", "1-4", "--cluster", "local:2", "--skip-existing")
    assert "frame 2: " in run.stdout and "frame 3: " not in run.stdout
    assert (tmp_path / "cluster" / "demo_0003.exr").stat().st_mtime_ns == kept
    np.testing.assert_array_equal(combined(tmp_path / "cluster" / "demo_0002.exr"), frames[1])


def test_a_killed_worker_s_frame_is_rendered_again(demo, addon, tmp_path):
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(demo))
    bpy.context.scene.render.resolution_percentage = 20  # 160 x 90: about a second a frame on one thread
    slow = tmp_path / "slow.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(slow))
    out = tmp_path / "out"
    command = launcher_command("render", str(slow), "--out", str(out), "--format", "EXR", "--frames", "1-4",
                               "--cluster", "local:2")
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        lines = []
        for line in process.stdout:  # the first frame done: both workers are busy with the next ones
            lines.append(line)
            if line.startswith("frame "):
                break
        workers = [p for p in psutil.Process(process.pid).children(recursive=True)
                   if any("spawn_main" in part for part in p.cmdline())]
        assert len(workers) == 2, [p.cmdline() for p in workers]
        # The worker that reported the frame has just begun its next one (a frame takes seconds): kill it, once
        # its CPU time shows it rendering (else the other, which is).
        port = int(line.rsplit("tcp://127.0.0.1:", 1)[1].split(")")[0])
        workers.sort(key=lambda p: not any(c.laddr.port == port for c in p.net_connections("tcp")))
        busy = next(p for p in workers if p.cpu_percent(interval=0.3) > 20)
        os.kill(busy.pid, signal.SIGKILL)
        rest, errors = process.communicate(timeout=240)
    finally:
        process.kill()
    assert process.returncode == 0, errors[-3000:]
    for frame in range(1, 5):
        pixels = combined(out / f"slow_{frame:04d}.exr")
        assert pixels.shape == (90, 160, 4) and np.isfinite(pixels).all() and (pixels[..., 3] == 1).all()
    assert hidden_files(out) == []  # no partial file of the killed frame
    assert sum(line.startswith("frame ") for line in lines + rest.splitlines()) == 4


def test_a_frame_that_keeps_failing_is_reported_while_the_rest_finish(splats_only, tmp_path):
    out = tmp_path / "out"
    run = render(splats_only, out, "--frames", "1-4", "--cluster", "local:2", "--retries", "1", check=False)
    assert run.returncode == 1
    error = run.stderr.strip().splitlines()[-1]  # the frame and the engine's own error, after the retry
    assert error.startswith("splatray.blender: error: frame 3 failed: ") and "beyond +-1e18" in error, error
    assert sorted(p.name for p in out.iterdir()) == ["donut_0001.exr", "donut_0002.exr", "donut_0004.exr"]


def test_split_tiles_of_a_splat_scene_equal_the_whole_frame(splats_only, tmp_path):
    render(splats_only, tmp_path / "single", "--frames", "2")
    run = render(splats_only, tmp_path / "split", "--frames", "2", "--cluster", "local:2", "--split", "4")
    assert "4 tiles" in run.stdout
    whole, merged = combined(tmp_path / "single" / "donut_0002.exr"), combined(tmp_path / "split" / "donut_0002.exr")
    assert whole.shape == merged.shape == (40, 48, 4) and whole[..., 3].max() > 0.5
    assert psnr(merged, whole) >= 60
    assert hidden_files(tmp_path / "split") == []


def test_split_samples_of_the_demo_scene_converge_as_one_render(demo, addon, tmp_path):
    import bpy
    blends = {}
    for name, samples in (("converged", 128), ("eight", 8)):
        bpy.ops.wm.open_mainfile(filepath=str(demo))
        bpy.context.scene.splatray.samples = samples
        blends[name] = tmp_path / f"{name}.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(blends[name]))
    render(blends["converged"], tmp_path / "converged", "--frames", "1")
    render(blends["eight"], tmp_path / "single", "--frames", "1")
    render(blends["eight"], tmp_path / "samples", "--frames", "1", "--cluster", "local:2", "--split", "4",
           "--split-by", "samples")  # 4 slices of 2 samples
    reference = combined(tmp_path / "converged" / "converged_0001.exr").astype(np.float64)
    single = combined(tmp_path / "single" / "eight_0001.exr").astype(np.float64)
    merged = combined(tmp_path / "samples" / "eight_0001.exr").astype(np.float64)
    assert np.abs(merged - single).max() > 0  # the slices have seeds of their own

    noise = float(np.mean((single - reference) ** 2))
    mean_error = np.sqrt(noise / reference[..., :3].size)  # the standard error of a frame's mean at 8 samples
    assert abs(merged[..., :3].mean() - reference[..., :3].mean()) <= 3 * mean_error
    # Each slice's samples are stratified among themselves only, not across slices: measured 1.03x the single
    # render's error here (an engine setting for the first sample index would make it 1.0x).
    assert float(np.mean((merged - reference) ** 2)) <= 1.1 * noise


def test_split_by_samples_needs_two_a_slice(demo, tmp_path):
    run = render(demo, tmp_path / "out", "--frames", "1", "--cluster", "local:2", "--split", "4", "--split-by",
                 "samples", check=False)
    assert run.returncode == 1 and "each slice needs at least 2 (8 in all)" in run.stderr


def test_an_unreachable_scheduler_is_named_within_ten_seconds(splats_only, tmp_path):
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{probe.getsockname()[1]}"
    start = time.monotonic()
    run = render(splats_only, tmp_path / "out", "--frames", "1", "--cluster", address, timeout=60, check=False)
    assert time.monotonic() - start < 10
    assert run.returncode == 1 and f"cannot reach the Dask scheduler at {address}" in run.stderr, run.stderr
