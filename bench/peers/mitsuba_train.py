"""Mitsuba 3 as a training peer: its differentiable `ellipsoids` shape rendered by `volprim_rf_basic`, optimised
with its own Adam (`mi.ad.Adam`, which is Dr.Jit's), from the same initial Gaussians as splatray's Trainer.

Shared with splatray's trainer, so that the comparison is of the renderers and their gradients:
- the initial Gaussians (a Trainer's parameters, converted to Mitsuba's layout by the forward peer's scene
  construction, with the same camera conversion) and the white background (the forward peer's backdrop);
- the parameterisation: positions, log scales, unnormalised quaternions, opacity logits and raw SH, mapped to
  Mitsuba's linear scales, unit quaternions and opacities in Dr.Jit before every render, so that any Adam step
  leaves a valid Gaussian;
- the learning rates of TrainConfig (positions times the scene extent, decaying per iteration; higher SH bands
  at the band-0 rate divided by `lr_sh_rest_divisor`);
- the image loss, (1 - lambda) L1 + lambda D-SSIM (`splatray.train.losses.photometric`), computed on the image
  Mitsuba renders, its gradient handed back to Dr.Jit, which differentiates the render;
- the scoring: PSNR / SSIM of the image clipped to [0, 1] on the held-out views, evaluation time not counted.

Not shared, because Mitsuba has no counterpart: densification and pruning, opacity resets, the SH band
schedule (the shape's SH degree is fixed when it is built, so every band trains from the start), training on
patches (each iteration renders one whole random view) and the isotropy regulariser.
"""

from __future__ import annotations

import math
import time

import numpy as np
from splatray.metrics import psnr
from splatray.train.losses import photometric, ssim
from splatray.train.parameters import GaussianParameters
from splatray.train.trainer import TrainConfig, TrainingDiverged, means_learning_rate, schedule_progress

from .mitsuba_ellipsoids import CLOUD_KEY, MAX_DEPTH, backdrop_dict, import_mitsuba, scene_dict, sensor_dict

# Splatray's (and 3DGS's) Adam epsilon rather than Dr.Jit's 1e-8: the gradients of a per-pixel mean loss are
# ~1e-6 per element, small enough for 1e-8 to shrink some steps.
ADAM_EPSILON = 1e-15


class MitsubaTrainer:
    """Trains Mitsuba's ellipsoids on `views` from `parameters` (left unchanged), with the time-limited interface
    of splatray's Trainer: `config.max_seconds`, `run(until_seconds)`, `done()`, `evaluate(views)`, `iteration`,
    `seconds`, and its schedule (the means' learning rate follows `schedule_progress`)."""

    def __init__(self, views, parameters: GaussianParameters, extent: float, config: TrainConfig,
                 threads: int = 2, max_depth: int = MAX_DEPTH):
        if not views:
            raise ValueError("mitsuba trainer: no training views")
        self.mi, self.dr = mi, dr = import_mitsuba(threads)
        self.views, self.config, self.extent = views, config, extent
        self.rng = np.random.default_rng(config.seed)
        self.count = len(parameters)
        self.iteration = 0
        self.seconds = 0.0  # training time so far
        # The backdrop's box encloses the model and the training cameras with a margin of 2x, room enough for
        # held-out cameras around the same scene.
        points = np.concatenate([parameters.means, [v.camera.position for v in views]])
        self.scene = mi.load_dict(scene_dict(mi, parameters.to_cloud(), None, max_depth=max_depth,
                                             backdrop=backdrop_dict(mi, points, config.background)))
        self.scene_parameters = mi.traverse(self.scene)
        self.sensors = [self.sensor(v.camera) for v in views]
        latent = {
            "means": parameters.means,
            "log_scales": parameters.log_scales,
            "rotations": np.roll(parameters.rotations, -1, axis=1),  # w,x,y,z -> Mitsuba's x,y,z,w
            "opacity_logits": parameters.opacity_logits,
            "sh": parameters.sh,  # coefficient-major per Gaussian, as Mitsuba stores it
        }
        # No global rate: each parameter gets its own, as in splatray's trainer. Masked updates leave a Gaussian
        # that received no gradient, and its moments, as they were (splatray's sparse Adam).
        self.optimizer = mi.ad.Adam(lr=0.0, params={name: mi.Float(np.ravel(a)) for name, a in latent.items()},
                                    epsilon=ADAM_EPSILON, mask_updates=True)
        self.optimizer.set_learning_rate({
            "means": self.means_learning_rate(),
            "log_scales": config.lr_log_scales,
            "rotations": config.lr_rotations,
            "opacity_logits": config.lr_opacity_logits,
            "sh": mi.Float(self.sh_learning_rates(parameters.sh.shape[1])),
        })

    def sensor(self, camera):
        return self.mi.load_dict(sensor_dict(self.mi, camera))

    # --- the parameterisation -------------------------------------------------------------------------

    def means_learning_rate(self) -> float:
        return self.extent * means_learning_rate(self.config, schedule_progress(self.config, self.iteration,
                                                                                self.seconds))

    def sh_learning_rates(self, coefficients: int) -> np.ndarray:
        per_coefficient = np.full((coefficients, 3), self.config.sh_dc_rate() / self.config.lr_sh_rest_divisor)
        per_coefficient[0] = self.config.sh_dc_rate()
        return np.tile(per_coefficient.ravel(), self.count).astype(np.float32)

    def upload(self) -> None:
        """The optimiser's parameters, activated, into the scene (differentiably, where gradients are on)."""
        mi, dr, latent = self.mi, self.dr, self.optimizer
        centers = dr.unravel(mi.Point3f, latent["means"])
        scales = dr.exp(dr.unravel(mi.Vector3f, latent["log_scales"]))
        quaternions = dr.normalize(dr.unravel(mi.Vector4f, latent["rotations"]))
        # Mitsuba keeps centre, scale and quaternion of each Gaussian side by side in one array.
        self.scene_parameters[f"{CLOUD_KEY}.data"] = dr.ravel(mi.ArrayXf(*centers, *scales, *quaternions))
        self.scene_parameters[f"{CLOUD_KEY}.opacities"] = 1 / (1 + dr.exp(-latent["opacity_logits"]))
        self.scene_parameters[f"{CLOUD_KEY}.sh_coeffs"] = latent["sh"]
        self.scene_parameters.update()

    # --- training -------------------------------------------------------------------------------------

    def step(self) -> float:
        """One random whole view: render, loss, gradients through Mitsuba, one Adam step. Returns the loss."""
        mi, dr = self.mi, self.dr
        index = int(self.rng.integers(len(self.views)))
        self.upload()
        image = mi.render(self.scene, self.scene_parameters, sensor=self.sensors[index], spp=1,
                          seed=self.iteration)
        loss, d_image = photometric(image.numpy(), self.views[index].image, self.config.ssim_weight)
        if not (math.isfinite(loss) and np.isfinite(d_image).all()):
            raise TrainingDiverged(f"mitsuba trainer: non-finite loss at iteration {self.iteration}")
        dr.backward(image * mi.TensorXf(d_image))  # the sum over pixels of image x dloss/dimage
        self.optimizer.set_learning_rate({"means": self.means_learning_rate()})
        self.optimizer.step()
        self.iteration += 1
        return loss

    def done(self) -> bool:
        c = self.config
        return self.iteration >= c.iterations or (c.max_seconds is not None and self.seconds >= c.max_seconds)

    def run(self, until_seconds: float | None = None) -> None:
        while not self.done() and (until_seconds is None or self.seconds < until_seconds):
            start = time.perf_counter()
            self.step()
            self.seconds += time.perf_counter() - start

    # --- rendering and scoring ------------------------------------------------------------------------

    def render(self, cameras) -> list[np.ndarray]:
        """The current model's images through `cameras`, over the background: (H,W,3) float32 each."""
        with self.dr.suspend_grad():
            self.upload()
            return [self.mi.render(self.scene, sensor=self.sensor(c), spp=1, seed=0).numpy() for c in cameras]

    def evaluate(self, views) -> dict:
        """The same scores, under the same keys, as splatray's Trainer.evaluate."""
        start = time.perf_counter()
        images = [np.clip(image, 0, 1) for image in self.render([v.camera for v in views])]
        return {"psnr": float(np.mean([psnr(image, v.image) for image, v in zip(images, views)])),
                "ssim": float(np.mean([ssim(image, v.image) for image, v in zip(images, views)])),
                "gaussians": self.count, "views": len(views), "iterations": self.iteration,
                "train_seconds": self.seconds, "eval_seconds": time.perf_counter() - start}
