"""Denoising through the add-on (its default for final renders): F12 and the viewport of a path-traced scene
come closer to its converged render, and each of Cycles' options (passes, prefilter, quality) reaches the
denoiser."""

from __future__ import annotations

import time

import numpy as np
import pytest

from splatray.denoise import DenoiseSettings, denoise

from addon_helpers import add_camera, engine_render, psnr, render_layers, synced

WIDTH, HEIGHT = 64, 48
CONVERGED_SPP = 256


def lit_box_scene(bpy, scene) -> None:
    """A box on a floor under an area light, seen from above: the floor and the box, four fifths of the frame, are
    path-traced (noisy at 4 samples)."""
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0.0, 0.0, 0.3))
    light = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", "AREA"))
    light.data.energy, light.data.size = 60.0, 1.0
    light.location = (0.8, 0.0, 2.0)  # facing down (its local -Z)
    scene.collection.objects.link(light)
    add_camera(bpy, scene, location=(0.0, -3.5, 2.5), target=(0.0, 0.0, 0.2), size=(WIDTH, HEIGHT))
    scene.splatray.samples = 4
    bpy.context.view_layer.update()


@pytest.fixture
def lit_box(bpy_scene, addon):
    import bpy
    lit_box_scene(bpy, bpy_scene)
    bpy_scene.splatray.use_denoising = True  # the add-on's default, which the other tests turn off
    converged = engine_render(addon, bpy_scene, spp=CONVERGED_SPP).rgba
    return bpy_scene, converged


def test_f12_denoises_toward_the_converged_render(lit_box, addon, tmp_path):
    """Denoising on, as the add-on ships (Cycles' defaults: albedo and normal guides, accurate prefilter, high
    quality): F12 is the denoiser's image of the noisy render, and much closer to the converged one (measured:
    22.6 dB noisy, 31.7 denoised; the other options of OPTIONS 29.9 to 31.4, the viewport's 30.2)."""
    import bpy
    scene, converged = lit_box
    settings = scene.splatray
    assert settings.bl_rna.properties["use_denoising"].default
    assert settings.denoise_settings() == DenoiseSettings()
    f12 = render_layers(bpy, scene, tmp_path / "denoised.exr")["Combined"]
    noisy = engine_render(addon, scene)
    assert (noisy.surface_coverage > 0).mean() > 0.5  # most pixels are path-traced
    np.testing.assert_allclose(f12, denoise(noisy, DenoiseSettings()), rtol=0, atol=1e-6)
    before, after = psnr(noisy.rgba, converged), psnr(f12, converged)
    assert after > before + 6, (before, after)


# On this scene each gives an image that differs from every other's somewhere by over 0.15 (measured), so an
# option that did not reach the denoiser would fail the comparison below (the options that change nothing here,
# such as a prefilter without guides, are left out).
OPTIONS = [("RGB_ALBEDO_NORMAL", "ACCURATE", "HIGH"), ("RGB_ALBEDO_NORMAL", "NONE", "HIGH"),
           ("RGB_ALBEDO_NORMAL", "FAST", "HIGH"), ("RGB_ALBEDO_NORMAL", "ACCURATE", "BALANCED"),
           ("RGB_ALBEDO_NORMAL", "ACCURATE", "FAST"), ("RGB_ALBEDO", "ACCURATE", "HIGH"), ("RGB", "NONE", "HIGH")]


def test_every_denoising_option_reaches_the_denoiser(lit_box, addon, tmp_path):
    import bpy
    scene, converged = lit_box
    settings = scene.splatray
    noisy = engine_render(addon, scene)
    images = []
    for passes, prefilter, quality in OPTIONS:
        settings.denoising_input_passes, settings.denoising_prefilter = passes, prefilter
        settings.denoising_quality = quality
        f12 = render_layers(bpy, scene, tmp_path / f"{passes}_{prefilter}_{quality}.exr")["Combined"]
        expected = denoise(noisy, DenoiseSettings(passes, prefilter, quality))
        np.testing.assert_allclose(f12, expected, rtol=0, atol=1e-6, err_msg=f"{passes} {prefilter} {quality}")
        assert psnr(f12, converged) > psnr(noisy.rgba, converged) + 6
        images.append(f12)
    for i in range(len(images)):
        for j in range(i):
            assert np.abs(images[i] - images[j]).max() > 0.05, (OPTIONS[i], OPTIONS[j])


def test_viewport_denoises_toward_the_converged_render(lit_box, addon):
    """The viewport's own options (Cycles' viewport defaults: albedo guide, fast prefilter, balanced quality):
    its full-resolution level is the denoiser's image of the preview render."""
    import splatray as sr
    scene, converged = lit_box
    settings = scene.splatray
    settings.use_preview_denoising, settings.preview_samples = True, 4
    denoising = settings.denoise_settings(preview=True)
    assert denoising == DenoiseSettings("RGB_ALBEDO", "FAST", "BALANCED")
    result, camera = synced(addon, scene)
    options = settings.engine_settings(preview=True, film_transparent=scene.render.film_transparent)
    job = addon.viewport.ProgressiveRender(result.scene, camera, options, denoising)
    deadline = time.time() + 60
    while not job.done and time.time() < deadline:
        time.sleep(0.01)
    assert job.done and job.error is None
    rgba, level = job.latest
    assert level == 1
    noisy = sr.render(result.scene, camera, outputs=("rgba", "surface_coverage", "denoising_albedo"), **options)
    np.testing.assert_allclose(rgba[::-1], denoise(noisy, denoising), rtol=0, atol=1e-6)
    assert psnr(rgba[::-1], converged) > psnr(noisy.rgba, converged) + 6
