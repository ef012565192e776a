"""`kbuffer` at its default settings against `exact` on real trained scenes (tests/data/splats).

The cameras frame each object from its own bounds (so they do not depend on where a file puts it): a view
direction chosen per object, the distance at which the central 98% of the means fill the frame. 3DGS data is
y-down, hence up = (0, -1, 0).
"""

from __future__ import annotations

import numpy as np
import pytest

import splatray as sr
from splatray.camera import look_at_matrix
from splatray.metrics import psnr

from reference import render_reference

KBUFFER_DB = 50.0
EXACT_DB = 60.0

SCENES = {
    # file: (direction from the object to the camera, width, height)
    "seal.splat": ((0.0, -0.4, -0.92), 192, 192),
    "donut.ply": ((0.35, -0.45, -0.82), 192, 192),
    "guitar.compressed.ply": ((1.0, -0.15, 0.05), 112, 288),  # tall: a portrait frame
}


def framing_camera(cloud: sr.GaussianCloud, direction, width: int, height: int, fov_x_deg: float = 40.0,
                   margin: float = 1.08) -> sr.Camera:
    pts = np.asarray(cloud.means, np.float64)
    lo, hi = np.percentile(pts, [1, 99], axis=0)
    pts = pts[((pts >= lo) & (pts <= hi)).all(1)]
    center = (lo + hi) / 2
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    axes = look_at_matrix(center + d, center, (0, -1, 0))[:3, :3]
    local = (pts - center) @ axes  # right, up, toward the camera
    half_x = np.tan(np.radians(fov_x_deg) / 2)
    half_y = half_x * height / width
    dist = margin * max(np.abs(local[:, 0]).max() / half_x, np.abs(local[:, 1]).max() / half_y) + local[:, 2].max()
    return sr.Camera.look_at(center + d * dist, center, (0, -1, 0), fov_x_deg, width, height)


def central_crop(cam: sr.Camera, fraction: float, width: int, height: int) -> sr.Camera:
    """The same view, narrowed to the central `fraction` of its width (a cheap window for the reference)."""
    half = np.tan(np.radians(cam.fov_x_deg) / 2) * fraction
    return sr.Camera(cam.matrix, width, height, fov_x_deg=float(np.degrees(2 * np.arctan(half))))


@pytest.mark.parametrize("name", list(SCENES))
def test_kbuffer_matches_exact_on_real_scene(data_dir, name):
    cloud = sr.load(data_dir / "splats" / name)
    assert len(cloud) > 10_000
    direction, width, height = SCENES[name]
    cam = framing_camera(cloud, direction, width, height)

    exact = sr.render(cloud, cam, method="exact")
    kbuf = sr.render(cloud, cam)  # kbuffer, k = 16, every default

    for img in (exact, kbuf):
        assert np.isfinite(img.rgba).all()
        assert ((img.rgba >= 0) & (img.rgba[..., 3:] <= 1 + 1e-6)).all()
    # Not a blank or flat image: the object covers a good part of the frame and has structure.
    alpha = exact.rgba[..., 3]
    assert alpha.mean() > 0.2, f"{name}: mean alpha {alpha.mean():.3f}, the object does not fill the view"
    assert (alpha > 0.9).mean() > 0.1 and (alpha < 0.01).mean() > 0.02, f"{name}: no opaque object on a background"
    assert exact.rgba[..., :3][alpha > 0.5].std() > 0.03, f"{name}: a flat colour"
    assert exact.hits.max() > 32, f"{name}: too few hits per ray for the k-buffer to need passes"

    db = psnr(kbuf.rgba, exact.rgba)
    assert db >= KBUFFER_DB, f"{name}: kbuffer vs exact {db:.2f} dB, need {KBUFFER_DB}"
    same = kbuf.hits == exact.hits
    assert same.mean() >= 0.99, f"{name}: hits equal on only {same.mean():.4f} of the pixels"


@pytest.mark.parametrize("name", list(SCENES))
def test_exact_matches_reference_on_real_scene(data_dir, name):
    """A 24x24 window at the middle of the view, against the float64 reference: real scenes hold flat
    Gaussians (scales down to 5e-7 in seal.splat) that synthetic scenes rarely have."""
    cloud = sr.load(data_dir / "splats" / name)
    direction, width, height = SCENES[name]
    cam = central_crop(framing_camera(cloud, direction, width, height), 0.3, 24, 24)
    ref = render_reference(cloud, cam)
    assert ref.rgba[..., 3].mean() > 0.3 and ref.hits.mean() > 8, f"{name}: the window misses the object"
    img = sr.render(cloud, cam, method="exact")
    db = psnr(img.rgba, ref.rgba)
    assert db >= EXACT_DB, f"{name}: exact vs reference {db:.2f} dB, need {EXACT_DB}"
    same = img.hits == ref.hits
    assert same.mean() >= 0.99, f"{name}: hits equal on only {same.mean():.4f} of the pixels"
