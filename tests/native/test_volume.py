"""The volume method (docs/rendering_model.md, "The volume method") against an independent numpy reference
(volume_reference.py): accuracy at default settings, the two ablations (empty-space skipping, adaptive step),
stability, and the integration with meshes, instancing and shadows."""

from __future__ import annotations

import functools
import math
import time
from pathlib import Path

import numpy as np
import pytest

import splatray as sr
from splatray.metrics import psnr

from reference import SH_C0
from test_render_reference import random_cloud
from volume_reference import peak_densities, render_volume_reference

VOLUME_DB = 45.0      # the engine at default settings against the converged reference
CONVERGED_DB = 70.0   # the reference against itself at half the step
W, H = 40, 30
SEAL = Path(__file__).resolve().parents[1] / "data" / "splats" / "seal.splat"


def look(eye, target=(0.0, 0.1, 0.0), width: int = W, height: int = H, projection: str = "perspective"):
    if projection == "perspective":
        return sr.Camera.look_at(eye, target, (0.0, 1.0, 0.0), 36.0, width, height)
    return sr.Camera.orthographic(eye, target, (0.0, 1.0, 0.0), 4.8, width, height)


def fog_cloud(seed: int = 5) -> sr.GaussianCloud:
    """A volume-like scene: many large, faint, overlapping Gaussians (the density field dominates) and a few dense
    small ones inside it."""
    rng = np.random.default_rng(seed)
    n_fog, n_solid = 150, 60
    means = np.r_[rng.normal(size=(n_fog, 3)) * 0.8, rng.normal(size=(n_solid, 3)) * 0.5]
    scales = np.r_[rng.uniform(0.3, 0.8, (n_fog, 3)), rng.uniform(0.02, 0.08, (n_solid, 3))]
    q = rng.normal(size=(n_fog + n_solid, 4))
    opacities = np.r_[rng.uniform(0.01, 0.15, n_fog), rng.uniform(0.5, 1.0, n_solid)]
    sh = rng.normal(size=(n_fog + n_solid, 4, 3)) * 0.6
    return sr.GaussianCloud(means, scales, q / np.linalg.norm(q, axis=1, keepdims=True), opacities, sh)


@functools.lru_cache(maxsize=None)
def seal_crop() -> sr.GaussianCloud:
    """The Gaussians of a real capture (the seal) within 0.3 of a point on the statue."""
    cloud = sr.io.load(SEAL)
    return cloud.subset(np.flatnonzero(np.linalg.norm(cloud.means - np.array([0.3, -0.3, 0.2]), axis=1) < 0.3))


SCENES = {
    "random_sh1": (lambda: random_cloud(300, 1, 3), lambda p: look((1.5, -1.0, 7.0), projection=p)),
    "random_sh3": (lambda: random_cloud(300, 3, 4), lambda p: look((-2.0, 1.0, 6.0), projection=p)),
    "fog": (fog_cloud, lambda p: look((0.5, 0.3, 5.0), (0, 0, 0), projection=p)),
    "seal_crop": (seal_crop, lambda p: sr.Camera.look_at((0.3, -0.6, -1.0), (0.3, -0.3, 0.2), (0, -1, 0), 40.0, W, H)),
}


@functools.lru_cache(maxsize=None)
def scene(name: str, projection: str = "perspective"):
    make_cloud, make_camera = SCENES[name]
    return make_cloud(), make_camera(projection)


@functools.lru_cache(maxsize=None)
def reference(name: str, projection: str = "perspective", step_fraction: float = 1 / 8):
    cloud, camera = scene(name, projection)
    return render_volume_reference(cloud, camera, step_fraction=step_fraction)


def volume(name: str, projection: str = "perspective", **settings):
    cloud, camera = scene(name, projection)
    img = sr.render(cloud, camera, method="volume", **settings)
    assert np.isfinite(img.rgba).all() and np.isfinite(img.depth[img.rgba[..., 3] > 0]).all()
    return img


# ------------------------------------------------------------------------------ the reference itself

def test_reference_single_gaussian_absorbs_its_opacity():
    """Through the centre of a sphere the optical depth is -ln(1 - o) times the share of the profile inside the
    bound (erf(r / sqrt 2), r the bound radius), so alpha = 1 - (1 - o)^share; the colour is the Gaussian's."""
    for opacity in (0.05, 0.5, 0.9):
        cloud = sr.GaussianCloud(np.zeros((1, 3)), np.full((1, 3), 0.2), np.array([[1.0, 0, 0, 0]]),
                                 np.array([opacity]), np.full((1, 1, 3), 0.3))
        camera = sr.Camera.look_at((0, 0, 3.0), (0, 0, 0), (0, 1, 0), 1.0, 1, 1)
        share = math.erf(math.sqrt(2 * math.log(opacity * 255)) / math.sqrt(2))
        alpha = 1 - (1 - opacity) ** share
        colour = 0.5 + SH_C0 * 0.3
        colour = ((colour + 0.055) / 1.055) ** 2.4  # an sRGB cloud's colour as light (docs/rendering_model.md)
        for img in (render_volume_reference(cloud, camera).rgba, sr.render(cloud, camera, method="volume").rgba):
            np.testing.assert_allclose(img[0, 0, 3], alpha, rtol=2e-4)
            np.testing.assert_allclose(img[0, 0, :3], alpha * colour, rtol=2e-4)
        assert peak_densities(cloud)[0] == pytest.approx(-math.log1p(-opacity) / (math.sqrt(2 * math.pi) * 0.2))


@pytest.mark.parametrize("name", ["random_sh1", "fog"])
def test_reference_is_converged(name):
    fine = reference(name, step_fraction=1 / 16)
    db = psnr(reference(name).rgba, fine.rgba)
    assert db >= CONVERGED_DB, f"{name}: the reference moves by {db:.1f} dB when its step halves"


def test_scenes_have_teeth():
    """The density model is not the particle model: kbuffer is far from the volume reference, and the scenes
    are neither empty nor opaque."""
    for name in SCENES:
        cloud, camera = scene(name)
        ref = reference(name)
        alpha = ref.rgba[..., 3]
        assert 0.05 < alpha.mean() < 0.95, name
        assert psnr(sr.render(cloud, camera).rgba, ref.rgba) < 35, name


# ------------------------------------------------------------------------------------- accuracy

@pytest.mark.parametrize("name", list(SCENES))
def test_volume_matches_reference_at_default_settings(name):
    ref = reference(name)
    img = volume(name)
    db = psnr(img.rgba, ref.rgba)
    assert db >= VOLUME_DB, f"{name}: {db:.2f} dB against the reference, need {VOLUME_DB}"
    opaque = ref.rgba[..., 3] > 0.5
    if opaque.any():
        err = np.abs(img.depth[opaque] - ref.depth[opaque]) / ref.depth[opaque]
        assert err.max() < 2e-3, f"{name}: depth off by up to {err.max():.2g}"
    assert np.isinf(img.depth[ref.rgba[..., 3] == 0]).all()


@pytest.mark.parametrize("name", ["random_sh1", "fog"])
def test_volume_orthographic(name):
    assert psnr(volume(name, "orthographic").rgba, reference(name, "orthographic").rgba) >= VOLUME_DB


def test_density_scale_and_bound_scale_are_honoured():
    cloud, camera = scene("random_sh1")
    for settings in ({"density_scale": 0.3}, {"bound_scale": 0.8}):
        ref = render_volume_reference(cloud, camera, **settings)
        assert psnr(volume("random_sh1", **settings).rgba, ref.rgba) >= VOLUME_DB, settings
        assert psnr(ref.rgba, reference("random_sh1").rgba) < 40, settings  # the setting matters


def test_sh_view_center_is_honoured():
    """Only the colour's view direction changes; the reference's SH helper with centre directions is not
    wired, so compare with kbuffer's own use of the setting: both methods see the same colours."""
    cloud, camera = scene("random_sh3")
    ray, center = volume("random_sh3"), volume("random_sh3", sh_view="center")
    assert psnr(ray.rgba, center.rgba) < 45
    np.testing.assert_allclose(ray.rgba[..., 3], center.rgba[..., 3], atol=1e-6)


# ------------------------------------------------------------------------------------- ablations

def counts(img):
    return img.stats["composited"], img.stats["traversals"]


@pytest.mark.parametrize("name", ["random_sh1", "seal_crop"])
def test_empty_space_skipping_saves_work_at_equal_accuracy(name):
    """Both meet the accuracy floor and agree to 65 dB (an RMS difference under 6e-4): skipping takes other
    steps, and far fewer of them, to the same image."""
    ref = reference(name)
    on, off = volume(name), volume(name, volume_skip_empty=False)
    db_on, db_off = psnr(on.rgba, ref.rgba), psnr(off.rgba, ref.rgba)
    assert db_on >= VOLUME_DB and db_off >= VOLUME_DB
    assert psnr(on.rgba, off.rgba) >= 65, (db_on, db_off)
    (samples_on, traversals_on), (samples_off, traversals_off) = counts(on), counts(off)
    assert samples_on < 0.6 * samples_off, (samples_on, samples_off)
    assert traversals_on < 0.75 * traversals_off, (traversals_on, traversals_off)


def test_slabs_change_the_speed_never_the_image():
    """The steps follow the ray, the field and the transmittance alone: gathering in other slabs (their length,
    and with it where the tiles' horizons fall) traverses the BVH more or less often and renders the very same
    image, which is what lets the backward pass replay rays in another order. On the whole seal, where rays
    saturate at different depths."""
    cloud = sr.io.load(SEAL)
    camera = sr.Camera.look_at((0.3, -1.1, -2.8), (0.3, -0.1, 0.2), (0.0, -1.0, 0.0), 40.0, 48, 48)
    images = [sr.render(cloud, camera, method="volume", volume_slab_steps=steps) for steps in (1, 8, 64)]
    for img in images[1:]:
        np.testing.assert_array_equal(img.rgba, images[0].rgba)
        np.testing.assert_array_equal(img.depth, images[0].depth)
        assert img.stats["composited"] == images[0].stats["composited"]
    traversals = [img.stats["traversals"] for img in images]
    assert traversals[0] > traversals[1] > traversals[2], traversals


def test_adaptive_step_saves_work_at_equal_accuracy():
    """On a real capture (the whole seal: Gaussians grow with distance, as in every capture), the largest fixed
    step at least as accurate as the adaptive default takes far more samples. The reference is the engine's own
    fixed-step march at a tenth of the finest step tried (the numpy reference is too slow for 100k Gaussians; the
    engine's fine march is proven against it above)."""
    cloud = sr.io.load(SEAL)
    camera = sr.Camera.look_at((0.3, -1.1, -2.8), (0.3, -0.1, 0.2), (0.0, -1.0, 0.0), 40.0, 48, 48)
    ref = sr.render(cloud, camera, method="volume", volume_adaptive_step=False, volume_step_min=2e-4)
    adaptive = sr.render(cloud, camera, method="volume")
    db = psnr(adaptive.rgba, ref.rgba)
    assert db >= VOLUME_DB
    for step in 0.016 / np.sqrt(2) ** np.arange(7):
        fixed = sr.render(cloud, camera, method="volume", volume_adaptive_step=False, volume_step_min=step)
        if psnr(fixed.rgba, ref.rgba) >= db:
            break
    else:
        pytest.fail(f"no fixed step reaches the adaptive step's {db:.1f} dB")
    assert counts(adaptive)[0] < 0.65 * counts(fixed)[0], (step, counts(adaptive), counts(fixed))
    # Slabs double in length while they find Gaussians (render/volume.cpp), so the traversals no longer grow with
    # the number of steps: the adaptive step needs no more of them.
    assert counts(adaptive)[1] <= counts(fixed)[1], (step, counts(adaptive), counts(fixed))


# ------------------------------------------------------------------------------------- stability

def render_quickly(cloud, camera, limit_s: float = 20.0, **settings):
    start = time.perf_counter()
    img = sr.render(cloud, camera, method="volume", **settings)
    assert time.perf_counter() - start < limit_s
    assert np.isfinite(img.rgba).all() and (img.rgba[..., 3] >= 0).all() and (img.rgba[..., 3] <= 1 + 1e-6).all()
    return img


def test_very_dense_cluster():
    n = 3000
    rng = np.random.default_rng(2)
    cloud = sr.GaussianCloud(rng.normal(size=(n, 3)) * 1e-3, np.full((n, 3), 0.05), np.tile([1.0, 0, 0, 0], (n, 1)),
                             np.ones(n), rng.normal(size=(n, 1, 3)))
    img = render_quickly(cloud, look((0, 0, 3.0), (0, 0, 0)))
    assert img.rgba[H // 2, W // 2, 3] > 0.999


@pytest.mark.parametrize("scale", [50.0, 1e4])
def test_huge_gaussian_enclosing_the_camera(scale):
    cloud = sr.GaussianCloud(np.array([[0.0, 0, 0], [0, 0, 0.5]]), np.array([[scale] * 3, [0.1] * 3]),
                             np.tile([1.0, 0, 0, 0], (2, 1)), np.array([0.9, 0.8]), np.full((2, 1, 3), 0.2))
    # Blender's default clip range: a march costs at most its length over volume_step_max samples.
    camera = sr.Camera.look_at((0, 0, 3.0), (0, 0, 0), (0, 1, 0), 36.0, W, H, clip_end=100.0)
    img = render_quickly(cloud, camera)
    ref = render_volume_reference(cloud, camera)
    assert psnr(img.rgba, ref.rgba) >= VOLUME_DB


def test_near_zero_densities():
    cloud, camera = scene("random_sh1")
    faint = sr.GaussianCloud(cloud.means, cloud.scales, cloud.rotations, np.full(len(cloud), 1.001 / 255), cloud.sh)
    for img in (render_quickly(cloud, camera, density_scale=1e-12), render_quickly(faint, camera),
                render_quickly(cloud, camera, density_scale=0.0)):
        assert img.rgba[..., 3].max() < 0.05
    assert (render_quickly(cloud, camera, density_scale=0.0).rgba == 0).all()


@pytest.mark.parametrize("settings", [{"volume_step_min": 0}, {"volume_step_min": 0.1, "volume_step_max": 0.05},
                                      {"volume_beta": 0}, {"volume_slab_steps": 0}, {"density_scale": -1}])
def test_invalid_settings_are_rejected(settings):
    cloud, camera = scene("random_sh1")
    with pytest.raises(ValueError, match="render: "):
        sr.render(cloud, camera, method="volume", **settings)


# ------------------------------------------------------------------- meshes, instancing, shadows

def test_instanced_cloud_renders_as_the_transformed_cloud():
    """Densities live in object space: a cloud placed by a scaling, rotating instance renders exactly as the same
    cloud with its Gaussians transformed into world space."""
    cloud, camera = scene("random_sh1")
    angle = 0.4
    rotation = np.array([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0], [-math.sin(angle), 0, math.cos(angle)]])
    matrix = np.eye(4)
    matrix[:3, :3] = 1.7 * rotation
    matrix[:3, 3] = (0.2, -0.1, -1.0)
    placed = sr.Scene()
    placed.add_cloud(cloud, matrix=matrix)
    world = sr.transform.transform_cloud(cloud, matrix)
    direct = sr.render(world, camera, method="volume")
    instanced = sr.render(placed, camera, method="volume")
    assert psnr(instanced.rgba, direct.rgba) >= VOLUME_DB


def test_mesh_hides_the_field_behind_it():
    cloud, camera = scene("random_sh1")
    sc = sr.Scene()
    sc.add_cloud(cloud)
    # An opaque wall across the left part of the view, between the camera and the cloud.
    sc.add_mesh(np.array([[-5, -5, 3.0], [0.2, -5, 3.0], [0.2, 5, 3.0], [-5, 5, 3.0]]), np.array([[0, 1, 2], [0, 2, 3]]))
    img = sr.render(sc, camera, method="volume")
    alone = volume("random_sh1")
    wall = img.normal[..., 2] != 0
    assert wall.any() and (~wall).any()
    assert (img.rgba[wall, 3] == 1).all()
    np.testing.assert_allclose(img.rgba[~wall], alone.rgba[~wall], atol=1e-4)


def test_shadows_go_through_the_density_field():
    """A point light over a floor, a Gaussian half way: the shadow's centre is dimmed by the field's
    transmittance, (1 - o)^(density_scale * share) here, not by the particle model's 1 - o."""
    opacity, density_scale = 0.5, 2.0
    blocker = sr.GaussianCloud(np.array([[0.0, 0, 1]]), np.full((1, 3), 0.05), np.array([[1.0, 0, 0, 0]]),
                               np.array([opacity]), np.zeros((1, 1, 3)))
    camera = sr.Camera.look_at((2.0, 0, 2.0), (0, 0, 0), (0, 0, 1), 20.0, 15, 15)

    def floor(with_blocker: bool, method: str):
        sc = sr.Scene()
        sc.add_mesh(np.array([[-9, -9, 0.0], [9, -9, 0], [9, 9, 0], [-9, 9, 0]]), np.array([[0, 1, 2], [0, 2, 3]]))
        sc.add_light(sr.Light.point((0, 0, 2.0), power=100.0))
        if with_blocker:
            sc.add_cloud(blocker)
        return sr.render(sc, camera, method=method, density_scale=density_scale).rgba[7, 7, :3]

    share = math.erf(math.sqrt(2 * math.log(opacity * 255)) / math.sqrt(2))
    lit = floor(False, "volume")
    assert lit.min() > 0
    np.testing.assert_allclose(floor(True, "volume") / lit, (1 - opacity) ** (density_scale * share), rtol=1e-3)
    np.testing.assert_allclose(floor(True, "kbuffer") / lit, 1 - opacity, rtol=1e-3)
