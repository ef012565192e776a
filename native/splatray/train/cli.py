"""`python -m splatray train DATA --out DIR`: train a Gaussian scene from a dataset folder (NeRF-synthetic,
instant-ngp transforms.json or a COLMAP sparse model).

DIR receives checkpoint.npz (atomic, every --checkpoint-every iterations and at the end), point_cloud.ply (a
standard 3DGS PLY, in the dataset's world) and eval.json (PSNR, SSIM, Gaussian count and seconds on the
held-out views). --resume continues from DIR's checkpoint with its settings. SIGTERM stops after the current
step, writes the checkpoint and exits with status 130 (--resume continues); nothing half-written is left.
--progress json prints one JSON object per line on stdout (what the Blender add-on reads).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from ..datasets import TEST_EVERY, load_dataset
from ..io import save
from ..io.files import write_atomically
from ..scene import COLOR_SPACES
from .differentiable import DIFFERENTIABLE_METHODS
from .trainer import TrainConfig, Trainer, TrainingDiverged

CHECKPOINT = "checkpoint.npz"
PLY = "point_cloud.ply"
PROGRESS_INTERVAL = 0.2  # seconds between two JSON step lines (the first and the last step are always printed)


def add_train_parser(subparsers) -> None:
    p = subparsers.add_parser("train", help="train a Gaussian scene from posed images",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="dataset folder: NeRF-synthetic (transforms_train.json, transforms_test.json), "
                                "instant-ngp (transforms.json) or COLMAP (sparse/0/ or sparse/, images/)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    defaults = TrainConfig()
    p.add_argument("--iterations", type=int, help=f"default {defaults.iterations}; with --resume, a new total")
    p.add_argument("--max-minutes", type=float, help="stop after this much training time (with --resume too)")
    p.add_argument("--method", choices=DIFFERENTIABLE_METHODS, default=defaults.method,
                   help="the render method trained through (and scored with): kbuffer (particles) or volume (a "
                        "density field); a resumed run keeps its checkpoint's")
    p.add_argument("--budget", type=int, default=defaults.budget, help="most Gaussians densification may reach")
    p.add_argument("--sh-degree", type=int, default=defaults.sh_degree)
    p.add_argument("--background", type=float, nargs=3, default=defaults.background, metavar=("R", "G", "B"),
                   help="colour the RGBA images are composited over (default white); photos without alpha "
                        "are not composited")
    p.add_argument("--color-space", choices=COLOR_SPACES, default="srgb",
                   help="what the images' values are: srgb (photos, the default) or linear; eval.json records it, "
                        "for the renderer to show the splats as trained")
    p.add_argument("--patch", type=int, default=defaults.patch_size, help="patch size in pixels (0: whole views)")
    p.add_argument("--seed", type=int, default=defaults.seed)
    p.add_argument("--lr-scale", type=float, default=1.0, help="multiplies every learning rate")
    p.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_interval)
    p.add_argument("--test-every", type=int, default=TEST_EVERY,
                   help="instant-ngp and COLMAP: hold out every Nth view for eval.json (0: none; the training "
                        "views are scored then, as they are for datasets with fewer than N views)")
    p.add_argument("--images", help="COLMAP: the image folder, relative to DATA (default images/; images_2/, "
                                    "images_4/ ... of the camera's size divided by a whole number work too)")
    p.add_argument("--resolution", type=int, default=1, metavar="N",
                   help="reduce every photo N times on load (3DGS's -r; COLMAP and instant-ngp / nerfstudio)")
    p.add_argument("--threads", type=int, default=0, help="0: all cores")
    p.add_argument("--progress", choices=("bar", "json", "none"), default="bar",
                   help="a progress bar on stderr, JSON lines on stdout, or nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar (--progress none)")
    p.set_defaults(run=run_train)


def _config(args) -> TrainConfig:
    d = TrainConfig(method=args.method)
    return TrainConfig(method=args.method, iterations=args.iterations or d.iterations, budget=args.budget,
                       sh_degree=args.sh_degree, background=tuple(args.background), patch_size=args.patch,
                       seed=args.seed, checkpoint_interval=args.checkpoint_every, threads=args.threads,
                       max_seconds=None if args.max_minutes is None else 60 * args.max_minutes,
                       lr_sh_dc=d.sh_dc_rate() * args.lr_scale,
                       **{name: getattr(d, name) * args.lr_scale for name in (
                           "lr_means_initial", "lr_means_final", "lr_log_scales", "lr_rotations",
                           "lr_opacity_logits")})


class _Stop(Exception):
    """SIGTERM arrived during training: stop after the step, checkpoint, exit 130."""


@contextmanager
def _terminate_handling(state: dict):
    """While training, SIGTERM only sets state['stop'] (the step in progress completes); at any other time it
    raises KeyboardInterrupt at once (an atomic write in progress is abandoned, its temporary file removed)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if state.get("training"):
            state["stop"] = True
        else:
            raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _emitter(mode: str):
    def emit(event: str, **fields) -> None:
        if mode == "json":
            print(json.dumps({"event": event, **fields}), flush=True)
    return emit


def run_train(args) -> int:
    out = Path(args.out)
    checkpoint = out / CHECKPOINT
    mode = "none" if args.quiet else args.progress
    emit = _emitter(mode)
    state: dict = {}
    with _terminate_handling(state):
        if args.resume and not checkpoint.is_file():
            raise ValueError(f"{checkpoint}: no checkpoint to resume from")
        config = _config(args)
        emit("stage", stage="loading", data=str(args.data))
        dataset = load_dataset(args.data, config.background, test_every=args.test_every, images=args.images,
                               resolution=args.resolution)
        out.mkdir(parents=True, exist_ok=True)
        if args.resume:
            trainer = Trainer.resume(checkpoint, dataset.train)
            trainer.config.iterations = args.iterations or trainer.config.iterations
            trainer.config.max_seconds = config.max_seconds
        else:
            trainer = Trainer(dataset.train, config, dataset.points, dataset.colors)
        total = trainer.config.iterations
        emit("start", format=dataset.format, axes=dataset.axes, views=len(dataset.train),
             test_views=len(dataset.test), test_split=dataset.test_split, iteration=trainer.iteration,
             iterations=total, max_seconds=trainer.config.max_seconds, gaussians=len(trainer.parameters),
             out=str(out))
        last = {"time": 0.0}
        with tqdm(total=total, initial=trainer.iteration, desc="train", disable=mode != "bar", unit="it") as bar:
            def report(step) -> None:
                bar.update(1)
                bar.set_postfix(loss=f"{step.loss:.4f}", psnr=f"{step.psnr:.2f}", gaussians=step.gaussians)
                now = time.monotonic()
                if now - last["time"] >= PROGRESS_INTERVAL or trainer.done():
                    last["time"] = now
                    emit("step", iteration=step.iteration, iterations=total, loss=step.loss, psnr=step.psnr,
                         gaussians=step.gaussians, seconds=trainer.seconds, max_seconds=trainer.config.max_seconds)
                if state.get("stop"):
                    raise _Stop
            state["training"] = True
            try:
                trainer.run(checkpoint, report)
            except _Stop:
                state["training"] = False
                trainer.save(checkpoint)
                emit("cancelled", iteration=trainer.iteration, checkpoint=str(checkpoint))
                print(f"splatray: stopped at iteration {trainer.iteration}; the checkpoint {checkpoint} is kept "
                      "(continue with --resume)", file=sys.stderr)
                return 130
            except TrainingDiverged as error:
                raise SystemExit(f"splatray: error: {error}; the last checkpoint in {out} is kept") from None
            except KeyboardInterrupt:
                raise SystemExit("splatray: interrupted; continue from the last checkpoint with --resume") from None
            finally:
                state["training"] = False
        emit("stage", stage="saving", iteration=trainer.iteration)
        save(trainer.parameters.to_cloud(source=str(out / PLY)), out / PLY)
        emit("stage", stage="evaluating", views=len(dataset.test))
        scores = trainer.evaluate(dataset.test)
        scores.update(format=dataset.format, axes=dataset.axes, test_split=dataset.test_split,
                      test_every=args.test_every if dataset.format != "nerf_synthetic" else None,
                      test_views=[view.name for view in dataset.test], resolution=args.resolution,
                      background=None if trainer.unbounded else list(trainer.config.background),
                      color_space=args.color_space)
        write_atomically(out / "eval.json",
                         lambda stream: stream.write((json.dumps(scores, indent=2) + "\n").encode()))
    emit("done", ply=str(out / PLY), axes=dataset.axes, color_space=args.color_space, **{k: scores[k] for k in (
        "psnr", "ssim", "gaussians", "iterations", "train_seconds")})
    print(f"{out}: {scores['gaussians']} Gaussians, held-out PSNR {scores['psnr']:.2f} dB, SSIM {scores['ssim']:.4f}"
          f", {scores['train_seconds']:.0f} s", file=sys.stderr)
    return 0
