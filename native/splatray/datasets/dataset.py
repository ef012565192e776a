"""A training dataset of any supported format: its views, held-out views, optional points, and checks.

Formats, recognised by the files in the folder:
  - NeRF-synthetic: transforms_train.json + transforms_test.json (its own split);
  - instant-ngp / nerfstudio: transforms.json (every `test_every`-th frame held out; nerfstudio's
    ply_file_path points);
  - COLMAP: a sparse model (cameras, images, points3D as .txt or .bin) in sparse/0/, sparse/ or the folder
    itself, images in images/ (every `test_every`-th image by name held out).

Captures without poses are recognised too, though not loaded here: a folder of photos ('photos') and a video
file ('video'); `capture.solve_capture` turns them into a COLMAP dataset first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .colmap import colmap_model_folder, load_colmap
from .instant_ngp import load_instant_ngp, load_points
from .nerf_synthetic import load_nerf_synthetic
from .sfm import IMAGE_SUFFIXES, is_photo_folder
from .video import VIDEO_SUFFIXES, is_video
from .views import TEST_EVERY, View, check_views_face_scene, split_views

UNPOSED_FORMATS = ("photos", "video")


@dataclass
class Dataset:
    """train and test views; points (N,3) float64 and colors (N,3) float32 in 0..1 (image encoding) or None
    (COLMAP's points3D, nerfstudio's ply_file_path).

    axes: the world's convention, as the add-on names it: 'BLENDER' (z up; NeRF-synthetic, instant-ngp) or
    'RDF' (COLMAP's own world, usually y down). The trained PLY is in that world.
    """

    format: str
    train: list[View]
    test: list[View]
    points: np.ndarray | None = None
    colors: np.ndarray | None = None
    axes: str = "BLENDER"
    test_split: str = "test"  # 'train' when the dataset was too small to hold views out


def detect_format(folder) -> str:
    """'nerf_synthetic', 'instant_ngp', 'colmap', or for captures without poses 'photos' (a folder of images)
    or 'video' (a video file); ValueError naming what was looked for."""
    folder = Path(folder)
    if folder.is_file() and folder.suffix == ".json":
        return "instant_ngp"
    if is_video(folder):
        return "video"
    if folder.is_file():
        raise ValueError(f"{folder}: not a dataset: a file that is neither transforms.json nor a video "
                         f"({', '.join(VIDEO_SUFFIXES)})")
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such dataset folder")
    if (folder / "transforms_train.json").is_file():
        return "nerf_synthetic"
    if (folder / "transforms.json").is_file():
        return "instant_ngp"
    if colmap_model_folder(folder) is not None:
        return "colmap"
    if is_photo_folder(folder):
        return "photos"
    raise ValueError(f"{folder}: not a dataset folder: transforms_train.json: no such file (NeRF-synthetic); nor "
                     "transforms.json (instant-ngp); nor cameras.txt / cameras.bin in sparse/0/, sparse/ or the "
                     f"folder (COLMAP); nor photos ({', '.join(IMAGE_SUFFIXES)}) in it or in images/")


def dataset_axes(folder) -> str:
    """The world convention of the dataset at `folder` (what the trained PLY is in): 'BLENDER' or 'RDF'."""
    return "RDF" if detect_format(folder) in ("colmap",) + UNPOSED_FORMATS else "BLENDER"


def load_dataset(folder, background=(1.0, 1.0, 1.0), test_every: int = TEST_EVERY,
                 images: str | None = None, resolution: int | None = None) -> Dataset:
    """Loads the dataset at `folder` whatever its format (see the module's doc); `images` overrides COLMAP's
    image folder (relative to `folder`); `resolution` reduces every photo that many times on load (3DGS's `-r`;
    COLMAP and instant-ngp / nerfstudio; None: photos longer than photos.MAX_LONG_SIDE are reduced to it)."""
    kind = detect_format(folder)
    folder = Path(folder)
    if kind in UNPOSED_FORMATS:
        raise ValueError(f"{folder}: {'a video' if kind == 'video' else 'photos'} without poses: solve them first "
                         "(`python -m splatray poses`, or `train`, which does it)")
    if kind == "nerf_synthetic":
        if resolution not in (None, 1):
            raise ValueError(f"{folder}: resolution {resolution}: NeRF-synthetic images are loaded as they are "
                             "(downscaling is for COLMAP and instant-ngp / nerfstudio datasets)")
        train = load_nerf_synthetic(folder, "train", background)
        check_views_face_scene(train, None, folder / "transforms_train.json")
        test_path = folder / "transforms_test.json"
        if test_path.is_file():
            return Dataset(kind, train, load_nerf_synthetic(folder, "test", background))
        return Dataset(kind, train, train, test_split="train")
    if kind == "instant_ngp":
        views = load_instant_ngp(folder, background, resolution=resolution)
        points, colors = load_points(folder)
        train, test, split = split_views(views, test_every)
        return Dataset(kind, train, test, points, colors, test_split=split)
    scene = load_colmap(folder, images=images, background=background, resolution=resolution)
    train, test, split = split_views(scene.views, test_every)
    return Dataset(kind, train, test, scene.points, scene.colors, axes="RDF", test_split=split)
