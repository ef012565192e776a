"""Samples per pixel: adaptive sampling stops converged pixels early; auxiliary outputs (issue 3)."""

import numpy as np

import splatray as sr
from splatray.metrics import psnr


def lit_floor_scene() -> sr.Scene:
    """A grey floor lit by a sun (noise-free: no indirect light) and, on one half, by a large area light."""
    scene = sr.Scene()
    grey = scene.add_material(sr.Material(base_color=(0.6, 0.5, 0.4), specular=0.0))
    scene.add_mesh(np.array([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]], np.float32), [[0, 1, 2], [0, 2, 3]],
                   material_ids=[grey, grey])
    scene.add_light(sr.Light.sun((0.2, 0.1, -1.0), strength=2.0))
    area = np.eye(4)
    area[:3, 3] = (1.5, 0.0, 1.0)
    scene.add_light(sr.Light.area(area, power=60.0, size=1.5))
    return scene


def test_adaptive_sampling_spends_samples_where_the_noise_is():
    scene = lit_floor_scene()
    cam = sr.Camera.orthographic((0, 0, 5), (0, 0, 0), (0, 1, 0), 6.0, 48, 32)
    full = sr.render(scene, cam, spp=128)
    adaptive = sr.render(scene, cam, spp=128, adaptive_threshold=0.01, adaptive_min_samples=16)
    assert (full.samples == 128).all()
    far_from_area = adaptive.samples[:, :12]    # x < -1.5: the area light adds little noise there
    under_area = adaptive.samples[:, 30:42]      # x in 1.5..3
    assert far_from_area.mean() < under_area.mean(), (far_from_area.mean(), under_area.mean())
    assert adaptive.samples.sum() < 0.8 * full.samples.sum()
    assert psnr(adaptive.rgba, full.rgba) > 35


def test_denoising_guides_and_normal_of_a_diffuse_floor():
    scene = lit_floor_scene()
    cam = sr.Camera.look_at((0, -3, 3), (0, 0, 0), (0, 0, 1), 40, 32, 24)
    img = sr.render(scene, cam, spp=2)
    covered = img.alpha > 0.999
    assert covered.mean() > 0.9
    assert np.allclose(img.denoising_albedo[covered], (0.6, 0.5, 0.4), atol=1e-5)
    assert np.allclose(img.normal[covered], (0, 0, 1), atol=1e-5)
    assert np.allclose(img.denoising_normal[covered], (0, 0, 1), atol=1e-5)


def test_the_denoising_guides_see_past_a_mirror():
    """Cycles' denoising guides: a mirror floor's pixels take the albedo (tinted by the mirror) and normal of the
    green wall it reflects, while the normal output keeps the mirror's own."""
    scene = sr.Scene()
    mirror = scene.add_material(sr.Material(base_color=(0.9, 0.9, 0.9), metallic=1.0, roughness=0.0))
    green = (0.2, 0.7, 0.3)
    wall = scene.add_material(sr.Material(base_color=green, specular=0.0))
    scene.add_mesh(np.array([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0]], np.float32), [[0, 1, 2], [0, 2, 3]],
                   material_ids=[mirror, mirror])
    scene.add_mesh(np.array([[-4, 2, 0], [4, 2, 0], [4, 2, 6], [-4, 2, 6]], np.float32), [[0, 2, 1], [0, 3, 2]],
                   material_ids=[wall, wall])
    scene.add_light(sr.Light.sun((0.2, 0.1, -1.0), strength=2.0))
    img = sr.render(scene, sr.Camera.look_at((0, -3, 3), (0, 0, 0), (0, 0, 1), 40, 32, 24), spp=2)
    on_mirror = np.all(np.abs(img.normal - (0, 0, 1)) < 1e-4, axis=-1)
    sees_wall = on_mirror & np.all(np.abs(img.denoising_normal - (0, -1, 0)) < 1e-4, axis=-1)
    assert sees_wall.mean() > 0.3, sees_wall.mean()
    albedo = img.denoising_albedo[sees_wall]
    tint = albedo[:, 1] / green[1]  # the mirror's Fresnel reflectance: its base colour, rising at grazing angles
    assert np.all((tint > 0.89) & (tint < 1.0)), (tint.min(), tint.max())
    np.testing.assert_allclose(albedo, tint[:, None] * np.array(green), rtol=1e-4)
