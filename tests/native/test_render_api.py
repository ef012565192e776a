"""The render entry point and the CLI: progress and cancel, storage order, outputs on disk, bad input."""

import subprocess
import sys

import numpy as np
import pytest

import splatray as sr
from splatray import _core
from splatray.cloud import morton_order
from splatray.imageio import read_image


@pytest.fixture(scope="module")
def donut(data_dir):
    return sr.load(data_dir / "splats" / "donut.ply")


def test_progress_reaches_one_and_cancel_stops(donut):
    cam = sr.Camera.framing(donut.means, 96, 64, 40)
    seen = []
    full = sr.render(donut, cam, progress=lambda f: seen.append(f))
    assert seen[0] == 0.0 and seen[-1] == 1.0 and all(a <= b for a, b in zip(seen, seen[1:]))
    assert np.array_equal(full.rgba, sr.render(donut, cam).rgba), "chunked rendering must not change the image"
    # A cancel asked at the first call stops before any work: deterministic however fast the machine (a cancel in
    # the middle of a render is test_cancel's).
    with pytest.raises(sr.RenderCancelled, match="before it began"):
        sr.render(donut, cam, progress=lambda f: False)


def test_storage_order_is_invisible(donut):
    # The engine stores Gaussians along a Morton curve; the image must not depend on it.
    cam = sr.Camera.framing(donut.means, 64, 64, 40)
    images = []
    for spatial_order in (True, False):
        scene = sr.Scene()
        scene.add_cloud(donut, spatial_order=spatial_order)
        images.append(sr.render(scene, cam, method="exact").rgba)
    assert images[0][..., 3].mean() > 0.2
    # Only peaks that round to the same float32 are ordered by storage index: a handful of pixels, slightly.
    difference = np.abs(images[0] - images[1]).max(-1)
    assert (difference > 1e-6).mean() < 0.01 and difference.max() < 1e-3


def test_morton_order_is_a_stable_sort_along_the_curve(donut):
    order = morton_order(donut.means)
    assert np.array_equal(np.sort(order), np.arange(len(donut)))
    # The codes, independently: each axis's 10-bit cell of the bounding box, bits interleaved x first.
    lower, upper = donut.means.min(0), donut.means.max(0)
    cells = np.clip((donut.means - lower) / (upper - lower) * np.float32(1023), 0, 1023).astype(np.int64)
    codes = sum(((cells[:, axis] >> bit) & 1) << (3 * bit + axis) for bit in range(10) for axis in range(3))
    steps = np.diff(codes[order])
    assert (steps >= 0).all() and (steps > 0).sum() > len(donut) // 4
    assert (np.diff(order.astype(np.int64))[steps == 0] > 0).all()  # equal codes keep the cloud's order


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "splatray", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_cli_writes_exr_with_depth_and_png(donut, data_dir, tmp_path):
    source = data_dir / "splats" / "donut.ply"
    exr, png = tmp_path / "donut.exr", tmp_path / "donut.png"
    for out in (exr, png):
        result = run_cli("render", source, "--out", out, "--width", 48, "--height", 32, "--quiet")
        assert result.returncode == 0, result.stderr
    pixels = read_image(exr)
    assert pixels.shape == (32, 48, 5)
    cam = sr.Camera.framing(donut.means, 48, 32, 50)
    direct = sr.render(donut, cam)
    assert np.abs(pixels[..., :4] - direct.rgba).max() < 1e-6, "the CLI's default camera frames the cloud"
    covered = direct.rgba[..., 3] > 0
    assert np.allclose(pixels[covered, 4], direct.depth[covered], rtol=1e-6)
    shown = read_image(png)
    assert shown.shape == (32, 48, 4) and shown[..., 3].max() > 0.9


def test_cli_reports_bad_input_and_writes_nothing(tmp_path):
    broken = tmp_path / "broken.ply"
    broken.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nend_header\n")
    out = tmp_path / "out.png"
    result = run_cli("render", broken, "--out", out, "--quiet")
    assert result.returncode == 1
    assert "broken.ply" in result.stderr and "error" in result.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.png*"))
