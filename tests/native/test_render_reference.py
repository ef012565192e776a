"""The engine's `exact` and `kbuffer` methods against the independent float64 reference (reference.py), depth of
field included (the reference's thin-lens rays).

The first tests check the reference itself on cases with a known answer; the rest compare the engine with it
on small random scenes that are dense enough (about 40 composited Gaussians per ray, more than 100 on some) that
sorting mistakes, dropped hits or a wrong SH basis cost tens of dB. Each "teeth" assertion shows that a
renderer with that bug would indeed fall below the threshold.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

import splatray as sr
from splatray.cloud import morton_order
from splatray.metrics import psnr

from reference import SH_C0, render_reference, sh_basis, sh_color, thin_lens_rays

EXACT_DB = 60.0
KBUFFER_DB = 50.0
# float32 peaks are good to about 1e-6 relative; z-depth instead of distance along the ray would be off by
# up to 6% in the corners, a wrong weighting by far more.
DEPTH_RTOL = 1e-4
HITS_EQUAL_FRACTION = 0.99

W, H = 64, 48


# --------------------------------------------------------------------------------------------- scenes

def random_cloud(n: int, degree: int, seed: int) -> sr.GaussianCloud:
    """Overlapping anisotropic Gaussians with random rotations, opacities over 0..1 and strong SH."""
    rng = np.random.default_rng(seed)
    means = np.clip(rng.normal(size=(n, 3)) * [1.0, 0.8, 0.6], -2.5, 2.5)
    scales = np.exp(rng.uniform(np.log(0.03), np.log(0.4), size=(n, 3)))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    opacities = rng.uniform(0.0, 1.0, n)
    k = (degree + 1) ** 2
    sh = rng.normal(size=(n, k, 3)) * np.r_[1.2, np.full(k - 1, 0.5)][None, :, None]
    return sr.GaussianCloud(means, scales, q, opacities, sh)


def camera(projection: str, width: int = W, height: int = H) -> sr.Camera:
    eye, target, up = (1.5, -1.0, 7.0), (0.0, 0.1, 0.0), (0.0, 1.0, 0.0)
    if projection == "perspective":
        return sr.Camera.look_at(eye, target, up, 36.0, width, height)
    return sr.Camera.orthographic(eye, target, up, 4.8, width, height)


@functools.lru_cache(maxsize=None)
def scene(degree: int, seed: int = 1, n: int = 1500) -> sr.GaussianCloud:
    return random_cloud(n, degree, seed)


@functools.lru_cache(maxsize=None)
def reference(degree: int, projection: str, sh_view: str = "ray", **settings):
    return render_reference(scene(degree), camera(projection), sh_view=sh_view, **settings)


def check_against_reference(img, ref, min_db: float, label: str) -> float:
    """PSNR on rgba, depth where alpha > 0.5, hits, and where nothing was hit; returns the PSNR."""
    h, w = ref.hits.shape
    assert img.rgba.shape == (h, w, 4) and img.rgba.dtype == np.float32
    assert img.depth.shape == (h, w) and img.depth.dtype == np.float32
    assert img.hits.shape == (h, w) and img.hits.dtype == np.int32
    assert np.isfinite(img.rgba).all(), f"{label}: non-finite rgba"
    db = psnr(img.rgba, ref.rgba)
    assert db >= min_db, f"{label}: PSNR {db:.2f} dB against the reference, need {min_db}"

    opaque = ref.rgba[..., 3] > 0.5
    assert opaque.any()
    err = np.abs(img.depth[opaque].astype(np.float64) - ref.depth[opaque]) / ref.depth[opaque]
    assert err.max() <= DEPTH_RTOL, f"{label}: depth relative error up to {err.max():.3g} where alpha > 0.5"

    same = img.hits == ref.hits
    assert same.mean() >= HITS_EQUAL_FRACTION, (
        f"{label}: hits equal on {same.mean():.4f} of pixels; largest difference "
        f"{np.abs(img.hits.astype(int) - ref.hits).max()}")
    empty = ref.hits == 0
    assert np.array_equal(img.hits == 0, empty), f"{label}: pixels hit by nothing differ"
    assert np.isinf(img.depth[empty]).all() and np.isfinite(img.depth[~empty]).all(), f"{label}: depth inf/finite"
    return db


# ------------------------------------------------------------------------------ the reference itself

def test_reference_single_gaussian_head_on():
    # 33x21 pixels: the centre pixel's ray passes exactly through the mean.
    cam = sr.Camera.look_at((0, 0, 0), (0, 0, -1), (0, 1, 0), 40.0, 33, 21)
    cloud = sr.GaussianCloud.from_colors([[0, 0, -5]], [[0.3, 0.2, 0.5]], [[1, 0, 0, 0]], [0.7], [[0.2, 0.4, 0.9]])
    ref = render_reference(cloud, cam, color_space="linear")
    o, c = float(cloud.opacities[0]), 0.5 + SH_C0 * cloud.sh[0, 0].astype(np.float64)
    np.testing.assert_allclose(ref.rgba[10, 16], [*(o * c), o], rtol=1e-12)
    assert ref.depth[10, 16] == pytest.approx(5.0, rel=1e-12) and ref.hits[10, 16] == 1
    # Off-axis, isotropic: the peak is the ray's closest approach r to the mean, alpha = o exp(-r²/2s²).
    iso = sr.GaussianCloud.from_colors([[0.4, -0.2, -5]], [[0.3] * 3], [[1, 0, 0, 0]], [0.7], [[0.2, 0.4, 0.9]])
    ref = render_reference(iso, cam, color_space="linear")
    _, dirs = cam.pixel_rays()
    mu = iso.means[0].astype(np.float64)
    for j, i in [(3, 25), (10, 16), (0, 0)]:
        d = dirs[j, i]
        t = mu @ d
        r2 = np.sum((t * d - mu) ** 2)
        alpha = o * math.exp(-0.5 * r2 / np.float32(0.3) ** 2)
        assert ref.rgba[j, i, 3] == pytest.approx(alpha if alpha >= 1 / 255 else 0.0, rel=1e-9)
        assert ref.hits[j, i] == (alpha >= 1 / 255)
        if alpha >= 1 / 255:
            assert ref.depth[j, i] == pytest.approx(t, rel=1e-12)


def test_reference_alpha_max_and_sorting():
    cam = sr.Camera.look_at((0, 0, 0), (0, 0, -1), (0, 1, 0), 30.0, 5, 5)
    red, green = [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]
    # Index 0 is behind index 1: the front one (green, opacity 1 clamped to 0.99) must come first.
    cloud = sr.GaussianCloud.from_colors([[0, 0, -6], [0, 0, -4]], [[0.5] * 3] * 2, [[1, 0, 0, 0]] * 2,
                                         [0.6, 1.0], [red, green])
    px = render_reference(cloud, cam, color_space="linear").rgba[2, 2]
    a_front, a_back = 0.99, float(np.float32(0.6))
    expected = a_front * np.array(green) + (1 - a_front) * a_back * np.array(red)
    np.testing.assert_allclose(px[:3], expected, atol=1e-6)
    assert px[3] == pytest.approx(a_front + (1 - a_front) * a_back)
    # Reversed order (the teeth switch) composites red first.
    back = render_reference(cloud, cam, order="reversed", color_space="linear").rgba[2, 2]
    assert back[0] > 0.5 and back[1] < 0.5


def test_reference_early_stop_and_ties():
    cam = sr.Camera.look_at((0, 0, 0), (0, 0, -1), (0, 1, 0), 30.0, 3, 3)
    n = 40
    colors = np.zeros((n, 3))
    colors[np.arange(n), np.arange(n) % 3] = 1.0
    cloud = sr.GaussianCloud.from_colors(np.tile([0, 0, -5.0], (n, 1)), np.full((n, 3), 0.4),
                                         np.tile([1.0, 0, 0, 0], (n, 1)), np.full(n, 0.5), colors)
    ref = render_reference(cloud, cam, color_space="linear")
    # T before hit i is 2^-i: hits 0..13 are composited (2^-13 >= 1e-4), after the 14th T = 2^-14 < 1e-4.
    assert ref.hits[1, 1] == 14
    # Equal t*: ties by index, so hit i has weight 2^-(i+1) and colour i % 3.
    weights = 0.5 ** (np.arange(14) + 1)
    rgb = 0.5 + SH_C0 * cloud.sh[:14, 0].astype(np.float64)  # colours as stored (float32 SH)
    np.testing.assert_allclose(ref.rgba[1, 1, :3], weights @ rgb, rtol=1e-12)


def test_reference_sh_basis_is_orthonormal():
    # Integrate Y_i Y_j over the sphere (Gauss-Legendre in cos(theta) x uniform phi; exact for degree <= 6).
    x, wx = np.polynomial.legendre.leggauss(12)
    phi = (np.arange(24) + 0.5) * 2 * np.pi / 24
    cz, ph = np.meshgrid(x, phi, indexing="ij")
    sz = np.sqrt(1 - cz ** 2)
    v = np.stack([sz * np.cos(ph), sz * np.sin(ph), cz], -1).reshape(-1, 3)
    w = (np.repeat(wx, len(phi)) * 2 * np.pi / len(phi))
    y = sh_basis(v, 3)
    gram = (y * w[:, None]).T @ y
    np.testing.assert_allclose(gram, np.eye(16), atol=1e-12)
    assert y[0, 0] == SH_C0
    # Band 1 as in 3DGS: -C1 y c1 + C1 z c2 - C1 x c3 (a +y direction lights up coefficient 1 negatively).
    sh = np.zeros((1, 4, 3))
    sh[0, 1] = 1.0
    assert sh_color(sh, np.array([[0, 1.0, 0]]))[0, 0] == pytest.approx(0.5 - 0.4886025119029199)
    assert sh_color(-sh * 5, np.array([[0, -1.0, 0]]))[0, 0] == 0.0  # clamped at 0


def test_reference_chunking_does_not_change_the_result():
    cloud, cam = scene(2, n=300), camera("orthographic", 16, 12)
    for sh_view in ("ray", "center"):
        a = render_reference(cloud, cam, sh_view=sh_view)
        b = render_reference(cloud, cam, sh_view=sh_view, pairs_per_chunk=1)
        np.testing.assert_allclose(a.rgba, b.rgba, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(a.depth, b.depth, rtol=1e-12)
        assert np.array_equal(a.hits, b.hits)


def test_scenes_have_teeth():
    """A renderer that sorted wrongly, dropped hits or ignored view dependence would fail these tests."""
    ref = reference(3, "perspective")
    assert ref.hits.mean() > 32 and (ref.rgba[..., 3] > 0.5).mean() > 0.9
    for wrong in (dict(order="index"), dict(order="reversed"), dict(max_hits=16), dict(max_hits=4)):
        bad = render_reference(scene(3), camera("perspective"), **wrong)
        assert psnr(bad.rgba, ref.rgba) < 30, wrong
    assert psnr(reference(3, "perspective", "center").rgba, ref.rgba) < 40  # sh_view matters
    assert psnr(reference(3, "orthographic", "center").rgba, reference(3, "orthographic").rgba) < 40
    assert psnr(render_reference(scene(3).with_sh_degree(2), camera("perspective")).rgba, ref.rgba) < 40


# ------------------------------------------------------------------------------ engine vs reference

@pytest.mark.parametrize("sh_view", ["ray", "center"])
@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_exact_matches_reference(degree, projection, sh_view):
    img = sr.render(scene(degree), camera(projection), method="exact", sh_view=sh_view)
    check_against_reference(img, reference(degree, projection, sh_view), EXACT_DB,
                            f"exact deg {degree} {projection} {sh_view}")


@pytest.mark.parametrize("k", [1, 2, 4, 16])
@pytest.mark.parametrize("projection, sh_view", [("perspective", "ray"), ("orthographic", "center")])
def test_kbuffer_matches_reference(k, projection, sh_view):
    img = sr.render(scene(3), camera(projection), method="kbuffer", k=k, sh_view=sh_view)
    check_against_reference(img, reference(3, projection, sh_view), KBUFFER_DB,
                            f"kbuffer k={k} {projection} {sh_view}")


def test_kbuffer_passes_beyond_insertion_sort_size_match_exact():
    """Passes of more than 128 hits (where the k-buffer's insertion sort hands over to std::sort) and of fewer
    composite the same hits in the same order as `exact`: no transmittance cut, and a k no ray reaches, so that
    every ray takes one pass with all its hits."""
    cloud, cam = scene(3, n=6000), camera("perspective", 4, 4)
    img = sr.render(cloud, cam, method="kbuffer", k=512, transmittance_min=0)
    assert img.stats["traversals"] == img.stats["rays"]
    assert img.hits.min() <= 128 < img.hits.max()
    exact = sr.render(cloud, cam, method="exact", transmittance_min=0)
    np.testing.assert_array_equal(img.hits, exact.hits)
    np.testing.assert_allclose(img.rgba, exact.rgba, rtol=0, atol=1e-6)


def test_kbuffer_default_matches_reference():
    img = sr.render(scene(3), camera("perspective"))
    check_against_reference(img, reference(3, "perspective"), KBUFFER_DB, "kbuffer defaults")


@pytest.mark.parametrize("method, min_db", [("exact", EXACT_DB), ("kbuffer", KBUFFER_DB)])
def test_settings_are_honoured(method, min_db):
    settings = dict(alpha_min=0.05, alpha_max=0.8, transmittance_min=0.02)
    ref = reference(3, "perspective", **settings)
    assert psnr(ref.rgba, reference(3, "perspective").rgba) < 40  # the settings change the image
    img = sr.render(scene(3), camera("perspective"), method=method, k=4, **settings)
    check_against_reference(img, ref, min_db, f"{method} with {settings}")


@pytest.mark.parametrize("method, min_db", [("exact", EXACT_DB), ("kbuffer", KBUFFER_DB)])
def test_larger_bounds_change_nothing(method, min_db):
    # bound_scale > 1 only adds candidates that fail alpha_min: the image is the model's.
    img = sr.render(scene(1), camera("perspective"), method=method, bound_scale=2.0)
    check_against_reference(img, reference(1, "perspective"), min_db, f"{method} bound_scale=2")


@functools.lru_cache(maxsize=None)
def clipped_camera(projection: str) -> sr.Camera:
    # The cloud's centre is 7.2 from the eye: the clip range cuts through its middle, on both sides.
    cam = camera(projection)
    return sr.Camera(cam.matrix, cam.width, cam.height, fov_x_deg=cam.fov_x_deg, projection=cam.projection,
                     ortho_width=cam.ortho_width, clip_start=6.5, clip_end=8.0)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
@pytest.mark.parametrize("method, min_db", [("exact", EXACT_DB), ("kbuffer", KBUFFER_DB)])
def test_clip_range_bounds_the_peaks(method, min_db, projection):
    """rendering_model.md: hit when t_near < t* < t_far, the camera's clip range being the ray's interval, t
    the distance along the unit ray (the same t as depth). Perspective rays off the axis tell this apart
    from clip planes at z-depth clip_start / clip_end."""
    # Gaussians the near plane cuts are seen from it, all at t_near in the engine's storage order (the model's
    # index): the reference gets the cloud in that order.
    cloud = scene(2)
    ref = render_reference(cloud.subset(morton_order(cloud.means)), clipped_camera(projection))
    assert psnr(ref.rgba, reference(2, projection).rgba) < 30  # the clip range matters
    img = sr.render(scene(2), clipped_camera(projection), method=method, k=4)
    check_against_reference(img, ref, min_db, f"{method} {projection} clipped to [6.5, 8]")


@functools.lru_cache(maxsize=None)
def flat_scene() -> sr.GaussianCloud:
    """Half the Gaussians flat like trained 3DGS splats: one scale 1e-7..1e-4 (seal.splat goes down to 5e-7)."""
    cloud = random_cloud(1500, 1, seed=4)
    rng = np.random.default_rng(40)
    scales = cloud.scales.copy()
    flat = rng.uniform(size=len(cloud)) < 0.5
    scales[flat, rng.integers(0, 3, flat.sum())] = 10 ** rng.uniform(-7, -4, flat.sum())
    return sr.GaussianCloud(cloud.means, scales, cloud.rotations, cloud.opacities, cloud.sh)


@functools.lru_cache(maxsize=None)
def flat_reference():
    return render_reference(flat_scene(), camera("perspective"))


@pytest.mark.parametrize("method, min_db", [("exact", EXACT_DB), ("kbuffer", KBUFFER_DB)])
def test_flat_gaussians_match_reference(method, min_db):
    # A disk 1e-6 thick seen at 7 m: its peak t* is not even representable in float32 to a tenth of the
    # thickness, so alpha must not be computed as a difference of large whitened vectors.
    ref = flat_reference()
    assert ref.hits.mean() > 16
    img = sr.render(flat_scene(), camera("perspective"), method=method)
    check_against_reference(img, ref, min_db, f"{method} flat Gaussians")


@pytest.mark.parametrize("method, k, min_db", [("exact", 16, EXACT_DB), ("kbuffer", 3, KBUFFER_DB)])
def test_equal_peaks_are_ordered_by_index(method, k, min_db):
    """64 identical Gaussians at one point, each its own colour: only the index tells their order."""
    n = 64
    rng = np.random.default_rng(7)
    cam = sr.Camera.look_at((0.3, 0.2, 4.0), (0, 0, 0), (0, 1, 0), 30.0, 24, 18)
    q = rng.normal(size=4)
    cloud = sr.GaussianCloud.from_colors(np.tile([0.05, -0.02, 0.1], (n, 1)), np.tile([0.6, 0.3, 0.45], (n, 1)),
                                         np.tile(q / np.linalg.norm(q), (n, 1)), np.full(n, 0.25),
                                         rng.uniform(0, 1, (n, 3)))
    ref = render_reference(cloud, cam)
    reversed_cloud = cloud.subset(np.arange(n)[::-1])
    assert psnr(render_reference(reversed_cloud, cam).rgba, ref.rgba) < 30  # the index order matters
    assert ref.hits.max() > 3 * k  # several k-buffer passes across a run of ties
    img = sr.render(cloud, cam, method=method, k=k)
    check_against_reference(img, ref, min_db, f"{method} k={k} ties")


# ------------------------------------------------------------------------------------------ depth of field

# The engine's 1024 samples per pixel against the reference's 512 lens and pixel positions: measured 53.2 dB
# (the reference against itself at another scrambling: 54.3); a lens 10% larger or smaller 47.2, the focus 10% off
# 40.9, a pinhole 28.6.
DOF_DB = 50.0
DOF_SAMPLES = 512


def dof_scene():
    """40 small Gaussians spread in depth from 3 to 12 m before a camera at the origin (looking down -Z), which
    focuses at 5 m: points off that plane are drawn as discs of a few pixels."""
    rng = np.random.default_rng(4)
    n, width, height, fov_x_deg = 40, 24, 16, 36.0
    depth = rng.uniform(3, 12, n)
    half_x = math.tan(math.radians(fov_x_deg / 2))
    means = np.stack([rng.uniform(-1, 1, n) * half_x * depth,
                      rng.uniform(-1, 1, n) * half_x * height / width * depth, -depth], 1)
    cloud = sr.GaussianCloud.from_colors(means, np.full((n, 3), 0.0075) * depth[:, None],
                                         np.tile([1.0, 0, 0, 0], (n, 1)), rng.uniform(0.6, 0.95, n),
                                         rng.uniform(0.2, 1.0, (n, 3)))

    def lens(**options):
        return sr.Camera(np.eye(4), width, height, fov_x_deg=fov_x_deg, **options)
    return cloud, lens


def thin_lens_reference(cloud, camera, samples: int = DOF_SAMPLES) -> np.ndarray:
    """The reference's pixel: the mean over `samples` positions in the pixel and on the lens (a scrambled Sobol
    set in 4D, fixed) of its thin-lens rays' composites."""
    from scipy.stats import qmc
    points = qmc.Sobol(4, scramble=True, seed=0).random(samples)
    rays = [thin_lens_rays(camera, point[:2], point[2:]) for point in points]
    origins, directions = (np.concatenate([r[i] for r in rays]) for i in (0, 1))
    image = render_reference(cloud, camera, rays=(origins, directions))
    return image.rgba.reshape(samples, camera.height, camera.width, 4).mean(0)


def test_thin_lens_rays_from_the_lens_centre_are_the_pinhole_rays():
    _, lens = dof_scene()
    camera = lens(aperture_radius=0.4, focus_distance=5.0)
    for offset in [(0.5, 0.5), (0.1, 0.8)]:
        for got, expected in zip(thin_lens_rays(camera, offset, (0.0, 0.3)), camera.pixel_rays(offset)):
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)


def test_depth_of_field_matches_thin_lens_reference():
    cloud, lens = dof_scene()
    camera = lens(aperture_radius=0.4, focus_distance=5.0)
    reference = thin_lens_reference(cloud, camera)
    db = psnr(sr.render(cloud, camera, spp=1024).rgba, reference)
    assert db >= DOF_DB, f"{db:.2f} dB"
    # Teeth: a lens 10% larger, a focus 10% farther, or no lens at all would fail.
    for wrong in (lens(aperture_radius=0.44, focus_distance=5.0), lens(aperture_radius=0.4, focus_distance=5.5),
                  lens()):
        assert psnr(sr.render(cloud, wrong, spp=1024).rgba, reference) < DOF_DB
