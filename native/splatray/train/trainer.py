"""The training loop: initialisation, one optimisation step per view, density control, checkpoints, evaluation."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import _core
from ..camera import Camera
from ..cloud import SH_C0, morton_order
from ..datasets import View
from ..datasets.views import in_view, pixel_coordinates
from ..io.files import write_atomically
from ..metrics import psnr
from ..render import RenderSettings
from ..settings import option, options_of
from .adam import Adam
from .density import DensityConfig, DensityStatistics, densify_and_prune, focal_length_pixels, reset_opacities
from .differentiable import DIFFERENTIABLE_METHODS, DifferentiableRender, Gradients
from .losses import isotropy, photometric, ssim
from .neighbours import neighbour_distances
from .parameters import PARAMETER_NAMES, GaussianParameters, logit
from .patches import random_patch

CHECKPOINT_VERSION = 1
# The volume method's density stops growing at this opacity (docs/rendering_model.md), and with it the opacity's
# gradient: training keeps the opacities just under it (see Trainer.step).
VOLUME_LOGIT_MAX = float(logit(np.float64(_core.DENSITY_OPACITY_MAX))) - 1e-3


class TrainingDiverged(RuntimeError):
    """The loss, a gradient or a parameter became non-finite; nothing non-finite was written."""


# The SH band 0's learning rate: 3DGS's through kbuffer, twice it through volume, where it gains and kbuffer loses
# (docs/training.md: lego's held-out PSNR after 2,000 iterations, volume 25.79 -> 26.05 dB, kbuffer 27.11 -> 27.00).
SH_DC_RATES = {"kbuffer": 2.5e-3, "volume": 5e-3}


# The densification statistic is a loss gradient, and the loss a mean over a step's pixels, so the statistic of a
# Gaussian shrinks as the patches grow: gradient_threshold holds for this many pixels a step and is scaled to the
# steps' own (the 20-minute lego run: 32.33 dB with 64x64 patches, 2e-5; 33 dB with 96x96 patches and 8.9e-6;
# docs/training.md).
THRESHOLD_PIXELS = 64 * 64


@dataclass
class TrainConfig:
    """Every option of a training run, declared once: the train command's flags (--name), the add-on's properties
    (the shown ones) and the trainer's command line in Blender are made from these rows (TRAIN_OPTIONS)."""

    method: str = option("kbuffer", "Method", "The render method trained through (and scored with): kbuffer "
                         "(particles) or volume (a density field); a resumed run keeps its checkpoint's",
                         choices=DIFFERENTIABLE_METHODS)
    iterations: int = option(7000, "Iterations", "Training steps (a resumed run: the new total)", 1, shown=True)
    max_seconds: float | None = option(None, "Time Limit (min)", "Stop after this much training time, in minutes "
                                       "(0: no limit; a resumed run too)", 0, shown=True, name="max_minutes",
                                       scale=60)
    seed: int = option(0, "Seed", "Seed of the initialisation and of the views' and patches' order", 0)
    background: tuple[float, float, float] = option(
        (1.0, 1.0, 1.0), "Background", "Colour the RGBA images are composited over (R G B); photos without alpha "
        "are not composited")
    initial_count: int = option(5000, "Initial Gaussians", "Random Gaussians a dataset without points starts "
                                "from", 1)
    initial_box: float = option(0.33, "Initial Box", "Half size of the random start's cube, as a fraction of the "
                                "camera distance", 0)
    # Photos without alpha show an unbounded scene: a shell of this many Gaussians, at this many times the
    # distance of the farthest points (or the cameras) from the cameras' centre, stands for what is far away.
    background_count: int = option(2000, "Background Gaussians", "Gaussians of the shell that stands for the "
                                   "far scene of photos without alpha", 0)
    background_distance: float = option(2.0, "Background Distance", "The shell's distance, in times the farthest "
                                        "points' (more than 1)", 1)
    sh_degree: int = option(3, "SH Degree", "Highest spherical-harmonics degree of the colours", 0, 3, shown=True)
    sh_degree_interval: int = option(1000, "SH Degree Interval", "One more SH band every this many iterations", 1)
    # Learning rates; the means' decays exponentially from initial to final, both times the scene extent.
    lr_means_initial: float = option(1.6e-4, "Means Rate", "The means' first learning rate, times the scene "
                                     "extent", 0)
    lr_means_final: float = option(1.6e-6, "Means Final Rate", "The means' last learning rate, times the scene "
                                   "extent", 0)
    lr_log_scales: float = option(1e-2, "Scales Rate", "The log scales' learning rate (twice 3DGS's: "
                                  "docs/training.md)", 0)
    lr_rotations: float = option(1e-3, "Rotations Rate", "The rotations' learning rate", 0)
    lr_opacity_logits: float = option(0.05, "Opacities Rate", "The opacity logits' learning rate", 0)
    lr_sh_dc: float | None = option(None, "SH Band 0 Rate", "The base colours' learning rate (default: the "
                                    "method's own, SH_DC_RATES: docs/training.md)", 0)
    lr_sh_rest_divisor: float = option(20.0, "SH Rest Divisor", "The higher SH bands learn this many times more "
                                       "slowly than band 0", 0)
    patch_size: int = option(96, "Patch Size", "Train on random square patches of this many pixels (0: whole "
                             "views)", 0, aliases=("patch",), shown=True)
    ssim_weight: float = option(0.2, "SSIM Weight", "The D-SSIM term's share of the photometric loss", 0, 1)
    isotropy_weight: float = option(0.1, "Isotropy Weight", "Weight of the loss on needle-like Gaussians", 0)
    isotropy_max_ratio: float = option(10.0, "Isotropy Ratio", "Largest ratio of a Gaussian's scales the "
                                       "isotropy loss allows", 1)
    densify_from: int = option(300, "Densify From", "First iteration of density control", 0)
    densify_until: int = option(3500, "Densify Until", "Last iteration of density control", 0)
    densify_interval: int = option(100, "Densify Interval", "Iterations between two densifications", 1)
    gradient_threshold: float = option(2e-5, "Gradient Threshold", "Densify Gaussians whose mean's gradient "
                                       "exceeds this, for steps of 64x64 pixels (scaled to the steps' own)", 0)
    clone_max_scale: float = option(0.01, "Clone Scale", "Gaussians densified smaller than this (times the scene "
                                    "extent) are cloned, larger ones split", 0)
    prune_opacity: float = option(0.005, "Prune Opacity", "Gaussians fainter than this are pruned", 0, 1)
    prune_max_scale: float = option(0.1, "Prune Scale", "Gaussians larger than this (times the scene extent) are "
                                    "pruned", 0)
    opacity_reset_interval: int = option(3000, "Opacity Reset Interval", "Iterations between two opacity "
                                         "resets", 1)
    opacity_reset_value: float = option(0.01, "Opacity Reset Value", "The opacity a reset lowers the Gaussians "
                                        "to", 0, 1)
    # A reset fires only while density control has at least this many iterations left: the opacities recover and
    # pruning removes the Gaussians that stay transparent, which is what the reset is for.
    opacity_reset_recovery: int = option(1000, "Opacity Reset Recovery", "A reset fires only while density "
                                         "control has this many iterations left", 0)
    budget: int = option(60_000, "Gaussian Budget", "Most Gaussians densification may reach (lego_200 needs no "
                         "more: docs/training.md)", 1, shown=True)
    checkpoint_interval: int = option(500, "Checkpoint Interval", "Iterations between two checkpoints", 1,
                                      aliases=("checkpoint_every",))
    threads: int = option(0, "Threads", "Render threads (0: all cores)", 0, shown=True)
    render: dict = field(default_factory=dict)  # RenderSettings overrides (k, alpha_min, ...)
    # volume: the march's step at distance t spans this many pixel footprints (volume_beta = the views' focal
    # length in pixels over it), decaying exponentially from the first to the final over the schedule, unless
    # render sets volume_beta
    volume_step_pixels: float = option(2.0, "Volume Step", "Volume: the march's first step, in pixel footprints "
                                       "(more than 0)", 0)
    volume_step_pixels_final: float = option(0.5, "Volume Final Step", "Volume: the march's last step, in pixel "
                                             "footprints (more than 0)", 0)

    def __post_init__(self) -> None:
        for entry in TRAIN_OPTIONS.values():  # the table's choices and ranges
            value, s = getattr(self, entry.field), entry.setting
            if s.choices and value not in s.choices:
                raise ValueError(f"train: {entry.field} '{value}' is not one of {s.choices}")
            if value is None or s.size > 1 or s.choices:
                continue
            low, high = (entry.field_value(bound) for bound in (s.minimum, s.maximum))
            if low is not None and value < low:
                raise ValueError(f"train: {entry.field} {value} must be at least {low}")
            if high is not None and value > high:
                raise ValueError(f"train: {entry.field} {value} must be at most {high}")
        if self.max_seconds == 0:
            self.max_seconds = None  # 0: no limit, as the add-on's property says it
        if not self.background_distance > 1:
            raise ValueError("train: background_distance must be > 1")
        for name in ("volume_step_pixels", "volume_step_pixels_final"):
            if not getattr(self, name) > 0:
                raise ValueError(f"train: {name} {getattr(self, name)} must be positive")
        for name in ("lr_means_initial", "lr_means_final", "lr_log_scales", "lr_rotations", "lr_opacity_logits",
                     "lr_sh_dc"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ValueError(f"train: {name} must be positive")
        self.background = tuple(float(c) for c in self.background)

    def sh_dc_rate(self) -> float:
        return SH_DC_RATES[self.method] if self.lr_sh_dc is None else self.lr_sh_dc

    def render_settings(self) -> RenderSettings:
        return RenderSettings(method=self.method, threads=self.threads, **self.render)

    def density(self, pixels_per_step: float) -> DensityConfig:
        """Density control's settings for training steps of `pixels_per_step` pixels each."""
        threshold = self.gradient_threshold * THRESHOLD_PIXELS / pixels_per_step
        return DensityConfig(threshold, self.clone_max_scale, self.prune_opacity, self.prune_max_scale, self.budget)


# TrainConfig's options by presented name (max_seconds as max_minutes): the train command's flags, the add-on's
# properties (the shown ones), the command line the add-on starts the trainer with.
TRAIN_OPTIONS = options_of(TrainConfig)


@dataclass
class StepReport:
    iteration: int
    loss: float
    psnr: float
    gaussians: int


def schedule_progress(config: TrainConfig, iteration: int, seconds: float) -> float:
    """How far a run is through its schedules, 0..1: by iterations, or in a time-limited run by training time,
    whichever is further, so that a run its time limit cuts short still anneals and densifies in proportion."""
    progress = iteration / max(1, config.iterations - 1)
    if config.max_seconds:
        progress = max(progress, seconds / config.max_seconds)
    return min(1.0, progress)


def exponential_schedule(initial: float, final: float, progress: float) -> float:
    """From initial at progress 0 to final at 1, by a constant factor per unit of progress."""
    return math.exp((1 - progress) * math.log(initial) + progress * math.log(final))


def means_learning_rate(config: TrainConfig, progress: float) -> float:
    """The means' learning rate (times the scene extent)."""
    return exponential_schedule(config.lr_means_initial, config.lr_means_final, progress)


def scene_frame(views: list[View]) -> tuple[np.ndarray, float]:
    """The point nearest every camera's optical axis (what the cameras look at) and the median camera distance."""
    origins = np.array([v.camera.position for v in views])
    axes = np.array([-v.camera.matrix[:3, 2] / np.linalg.norm(v.camera.matrix[:3, 2]) for v in views])
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    centre = np.linalg.lstsq(projectors.sum(0), np.einsum("nij,nj->i", projectors, origins), rcond=None)[0]
    if len(views) < 2 or not np.isfinite(centre).all():
        centre = origins.mean(0)
    distance = float(np.median(np.linalg.norm(origins - centre, axis=1)))
    if not distance > 0:
        raise ValueError("train: the cameras do not surround a scene (all at one point)")
    return centre, distance


def camera_sphere(views: list[View]) -> tuple[np.ndarray, float]:
    """3DGS's scene extent: the cameras' centroid and 1.1 times the largest camera distance from it (the median
    distance to what the cameras look at when they all stand at one point). Density control's thresholds are
    relative to it, so that an object and a room train with the same defaults."""
    origins = np.array([v.camera.position for v in views])
    centroid = origins.mean(0)
    radius = 1.1 * float(np.max(np.linalg.norm(origins - centroid, axis=1)))
    if not radius > 1e-9 * max(1.0, float(np.abs(centroid).max())):
        radius = scene_frame(views)[1]
    return centroid, radius


def seen_by(views: list[View], points: np.ndarray) -> np.ndarray:
    """How many of the views see each point (in front of the camera and inside the image)."""
    return sum(in_view(view, points).astype(np.int64) for view in views)


def isotropic_parameters(means: np.ndarray, radii: np.ndarray, colors: np.ndarray, sh_degree: int) -> GaussianParameters:
    """Isotropic Gaussians of the given radii and colours (0..1, band 0 only), opacity 0.1 (3DGS's start)."""
    n = len(means)
    sh = np.zeros((n, (sh_degree + 1) ** 2, 3), np.float32)
    sh[:, 0] = (np.clip(colors, 0, 1) - 0.5) / SH_C0
    return GaussianParameters(means=means, log_scales=np.repeat(np.log(radii)[:, None], 3, axis=1),
                              rotations=np.tile([1.0, 0, 0, 0], (n, 1)),
                              opacity_logits=np.full(n, logit(np.float64(0.1))), sh=sh)


def initial_parameters(views: list[View], config: TrainConfig, rng: np.random.Generator) -> GaussianParameters:
    """Random Gaussians where the cameras look, for a dataset without points (NeRF-synthetic, instant-ngp): in a
    cube around the point nearest every camera's optical axis, a third of the camera distance across each way,
    and only where at least two views (one, with a single view) see them."""
    centre, distance = scene_frame(views)
    half = config.initial_box * distance
    n = config.initial_count
    needed = min(2, len(views))
    means = np.empty((0, 3))
    for _ in range(64):  # rejection sampling; the cube is mostly inside the frustums, so this ends in a few rounds
        candidates = centre + rng.uniform(-half, half, (2 * n, 3))
        means = np.concatenate([means, candidates[seen_by(views, candidates) >= needed]])[:n]
        if len(means) == n:
            break
    if not len(means):
        raise ValueError("train: no point of the initial cube is seen by the cameras (are the poses right?)")
    spacing = 2 * half / n ** (1 / 3)
    return isotropic_parameters(means, np.full(len(means), 0.5 * spacing), rng.uniform(0, 1, (len(means), 3)),
                                config.sh_degree)


def fibonacci_directions(count: int) -> np.ndarray:
    """`count` unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    azimuth = math.pi * (1 + math.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], axis=1)


def background_parameters(views: list[View], points: np.ndarray | None, config: TrainConfig) -> GaussianParameters:
    """The background of an unbounded scene: Gaussians on a sphere around the cameras' centre, beyond the scene
    (background_distance times the farthest points' or cameras' distance), in the directions the training views
    see, each the colour the views see there and as large as the lattice's spacing."""
    centroid, _ = camera_sphere(views)
    origins = np.array([v.camera.position for v in views])
    reach = float(np.max(np.linalg.norm(origins - centroid, axis=1)))
    if points is not None and len(points):
        reach = max(reach, float(np.percentile(np.linalg.norm(points - centroid, axis=1), 99)))
    else:
        reach = max(reach, scene_frame(views)[1])
    radius = config.background_distance * reach
    # The share of the sphere the views see, from a fine lattice, sizes the lattice that puts background_count
    # Gaussians on it.
    probe = centroid + radius * fibonacci_directions(20_000)
    share = max(float(np.mean(seen_by(views, probe) > 0)), 1e-4)
    total = max(1, int(round(config.background_count / share)))
    means = centroid + radius * fibonacci_directions(total)
    colour_sum, seen = np.zeros((total, 3)), np.zeros(total)
    for view in views:
        u, v, visible = pixel_coordinates(view, means)
        rows = np.clip(v[visible].astype(np.int64), 0, view.camera.height - 1)
        columns = np.clip(u[visible].astype(np.int64), 0, view.camera.width - 1)
        colour_sum[visible] += view.image[rows, columns]
        seen[visible] += 1
    keep = seen > 0
    spacing = radius * math.sqrt(4 * math.pi / total)
    return isotropic_parameters(means[keep], np.full(int(keep.sum()), spacing),
                                (colour_sum[keep] / seen[keep, None]).astype(np.float32), config.sh_degree)


def point_parameters(points: np.ndarray, colors: np.ndarray | None, config: TrainConfig,
                     rng: np.random.Generator) -> GaussianParameters:
    """One isotropic Gaussian per point (as 3DGS initialises from COLMAP's points): the point's colour, opacity
    0.1, a radius of the RMS distance to its 3 nearest neighbours. More points than the budget are subsampled."""
    points = np.asarray(points, np.float64)
    colors = np.full((len(points), 3), 0.5, np.float32) if colors is None else np.asarray(colors, np.float32)
    if len(points) > config.budget:
        keep = np.sort(rng.choice(len(points), config.budget, replace=False))
        points, colors = points[keep], colors[keep]
    distances = neighbour_distances(points)
    finite = np.isfinite(distances)
    squared = np.where(finite, distances ** 2, 0).sum(1) / np.maximum(finite.sum(1), 1)
    fallback = float(np.median(squared[finite.any(1)])) if finite.any() else 1e-4
    squared = np.where(finite.any(1), squared, fallback)
    return isotropic_parameters(points, np.sqrt(np.maximum(squared, 1e-14)), colors, config.sh_degree)


class Trainer:
    """Trains from `views`; `points` (N,3) with `colors` (N,3, 0..1) initialise the Gaussians when given (COLMAP),
    random Gaussians around what the cameras look at otherwise."""

    def __init__(self, views: list[View], config: TrainConfig, points: np.ndarray | None = None,
                 colors: np.ndarray | None = None):
        if not views:
            raise ValueError("train: no training views")
        self.views, self.config = views, config
        self.base_settings = config.render_settings()
        self.focal_length_pixels = float(np.median([focal_length_pixels(v.camera) for v in views]))
        self.rng = np.random.default_rng(config.seed)
        # Photos with alpha are composited over the background; photos without show their whole scene, and the
        # model must then explain every pixel (its remaining transmittance shows black).
        self.unbounded = not any(v.has_alpha for v in views)
        if not self.unbounded:
            self.background = np.asarray(config.background, np.float32)
        else:
            self.background = np.zeros(3, np.float32)
        if points is not None and len(points):
            self.parameters = point_parameters(points, colors, config, self.rng)
        else:
            self.parameters = initial_parameters(views, config, self.rng)
        if self.unbounded and config.background_count:
            self.parameters = self.parameters.concatenated(background_parameters(views, points, config))
        self.centre, self.extent = camera_sphere(views)
        self.adam = Adam(self.parameters)
        self.statistics = DensityStatistics(len(self.parameters))
        self.iteration = 0
        self.seconds = 0.0  # training time so far, across resumes
        self.step_seconds: float | None = None  # recent seconds per step (moving average), for time-limited runs

    # --- one step -------------------------------------------------------------------------------------

    def active_sh_degree(self) -> int:
        return min(self.config.sh_degree, self.iteration // self.config.sh_degree_interval)

    def progress(self) -> float:
        return schedule_progress(self.config, self.iteration, self.seconds)

    @property
    def settings(self) -> RenderSettings:
        """The render settings of this iteration. Under volume the march's step t / beta is the footprint of
        volume_step_pixels pixels at t, then finer: each Gaussian's optical depth over a step is exact whatever
        its length, but a step mixes the colours within it regardless of their order. Coarse steps suit the
        first iterations' large Gaussians, where fine ones cost time; once Gaussians are small the march's cost
        is in the Gaussians, not the steps, and fine steps resolve them (docs/training.md measures both)."""
        c = self.config
        if c.method != "volume" or "volume_beta" in c.render:
            return self.base_settings
        pixels = exponential_schedule(c.volume_step_pixels, c.volume_step_pixels_final, self.progress())
        return dataclasses.replace(self.base_settings, volume_beta=self.focal_length_pixels / pixels)

    def learning_rates(self) -> dict[str, float | np.ndarray]:
        c = self.config
        means = means_learning_rate(c, self.progress())
        sh = np.full((1, self.parameters.sh.shape[1], 1), c.sh_dc_rate() / c.lr_sh_rest_divisor, np.float32)
        sh[0, 0, 0] = c.sh_dc_rate()
        return {"means": means * self.extent, "log_scales": c.lr_log_scales, "rotations": c.lr_rotations,
                "opacity_logits": c.lr_opacity_logits, "sh": sh}

    def composite(self, rgba: np.ndarray) -> np.ndarray:
        return rgba[..., :3] + (1 - rgba[..., 3:]) * self.background

    def active_parameters(self) -> GaussianParameters:
        """The parameters with the SH bands not yet trained left out (they cost time and are zero)."""
        coefficients = (self.active_sh_degree() + 1) ** 2
        return self.parameters.replaced(sh=self.parameters.sh[:, :coefficients])

    def render_image(self, view: View) -> np.ndarray:
        """The current model's image of a view, over the background."""
        return self.composite(DifferentiableRender(self.active_parameters(), self.settings).forward(view.camera))

    def sample(self) -> tuple[Camera, np.ndarray, np.ndarray | None]:
        """A random view, or a random patch of one: its camera, target image and mask (None: every pixel)."""
        view = self.views[int(self.rng.integers(len(self.views)))]
        if self.config.patch_size <= 0:
            return view.camera, view.image, view.mask
        camera, window = random_patch(view.camera, self.config.patch_size, self.rng)
        return camera, view.image[window], None if view.mask is None else view.mask[window]

    def gradients(self, camera: Camera, target: np.ndarray,
                  mask: np.ndarray | None = None) -> tuple[float, np.ndarray, Gradients]:
        """Loss, rendered image and gradients (SH padded to the stored degree) for one camera. A mask blends the
        target in where it is 0: the render there passes no gradient, and what is hidden counts only in the SSIM
        windows (11 pixels) that also hold kept pixels."""
        active = self.active_parameters()
        render = DifferentiableRender(active, self.settings)
        rgba = render.forward(camera)
        image = self.composite(rgba)
        if mask is None:
            loss, d_image = photometric(image, target, self.config.ssim_weight)
        else:
            weight = mask[..., None]
            loss, d_image = photometric(image * weight + target * (1 - weight), target, self.config.ssim_weight)
            d_image = d_image * weight
        # image = C + (1 − A)·background
        d_rgba = np.concatenate([d_image, -(d_image * self.background).sum(-1, keepdims=True)], axis=-1)
        grads = render.backward(camera, rgba, d_rgba)
        sh = np.zeros_like(self.parameters.sh)
        sh[:, :active.sh.shape[1]] = grads.sh
        grads.sh = sh
        iso_loss, iso_grad = isotropy(self.parameters.log_scales, self.config.isotropy_max_ratio)
        grads.log_scales += self.config.isotropy_weight * iso_grad
        return loss + self.config.isotropy_weight * iso_loss, image, grads

    def step(self) -> StepReport:
        """One patch of one view: loss, gradients, an Adam step, density statistics and control."""
        c = self.config
        camera, target, mask = self.sample()
        loss, image, grads = self.gradients(camera, target, mask)
        if not math.isfinite(loss) or not all(np.isfinite(a).all() for a in grads.arrays().values()):
            raise TrainingDiverged(f"train: non-finite loss or gradients at iteration {self.iteration}")
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is caught just below, by value
            self.adam.step(self.parameters, grads.arrays(), self.learning_rates(), rows=np.flatnonzero(grads.weights))
        if c.method == "volume":
            # A projected step: past opacity 0.9999 a Gaussian's density, and so its opacity gradient, would stall;
            # held just under it, it keeps a gradient that can bring it back down.
            np.minimum(self.parameters.opacity_logits, VOLUME_LOGIT_MAX, out=self.parameters.opacity_logits)
        if not self.parameters.is_finite():
            raise TrainingDiverged(f"train: non-finite parameters after iteration {self.iteration} "
                                   "(is a learning rate too high?)")
        if self.densifying():
            self.statistics.add_view(camera, self.parameters.means, grads.means, grads.weights)
        self.iteration += 1
        self.control_density()
        return StepReport(self.iteration, loss, psnr(np.clip(image, 0, 1), target), len(self.parameters))

    # --- density control ------------------------------------------------------------------------------

    def densifying(self) -> bool:
        """Density control runs to iteration densify_until, and in a time-limited run to the same share of its
        time (half of it by default)."""
        c = self.config
        in_time = not c.max_seconds or self.seconds <= self.density_control_seconds()
        return self.iteration <= c.densify_until and in_time

    def density_control_seconds(self) -> float:
        """In a time-limited run, the training time until which density control runs."""
        c = self.config
        return c.max_seconds * min(1.0, c.densify_until / c.iterations)

    def densify_started(self) -> bool:
        """From iteration densify_from, or in a time-limited run from the same share of its time, whichever comes
        first: on a slow or busy machine the window by time (above) would otherwise close before densify_from
        (lund_door on 2 shared cores: 262 iterations in 840 s of a 1,200 s run, and never densified)."""
        c = self.config
        by_time = bool(c.max_seconds) and self.seconds >= c.max_seconds * c.densify_from / c.iterations
        return self.iteration >= c.densify_from or by_time

    def control_density(self) -> None:
        c, i = self.config, self.iteration
        if i % c.densify_interval == 0 and self.densify_started() and self.densifying():
            visible = seen_by(self.views, self.parameters.means.astype(np.float64)) > 0
            change = densify_and_prune(self.parameters, self.statistics, c.density(self.pixels_per_step()),
                                       self.centre, self.extent, visible, self.rng)
            self.parameters = self.parameters.subset(change.kept).concatenated(change.added)
            self.adam.select(change.kept)
            self.adam.extend(len(change.added))
            self.statistics.reset(len(self.parameters))
            self.reorder()
        if (i % c.opacity_reset_interval == 0 and self.densifying()
                and self.density_control_left() >= c.opacity_reset_recovery):
            reset_opacities(self.parameters, c.opacity_reset_value)
            # Dense Gaussians' logit gradients are large under the volume method (dτ/dlogit = o): without a
            # restart their second moments would shrink the steps that recover the opacities for ~1000 iterations.
            self.adam.restart("opacity_logits")

    def pixels_per_step(self) -> float:
        """The pixels of a training step: a patch (or as much of one as a view holds), else a whole view."""
        size = self.config.patch_size
        return float(np.median([min(size, v.camera.width) * min(size, v.camera.height) if size > 0
                                else v.camera.width * v.camera.height for v in self.views]))

    def density_control_left(self) -> float:
        """Iterations density control still runs: to densify_until (or the iteration limit), and in a time-limited
        run also an estimate of how many fit in its share of the time (densifying) at the recent step time
        (steps slow down as Gaussians are added)."""
        c = self.config
        left = float(min(c.densify_until, c.iterations) - self.iteration)
        if c.max_seconds is not None:
            rate = self.step_seconds if self.step_seconds else self.seconds / max(self.iteration, 1)
            if rate > 0:
                left = min(left, max(0.0, self.density_control_seconds() - self.seconds) / rate)
        return left

    def reorder(self) -> None:
        """Morton order: neighbours in space become neighbours in memory, so rays read fewer cache lines."""
        order = morton_order(self.parameters.means)
        self.parameters = self.parameters.subset(order)
        self.adam.select(order)
        self.statistics.select(order)

    # --- running --------------------------------------------------------------------------------------

    def done(self) -> bool:
        c = self.config
        return self.iteration >= c.iterations or (c.max_seconds is not None and self.seconds >= c.max_seconds)

    def run(self, checkpoint: Path | None = None, report=None, until_seconds: float | None = None) -> None:
        """Steps until done (or, if given, until `until_seconds` of training time: a pause, the schedules go
        on as before); `report(StepReport)` after each; checkpoints every checkpoint_interval steps."""
        while not self.done() and (until_seconds is None or self.seconds < until_seconds):
            start = time.perf_counter()
            result = self.step()
            elapsed = time.perf_counter() - start
            self.seconds += elapsed
            self.step_seconds = elapsed if self.step_seconds is None else 0.95 * self.step_seconds + 0.05 * elapsed
            if report is not None:
                report(result)
            if checkpoint is not None and self.iteration % self.config.checkpoint_interval == 0:
                self.save(checkpoint)
        if checkpoint is not None:
            self.save(checkpoint)

    def evaluate(self, views: list[View]) -> dict:
        start = time.perf_counter()
        scores = [(psnr(np.clip(image, 0, 1), v.image), ssim(np.clip(image, 0, 1), v.image))
                  for v in views for image in [self.render_image(v)]]
        return {"psnr": float(np.mean([s[0] for s in scores])), "ssim": float(np.mean([s[1] for s in scores])),
                "method": self.config.method, "gaussians": len(self.parameters), "views": len(views),
                "iterations": self.iteration,
                "train_seconds": self.seconds, "eval_seconds": time.perf_counter() - start}

    # --- checkpoints ----------------------------------------------------------------------------------

    def save(self, path: Path) -> None:
        """Atomically; refuses to write a non-finite state."""
        if not self.parameters.is_finite():
            raise TrainingDiverged(f"{path}: refusing to checkpoint non-finite parameters")
        meta = {"version": CHECKPOINT_VERSION, "config": dataclasses.asdict(self.config),
                "iteration": self.iteration, "seconds": self.seconds, "extent": self.extent,
                "rng": self.rng.bit_generator.state}
        arrays = {f"param_{k}": v for k, v in self.parameters.arrays().items()}
        arrays.update(self.adam.state())
        arrays.update(density_gradient_sum=self.statistics.gradient_sum, density_views_seen=self.statistics.views_seen)
        buffer = io.BytesIO()
        np.savez(buffer, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
        write_atomically(path, lambda stream: stream.write(buffer.getvalue()))

    @classmethod
    def resume(cls, path: Path, views: list[View]) -> "Trainer":
        try:
            archive = np.load(path)
            meta = json.loads(archive["meta"].tobytes().decode())
        except (OSError, ValueError, KeyError) as error:
            raise ValueError(f"{path}: not a training checkpoint: {error}") from None
        if meta.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{path}: checkpoint version {meta.get('version')} is not {CHECKPOINT_VERSION}")
        config = meta["config"]
        trainer = cls(views, TrainConfig(**{**config, "background": tuple(config["background"])}))
        trainer.parameters = GaussianParameters(**{k: archive[f"param_{k}"] for k in PARAMETER_NAMES})
        trainer.adam.load_state(archive)
        trainer.statistics.gradient_sum = np.array(archive["density_gradient_sum"])
        trainer.statistics.views_seen = np.array(archive["density_views_seen"])
        trainer.iteration, trainer.seconds, trainer.extent = meta["iteration"], meta["seconds"], meta["extent"]
        trainer.rng.bit_generator.state = meta["rng"]
        return trainer
