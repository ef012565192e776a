"""Captures as people bring them: a folder of photos or a video, without poses, solved by COLMAP into a dataset
folder that training reads (`sfm.solve_poses`); and posed captures without points, given points triangulated
from their poses (`initial_points`)."""

from __future__ import annotations

import shutil
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .dataset import Dataset
from .sfm import MIN_TRIANGULATED, Progress, SfmResult, _no_progress, find_photos, solve_poses, solved, \
    triangulate_views
from .video import DEFAULT_FPS, MAX_FRAMES, is_video, pick_frames


def solve_capture(source, out, fps: float = DEFAULT_FPS, max_frames: int = MAX_FRAMES, matcher: str = "auto",
                  threads: int = 0, seed: int = 0, progress: Progress = _no_progress,
                  cancel: threading.Event | None = None) -> SfmResult:
    """The COLMAP dataset folder `out` (images/, sparse/0/) of a photo folder or a video `source`; a finished
    one is reused. A video's frames are picked first (video.pick_frames) and matched sequentially."""
    source, out = Path(source), Path(out)
    if is_video(source):
        if not solved(out):
            names = pick_frames(source, out / "images", fps, max_frames, progress, cancel)
            photos = [out / "images" / name for name in names]
        else:
            photos = find_photos(out / "images")
        matcher = "sequential" if matcher == "auto" else matcher
    else:
        photos = find_photos(source)
        if not photos:
            raise ValueError(f"{source}: no photos in the folder or in its images/ (looked for "
                             ".jpg, .jpeg, .png, .tif, .tiff, .bmp, .webp)")
    return solve_poses(photos, out, matcher, threads, seed, progress, cancel)


@dataclass
class Initialisation:
    """How training starts: from the dataset's points, points triangulated from its poses, or random."""

    kind: str           # 'points', 'triangulated' or 'random'
    points: int
    reason: str = ""

    def as_dict(self) -> dict:
        return {"kind": self.kind, "points": self.points, **({"reason": self.reason} if self.reason else {})}


def initial_points(dataset: Dataset, work, mode: str = "auto", threads: int = 0,
                   progress: Progress = _no_progress,
                   cancel: threading.Event | None = None) -> tuple[np.ndarray | None, np.ndarray | None,
                                                                   Initialisation]:
    """The points training starts from, and how they were found. mode 'auto': the dataset's points, else
    points triangulated from the known poses of every view (photo captures; NeRF-synthetic renders start
    random), else random when triangulation finds fewer than MIN_TRIANGULATED; 'random': none. Every view, the
    held-out ones too, as an SfM model's points come from all its photos (lund_door, 10 minutes: 22.49 dB held
    out from the training views' points, 23.24 dB from every view's, 24.39 dB from the shipped model's)."""
    if mode not in ("auto", "random"):
        raise ValueError(f"init '{mode}' is not one of auto, random")
    if mode == "random":
        return None, None, Initialisation("random", 0, "asked for (--init random)")
    if dataset.points is not None and len(dataset.points):
        return dataset.points, dataset.colors, Initialisation("points", len(dataset.points))
    if dataset.format == "nerf_synthetic":
        return None, None, Initialisation("random", 0, "NeRF-synthetic renders start from random Gaussians")
    views = list({id(view): view for view in dataset.train + dataset.test}.values())
    points, colors = triangulate_views(views, work, threads=threads, progress=progress, cancel=cancel)
    shutil.rmtree(work, ignore_errors=True)  # COLMAP's copies of the views; the points go on in the checkpoint
    if len(points) < MIN_TRIANGULATED:
        return None, None, Initialisation("random", 0, f"triangulation from the poses found {len(points)} points "
                                          f"(fewer than {MIN_TRIANGULATED})")
    return points, colors, Initialisation("triangulated", len(points))
