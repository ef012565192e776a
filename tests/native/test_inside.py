"""A ray that starts inside a Gaussian sees the share of its optical depth beyond the start
(docs/rendering_model.md): every method agrees, with the independent reference, and a camera flying through a
Gaussian's peak sees no pop."""

from __future__ import annotations

import math

import numpy as np
import pytest

import splatray as sr

from reference import render_reference, scene_linear

OPACITY = 0.8
PARTICLE_METHODS = ("kbuffer", "exact", "stochastic")


def one_gaussian(scale=(0.5, 0.5, 0.5), opacity=OPACITY, colour=(0.9, 0.4, 0.1)):
    sh = ((np.asarray(colour) - 0.5) / 0.28209479177387814).reshape(1, 1, 3)
    return sr.GaussianCloud([[0, 0, 0]], [scale], [[1, 0, 0, 0]], [opacity], sh)


def camera_at(z, size=8):
    return sr.Camera.look_at((0, 0, z), (0, 0, z + 1), (0, -1, 0), 40, size, size)


def centre_alpha(image):
    h, w = image.shape[:2]
    return float(image[h // 2 - 1:h // 2 + 1, w // 2 - 1:w // 2 + 1, 3].mean())


@pytest.mark.parametrize("method", PARTICLE_METHODS + ("volume",))
def test_a_camera_at_the_centre_sees_half_the_optical_depth(method):
    expected = 1 - math.sqrt(1 - OPACITY)  # 0.553: half of -ln(1 - o) lies ahead
    spp = 256 if method == "stochastic" else 1
    image = sr.render(one_gaussian(), camera_at(0.0), method=method, spp=spp)
    tolerance = {"stochastic": 0.04, "volume": 0.01}.get(method, 1e-3)
    assert centre_alpha(image.rgba) == pytest.approx(expected, abs=tolerance)
    # Its colour, as the light of an sRGB cloud: the composite of that alpha, decoded.
    composite = np.concatenate([image.rgba[..., 3:] * [0.9, 0.4, 0.1], image.rgba[..., 3:]], axis=-1)
    np.testing.assert_allclose(image.rgba[..., :3], scene_linear(composite, "srgb")[..., :3], atol=0.02)


def test_the_particle_methods_match_the_reference_through_a_fly_through():
    cloud = one_gaussian(scale=(0.5, 0.3, 0.4))
    for z in np.linspace(-2.5, 1.5, 17):
        camera = camera_at(float(z), size=12)
        reference = render_reference(cloud, camera).rgba
        for method in ("kbuffer", "exact"):
            image = sr.render(cloud, camera, method=method).rgba
            np.testing.assert_allclose(image, reference, atol=2e-5, err_msg=f"{method} at z = {z:.2f}")


def fly_through(method, spp=1):
    """The centre pixels' alpha of a camera moving through the centre of one_gaussian(), in steps of a fifth of
    its scale."""
    cloud = one_gaussian()
    return np.array([centre_alpha(sr.render(cloud, camera_at(float(z)), method=method, spp=spp, seed=1).rgba)
                     for z in np.linspace(-3, 3, 61)])


def test_no_pop_as_the_camera_crosses_the_peak():
    """Each frame changes by little (before this rule, the alpha fell from 0.8 to 0 at the peak), falling from
    the full opacity well in front to nothing well behind, and every method follows the same curve."""
    kbuffer = fly_through("kbuffer")
    assert kbuffer[0] > 0.7 and kbuffer[-1] < 0.01  # 0.8 at the peak, seen 3 scales away over a pixel
    assert (np.diff(kbuffer) < 0.005).all()  # falling, but for the pixel footprint's shrinking a little at first
    for method, spp, agreement in (("kbuffer", 1, 0.0), ("exact", 1, 1e-6), ("volume", 1, 0.05),
                                   ("stochastic", 256, 0.1)):
        alphas = kbuffer if method == "kbuffer" else fly_through(method, spp)
        assert np.abs(np.diff(alphas)).max() < 0.1 + agreement, (method, alphas)  # the curve's steepest: 0.07
        assert np.abs(alphas - kbuffer).max() <= agreement, (method, alphas)


def test_a_camera_inside_a_huge_gaussian():
    """A background Gaussian of scale 1e6 around the camera: seen as half its opacity in every method."""
    cloud = one_gaussian(scale=(1e6, 1e6, 1e6))
    for method in ("kbuffer", "exact"):
        assert centre_alpha(sr.render(cloud, camera_at(-3.0), method=method).rgba) == pytest.approx(
            1 - math.sqrt(1 - OPACITY), abs=1e-3)


def test_a_gaussian_of_scale_1e30_is_refused_not_silent():
    cloud = one_gaussian(scale=(1e30, 1e30, 1e30))
    with pytest.raises(ValueError, match="reaches beyond"):
        sr.render(cloud, camera_at(-3.0))
