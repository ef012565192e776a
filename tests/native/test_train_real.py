"""Training on a real photo capture (tests/data/real_capture/lund_door: 12 photos, a COLMAP model) and the photo
pipeline under it: EXIF orientation, whole-number downscaling with an exact camera, masks, no compositing for
photos without alpha, the background shell of an unbounded scene, and a Gaussian count that does not collapse."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from splatray.datasets import View, load_dataset
from splatray.datasets.lens import Lens
from splatray.datasets.photos import downscale, read_rgba
from splatray.datasets.views import pixel_coordinates
from splatray.train.trainer import TrainConfig, Trainer

LUND_DOOR = Path(__file__).resolve().parent.parent / "data" / "real_capture" / "lund_door"
FLOOR_DB = 18.5  # held-out PSNR of the short run below: first measured 19.38 dB (from 12.10 before training)


# --- photos -------------------------------------------------------------------------------------------------

def write_jpeg(path: Path, pixels: np.ndarray, orientation: int) -> None:
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], oiio.UINT8)
    spec.attribute("Orientation", orientation)
    spec.attribute("Compression", "jpeg:100")
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    out.write_image(pixels)
    out.close()


def upright(stored: np.ndarray, orientation: int) -> np.ndarray:
    """EXIF 2.3's table, pixel by pixel: where the stored row 0 and column 0 are seen (tags 5-8 swap the axes)."""
    h, w = stored.shape[:2]
    swap = orientation >= 5
    out = np.empty((w, h) + stored.shape[2:] if swap else stored.shape, stored.dtype)
    for r in range(h):
        for c in range(w):
            # (row 0 is seen at: top, top, bottom, bottom, left, right, right, left; column 0 at: left, right,
            # right, left, top, top, bottom, bottom)
            y, x = {1: (r, c), 2: (r, w - 1 - c), 3: (h - 1 - r, w - 1 - c), 4: (h - 1 - r, c),
                    5: (c, r), 6: (c, h - 1 - r), 7: (w - 1 - c, h - 1 - r), 8: (w - 1 - c, r)}[orientation]
            out[y, x] = stored[r, c]
    return out


@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation_is_applied(tmp_path, orientation):
    stored = np.zeros((8, 12, 3), np.uint8)
    stored[:4, :6] = (250, 10, 10)   # an asymmetric pattern: red top-left block, green bottom row
    stored[-1] = (10, 250, 10)
    path = tmp_path / "photo.jpg"
    write_jpeg(path, stored, orientation)
    raw, has_alpha = read_rgba(path, orient=False)
    shown, _ = read_rgba(path)
    assert not has_alpha and raw.shape[:2] == (8, 12)
    expected = upright(raw[..., :3], orientation)
    np.testing.assert_array_equal(shown[..., :3], expected)


def test_downscale_keeps_the_camera_exact():
    """A point's pixel in the downscaled image is its pixel in the full one over the factor (block averaging maps
    [0, k*w] onto [0, w]), for a lens with distortion, on a size the factor does not divide."""
    lens = Lens(487, 730, 913.0, 913.0, 243.4, 362.9, "opencv", {"k1": -0.03})
    image = np.random.default_rng(0).uniform(0, 1, (730, 487, 3)).astype(np.float32)
    small_lens, small = downscale(lens, image, 4)
    assert small.shape == (182, 121, 3) and (small_lens.width, small_lens.height) == (121, 182)
    np.testing.assert_allclose(small[5, 7], image[20:24, 28:32].mean((0, 1)), rtol=1e-6)
    assert small_lens.model == lens.model and small_lens.coefficients == lens.coefficients
    xd, yd = lens.distort(np.array([0.1, -0.2]), np.array([0.05, 0.3]))
    np.testing.assert_allclose(small_lens.fx * xd + small_lens.cx, (lens.fx * xd + lens.cx) / 4, rtol=1e-12)
    np.testing.assert_allclose(small_lens.fy * yd + small_lens.cy, (lens.fy * yd + lens.cy) / 4, rtol=1e-12)


def test_lund_door_loads_opaque_and_downscaled_views_see_the_keypoints():
    """The photos have no alpha; at --resolution 4 every COLMAP point still projects onto its keypoints (the
    downscaled, undistorted camera is exact): checked on the points' colours, which must match the pixels."""
    full = load_dataset(LUND_DOOR)
    small = load_dataset(LUND_DOOR, resolution=4)
    assert not any(v.has_alpha for v in full.train + full.test)
    assert [v.name for v in full.test] == ["DSC_0001.JPG", "DSC_0009.JPG"]  # every 8th image by name
    assert small.train[0].image.shape == (181, 121, 3)
    rng = np.random.default_rng(0)
    for dataset in (full, small):
        errors, chance = [], []
        for view in dataset.train:
            u, v, visible = pixel_coordinates(view, full.points)
            rows = np.clip(v[visible].astype(int), 0, view.camera.height - 1)
            columns = np.clip(u[visible].astype(int), 0, view.camera.width - 1)
            errors.append(np.abs(view.image[rows, columns] - full.colors[visible]).mean())
            shuffled = rng.permutation(len(rows))
            chance.append(np.abs(view.image[rows[shuffled], columns] - full.colors[visible]).mean())
        # Every point of the model is projected, occluded ones and those not observed in the view too (measured:
        # 0.090 at full size); a wrong camera would score as pixels picked at random.
        assert np.mean(errors) < 0.5 * np.mean(chance), (np.mean(errors), np.mean(chance))


def test_masked_pixels_pass_no_gradient():
    dataset = load_dataset(LUND_DOOR, resolution=8)
    view = dataset.train[0]
    mask = np.zeros(view.image.shape[:2], np.float32)
    mask[:, : mask.shape[1] // 2] = 1
    masked = [View(v.name, v.camera, v.image, mask, has_alpha=False) for v in dataset.train[:2]]
    trainer = Trainer(masked, TrainConfig(patch_size=0, sh_degree=0), dataset.points, dataset.colors)
    changed = view.image.copy()
    hidden = mask.shape[1] // 2 + 11  # hidden, and out of every SSIM window (11 pixels) that holds a kept pixel
    changed[:, hidden:] = 1 - changed[:, hidden:]
    loss_a, _, grads_a = trainer.gradients(view.camera, view.image, mask)
    loss_b, _, grads_b = trainer.gradients(view.camera, changed, mask)
    assert loss_a == pytest.approx(loss_b, rel=1e-6)
    np.testing.assert_allclose(grads_a.means, grads_b.means, rtol=1e-5, atol=1e-12)
    _, _, unmasked = trainer.gradients(view.camera, changed)
    assert not np.allclose(unmasked.means, grads_a.means)


# --- training -----------------------------------------------------------------------------------------------

def test_trains_lund_door_without_collapsing():
    """A short run at a quarter of the resolution: an unbounded scene (background shell, nothing composited),
    scored on the held-out views against a floor set from a first measurement, the count never below half its
    peak."""
    dataset = load_dataset(LUND_DOOR, resolution=4)
    config = TrainConfig(iterations=300, densify_from=50, densify_interval=50, densify_until=250, sh_degree=1,
                         budget=20_000, checkpoint_interval=10 ** 9)
    trainer = Trainer(dataset.train, config, dataset.points, dataset.colors)
    assert trainer.unbounded and not trainer.background.any()
    assert len(trainer.parameters) > len(dataset.points)  # the points and the background shell
    start = trainer.evaluate(dataset.test)["psnr"]
    counts = []
    trainer.run(report=lambda step: counts.append(step.gaussians))
    scores = trainer.evaluate(dataset.test)
    peak = int(np.argmax(counts))
    assert min(counts[peak:]) >= 0.5 * counts[peak], (counts[peak], min(counts[peak:]))
    assert max(counts) > len(dataset.points)  # densification added Gaussians
    assert scores["psnr"] >= FLOOR_DB and scores["psnr"] >= start + 2, (start, scores)



def test_resume_on_lund_door_reproduces_the_uninterrupted_run(tmp_path):
    """The background shell and the frustum pruning are rebuilt from the views on resume, the rest is in the
    checkpoint: a run resumed at iteration 60 ends where the uninterrupted one does (densification at 50)."""
    dataset = load_dataset(LUND_DOOR, resolution=8)
    config = TrainConfig(iterations=70, densify_from=50, densify_interval=50, sh_degree=0, budget=20_000,
                         checkpoint_interval=60)
    uninterrupted = Trainer(dataset.train, config, dataset.points, dataset.colors)
    uninterrupted.run(checkpoint=tmp_path / "checkpoint.npz", until_seconds=None)
    interrupted = Trainer(dataset.train, config, dataset.points, dataset.colors)
    while interrupted.iteration < 60:
        interrupted.step()
    interrupted.save(tmp_path / "at60.npz")
    resumed = Trainer.resume(tmp_path / "at60.npz", dataset.train)
    resumed.run()
    assert resumed.iteration == uninterrupted.iteration == 70
    for name, value in uninterrupted.parameters.arrays().items():
        np.testing.assert_array_equal(getattr(resumed.parameters, name), value, err_msg=name)


def test_density_control_does_not_depend_on_the_scene_scale(monkeypatch):
    """The same views of a scene ten times larger (cameras and all) train the same: density control's thresholds
    are relative to the cameras' radius and the criterion is per pixel of screen motion, so the same Gaussians are
    cloned, split and pruned, ten times larger.

    Float rounding differs between the scales, and 200 Adam steps carry it (0.17% of the extent at most, measured):
    a Gaussian whose criterion lies that close to its threshold may fall either side. So each densification's
    clones, splits and prunes may differ between the runs by the Gaussians within 1% of a threshold in either run,
    and by no more; those are few, under 5% of the decisions (measured: 17 near a threshold against 782 clones,
    splits and prunes; a threshold absolute in scene units would move hundreds)."""
    import splatray.train.trainer as trainer_module
    from splatray.train.density import apparent_scales, densify_and_prune
    from splatray.train.trainer import THRESHOLD_PIXELS
    from test_train_optimizer import SIZE, synthetic_config, synthetic_views

    views = synthetic_views()
    scaled = []
    for view in views:
        matrix = view.camera.matrix.copy()
        matrix[:3, 3] *= 10
        scaled.append(View(view.name, dataclasses.replace(view.camera, matrix=matrix), view.image))
    # The threshold these figures were measured at: 2e-5 on the whole views, before it followed the step's pixels.
    config = synthetic_config(iterations=201, densify_from=100, densify_until=200,
                              gradient_threshold=2e-5 * SIZE ** 2 / THRESHOLD_PIXELS)
    small, large = Trainer(views, config), Trainer(scaled, config)
    assert large.extent == pytest.approx(10 * small.extent)

    events = []  # per densification of the run: ((cloned, split, pruned), Gaussians within 1% of a threshold)

    def recorded(parameters, statistics, density, centre, extent, visible, rng):
        scales = apparent_scales(parameters, centre, extent)
        relative = np.stack([statistics.mean_gradient() / density.gradient_threshold,
                             scales / (density.clone_max_scale * extent), scales / (density.prune_max_scale * extent),
                             parameters.opacities() / density.prune_opacity])
        change = densify_and_prune(parameters, statistics, density, centre, extent, visible, rng)
        events[-1].append(((change.cloned, change.split, change.pruned),
                           int((np.abs(relative - 1) < 0.01).any(axis=0).sum())))
        return change

    monkeypatch.setattr(trainer_module, "densify_and_prune", recorded)
    counts = []
    for trainer in (small, large):
        events.append([])
        trainer.run()
        counts.append(len(trainer.parameters))
    assert counts[0] != config.initial_count and len(events[0]) == len(events[1]) >= 2, (counts, events)
    near_total = decided_total = 0
    for (decided_small, near_small), (decided_large, near_large) in zip(*events):
        near = near_small + near_large
        near_total += near
        decided_total += sum(decided_small)
        assert all(abs(a - b) <= near for a, b in zip(decided_small, decided_large)), events
    assert abs(counts[0] - counts[1]) <= near_total < 0.05 * decided_total, (counts, events)
    # Morton order may break its ties differently: each Gaussian is matched to its nearest counterpart, but for
    # those the other run has fewer of (a decision that fell the other way), which have none.
    distances = np.sqrt(((large.parameters.means[:, None] / 10 - small.parameters.means[None]) ** 2).sum(-1))
    for nearest, unmatched in ((distances.min(1), counts[1] - counts[0]), (distances.min(0), counts[0] - counts[1])):
        matched = np.sort(nearest)[:len(nearest) - max(unmatched, 0)]
        assert matched.max() < 1e-2 * small.extent, matched.max()


def test_a_slow_time_limited_run_still_densifies():
    """Density control starts at densify_from or at the same share of the time limit, whichever is first, and
    ends at densify_until or at its share of the time: a run that gets few iterations still densifies."""
    from test_train_optimizer import synthetic_config, synthetic_views

    trainer = Trainer(synthetic_views(count=4), synthetic_config(iterations=7000, densify_from=300,
                                                                 densify_until=3500, max_seconds=1200))
    trainer.iteration, trainer.seconds = 100, 40.0   # before both: 300 iterations, 1200 * 300 / 7000 = 51.4 s
    assert not trainer.densify_started()
    trainer.seconds = 60.0
    assert trainer.densify_started() and trainer.densifying()
    trainer.seconds = 700.0                           # past half the time
    assert not trainer.densifying()
