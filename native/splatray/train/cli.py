"""`python -m splatray train DATA --out DIR`: train a Gaussian scene from a dataset folder (NeRF-synthetic,
instant-ngp transforms.json or a COLMAP sparse model), or from a capture without poses (a folder of photos, a
video), whose poses and points COLMAP solves first into DIR/colmap/ (kept, and reused by --resume).

DIR receives checkpoint.npz (atomic, every --checkpoint-interval iterations and at the end), point_cloud.ply (a
standard 3DGS PLY, in the dataset's world), initialisation.json (what training started from: the dataset's
points, points triangulated from its poses, or random Gaussians, and why) and eval.json (PSNR, SSIM, Gaussian
count and seconds on the held-out views, the resolution scored at). --resume continues from DIR's checkpoint
with its settings. SIGTERM stops after the current step (or stage of the solve), writes the checkpoint and
exits with status 130 (--resume continues); nothing half-written is left. --progress json prints one JSON
object per line on stdout (what the Blender add-on reads).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import threading
import time
from pathlib import Path

from tqdm import tqdm

from ..datasets import TEST_EVERY, load_dataset
from ..datasets.capture import initial_points, solve_capture
from ..datasets.dataset import UNPOSED_FORMATS, detect_format
from ..datasets.photos import MAX_LONG_SIDE
from ..datasets.sfm import MATCHERS, SfmCancelled
from ..datasets.video import DEFAULT_FPS, MAX_FRAMES
from ..io import save
from ..io.files import write_atomically
from ..jobs import PROGRESS_INTERVAL, StageProgress, emitter, terminate_handling
from ..scene import COLOR_SPACES
from ..settings import add_arguments, command_line, field_values, given_values
from .trainer import TRAIN_OPTIONS, TrainConfig, Trainer, TrainingDiverged

CHECKPOINT = "checkpoint.npz"
PLY = "point_cloud.ply"
COLMAP_FOLDER = "colmap"              # the solved capture: images/, sparse/0/, sfm.json
INITIALISATION = "initialisation.json"


def resolution_argument(text: str) -> int | None:
    """--resolution: a whole downscale factor >= 1, or 'auto' (None)."""
    if text == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is neither 'auto' nor a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def add_capture_arguments(p) -> None:
    """The options of a capture without poses (train and poses share them)."""
    p.add_argument("--fps", type=float, default=DEFAULT_FPS,
                   help="a video: frames kept per second (the sharpest of each window)")
    p.add_argument("--max-frames", type=int, default=MAX_FRAMES, help="a video: the most frames kept")
    p.add_argument("--matcher", choices=MATCHERS, default="auto",
                   help="COLMAP's feature matching: exhaustive (every pair; auto up to 100 photos) or sequential "
                        "(neighbours by name; auto for a video and more photos)")


def add_train_parser(subparsers) -> None:
    p = subparsers.add_parser("train", help="train a Gaussian scene from posed images",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="dataset folder: NeRF-synthetic (transforms_train.json, transforms_test.json), "
                                "instant-ngp (transforms.json) or COLMAP (sparse/0/ or sparse/, images/); or a "
                                "folder of photos or a video without poses (COLMAP solves them first)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    add_arguments(p, (entry.setting for entry in TRAIN_OPTIONS.values()))
    p.add_argument("--lr-scale", type=float, default=1.0, help="multiplies every learning rate")
    p.add_argument("--color-space", choices=COLOR_SPACES, default="srgb",
                   help="what the images' values are: srgb (photos, the default) or linear; eval.json records it, "
                        "for the renderer to show the splats as trained")
    p.add_argument("--test-every", type=int, default=TEST_EVERY,
                   help="instant-ngp and COLMAP: hold out every Nth view for eval.json (0: none; the training "
                        "views are scored then, as they are for datasets with fewer than N views)")
    p.add_argument("--images", help="COLMAP: the image folder, relative to DATA (default images/; images_2/, "
                                    "images_4/ ... of the camera's size divided by a whole number work too)")
    p.add_argument("--resolution", type=resolution_argument, default=None, metavar="N",
                   help="reduce every photo N times on load (3DGS's -r; COLMAP and instant-ngp / nerfstudio); "
                        f"default auto: photos longer than {MAX_LONG_SIDE} pixels are reduced to at most that")
    p.add_argument("--init", choices=("auto", "random"), default="auto",
                   help="auto: start from the dataset's points, else from points triangulated from its poses "
                        "(photos), else random; random: random Gaussians where the cameras look")
    add_capture_arguments(p)
    p.add_argument("--progress", choices=("bar", "json", "none"), default="bar",
                   help="a progress bar on stderr, JSON lines on stdout, or nothing")
    p.add_argument("--quiet", action="store_true", help="no progress bar (--progress none)")
    p.set_defaults(run=run_train)


def add_poses_parser(subparsers) -> None:
    p = subparsers.add_parser("poses", help="solve the poses and points of photos or a video (COLMAP)",
                              description="Structure from motion by COLMAP (pycolmap): a folder of photos or a "
                                          "video in, a COLMAP dataset folder out (OUT/images/, OUT/sparse/0/, "
                                          "OUT/sfm.json) that `train` reads. A finished OUT is reused.")
    p.add_argument("data", help="a folder of photos (or with them in images/), or a video file")
    p.add_argument("--out", required=True, help="output folder")
    add_capture_arguments(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="0: all cores")
    p.add_argument("--progress", choices=("bar", "json", "none"), default="bar",
                   help="progress bars on stderr, JSON lines on stdout, or nothing")
    p.set_defaults(run=run_poses)


def run_poses(args) -> int:
    if detect_format(args.data) not in UNPOSED_FORMATS:
        raise ValueError(f"{args.data}: neither a folder of photos nor a video (it is a {detect_format(args.data)} "
                         "dataset, with poses already)")
    state: dict = {}
    with terminate_handling(state):
        try:
            result = solve_unposed(args, Path(args.out), StageProgress(args.progress), state, args.threads,
                                      args.seed)
        except SfmCancelled:
            print("splatray: stopped; nothing of the solve is kept but the copied photos", file=sys.stderr)
            return 130
    emitter(args.progress)("done", colmap=str(result.folder), registered=len(result.registered),
                           unregistered=result.unregistered, points=result.points)
    return 0


LEARNING_RATES = ("lr_means_initial", "lr_means_final", "lr_log_scales", "lr_rotations", "lr_opacity_logits")


def given_options(args) -> dict:
    """The training options the command line gave, {presented name: value} (TRAIN_OPTIONS)."""
    return given_values(args, (entry.setting for entry in TRAIN_OPTIONS.values()))


def training_arguments(values: dict) -> list[str]:
    """The train command's flags that set these training options ({presented name: value}; None left out)."""
    return command_line({name: entry.setting for name, entry in TRAIN_OPTIONS.items()}, values)


def _config(args) -> TrainConfig:
    """TrainConfig's defaults with the options given; --lr-scale multiplies every learning rate. The colours'
    rate is recorded as the method's (SH_DC_RATES) when not given, so that a resumed run keeps the one it began
    with."""
    config = TrainConfig(**field_values(TRAIN_OPTIONS, given_options(args)))
    return dataclasses.replace(config, lr_sh_dc=config.sh_dc_rate() * args.lr_scale,
                               **{name: getattr(config, name) * args.lr_scale for name in LEARNING_RATES})


class _Stop(Exception):
    """SIGTERM arrived during training: stop after the step, checkpoint, exit 130."""


def _write_json(path: Path, document: dict) -> None:
    write_atomically(path, lambda stream: stream.write((json.dumps(document, indent=2) + "\n").encode()))


def solve_unposed(args, folder: Path, stages: StageProgress, state: dict, threads: int, seed: int):
    """The COLMAP dataset folder of a capture without poses (solved into `folder`, or reused there), with its
    summary printed; raises SfmCancelled when SIGTERM arrives meanwhile."""
    state["cancel"] = threading.Event()
    try:
        result = solve_capture(args.data, folder, fps=args.fps, max_frames=args.max_frames,
                               matcher=args.matcher, threads=threads, seed=seed, progress=stages,
                               cancel=state["cancel"])
    finally:
        state.pop("cancel", None)
        stages.close()
    total = len(result.registered) + len(result.unregistered)
    print(f"{result.folder}: {'reused: ' if result.reused else ''}{len(result.registered)} of {total} photos "
          f"registered, {result.points} points, reprojection error {result.reprojection_error:.2f} px"
          + (f"; not registered: {', '.join(result.unregistered)}" if result.unregistered else ""), file=sys.stderr)
    return result


def run_train(args) -> int:
    out = Path(args.out)
    checkpoint = out / CHECKPOINT
    mode = "none" if args.quiet else args.progress
    emit = emitter(mode)
    stages = StageProgress(mode)
    state: dict = {}
    with terminate_handling(state):
        if args.resume and not checkpoint.is_file():
            raise ValueError(f"{checkpoint}: no checkpoint to resume from")
        config = _config(args)
        emit("stage", stage="loading", data=str(args.data))
        data, solve = Path(args.data), None
        if detect_format(data) in UNPOSED_FORMATS:
            out.mkdir(parents=True, exist_ok=True)
            emit("stage", stage="poses", data=str(data))
            try:
                solve = solve_unposed(args, out / COLMAP_FOLDER, stages, state, config.threads, config.seed)
            except SfmCancelled:
                emit("cancelled", stage="poses")
                print("splatray: stopped while solving the poses; run the same command again to solve them",
                      file=sys.stderr)
                return 130
            data = solve.folder
            emit("stage", stage="loading", data=str(data))
        dataset = load_dataset(data, config.background, test_every=args.test_every, images=args.images,
                               resolution=args.resolution)
        out.mkdir(parents=True, exist_ok=True)
        if args.resume:
            trainer = Trainer.resume(checkpoint, dataset.train)
            # The checkpoint's settings, but for a new total and time limit.
            trainer.config.iterations = given_options(args).get("iterations", trainer.config.iterations)
            trainer.config.max_seconds = config.max_seconds
            initialisation = json.loads((out / INITIALISATION).read_text()) if (out / INITIALISATION).is_file() \
                else None
        else:
            state["cancel"] = threading.Event()
            try:
                points, colors, start = initial_points(dataset, out / "triangulation", args.init, config.threads,
                                                       stages, state["cancel"])
            except SfmCancelled:
                emit("cancelled", stage="triangulation")
                print("splatray: stopped while triangulating points; run the same command again", file=sys.stderr)
                return 130
            finally:
                state.pop("cancel", None)
                stages.close()
            initialisation = start.as_dict()
            _write_json(out / INITIALISATION, initialisation)
            print(f"splatray: initialisation: {start.kind}, {start.points} points"
                  + (f" ({start.reason})" if start.reason else ""), file=sys.stderr)
            trainer = Trainer(dataset.train, config, points, colors)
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
                      test_views=[view.name for view in dataset.test],
                      resolution="auto" if args.resolution is None else args.resolution,
                      image_sizes=sorted({(v.camera.width, v.camera.height) for v in dataset.test}),
                      initialisation=initialisation,
                      background=None if trainer.unbounded else list(trainer.config.background),
                      color_space=args.color_space)
        if solve is not None:
            scores["poses"] = {"source": str(args.data), "colmap": str(solve.folder),
                               "registered": len(solve.registered), "unregistered": solve.unregistered,
                               "points": solve.points, "reprojection_error": solve.reprojection_error}
        _write_json(out / "eval.json", scores)
    cameras = {} if solve is None else {"cameras": str(solve.folder)}
    emit("done", ply=str(out / PLY), axes=dataset.axes, color_space=args.color_space, **cameras, **{
        k: scores[k] for k in ("psnr", "ssim", "gaussians", "iterations", "train_seconds")})
    print(f"{out}: {scores['gaussians']} Gaussians, held-out PSNR {scores['psnr']:.2f} dB, SSIM {scores['ssim']:.4f}"
          f", {scores['train_seconds']:.0f} s", file=sys.stderr)
    return 0
