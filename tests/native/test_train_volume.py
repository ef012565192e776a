"""The volume backward pass against finite differences, and volume training end to end.

As in test_train_gradients.py, the loss is a fixed random linear function of the premultiplied RGBA, and the
scenes are small and smooth (alpha_min tiny, so that the field's cut-off at the bounds is negligible;
transmittance_min 0, so that no ray stops early). Two references:
- the independent float64 model of volume_reference.py, integrated on a grid that does not move with the
  Gaussians (render_volume_on_grid), differentiated along random directions of each parameter kind; the engine
  marches with a fine fixed step there, so both are close to the continuous model;
- the engine's own float32 render at its default march (adaptive step, empty-space skipping), entry by entry:
  the step positions the backward pass holds constant (they follow the transmittance and the bounds) move under
  the differences, so this also measures what holding them costs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import splatray as sr
from splatray.cli import main
from splatray.metrics import psnr
from splatray.render import RenderSettings
from splatray.train.differentiable import DifferentiableRender
from splatray.train.parameters import PARAMETER_NAMES
from splatray.train.trainer import SH_DC_RATES, Trainer

from test_train_gradients import (Float64Cloud, analytic_gradients, camera, engine_loss, finite_difference,
                                  gradient_scene, random_parameters, relative_error)
from test_train_optimizer import synthetic_config, synthetic_views
from test_volume import VOLUME_DB
from volume_reference import render_volume_on_grid, render_volume_reference

SMOOTH = dict(method="volume", alpha_min=1e-9, transmittance_min=0.0)
FINE = dict(SMOOTH, volume_adaptive_step=False, volume_step_min=0.005)  # the reference's cells: 0.005 as well
GRID = (0.0, 5.5)  # holds every bound on every ray of camera(): the Gaussians lie within 2.3 of the origin
RELATIVE_ERROR = 1e-4  # against the float64 reference, relative to the gradient's norm (measured: about 1e-6)
FLOAT32_RELATIVE_ERROR = 1e-2  # against the engine's float32 render (measured: 2e-4 to 1.5e-3)
STEP = 1e-4
FLOAT32_STEP = 3e-3
DIRECTIONS = 3


@pytest.fixture(scope="module")
def scene():
    return gradient_scene(7, sh_degree=3)


def grid_loss(arrays, cam, weights) -> float:
    image = render_volume_on_grid(Float64Cloud(arrays), cam, GRID, FINE["volume_step_min"],
                                  alpha_min=FINE["alpha_min"], color_space="linear")  # as training renders
    return float(np.sum(image * weights))


def test_forward_matches_the_reference(scene):
    parameters, cam, _ = scene
    engine = DifferentiableRender(parameters, RenderSettings(**FINE)).forward(cam)
    reference = render_volume_on_grid(Float64Cloud(parameters.arrays()), cam, GRID, FINE["volume_step_min"],
                                      alpha_min=FINE["alpha_min"], color_space="linear")
    assert np.abs(engine - reference).max() < 1e-5
    assert reference[..., 3].max() > 0.5  # the Gaussians overlap: transmittance matters


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_gradient_matches_float64_differences(scene, name):
    """Directional derivatives along random directions of one parameter kind (all its entries at once)."""
    parameters, cam, weights = scene
    gradient = getattr(analytic_gradients(parameters, cam, weights, **FINE), name).astype(np.float64)
    base = {k: v.astype(np.float64) for k, v in parameters.arrays().items()}
    rng = np.random.default_rng(list(PARAMETER_NAMES).index(name))
    size = np.linalg.norm(gradient)  # a random direction's derivative is about this large
    assert size > 1e-2  # the parameter does move the image
    for _ in range(DIRECTIONS):
        direction = rng.normal(size=base[name].shape)
        shifted = [{**base, name: base[name] + sign * STEP * direction} for sign in (1, -1)]
        numeric = (grid_loss(shifted[0], cam, weights) - grid_loss(shifted[1], cam, weights)) / (2 * STEP)
        analytic = float(np.sum(gradient * direction))
        assert abs(analytic - numeric) < RELATIVE_ERROR * size, (analytic, numeric)


@pytest.fixture(scope="module")
def sh1_scene():
    parameters, cam, weights = gradient_scene(11, sh_degree=1)
    return parameters, cam, weights, analytic_gradients(parameters, cam, weights, **SMOOTH)


@pytest.mark.parametrize("name", PARAMETER_NAMES)
def test_gradient_matches_float32_engine_differences(sh1_scene, name):
    parameters, cam, weights, gradients = sh1_scene
    numeric = finite_difference(parameters, name, cam, weights, loss=engine_loss, step=FLOAT32_STEP, **SMOOTH)
    assert np.linalg.norm(numeric) > 1e-2
    assert relative_error(getattr(gradients, name), numeric) < FLOAT32_RELATIVE_ERROR


def test_clamped_density_passes_no_opacity_gradient():
    """Beyond opacity 0.9999 the density no longer grows (docs/rendering_model.md): no gradient on that Gaussian's
    opacity logit, while its shape and colour still have theirs."""
    rng = np.random.default_rng(3)
    parameters = random_parameters(rng, 3, sh_degree=0, opacity=(0.4, 0.6))
    parameters.opacity_logits[0] = 12.0  # opacity 0.999994, past the clamp
    cam = camera(6, 5)
    weights = rng.uniform(-1, 1, (cam.height, cam.width, 4)).astype(np.float32)
    gradients = analytic_gradients(parameters, cam, weights, **SMOOTH)
    assert gradients.opacity_logits[0] == 0 and gradients.opacity_logits[1:].all()
    assert gradients.means[0].any() and gradients.sh[0].any()
    numeric = finite_difference(parameters, "opacity_logits", cam, weights, loss=engine_loss, step=FLOAT32_STEP,
                                **SMOOTH)
    assert relative_error(gradients.opacity_logits, numeric) < FLOAT32_RELATIVE_ERROR


def test_weights_are_compositing_weights(sh1_scene):
    parameters, cam, _, gradients = sh1_scene
    rgba = DifferentiableRender(parameters, RenderSettings(**SMOOTH)).forward(cam)
    # Each step's absorption T (1 - e^-x) is shared out over its Gaussians by depth: the weights sum to alpha.
    assert np.isclose(gradients.weights.sum(), rgba[..., 3].sum(), rtol=1e-5)
    assert (gradients.weights > 0).all()


def test_gradients_are_reproducible_and_local(sh1_scene):
    parameters, cam, weights, gradients = sh1_scene
    again = analytic_gradients(parameters, cam, weights, **SMOOTH)
    for name in PARAMETER_NAMES:
        np.testing.assert_array_equal(getattr(again, name), getattr(gradients, name), err_msg=name)
    none = analytic_gradients(parameters, cam, np.zeros_like(weights), **SMOOTH)
    assert not any(a.any() for a in none.arrays().values())


# ------------------------------------------------------------------------------------ training

@pytest.fixture(scope="module")
def volume_trained():
    """A scene trained through the volume method (from views of 24 known Gaussians), and its views."""
    views = synthetic_views(method="volume")
    trainer = Trainer(views, synthetic_config(method="volume", iterations=400, densify_until=300))
    assert trainer.settings.method == "volume" and trainer.settings.volume_beta == pytest.approx(
        44 / trainer.config.volume_step_pixels, rel=0.01)  # in pixel footprints: the views' focal length is 44 pixels
    trainer.run()
    return trainer, views


def test_volume_step_refines_over_the_schedule(volume_trained):
    """volume_step_pixels footprints at the start, volume_step_pixels_final at the end, geometrically in between;
    a volume_beta the caller sets stays as set, and kbuffer has no step."""
    trainer, views = volume_trained
    focal, first, final = 44, trainer.config.volume_step_pixels, trainer.config.volume_step_pixels_final
    assert final < first
    betas, end = [], trainer.iteration
    for iteration in (0, (trainer.config.iterations - 1) // 2, trainer.config.iterations - 1):
        trainer.iteration = iteration
        betas.append(trainer.settings.volume_beta)
    trainer.iteration = end
    assert betas == pytest.approx([focal / first, focal / np.sqrt(first * final), focal / final], rel=0.02)
    fixed = Trainer(views, synthetic_config(method="volume", render={"volume_beta": 300.0}))
    fixed.iteration = fixed.config.iterations - 1
    assert fixed.settings.volume_beta == 300.0
    kbuffer = Trainer(views, synthetic_config())
    kbuffer.iteration = kbuffer.config.iterations - 1
    assert kbuffer.settings == kbuffer.config.render_settings()


def test_volume_training_recovers_a_known_scene(volume_trained):
    """Scored on views it never saw: measured 34.0 dB there (34.7 on its own views). Earlier, on its own views:
    35.9 dB from 12.7 (32.4 at kbuffer's rate for the colours' band 0, 2.5e-3; at 3DGS's log-scale rate and the
    clamp at 0.99, with the means', log-scales' or opacity logits' gradients zeroed, 24.6 to 27.8 dB)."""
    trainer, _views = volume_trained
    scores = trainer.evaluate(synthetic_views(method="volume", between=True))
    assert scores["psnr"] >= 33.0, scores
    assert len(trainer.parameters) <= 1000
    # The density cannot grow past opacity 0.9999, and the optimiser keeps every opacity under it, where the
    # gradient is alive.
    assert trainer.parameters.opacities().max() < sr._core.DENSITY_OPACITY_MAX


def test_volume_trained_scene_matches_the_reference_at_default_settings(volume_trained):
    """The engine's volume render at its default settings (adaptive step, skipping) of a volume-trained scene,
    against the independent float64 reference march. Measured: 105 to 107 dB (the kbuffer render of the same
    scene: 32 to 35 dB)."""
    trainer, views = volume_trained
    cloud = trainer.parameters.to_cloud()
    for view in views[:3]:
        reference = render_volume_reference(cloud, view.camera)
        db = psnr(sr.render(cloud, view.camera, method="volume").rgba, reference.rgba)
        assert db >= VOLUME_DB, f"{view.name}: {db:.1f} dB"


def test_train_command_trains_through_the_volume_method(data_dir, tmp_path):
    out = tmp_path / "run"
    common = [str(data_dir / "hotdog_dummy"), "--out", str(out), "--patch", "16", "--sh-degree", "0", "--quiet"]
    assert main(["train", *common, "--iterations", "2", "--method", "volume"]) == 0
    scores = json.loads((out / "eval.json").read_text())
    assert scores["method"] == "volume" and scores["iterations"] == 2
    config = json.loads(np.load(out / "checkpoint.npz")["meta"].tobytes())["config"]
    assert config["method"] == "volume"  # what --resume continues with
    # and the volume method's own learning rate for the colours, not kbuffer's
    assert SH_DC_RATES["volume"] != SH_DC_RATES["kbuffer"]
    assert config["lr_sh_dc"] == pytest.approx(SH_DC_RATES["volume"])
