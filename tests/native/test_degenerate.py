"""Degenerate scenes render finite images, without crashing, and (where the model is well defined in float32)
the same images as the reference: a camera inside a Gaussian, 10,000 Gaussians at one point, needle-thin
Gaussians, an all-transparent cloud and an empty one."""

from __future__ import annotations

import math

import numpy as np
import pytest

import splatray as sr
from splatray.metrics import psnr

from reference import render_reference

EXACT_DB = 60.0
KBUFFER_DB = 50.0
METHODS = [("exact", 16, EXACT_DB), ("kbuffer", 16, KBUFFER_DB), ("kbuffer", 1, KBUFFER_DB)]
METHOD_IDS = ["exact", "kbuffer16", "kbuffer1"]


def check_finite(img, cam: sr.Camera, label: str) -> None:
    assert img.rgba.shape == (cam.height, cam.width, 4)
    assert img.depth.shape == img.hits.shape == (cam.height, cam.width)
    assert np.isfinite(img.rgba).all(), f"{label}: NaN or inf in rgba"
    alpha = img.rgba[..., 3]
    assert (img.rgba >= 0).all() and (alpha <= 1).all(), f"{label}: rgba outside [0, 1] / negative"
    assert not np.isnan(img.depth).any(), f"{label}: NaN depth"
    assert (img.depth[np.isinf(img.depth)] > 0).all(), f"{label}: -inf depth"
    assert (alpha[np.isinf(img.depth)] == 0).all(), f"{label}: depth inf where alpha > 0"
    assert np.isfinite(img.depth[img.hits > 0]).all(), f"{label}: depth not finite where something was hit"
    assert (img.hits >= 0).all()


def check_reference(img, ref, min_db: float, label: str) -> float:
    db = psnr(img.rgba, ref.rgba)
    assert db >= min_db, f"{label}: {db:.2f} dB against the reference, need {min_db}"
    same = img.hits == ref.hits
    assert same.mean() >= 0.99, f"{label}: hits equal on {same.mean():.4f} of pixels"
    return db


def sparse_cloud(n: int, seed: int, center=(0, 0, 0), spread: float = 1.0) -> sr.GaussianCloud:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return sr.GaussianCloud.from_colors(np.asarray(center) + rng.normal(size=(n, 3)) * spread,
                                        np.exp(rng.uniform(np.log(0.05), np.log(0.3), (n, 3))),
                                        q / np.linalg.norm(q, axis=1, keepdims=True),
                                        rng.uniform(0.2, 1.0, n), rng.uniform(0, 1, (n, 3)))


def concat(*clouds: sr.GaussianCloud) -> sr.GaussianCloud:
    return sr.GaussianCloud(*(np.concatenate([getattr(c, f) for c in clouds]) for f in
                              ("means", "scales", "rotations", "opacities", "sh")))


# ------------------------------------------------------------------------------ camera inside

# Camera at (0.5, -0.25, 2) (exact in float32) looking down -z, inside a big Gaussian. "ahead": its mean is 0.375
# in front of the eye, every ray peaks ahead. "behind": the mean is 0.375 behind the eye, every forward ray peaks
# behind it (t* < 0). "at_eye": the mean is the eye, t* = 0. Each ray sees the share of the Gaussian beyond its
# start (docs/rendering_model.md: a ray that starts inside a Gaussian), so the big one covers every pixel, more
# the more of it lies ahead.
INSIDE_CASES = {"ahead": -0.375, "behind": 0.375, "at_eye": 0.0}


@pytest.mark.parametrize("method, k, min_db", METHODS, ids=METHOD_IDS)
@pytest.mark.parametrize("where", list(INSIDE_CASES))
def test_camera_inside_a_gaussian(where, method, k, min_db):
    eye = np.array([0.5, -0.25, 2.0])
    cam = sr.Camera.look_at(eye, eye + [0, 0, -1], (0, 1, 0), 70.0, 40, 30)
    big = sr.GaussianCloud.from_colors([eye + [0, 0, INSIDE_CASES[where]]], [[1.5, 1.0, 2.0]], [[1, 0, 0, 0]],
                                       [0.6], [[0.9, 0.3, 0.1]])
    cloud = concat(big, sparse_cloud(200, 3, center=(0.5, -0.25, -1.0)))
    ref = render_reference(cloud, cam)
    big_alone = render_reference(big, cam)
    assert (big_alone.hits == 1).all()
    ahead = -INSIDE_CASES[where] / 2.0  # standard deviations of the profile along the view axis
    share = 0.5 * math.erfc(-ahead / math.sqrt(2))
    assert big_alone.rgba[15, 20, 3] == pytest.approx(1 - 0.4 ** share, abs=0.01)  # a pixel by the view axis
    img = sr.render(cloud, cam, method=method, k=k)
    check_finite(img, cam, f"inside {where} {method}")
    check_reference(img, ref, min_db, f"inside {where} {method} k={k}")


# ------------------------------------------------------------------------------ one point

def coincident_cloud(n: int, same_shape: bool, seed: int = 11) -> sr.GaussianCloud:
    """n Gaussians at one point, each its own colour, low opacity so that hundreds are composited."""
    rng = np.random.default_rng(seed)
    if same_shape:
        q = np.tile(rng.normal(size=4), (n, 1))
        scales = np.tile([0.5, 0.3, 0.4], (n, 1))
    else:
        q = rng.normal(size=(n, 4))
        scales = np.exp(rng.uniform(np.log(0.1), np.log(0.6), (n, 3)))
    return sr.GaussianCloud.from_colors(np.tile([0.1, -0.05, 0.0], (n, 1)), scales,
                                        q / np.linalg.norm(q, axis=1, keepdims=True),
                                        rng.uniform(0.01, 0.06, n), rng.uniform(0, 1, (n, 3)))


@pytest.mark.parametrize("method, k, min_db", METHODS[:2], ids=METHOD_IDS[:2])
@pytest.mark.parametrize("same_shape", [True, False], ids=["identical", "random_shapes"])
def test_ten_thousand_gaussians_at_one_point(same_shape, method, k, min_db):
    n = 10_000
    cloud = coincident_cloud(n, same_shape)
    cam = sr.Camera.look_at((0.6, 0.4, 3.0), (0.1, -0.05, 0.0), (0, 1, 0), 30.0, 20, 16)
    ref = render_reference(cloud, cam)
    assert ref.hits.max() > 100  # a long run of (for identical shapes, exactly equal) peaks per ray
    if same_shape:  # every peak ties: the index order alone decides the image
        assert psnr(render_reference(cloud.subset(np.arange(n)[::-1]), cam).rgba, ref.rgba) < 40
    img = sr.render(cloud, cam, method=method, k=k)
    check_finite(img, cam, f"coincident {method}")
    check_reference(img, ref, min_db, f"coincident same_shape={same_shape} {method}")


# ------------------------------------------------------------------------------ needles

def needle_cloud(n: int, seed: int = 5) -> sr.GaussianCloud:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return sr.GaussianCloud.from_colors(rng.uniform(-1, 1, (n, 3)), np.tile([1e-6, 1e-6, 1.0], (n, 1)),
                                        q / np.linalg.norm(q, axis=1, keepdims=True), rng.uniform(0.3, 1.0, n),
                                        rng.uniform(0, 1, (n, 3)))


@pytest.mark.parametrize("method, k, min_db", METHODS, ids=METHOD_IDS)
def test_needle_thin_gaussians(method, k, min_db):
    # Randomly oriented needles 1e-6 thick, at distance 4: the few rays passing within a few thicknesses of an
    # axis must hit exactly those needles, with finite values. Alpha is compared at 50 dB, not 60: a float32 ray
    # at distance 4 is placed to about 2.4e-7 (a quarter of the thickness), so alpha is only that well defined.
    cloud = needle_cloud(2000)
    cam = sr.Camera.look_at((0.3, 0.2, 4.0), (0, 0, 0), (0, 1, 0), 40.0, 48, 36)
    ref = render_reference(cloud, cam)
    img = sr.render(cloud, cam, method=method, k=k)
    check_finite(img, cam, f"needles {method}")
    assert ref.hits.sum() > 0, "the scene must contain near misses to be a test"
    assert np.array_equal(img.hits, ref.hits), "needles: different Gaussians were hit"
    check_reference(img, ref, KBUFFER_DB, f"needles {method} k={k}")


@pytest.mark.parametrize("method, k, min_db", METHODS, ids=METHOD_IDS)
def test_needles_seen_end_on(method, k, min_db):
    # Needles along the viewing direction of an orthographic camera, one on each pixel's ray: seen end-on each
    # is a dot of its full opacity. (Where exactly the axis lies relative to the ray at 1e-6 is below float32
    # resolution, so this compares coverage and finiteness, not values.)
    cam = sr.Camera.orthographic((0, 0, 5.0), (0, 0, 0), (0, 1, 0), 2.0, 16, 16)
    origins, _ = cam.pixel_rays()
    centres = origins.reshape(-1, 3)[::3] * [1, 1, 0]
    n = len(centres)
    cloud = sr.GaussianCloud.from_colors(centres, np.tile([1e-6, 1e-6, 1.0], (n, 1)), np.tile([1, 0, 0, 0], (n, 1)),
                                         np.full(n, 0.8), np.tile([0.2, 0.9, 0.4], (n, 1)))
    img = sr.render(cloud, cam, method=method, k=k)
    check_finite(img, cam, f"end-on needles {method}")
    ref = render_reference(cloud, cam)
    hit = ref.hits.ravel() > 0
    assert hit.sum() == n
    assert np.array_equal(img.hits.ravel() > 0, hit), "end-on needles: the wrong pixels were hit"
    assert (img.rgba[..., 3].ravel()[~hit] == 0).all()


# ------------------------------------------------------------------------------ nothing to see

@pytest.mark.parametrize("method, k, min_db", METHODS, ids=METHOD_IDS)
@pytest.mark.parametrize("opacity", [0.0, 0.99 / 255], ids=["zero", "below_alpha_min"])
def test_transparent_cloud_renders_nothing(opacity, method, k, min_db):
    cloud = sparse_cloud(500, 8)
    cloud = sr.GaussianCloud(cloud.means, cloud.scales, cloud.rotations, np.full(len(cloud), opacity), cloud.sh)
    cam = sr.Camera.look_at((0.3, 0.2, 4.0), (0, 0, 0), (0, 1, 0), 40.0, 32, 24)
    img = sr.render(cloud, cam, method=method, k=k)
    check_finite(img, cam, f"transparent {method}")
    assert (img.rgba == 0).all() and (img.hits == 0).all() and np.isposinf(img.depth).all()
    assert (render_reference(cloud, cam).hits == 0).all()


@pytest.mark.parametrize("method, k, min_db", METHODS, ids=METHOD_IDS)
@pytest.mark.parametrize("degree", [0, 3])
@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_empty_cloud_renders_nothing(projection, degree, method, k, min_db):
    k_sh = (degree + 1) ** 2
    cloud = sr.GaussianCloud(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0), np.zeros((0, k_sh, 3)))
    if projection == "perspective":
        cam = sr.Camera.look_at((0, 0, 4.0), (0, 0, 0), (0, 1, 0), 40.0, 17, 9)
    else:
        cam = sr.Camera.orthographic((0, 0, 4.0), (0, 0, 0), (0, 1, 0), 3.0, 17, 9)
    img = sr.render(cloud, cam, method=method, k=k)
    check_finite(img, cam, f"empty {method}")
    assert (img.rgba == 0).all() and (img.hits == 0).all() and np.isposinf(img.depth).all()
