"""bpy.ops.splatray.optimize: the trainer runs as a subprocess, its progress reaches Blender, the result is imported,
cancel stops it cleanly (the checkpoint stays, no partial PLY), and bad datasets are reported.

Background mode runs no timers, so these tests call the timer function (`optimize.tick`) themselves, as Blender's
event loop would: the operator returns at once and Blender is never blocked.
"""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest

import splatray as sr

from addon_helpers import DATA

HOTDOG = DATA / "hotdog_dummy"
QUICK = dict(patch_size=24, sh_degree=0, threads=2)


@pytest.fixture
def optimize(addon, bpy_scene):
    """The optimize module; no run is left behind by a test."""
    module = addon.operators.optimize
    yield module
    job = module.current_job()
    if job is not None and job.running:
        job.cancel()
        job.wait(timeout=30)


def drive(module, until, timeout=90.0) -> list[float]:
    """Calls the timer function every 50 ms until `until(job)` or the job ends; the progress seen at each call."""
    job, seen, start = module.current_job(), [], time.monotonic()
    while time.monotonic() - start < timeout:
        delay = module.tick()
        seen.append(job.progress)
        if until(job) or delay is None:
            return seen
        time.sleep(0.05)
    pytest.fail(f"optimize: still {job.state} ({job.status_text()}) after {timeout} s; log: {job.log[-5:]}")


def test_optimize_shows_progress_and_imports_the_result(optimize, addon, bpy_scene, tmp_path):
    import bpy
    out = tmp_path / "run"
    assert bpy.ops.splatray.optimize(data=str(HOTDOG), out=str(out), iterations=60, **QUICK) == {"FINISHED"}
    job = optimize.current_job()
    assert job.running and bpy.app.timers.is_registered(optimize.tick)
    assert not bpy.ops.splatray.optimize.poll()  # one run at a time
    seen = drive(optimize, lambda job: False)
    assert job.state == "FINISHED", (job.state, job.error, job.log[-5:])
    assert job.process.returncode == 0 and optimize.tick() is None  # the timer stops
    # The progress advanced in steps while the trainer ran, never backwards, to the end.
    assert len({p for p in seen if 0 < p < 1}) >= 2 and seen == sorted(seen) and seen[-1] == 1.0
    assert job.iteration == job.iterations == 60
    scores = json.loads((out / "eval.json").read_text())
    obj = bpy_scene.objects[job.object_name]
    go = addon.gaussian_object
    assert go.is_gaussian_object(obj) and obj.data.splatray.file_axes == "BLENDER"
    assert go.point_count(obj.data) == scores["gaussians"] == job.gaussians
    positions = np.empty(go.point_count(obj.data) * 3, np.float32)
    obj.data.attributes["position"].data.foreach_get("vector", positions)
    np.testing.assert_allclose(positions.reshape(-1, 3), sr.load(out / "point_cloud.ply").means, atol=1e-6)
    assert bpy.context.view_layer.objects.active == obj


def test_cancel_keeps_the_checkpoint_and_leaves_no_ply(optimize, bpy_scene, tmp_path):
    import bpy
    out = tmp_path / "run"
    objects = len(bpy.data.objects)
    assert bpy.ops.splatray.optimize(data=str(HOTDOG), out=str(out), iterations=100_000, **QUICK) == {"FINISHED"}
    job = optimize.current_job()
    drive(optimize, lambda job: job.iteration >= 3)
    assert job.running and 0 < job.progress < 0.01
    assert bpy.ops.splatray.optimize_cancel() == {"FINISHED"}
    drive(optimize, lambda job: not job.running, timeout=30)
    assert job.state == "CANCELLED" and job.process.returncode == 130, (job.state, job.log[-5:])
    assert not (out / "point_cloud.ply").exists() and not list(out.glob(".*.tmp"))
    assert len(bpy.data.objects) == objects  # nothing imported
    with np.load(out / "checkpoint.npz") as archive:
        meta = json.loads(archive["meta"].tobytes())
    iteration = meta["iteration"]
    assert iteration >= 3
    shutil.copy(out / "checkpoint.npz", tmp_path / "stopped.npz")
    # The checkpoint is a working one: resuming continues from it to a new total (wait=True blocks, for scripts).
    assert bpy.ops.splatray.optimize(data=str(HOTDOG), out=str(out), iterations=iteration + 4, resume=True,
                                     wait=True, **QUICK) == {"FINISHED"}
    job = optimize.current_job()
    assert job.state == "FINISHED" and job.iteration == iteration + 4
    assert len(bpy.data.objects) == objects + 1
    # What the trainer gives continued from that checkpoint to the same total, bit for bit (a fresh start of 4 + k
    # iterations would not be).
    from splatray.datasets import load_dataset
    from splatray.train.trainer import Trainer
    views = load_dataset(HOTDOG, tuple(meta["config"]["background"])).train
    continued = Trainer.resume(tmp_path / "stopped.npz", views)
    continued.config.iterations = iteration + 4
    continued.run()
    with np.load(out / "checkpoint.npz") as archive:
        for name, value in continued.parameters.arrays().items():
            np.testing.assert_array_equal(archive[f"param_{name}"], value, err_msg=name)


def test_bad_dataset_path_reports_an_error(optimize, tmp_path):
    import bpy
    before = optimize.current_job()
    with pytest.raises(RuntimeError, match=r"Splatray optimize: .*nowhere: no such dataset folder"):
        bpy.ops.splatray.optimize(data=str(tmp_path / "nowhere"), out=str(tmp_path / "run"))
    with pytest.raises(RuntimeError, match=r"not a dataset folder"):
        bpy.ops.splatray.optimize(data=str(tmp_path), out=str(tmp_path / "run"))
    assert optimize.current_job() is before and not (tmp_path / "run").exists()


def test_dataset_error_in_the_trainer_is_reported(optimize, tmp_path):
    import bpy
    data = tmp_path / "hotdog"
    shutil.copytree(HOTDOG, data)
    (data / "transforms_train.json").write_text('{"camera_angle_x": 0.7, "frames": [')
    with pytest.raises(RuntimeError, match=r"Splatray optimize failed: .*transforms_train\.json: not valid JSON"):
        bpy.ops.splatray.optimize(data=str(data), out=str(tmp_path / "run"), wait=True, **QUICK)
    job = optimize.current_job()
    assert job.state == "FAILED" and job.process.returncode == 1 and "not valid JSON" in job.status_text()


def test_panel_is_registered(addon):
    import bpy
    assert bpy.types.SPLATRAY_PT_optimize.bl_space_type == "VIEW_3D"
    assert hasattr(bpy.types.Scene, "splatray_optimize")
