"""File > Import > Photos as Gaussian Splats: a folder of real photos (lund_door's, at a quarter of their size)
goes through COLMAP and the trainer in the background; its progress shows the solve's stages, and the cameras
come in as Blender cameras, in the same world as the imported splats."""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

import splatray as sr

from addon_helpers import DATA
from test_optimize import drive, optimize  # noqa: F401  (the fixture)

LUND_DOOR = DATA / "real_capture" / "lund_door"


def test_photos_become_cameras_and_splats(optimize, bpy_scene, tmp_path):  # noqa: F811
    import bpy
    photos = tmp_path / "photos"
    photos.mkdir()
    for photo in sorted((LUND_DOOR / "images").iterdir()):
        with Image.open(photo) as image:
            image.resize((243, 363), Image.LANCZOS).save(photos / photo.name, quality=95)
    out = tmp_path / "run"
    assert bpy.ops.splatray.import_photos(directory=str(photos), out=str(out), iterations=30, max_minutes=0,
                                          patch_size=32, sh_degree=0, threads=2) == {"FINISHED"}
    job = optimize.current_job()
    stages = set()
    drive(optimize, lambda job: stages.add(job.status_text().split(" ")[0]) and False, timeout=300)
    assert job.state == "FINISHED", (job.state, job.error, job.log[-5:])
    assert {"Features", "Mapping"} <= stages, stages
    assert len(job.camera_names) == 12
    cloud = bpy_scene.objects[job.object_name]
    assert cloud.data.splatray.file_axes == "RDF"
    scores = json.loads((out / "eval.json").read_text())
    assert scores["poses"]["registered"] == 12
    assert bpy_scene.camera is not None and bpy_scene.camera.name == "DSC_0001.JPG"
    # Each camera sees the splats in front of it, in its field of view: the cameras and the cloud share a world.
    attribute = cloud.data.attributes["position"].data
    positions = np.empty(len(attribute) * 3, np.float32)
    attribute.foreach_get("vector", positions)
    positions = positions.reshape(-1, 3) @ np.array(cloud.matrix_world)[:3, :3].T + np.array(cloud.matrix_world)[:3, 3]
    assert len(positions) == scores["gaussians"] == len(sr.load(out / "point_cloud.ply"))
    # The scene's core: the half nearest its median (the background shell of an unbounded scene lies far out).
    distance = np.linalg.norm(positions - np.median(positions, axis=0), axis=1)
    positions = positions[distance <= np.median(distance)]
    for name in job.camera_names:
        camera = bpy_scene.objects[name]
        world_to_camera = np.linalg.inv(np.array(camera.matrix_world))
        local = positions @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
        ahead = local[:, 2] < 0
        half = np.tan(camera.data.angle / 2)
        seen = ahead & (np.abs(local[:, 0] / -local[:, 2]) < half * 243 / 363) & (np.abs(local[:, 1] / -local[:, 2]) < half)
        assert seen.mean() > 0.8, (name, seen.mean())
