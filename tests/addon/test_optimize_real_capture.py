"""bpy.ops.splatray.optimize on a real photo capture (tests/data/real_capture/lund_door, COLMAP), as on the
synthetic datasets of test_optimize.py: progress, cancel (the checkpoint stays), resume, and the result imported in
COLMAP's axes."""

from __future__ import annotations

import json

import numpy as np

import splatray as sr

from addon_helpers import DATA
from test_optimize import drive, optimize  # noqa: F401  (the fixture)

LUND_DOOR = DATA / "real_capture" / "lund_door"
QUICK = dict(patch_size=24, sh_degree=0, threads=2)


def test_cancel_resume_and_import_on_a_real_capture(optimize, bpy_scene, tmp_path):  # noqa: F811
    import bpy
    out = tmp_path / "run"
    objects = len(bpy.data.objects)
    assert bpy.ops.splatray.optimize(data=str(LUND_DOOR), out=str(out), iterations=100_000, **QUICK) == {"FINISHED"}
    job = optimize.current_job()
    drive(optimize, lambda job: job.iteration >= 3, timeout=300)
    assert bpy.ops.splatray.optimize_cancel() == {"FINISHED"}
    drive(optimize, lambda job: not job.running, timeout=60)
    assert job.state == "CANCELLED" and job.process.returncode == 130, (job.state, job.log[-5:])
    assert not (out / "point_cloud.ply").exists() and len(bpy.data.objects) == objects
    with np.load(out / "checkpoint.npz") as archive:
        iteration = json.loads(archive["meta"].tobytes())["iteration"]
    assert bpy.ops.splatray.optimize(data=str(LUND_DOOR), out=str(out), iterations=iteration + 4, resume=True,
                                     wait=True, **QUICK) == {"FINISHED"}
    job = optimize.current_job()
    assert job.state == "FINISHED" and job.iteration == iteration + 4, (job.state, job.error, job.log[-5:])
    scores = json.loads((out / "eval.json").read_text())
    assert scores["test_every"] == 8 and scores["test_views"] == ["DSC_0001.JPG", "DSC_0009.JPG"]
    assert scores["background"] is None  # photos without alpha: nothing composited
    obj = bpy_scene.objects[job.object_name]
    # A native splat cloud on Blender 5.3 and later, a mesh cloud before.
    assert getattr(obj.data, "type", None) == "GAUSSIAN_SPLAT" or obj.data.splatray.is_gaussians
    assert obj.data.splatray.file_axes == "RDF"
    assert len(obj.data.attributes["position"].data) == scores["gaussians"] == len(sr.load(out / "point_cloud.ply"))
