"""The kbuffer backward pass against central finite differences of the float64 reference renderer.

The loss is a fixed random linear function of the premultiplied RGBA, so dLoss/dRGBA is known exactly and the
only approximations are the finite differences themselves. Scenes are small and smooth: alpha_min tiny and
transmittance_min 0 so that no hit appears or disappears under a perturbation (those are discontinuities of
the model, where no gradient exists); a separate test covers alpha_max's clamp.
"""

from __future__ import annotations

import numpy as np
import pytest

import splatray as sr
from splatray.render import RenderSettings
from splatray.transform import quaternions_to_matrices
from splatray.train.differentiable import DifferentiableRender
from splatray.train.parameters import PARAMETER_NAMES, GaussianParameters, sigmoid

from reference import render_reference

SMOOTH = dict(alpha_min=1e-9, transmittance_min=0.0)
RELATIVE_ERROR = 1e-4  # against the float64 reference (measured: about 5e-7)
FLOAT32_RELATIVE_ERROR = 1e-2  # against differences of the engine's own float32 render
STEP = 1e-4
FLOAT32_STEP = 3e-3


class Float64Cloud:
    """What render_reference reads of a cloud, in float64 (a GaussianCloud would round to float32)."""

    def __init__(self, p: dict[str, np.ndarray]):
        self.means, self.sh = p["means"], p["sh"]
        self.scales = np.exp(p["log_scales"])
        self.rotations = p["rotations"] / np.linalg.norm(p["rotations"], axis=1, keepdims=True)
        self.opacities = sigmoid(p["opacity_logits"])

    def __len__(self) -> int:
        return len(self.means)


def random_parameters(rng, n: int, sh_degree: int, opacity=(0.3, 0.8)) -> GaussianParameters:
    k = (sh_degree + 1) ** 2
    sh = rng.normal(0, 0.15, (n, k, 3))
    sh[:, 0] = rng.uniform(0.2, 1.2, (n, 3))  # colours well above the clamp at 0
    return GaussianParameters(means=rng.uniform(-0.35, 0.35, (n, 3)),
                              log_scales=np.log(rng.uniform(0.12, 0.3, (n, 3))),
                              rotations=rng.normal(0, 1, (n, 4)) * rng.uniform(0.5, 2.0, (n, 1)),
                              opacity_logits=np.log(1 / rng.uniform(*opacity, n) - 1) * -1, sh=sh)


def camera(width=10, height=8):
    return sr.Camera.look_at((0.4, -2.5, 0.6), (0, 0, 0), (0, 0, 1), 40, width, height)


def analytic_gradients(parameters, cam, weights, **settings):
    render = DifferentiableRender(parameters, RenderSettings(**settings))
    rgba = render.forward(cam)
    return render.backward(cam, rgba, weights)


def reference_loss(arrays, cam, weights, **settings) -> float:
    image = render_reference(Float64Cloud(arrays), cam, color_space="linear", **settings)  # as training renders
    return float(np.sum(image.rgba * weights))


def engine_loss(arrays, cam, weights, **settings) -> float:
    rgba = DifferentiableRender(GaussianParameters(**arrays), RenderSettings(**settings)).forward(cam)
    return float(np.sum(rgba.astype(np.float64) * weights))


def finite_difference(parameters, name, cam, weights, loss=reference_loss, step=STEP, **settings) -> np.ndarray:
    base = {k: v.astype(np.float64) for k, v in parameters.arrays().items()}
    gradient = np.zeros_like(base[name])
    flat = gradient.reshape(-1)
    for i in range(flat.size):
        shifted = {k: v.copy() for k, v in base.items()}
        values = shifted[name].reshape(-1)
        value = values[i]
        values[i] = value + step
        plus = loss(shifted, cam, weights, **settings)
        values[i] = value - step
        minus = loss(shifted, cam, weights, **settings)
        flat[i] = (plus - minus) / (2 * step)
    return gradient


def relative_error(analytic, numeric) -> float:
    return float(np.linalg.norm(analytic - numeric) / max(np.linalg.norm(numeric), 1e-12))


def gradient_scene(seed: int, sh_degree: int):
    """Six random Gaussians, the small camera and a random loss gradient per pixel and channel."""
    rng = np.random.default_rng(seed)
    parameters = random_parameters(rng, 6, sh_degree=sh_degree)
    cam = camera()
    weights = rng.uniform(-1, 1, (cam.height, cam.width, 4)).astype(np.float32)
    return parameters, cam, weights


@pytest.fixture(scope="module")
def scene():
    parameters, cam, weights = gradient_scene(7, sh_degree=3)
    return parameters, cam, weights, analytic_gradients(parameters, cam, weights, **SMOOTH)


def test_forward_matches_reference(scene):
    parameters, cam, _, _ = scene
    engine = DifferentiableRender(parameters, RenderSettings(**SMOOTH)).forward(cam)
    reference = render_reference(Float64Cloud(parameters.arrays()), cam, color_space="linear", **SMOOTH).rgba
    assert np.abs(engine - reference).max() < 1e-5
    assert reference[..., 3].max() > 0.5  # the Gaussians overlap: transmittance matters


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_gradient_matches_finite_differences(scene, name):
    parameters, cam, weights, gradients = scene
    numeric = finite_difference(parameters, name, cam, weights, **SMOOTH)
    analytic = getattr(gradients, name)
    assert np.linalg.norm(numeric) > 1e-3  # the parameter does move the image
    assert relative_error(analytic, numeric) < RELATIVE_ERROR


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_gradient_matches_float32_engine_differences(scene, name):
    parameters, cam, weights, gradients = scene
    numeric = finite_difference(parameters, name, cam, weights, loss=engine_loss, step=FLOAT32_STEP, **SMOOTH)
    assert relative_error(getattr(gradients, name), numeric) < FLOAT32_RELATIVE_ERROR


def test_backward_refuses_a_reordered_scene(scene):
    # Gradients go to the hits' storage positions: a scene that stores its Gaussians in Morton order (the
    # rendering default) would hand them to the wrong parameters.
    parameters, cam, _, _ = scene
    render = DifferentiableRender(parameters, RenderSettings(**SMOOTH))
    rgba = render.forward(cam)
    reordered = sr.Scene()
    reordered.add_cloud(parameters.to_cloud())
    render.scene = reordered
    with pytest.raises(ValueError, match=r"spatial_order=False"):
        render.backward(cam, rgba, np.ones_like(rgba))


def test_rotation_gradient_is_tangent_to_the_quaternion(scene):
    parameters, _, _, gradients = scene
    radial = np.sum(gradients.rotations * parameters.rotations, axis=1)
    assert np.abs(radial).max() < 1e-5 * np.abs(gradients.rotations).max()


def test_clamped_alpha_has_no_geometry_or_opacity_gradient():
    rng = np.random.default_rng(3)
    parameters = random_parameters(rng, 3, sh_degree=0, opacity=(0.4, 0.6))
    parameters.opacity_logits[0] = 8.0  # opacity 0.9997: alpha_max clamps it near its centre
    # A disc facing the camera, so wide that alpha_max clamps it on every pixel, and thin, so that the camera lies
    # wholly outside it (a ray that starts inside one sees the share beyond its start, which the geometry moves).
    parameters.rotations[0] = (1, 0, 0, 0)
    parameters.log_scales[0] = np.log((20.0, 0.05, 20.0))
    cam = camera(6, 5)
    weights = rng.uniform(-1, 1, (cam.height, cam.width, 4)).astype(np.float32)
    gradients = analytic_gradients(parameters, cam, weights, **SMOOTH)
    assert gradients.opacity_logits[0] == 0 and not gradients.means[0].any()
    assert gradients.sh[0].any()  # its colour still counts
    numeric = finite_difference(parameters, "opacity_logits", cam, weights, **SMOOTH)
    assert relative_error(gradients.opacity_logits, numeric) < RELATIVE_ERROR


def test_weights_are_compositing_weights(scene):
    parameters, cam, _, gradients = scene
    render = DifferentiableRender(parameters, RenderSettings(**SMOOTH))
    rgba = render.forward(cam)
    # Only alpha's gradient asked for: the weights do not depend on the loss.
    assert np.isclose(gradients.weights.sum(), rgba[..., 3].sum(), rtol=1e-5)
    assert (gradients.weights > 0).all()


def test_pixels_without_loss_gradient_contribute_nothing(scene):
    parameters, cam, _, _ = scene
    gradients = analytic_gradients(parameters, cam, np.zeros((cam.height, cam.width, 4), np.float32), **SMOOTH)
    assert not any(a.any() for a in gradients.arrays().values())



@pytest.fixture(scope="module")
def inside_scene():
    """The camera among the Gaussians: its rays start inside several of them, with peaks ahead of, about and behind
    the start, where alpha is the share of the optical depth beyond the start (docs/rendering_model.md)."""
    rng = np.random.default_rng(11)
    parameters = random_parameters(rng, 6, sh_degree=1)
    eye = np.array([0.05, -0.1, 0.02])
    cam = sr.Camera.look_at(eye, (0.1, 1, 0), (0, 0, 1), 70, 10, 8, clip_start=0.02)
    weights = rng.uniform(-1, 1, (cam.height, cam.width, 4)).astype(np.float32)
    return parameters, cam, weights, analytic_gradients(parameters, cam, weights, **SMOOTH)


def test_the_inside_scene_starts_inside_gaussians(inside_scene):
    parameters, cam, _, _ = inside_scene
    cloud = Float64Cloud(parameters.arrays())
    whitened = np.einsum("nji,nj->ni", quaternions_to_matrices(cloud.rotations), cam.matrix[:3, 3] - cloud.means)
    distances = np.linalg.norm(whitened / cloud.scales, axis=1)  # the eye's, in standard deviations
    assert (distances < 2.5).sum() >= 3  # within 6 the share beyond the start counts; here it is far below 1


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_gradient_of_rays_that_start_inside_gaussians(inside_scene, name):
    parameters, cam, weights, gradients = inside_scene
    numeric = finite_difference(parameters, name, cam, weights, **SMOOTH)
    assert np.linalg.norm(numeric) > 1e-3
    assert relative_error(getattr(gradients, name), numeric) < RELATIVE_ERROR
