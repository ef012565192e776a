"""Captures as people bring them: structure from motion by COLMAP on a folder of photos (lund_door's 12 real photos,
against the COLMAP model shipped with them), points triangulated from known poses, frames picked from a video, the
resolution default, bad input, and `train` / `poses` from a folder of photos with progress and cancel."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from splatray.datasets import load_colmap, load_dataset
from splatray.datasets.capture import initial_points, solve_capture
from splatray.datasets.colmap import camera_to_world, read_model
from splatray.datasets.photos import MAX_LONG_SIDE, downscale_factor
from splatray.datasets.sfm import cam_from_world, pinhole_parameters, pose_errors, prepare_photos, solve_poses, \
    triangulate_views
from splatray.datasets.video import pick_frames, sharpness
from splatray.datasets.views import pixel_coordinates

from test_train_real import LUND_DOOR, upright, write_jpeg

HALF = (243, 363)  # lund_door's photos at half their size, for speed


def reference_model():
    cameras, images, points, _, _ = read_model(LUND_DOOR / "sparse" / "0")
    return {image.name: camera_to_world(image) for image in images}, points


def nearest_distances(points: np.ndarray, reference: np.ndarray, block: int = 2048) -> np.ndarray:
    """Each point's distance to its nearest reference point (brute force, in blocks)."""
    return np.concatenate([np.sqrt(((points[i:i + block, None] - reference[None]) ** 2).sum(-1)).min(1)
                           for i in range(0, len(points), block)])


@pytest.fixture(scope="module")
def half_size_photos(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("photos")
    for photo in sorted((LUND_DOOR / "images").iterdir()):
        with Image.open(photo) as image:
            image.resize(HALF, Image.LANCZOS).save(folder / photo.name, quality=95)
    return folder


@pytest.fixture(scope="module")
def solved(half_size_photos, tmp_path_factory):
    out = tmp_path_factory.mktemp("solved") / "colmap"
    stages = []
    result = solve_capture(half_size_photos, out, threads=2, progress=lambda *event: stages.append(event))
    return result, stages


# --- structure from motion ------------------------------------------------------------------------------------

def test_sfm_registers_every_photo_and_agrees_with_the_shipped_model(solved, half_size_photos):
    result, stages = solved
    assert result.registered == sorted(p.name for p in half_size_photos.iterdir()) and not result.unregistered
    assert result.points > 1000 and result.reprojection_error < 1.0
    assert {stage for stage, _, _ in stages} == {"images", "features", "matching", "mapping"}
    assert stages[-1] == ("mapping", 12, 12)
    _, images, _, _, _ = read_model(result.folder / "sparse" / "0")
    reference, points = reference_model()
    errors = pose_errors(reference, {image.name: camera_to_world(image) for image in images}, points)
    assert errors["max_rotation_deg"] <= 2.0, errors["rotation_deg"]
    assert errors["max_centre_fraction"] <= 0.02, errors["centre_fraction"]
    # The folder is a COLMAP dataset the loader reads, photos copied (the source is not touched).
    views = load_colmap(result.folder).views
    assert len(views) == 12 and views[0].image.shape == (HALF[1], HALF[0], 3)
    summary = json.loads((result.folder / "sfm.json").read_text())
    assert summary["registered"] == result.registered and summary["matcher"] == "exhaustive"


def test_a_finished_solve_is_reused(solved, half_size_photos):
    result, _ = solved
    model = result.folder / "sparse" / "0" / "images.bin"
    before = model.stat().st_mtime_ns
    again = solve_poses(sorted(half_size_photos.iterdir()), result.folder)
    assert again.reused and again.registered == result.registered and model.stat().st_mtime_ns == before


def test_photos_of_two_sizes_get_a_camera_each(half_size_photos, tmp_path):
    folder = tmp_path / "mixed"
    shutil.copytree(half_size_photos, folder)
    smaller = (183, 273)   # 3/8 of the original size: another camera
    for name in ("DSC_0003.JPG", "DSC_0008.JPG"):
        with Image.open(folder / name) as image:
            resized = image.resize(smaller, Image.LANCZOS)
        resized.save(folder / name, quality=95)
    result = solve_capture(folder, tmp_path / "colmap", threads=2)
    assert len(result.registered) == 12
    cameras, images, _, _, _ = read_model(result.folder / "sparse" / "0")
    sizes = {image.name: (cameras[image.camera_id].width, cameras[image.camera_id].height) for image in images}
    assert sizes["DSC_0003.JPG"] == sizes["DSC_0008.JPG"] == smaller and sizes["DSC_0001.JPG"] == HALF
    views = {view.name: view for view in load_colmap(result.folder).views}
    assert views["DSC_0003.JPG"].image.shape == (smaller[1], smaller[0], 3)


# --- points from known poses --------------------------------------------------------------------------------

def test_pinhole_and_pose_of_a_view_project_as_the_view_does():
    scene = load_colmap(LUND_DOOR, resolution=4, max_views=3)
    for view in scene.views:
        fx, fy, cx, cy = pinhole_parameters(view)
        rotation, translation = cam_from_world(view)
        local = scene.points @ rotation.T + translation
        u, v, inside = pixel_coordinates(view, scene.points)
        assert inside.sum() > 100
        np.testing.assert_allclose(fx * local[inside, 0] / local[inside, 2] + cx, u[inside], atol=1e-6)
        np.testing.assert_allclose(fy * local[inside, 1] / local[inside, 2] + cy, v[inside], atol=1e-6)


def test_points_triangulated_from_the_known_poses_lie_on_the_shipped_points(tmp_path):
    scene = load_colmap(LUND_DOOR, resolution=2)
    points, colors = triangulate_views(scene.views, tmp_path / "work", threads=2)
    assert len(points) > 1000 and colors.shape == points.shape and 0 <= colors.min() and colors.max() <= 1
    low, high = np.percentile(scene.points, [1, 99], axis=0)
    extent = np.linalg.norm(high - low)
    assert np.median(nearest_distances(points, scene.points)) <= 0.01 * extent


def test_initialisation_triangulates_for_posed_photos_without_points(tmp_path):
    dataset = load_dataset(LUND_DOOR, resolution=2)
    dataset.points = dataset.points[:0]   # the points withheld
    points, colors, start = initial_points(dataset, tmp_path / "work", threads=2)
    assert start.kind == "triangulated" and start.points == len(points) > 200
    assert not (tmp_path / "work").exists()
    _, _, random = initial_points(dataset, tmp_path / "work", mode="random")
    assert random.kind == "random"


# --- video ----------------------------------------------------------------------------------------------------

def _textured_frame(rng, width=96, height=64, block=4) -> np.ndarray:
    """Grey blocks of random levels (a video codec keeps them; per-pixel colour noise it does not)."""
    levels = rng.random((height // block, width // block)) * 255
    return np.repeat(np.repeat(levels, block, 0), block, 1)[..., None].repeat(3, 2).astype(np.uint8)


def _blurred(frame: np.ndarray, radius: int = 3) -> np.ndarray:
    out = frame.astype(np.float32)
    for axis in (0, 1):
        out = sum(np.roll(out, shift, axis) for shift in range(-radius, radius + 1)) / (2 * radius + 1)
    return out.astype(np.uint8)


def test_the_sharpest_frame_of_each_window_is_kept(tmp_path):
    import av

    rng = np.random.default_rng(1)
    rate, windows, per_window = 10, 4, 5   # 2 frames per second: a window is 5 frames
    sharp_at = [1, 8, 12, 19]              # one sharp frame in each window, the others blurred
    frames = [_textured_frame(rng) for _ in range(windows * per_window)]
    shown = [frame if index in sharp_at else _blurred(frame) for index, frame in enumerate(frames)]
    video = tmp_path / "walk.mp4"
    with av.open(str(video), "w") as container:
        stream = container.add_stream("mpeg4", rate=rate)
        stream.width, stream.height, stream.pix_fmt = 96, 64, "yuv420p"
        stream.options = {"qscale": "1"}
        for pixels in shown:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(pixels, format="rgb24")))
        container.mux(stream.encode())
    progress = []
    names = pick_frames(video, tmp_path / "images", fps=2, progress=lambda *event: progress.append(event))
    assert names == [f"frame_{i:05d}.jpg" for i in range(windows)] and progress[-1] == ("frames", 4, 4)
    for name, index in zip(names, sharp_at):
        kept = np.asarray(Image.open(tmp_path / "images" / name).convert("RGB"), np.float32)
        errors = [np.abs(kept - candidate).mean() for candidate in shown]
        assert int(np.argmin(errors)) == index
    assert sharpness(frames[0].mean(2)) > 4 * sharpness(_blurred(frames[0]).mean(2))
    # A cap on the count widens the windows.
    assert len(pick_frames(video, tmp_path / "capped", fps=10, max_frames=3)) == 3


def test_a_video_that_does_not_decode_names_the_file(tmp_path):
    video = tmp_path / "broken.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 8)
    with pytest.raises(ValueError, match=r"broken\.mp4: not a video the decoder can read"):
        pick_frames(video, tmp_path / "images")


# --- bad input ----------------------------------------------------------------------------------------------

def test_too_few_photos_and_unreadable_ones_are_named(tmp_path):
    folder = tmp_path / "two"
    folder.mkdir()
    for name in ("a.jpg", "b.jpg"):
        shutil.copy(LUND_DOOR / "images" / "DSC_0001.JPG", folder / name)
    (folder / "c.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ValueError, match=r"two: 2 usable image\(s\); structure from motion needs at least 3 "
                                         r"\(.*c\.jpg: not an image that can be read"):
        solve_capture(folder, tmp_path / "out")
    assert sorted(p.name for p in folder.iterdir()) == ["a.jpg", "b.jpg", "c.jpg"]   # the source untouched


def test_photos_that_do_not_register_are_listed(tmp_path):
    folder = tmp_path / "noise"
    folder.mkdir()
    rng = np.random.default_rng(3)
    for index in range(4):
        Image.fromarray(_textured_frame(rng, 160, 120)).save(folder / f"noise_{index}.png")
    with pytest.raises(ValueError, match=r"registered 0 of 4 photos .*not registered: noise_0\.png, noise_1\.png"):
        solve_capture(folder, tmp_path / "out", threads=2)
    assert not (tmp_path / "out" / "sparse").exists()


def test_exif_orientation_is_honoured_before_sfm(tmp_path):
    stored = np.zeros((16, 24, 3), np.uint8)
    stored[:8, :12] = (250, 10, 10)   # an asymmetric pattern: red top-left block, green bottom rows
    stored[-4:] = (10, 250, 10)
    for orientation in (1, 6, 3):
        write_jpeg(tmp_path / f"o{orientation}.jpg", stored, orientation)
    names, sizes, skipped = prepare_photos(sorted(tmp_path.glob("o*.jpg")), tmp_path / "images")
    assert not skipped and sizes == {"o1.jpg": (24, 16), "o3.jpg": (24, 16), "o6.jpg": (16, 24)}
    for orientation in (1, 6, 3):
        with Image.open(tmp_path / f"o{orientation}.jpg") as source:
            decoded = np.asarray(source.convert("RGB"), np.int16)   # the stored pixels, as JPEG keeps them
        with Image.open(tmp_path / "images" / f"o{orientation}.jpg") as image:
            assert image.getexif().get(0x0112, 1) == 1
            pixels = np.asarray(image.convert("RGB"), np.int16)
        assert np.abs(pixels - upright(decoded, orientation)).max() <= (0 if orientation == 1 else 24)


def test_resolution_default_brings_long_photos_to_the_limit():
    assert downscale_factor(None, 486, 726) == 1
    assert downscale_factor(None, 1080, 1920) == 2 and downscale_factor(None, 4032, 3024) == 3
    assert max(4032, 3024) / 3 <= MAX_LONG_SIDE < max(4032, 3024) / 2
    assert downscale_factor(4, 1080, 1920) == 4


# --- the command line -----------------------------------------------------------------------------------------

def _splatray(*arguments, **options):
    return subprocess.run([sys.executable, "-m", "splatray", *map(str, arguments)], capture_output=True,
                          text=True, timeout=600, **options)


def test_train_from_a_folder_of_photos_solves_then_trains(solved, half_size_photos, tmp_path):
    result, _ = solved
    out = tmp_path / "run"
    shutil.copytree(result.folder, out / "colmap")   # a solve in place: `train` reuses it, as --resume does
    run = _splatray("train", half_size_photos, "--out", out, "--iterations", 20, "--patch", 32, "--sh-degree", 0,
                    "--threads", 2, "--progress", "none")
    assert run.returncode == 0, run.stderr[-2000:]
    assert "reused: 12 of 12 photos registered" in run.stderr
    scores = json.loads((out / "eval.json").read_text())
    assert scores["poses"]["registered"] == 12 and scores["initialisation"]["kind"] == "points"
    assert scores["resolution"] == "auto" and scores["image_sizes"] == [list(HALF)]
    assert scores["axes"] == "RDF" and (out / "point_cloud.ply").is_file()


def test_poses_stops_cleanly_on_sigterm(half_size_photos, tmp_path):
    out = tmp_path / "model"
    process = subprocess.Popen([sys.executable, "-m", "splatray", "poses", str(half_size_photos), "--out", str(out),
                                "--progress", "json", "--threads", "2"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    for line in process.stdout:
        event = json.loads(line)
        if event.get("stage") == "features" and event["done"] >= 2:
            break
    process.send_signal(signal.SIGTERM)
    _, errors = process.communicate(timeout=60)
    assert process.returncode == 130, errors[-2000:]
    assert not (out / "sparse").exists() and not (out / "sfm.json").exists()
    assert not [p for p in out.rglob(".*.tmp")]
