"""The optimiser end to end: a scene rendered by the engine is recovered from its own views; a resumed run is
the uninterrupted run; a diverging run is stopped before anything non-finite is written; the losses' gradients
and the patch cameras are exact."""

from __future__ import annotations


import numpy as np
import pytest

import splatray as sr
from splatray.datasets import View
from splatray.train.losses import isotropy, photometric, ssim
from splatray.train.patches import crop_camera
from splatray.train.trainer import TrainConfig, Trainer, TrainingDiverged

SIZE = 32


def synthetic_views(count: int = 12, method: str = "kbuffer", between: bool = False) -> list[View]:
    """Views around 24 known Gaussians, rendered by the engine's `method` over black: their composite itself, as
    a photo holds what a 3DGS model is trained to show (color_space linear: no decode). between: views for
    scoring, each halfway in azimuth between two of the others (one seen from above, the other from below)."""
    rng = np.random.default_rng(1)
    n = 24
    truth = sr.GaussianCloud.from_colors(rng.uniform(-0.5, 0.5, (n, 3)), rng.uniform(0.08, 0.2, (n, 3)),
                                         rng.normal(size=(n, 4)), rng.uniform(0.5, 0.95, n),
                                         rng.uniform(0.1, 0.9, (n, 3))).sanitized()
    scene = sr.Scene()
    scene.add_cloud(truth, color_space="linear")
    views = []
    for i in range(count):
        angle = 2 * np.pi * (i + 0.5 * between) / count
        camera = sr.Camera.look_at((3 * np.cos(angle), 3 * np.sin(angle), 0.8 * (-1) ** i), (0, 0, 0), (0, 0, 1),
                                   40, SIZE, SIZE)
        image = sr.render(scene, camera, method=method).rgba[..., :3]
        views.append(View(f"view{i}", camera, np.ascontiguousarray(image)))
    return views


def synthetic_config(**overrides) -> TrainConfig:
    settings = dict(iterations=800, background=(0, 0, 0), patch_size=0, initial_count=300, sh_degree=0,
                    densify_from=100, densify_until=400, densify_interval=100, opacity_reset_interval=10 ** 9,
                    budget=1000, checkpoint_interval=10 ** 9)
    return TrainConfig(**{**settings, **overrides})


@pytest.fixture(scope="module")
def views():
    return synthetic_views()


@pytest.fixture(scope="module")
def held_out_views():
    return synthetic_views(between=True)


def test_recovers_a_known_scene_from_its_views(views, held_out_views):
    """Scored on views it never saw (measured: 37.5 dB there, 38.5 on its own views; 23.9 after 400 iterations)."""
    trainer = Trainer(views, synthetic_config())
    trainer.run()
    scores = trainer.evaluate(held_out_views)
    assert scores["psnr"] >= 35.0, scores
    assert len(trainer.parameters) <= 1000


def test_resume_reproduces_the_uninterrupted_run(views, tmp_path):
    # Densification, pruning, reordering and an opacity reset all happen within the 40 steps.
    config = synthetic_config(iterations=40, densify_from=10, densify_until=30, densify_interval=10,
                              opacity_reset_interval=25, sh_degree=1, sh_degree_interval=15, patch_size=16)
    uninterrupted = Trainer(views, config)
    uninterrupted.run()
    interrupted = Trainer(views, config)
    for _ in range(17):
        interrupted.step()
    interrupted.save(tmp_path / "checkpoint.npz")
    resumed = Trainer.resume(tmp_path / "checkpoint.npz", views)
    resumed.run()
    assert resumed.iteration == uninterrupted.iteration == 40
    for name, value in uninterrupted.parameters.arrays().items():
        np.testing.assert_array_equal(getattr(resumed.parameters, name), value, err_msg=name)


def test_divergence_is_caught_and_the_checkpoint_stays_finite(views, tmp_path):
    path = tmp_path / "checkpoint.npz"
    trainer = Trainer(views, synthetic_config(iterations=50))
    for _ in range(5):
        trainer.step()
    trainer.save(path)
    trainer.config.lr_means_initial = trainer.config.lr_means_final = 1e38  # overflows float32 at once
    with pytest.raises(TrainingDiverged):
        trainer.run(checkpoint=path)
    kept = Trainer.resume(path, views)
    assert kept.iteration == 5 and kept.parameters.is_finite()
    with pytest.raises(TrainingDiverged):
        trainer.save(path)  # the diverged state itself is refused


def test_crop_camera_renders_exactly_the_window():
    rng = np.random.default_rng(0)
    n = 200
    cloud = sr.GaussianCloud.from_colors(rng.uniform(-1, 1, (n, 3)), np.full((n, 3), 0.12), np.tile([1, 0, 0, 0], (n, 1)),
                                         np.full(n, 0.6), rng.uniform(0, 1, (n, 3)))
    camera = sr.Camera.look_at((0, -4, 0.5), (0, 0, 0), (0, 0, 1), 40, 60, 50)
    window = crop_camera(camera, 13, 7, 20, 30)
    np.testing.assert_allclose(sr.render(cloud, window).rgba, sr.render(cloud, camera).rgba[7:37, 13:33], atol=2e-6)


def _numeric_gradient(f, x, step=1e-5):
    gradient = np.zeros_like(x, dtype=np.float64)
    for i in np.ndindex(x.shape):
        shifted = x.astype(np.float64).copy()
        shifted[i] += step
        plus = f(shifted)
        shifted[i] -= 2 * step
        gradient[i] = (plus - f(shifted)) / (2 * step)
    return gradient


def test_photometric_loss_gradient():
    rng = np.random.default_rng(2)
    image, target = rng.uniform(0, 1, (9, 8, 3)), rng.uniform(0, 1, (9, 8, 3))
    _, analytic = photometric(image, target, 0.2)
    numeric = _numeric_gradient(lambda x: photometric(x, target, 0.2)[0], image)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-3, atol=1e-7)
    assert ssim(target, target) == pytest.approx(1.0)


def test_ssim_filter_and_gradient_on_an_image_larger_than_a_block():
    """The blur, done in blocks of rows by matrix products, against a brute-force 2D correlation with zero padding,
    on an image that spans two blocks along each axis; SSIM's gradient there against central differences."""
    from splatray.train.losses import SSIM_WINDOW, _blur, _gaussian_window

    rng = np.random.default_rng(5)
    image, target = rng.uniform(0, 1, (70, 131, 3)), rng.uniform(0, 1, (70, 131, 3))
    window, r = np.outer(_gaussian_window(), _gaussian_window()), SSIM_WINDOW // 2
    padded = np.pad(image, ((r, r), (r, r), (0, 0)))
    expected = np.zeros_like(image)
    for dy in range(SSIM_WINDOW):
        for dx in range(SSIM_WINDOW):
            expected += window[dy, dx] * padded[dy:dy + 70, dx:dx + 131]
    np.testing.assert_allclose(_blur(image), expected, rtol=0, atol=1e-14)

    _, analytic = ssim(image, target, gradient=True)
    for pixel in [(0, 0, 0), (5, 63, 1), (63, 64, 2), (64, 65, 0), (69, 130, 1), (35, 100, 2)]:
        shifted = image.copy()
        shifted[pixel] += 1e-5
        plus = ssim(shifted, target)
        shifted[pixel] -= 2e-5
        numeric = (plus - ssim(shifted, target)) / 2e-5
        assert analytic[pixel] == pytest.approx(numeric, rel=1e-4, abs=1e-10), pixel


def test_isotropy_loss_gradient_and_clamp():
    log_scales = np.log(np.array([[1.0, 1.5, 30.0], [1.0, 2.0, 3.0]], np.float32))
    value, analytic = isotropy(log_scales, 10.0)
    assert value == pytest.approx((30 - 10) / 2, rel=1e-5)  # mean over both Gaussians
    assert not analytic[1].any()  # under the clamp: no penalty
    numeric = _numeric_gradient(lambda x: isotropy(x, 10.0)[0], log_scales, step=1e-4)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-3, atol=1e-6)
