"""Display-referred splats (docs/rendering_model.md, Colour): a PNG from the CLI shows the composite the splats were
trained to show, against the independent reference (reference.py) on real trained scenes; EXR holds its
sRGB-decoded version; a cloud in the linear colour space is carried as it is."""

from __future__ import annotations

import functools

import numpy as np
import OpenImageIO as oiio
import pytest

import splatray as sr
from splatray.cli import main
from splatray.metrics import psnr

from reference import render_reference
from test_render_real import SCENES, framing_camera

DISPLAY_DB = 45.0  # 8-bit output against the exact composite
DOWNSCALE = 8      # each scene's whole view at 1/8 of test_render_real's size (the reference is brute force)


def srgb_encode(x):
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def srgb_decode(x):
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def read_straight(path) -> np.ndarray:
    """A file's pixels as stored: colour not multiplied by alpha (OIIO associates alpha on read by default)."""
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    image = oiio.ImageInput.open(str(path), config)
    try:
        return image.read_image(oiio.FLOAT)
    finally:
        image.close()


@functools.lru_cache(maxsize=None)
def window(data_dir, name):
    """The cloud, a camera framing it, the exact composite it sees (over transparent black): the reference's
    composite itself (its colour space "linear"), decoded here where the test needs it."""
    cloud = sr.load(data_dir / "splats" / name)
    direction, width, height = SCENES[name]
    cam = framing_camera(cloud, direction, width // DOWNSCALE, height // DOWNSCALE)
    return cloud, cam, render_reference(cloud, cam, color_space="linear").rgba


def cli_render(tmp_path, data_dir, name, cam, out: str, *extra) -> np.ndarray:
    eye = cam.matrix[:3, 3]
    target = eye - cam.matrix[:3, 2]  # the camera looks down its -Z
    up = cam.matrix[:3, 1]
    path = tmp_path / out
    argv = ["render", str(data_dir / "splats" / name), "--out", str(path), "--width", str(cam.width),
            "--height", str(cam.height), "--fov", repr(cam.fov_x_deg), "--eye", *map(repr, eye), "--target",
            *map(repr, target), "--up", *map(repr, up), "--quiet", *extra]
    assert main(argv) == 0
    return read_straight(path)


@pytest.mark.parametrize("name", list(SCENES))
def test_cli_png_shows_the_trained_composite(tmp_path, data_dir, name):
    cloud, cam, composite = window(data_dir, name)
    png = cli_render(tmp_path, data_dir, name, cam, "view.png")
    over_black = png[..., :3] * png[..., 3:]
    expected = np.clip(composite[..., :3], 0, 1)
    assert composite[..., 3].mean() > 0.2, f"{name}: the view must show the object"
    db = psnr(over_black, expected)
    assert db >= DISPLAY_DB, f"{name}: PNG over black vs the exact composite {db:.2f} dB, need {DISPLAY_DB}"
    # Teeth: the washed-out image (the composite taken as scene-linear, then sRGB-encoded) is far off, and so is
    # the decoding of each splat before compositing wherever splats are partly transparent (Blender 5.3's way).
    washed = srgb_encode(composite[..., :3] / np.maximum(composite[..., 3:], 1e-12)) * composite[..., 3:]
    assert psnr(washed, expected) < DISPLAY_DB - 15


def test_exr_holds_the_decoded_composite(tmp_path, data_dir):
    name = "seal.splat"
    _, cam, composite = window(data_dir, name)
    exr = cli_render(tmp_path, data_dir, name, cam, "view.exr")
    alpha = composite[..., 3:]
    decoded = srgb_decode(composite[..., :3] / np.maximum(alpha, 1e-12)) * alpha
    np.testing.assert_allclose(exr[..., 3:4], alpha, atol=1e-4)
    assert psnr(exr[..., :3], decoded) >= 60


def test_linear_cloud_is_carried_as_it_is(tmp_path, data_dir):
    """A cloud trained on linear data: the engine's image is its composite; the PNG its sRGB encoding."""
    name = "donut.ply"
    _, cam, composite = window(data_dir, name)
    exr = cli_render(tmp_path, data_dir, name, cam, "linear.exr", "--color-space", "linear")
    assert psnr(exr[..., :4], composite) >= 60


def test_a_glb_declaring_linear_colours_renders_them_as_they_are(tmp_path, data_dir):
    """KHR_gaussian_splatting's colorSpace reaches the render: the donut written as a glb that declares
    lin_rec709_display renders, with no --color-space, as its composite itself (as a linear cloud does)."""
    name = "donut.ply"
    cloud, cam, composite = window(data_dir, name)
    (tmp_path / "splats").mkdir()
    sr.save(sr.load(data_dir / "splats" / name), tmp_path / "splats" / "donut.glb", colour_space="lin_rec709_display")
    exr = cli_render(tmp_path, tmp_path, "donut.glb", cam, "declared.exr")
    assert psnr(exr[..., :4], composite) >= 60


def test_the_trainers_record_beside_a_file_sets_its_colour_space(tmp_path, data_dir):
    """A cloud whose eval.json (the trainer's record) says linear renders as its composite without a flag; a
    record naming no known colour space is an error naming the record."""
    import json
    import shutil
    name = "donut.ply"
    _, cam, composite = window(data_dir, name)
    (tmp_path / "splats").mkdir()
    shutil.copy(data_dir / "splats" / name, tmp_path / "splats" / name)
    record = tmp_path / "splats" / "eval.json"
    record.write_text(json.dumps({"color_space": "linear"}))
    exr = cli_render(tmp_path, tmp_path, name, cam, "recorded.exr")
    assert psnr(exr[..., :4], composite) >= 60
    record.write_text(json.dumps({"color_space": "acescg"}))
    with pytest.raises(ValueError, match=r"eval\.json: color_space 'acescg'"):
        sr.io.recorded_color_space(tmp_path / "splats" / name)


def test_a_segment_decodes_only_its_display_referred_share():
    """Two clouds in one segment, one sRGB and one linear: the linear one's light is carried as it is, the sRGB
    one's composite decoded (here each is alone on its own half of the view, and both overlap in the middle)."""
    def slab(x0, color):
        xs = np.linspace(x0, x0 + 1.0, 12)
        x, y = np.meshgrid(xs, np.linspace(-0.5, 0.5, 12))
        n = x.size
        means = np.stack([x.ravel(), y.ravel(), np.zeros(n)], 1)
        return sr.GaussianCloud.from_colors(means, np.full((n, 3), 0.08), np.tile([1, 0, 0, 0], (n, 1)),
                                            np.full(n, 0.6), np.tile(color, (n, 1)))
    srgb_cloud, linear_cloud = slab(-1.0, (0.6, 0.3, 0.2)), slab(0.0, (0.6, 0.3, 0.2))
    cam = sr.Camera.orthographic((0, 0, 5), (0, 0, 0), (0, 1, 0), 3.0, 30, 10)
    scene = sr.Scene()
    scene.add_cloud(srgb_cloud)
    scene.add_cloud(linear_cloud, color_space="linear")
    both = sr.render(scene, cam, method="exact").rgba
    raw = sr.Scene()
    raw.add_cloud(srgb_cloud, color_space="linear")
    raw.add_cloud(linear_cloud, color_space="linear")
    composite = sr.render(raw, cam, method="exact").rgba
    np.testing.assert_allclose(both[..., 3], composite[..., 3], atol=1e-6)
    left, right = (slice(None), slice(2, 8)), (slice(None), slice(22, 28))
    alpha = composite[left][..., 3:]
    np.testing.assert_allclose(both[left][..., :3], srgb_decode(composite[left][..., :3] / alpha) * alpha, atol=1e-5)
    np.testing.assert_allclose(both[right], composite[right], atol=1e-6)


def test_color_space_is_checked():
    cloud = sr.GaussianCloud.from_colors(np.zeros((1, 3)), np.full((1, 3), 0.1), [[1, 0, 0, 0]], [0.5], [[0.5] * 3])
    with pytest.raises(ValueError, match="color_space 'rec709'"):
        sr.Scene().add_cloud(cloud, color_space="rec709")
