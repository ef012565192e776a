"""The denoiser (splatray.denoise, OpenImageDenoise): a splat-only view is left as it is; a path-traced one comes
closer to its converged image."""

from __future__ import annotations

import numpy as np
import pytest

import splatray as sr
from splatray.denoise import DenoiseSettings, denoise
from splatray.metrics import psnr

SPLAT_ONLY_DB = 45.0


def test_a_splat_only_view_is_left_as_it_is(data_dir):
    cloud = sr.load(data_dir / "splats" / "seal.splat")
    image = sr.render(cloud, sr.Camera.framing(cloud.means, 64, 48, 50.0, up=(0, -1, 0)), spp=4)
    assert image.rgba[..., 3].mean() > 0.1
    assert psnr(denoise(image), image.rgba) >= SPLAT_ONLY_DB


def lit_plane_scene() -> sr.Scene:
    scene = sr.Scene()
    floor = scene.add_material(sr.Material(base_color=(0.6, 0.5, 0.4), roughness=0.6))
    v = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], np.float32)
    scene.add_mesh(v, [(0, 1, 2), (0, 2, 3)], material_ids=[floor, floor])
    box = np.array([[x, y, z] for z in (0.0, 0.6) for y in (-0.3, 0.3) for x in (-0.3, 0.3)], np.float32)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    scene.add_mesh(box, [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], material_ids=[floor] * 12)
    above = np.eye(4)
    above[:3, 3] = (0.8, 0.0, 2.0)  # facing down (its local -Z)
    scene.add_light(sr.Light.area(above, 200.0, (1, 1, 1), size=1.0))
    return scene


@pytest.mark.parametrize("input_passes", ["RGB", "RGB_ALBEDO_NORMAL"])
def test_a_noisy_render_comes_closer_to_its_converged_image(input_passes):
    scene = lit_plane_scene()
    cam = sr.Camera.look_at((0, -3.5, 2.5), (0, 0, 0.2), (0, 0, 1), 50, 64, 48)
    converged = sr.render(scene, cam, spp=256, transparent_background=False).rgba
    noisy = sr.render(scene, cam, spp=4, seed=1, transparent_background=False)
    assert (noisy.surface_coverage > 0).mean() > 0.5
    before = psnr(noisy.rgba, converged)
    after = psnr(denoise(noisy, DenoiseSettings(input_passes=input_passes)), converged)
    print(f"{input_passes}: noisy {before:.2f} dB, denoised {after:.2f} dB")
    assert after > before + 6


def test_options_are_checked():
    with pytest.raises(ValueError, match="prefilter 'SLOW'"):
        DenoiseSettings(prefilter="SLOW")
