"""Poses and points by COLMAP (through pycolmap) for captures that lack them: structure from motion on a folder of
photos or a video's frames, and points triangulated from known poses.

`solve_poses` turns photos into a COLMAP dataset folder that `load_colmap` reads:

    OUT/images/      the photos, upright (a photo with an EXIF orientation is written turned; others are copied)
    OUT/database.db  COLMAP's features and matches
    OUT/sparse/0/    the reconstruction with the most registered images (COLMAP's binary model)
    OUT/sfm.json     what happened: images registered and not, points, reprojection error, seconds per stage

Stages report progress through `progress(stage, done, total)` and stop at the next check after `cancel` is set
(a `threading.Event`): COLMAP's own calls run in a worker thread with a pycolmap CancellationToken, so that a
cancel reaches into them. A finished OUT/sparse/0 is reused as it is (a resumed run does not solve again).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..io.files import write_atomically
from .colmap import FLIP_YZ
from .views import View

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp")
MIN_IMAGES = 3
# Exhaustive matching pairs every photo with every other (n^2 / 2 pairs): best for unordered photos, and what
# COLMAP's automatic reconstructor uses for small sets. Beyond this count, and always for video frames, the
# sequential matcher pairs each image with its neighbours in name order.
EXHAUSTIVE_MAX = 100
SEQUENTIAL_OVERLAP = 12
# Triangulation from known poses: fewer points than this and the trainer starts from random Gaussians instead.
MIN_TRIANGULATED = 200
MAX_REPROJECTION_ERROR = 2.0  # pixels: triangulated points observed worse than this are left out
MATCHERS = ("auto", "exhaustive", "sequential")

Progress = Callable[[str, int, int], None]


class SfmCancelled(Exception):
    """The cancel event was set: the stage in progress stopped; nothing half-written is kept."""


def _no_progress(stage: str, done: int, total: int) -> None:
    pass


def _pycolmap():
    """pycolmap, its log kept to errors (the stages report their own progress). Its import installs glog's
    failure handler for SIGTERM, which would abort the process: Python's own handler is put back."""
    import sys

    first = "pycolmap" not in sys.modules
    import pycolmap

    if first and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, signal.getsignal(signal.SIGTERM))
    pycolmap.logging.minloglevel = pycolmap.logging.ERROR
    return pycolmap


@dataclass
class SfmResult:
    """The dataset folder (images/ and sparse/0/) and what the solve found."""

    folder: Path
    registered: list[str]
    unregistered: list[str]
    points: int
    reprojection_error: float
    seconds: dict = field(default_factory=dict)
    reused: bool = False


# --- the photos ---------------------------------------------------------------------------------------------

def find_photos(folder) -> list[Path]:
    """The image files of `folder` (or of its images/ subfolder when the folder itself holds none), by name."""
    folder = Path(folder)
    for candidate in (folder, folder / "images"):
        if candidate.is_dir():
            photos = sorted(p for p in candidate.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
                            and not p.name.startswith("."))
            if photos:
                return photos
    return []


def is_photo_folder(folder) -> bool:
    return Path(folder).is_dir() and bool(find_photos(folder))


def _upright_copy(source: Path, target: Path) -> tuple[int, int]:
    """Copies `source` to `target` (unless they are one file), turned upright when its EXIF says so (written
    without the tag); the upright size. ValueError naming the file when it cannot be decoded."""
    from PIL import Image, ImageOps, UnidentifiedImageError

    try:
        with Image.open(source) as image:
            orientation = image.getexif().get(0x0112, 1)
            if orientation in (1, None):
                image.load()  # decodes it: a truncated or corrupt photo is refused here, not in COLMAP
                size = image.size
                if not (target.exists() and target.samefile(source)):
                    write_atomically(target, lambda stream: stream.write(source.read_bytes()))
                return size
            upright = ImageOps.exif_transpose(image)
            options = {"quality": 95, "subsampling": 0} if image.format == "JPEG" else {}
            upright_format = image.format or "PNG"
            write_atomically(target, lambda stream: upright.save(stream, format=upright_format, **options))
            return upright.size
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as error:
        raise ValueError(f"{source}: not an image that can be read ({error})") from None


def prepare_photos(photos: list[Path], images: Path, progress: Progress = _no_progress,
                   cancel: threading.Event | None = None) -> tuple[list[str], dict[str, tuple[int, int]], list[str]]:
    """The photos copied upright into `images`: their names, sizes, and the messages for those skipped (a file
    that does not decode). ValueError when fewer than MIN_IMAGES remain, or two photos share a name."""
    images.mkdir(parents=True, exist_ok=True)
    names, sizes, skipped = [], {}, []
    seen = {}
    for index, photo in enumerate(photos):
        _check(cancel)
        if photo.name in seen:
            raise ValueError(f"{photo}: the name is also {seen[photo.name]}'s (COLMAP needs one name per photo)")
        seen[photo.name] = photo
        try:
            sizes[photo.name] = _upright_copy(photo, images / photo.name)
            names.append(photo.name)
        except ValueError as error:
            skipped.append(str(error))
        progress("images", index + 1, len(photos))
    if len(names) < MIN_IMAGES:
        folder = photos[0].parent if photos else images
        raise ValueError(f"{folder}: {len(names)} usable image(s); structure from motion needs at least "
                         f"{MIN_IMAGES}" + (f" ({'; '.join(skipped)})" if skipped else ""))
    return names, sizes, skipped


# --- COLMAP's calls, cancellable ------------------------------------------------------------------------------

def _check(cancel: threading.Event | None) -> None:
    if cancel is not None and cancel.is_set():
        raise SfmCancelled("cancelled")


def _cancellable(call: Callable, cancel: threading.Event | None, **kwargs):
    """Runs a pycolmap call with a CancellationToken in a worker thread (pycolmap releases the GIL), so that the
    calling thread can pass a cancel on and a signal handler in it still runs."""
    pycolmap = _pycolmap()

    token = pycolmap.CancellationToken()
    outcome: dict = {}

    def work():
        try:
            outcome["value"] = call(cancellation_token=token, **kwargs)
        except BaseException as error:  # handed to the calling thread below
            outcome["error"] = error

    worker = threading.Thread(target=work, name="splatray-colmap", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(0.1)
        if cancel is not None and cancel.is_set():
            token.cancel()
    _check(cancel)  # before the call's own error: a cancelled call raises one ("Operation cancelled")
    if "error" in outcome:
        raise outcome["error"]
    return outcome.get("value")


def _threads(threads: int) -> int:
    return threads if threads > 0 else (os.cpu_count() or 1)


def _extract_features(database: Path, images: Path, names: list[str], camera_mode, threads: int,
                      progress: Progress, cancel: threading.Event | None, stage: str = "features") -> None:
    """SIFT features of each image in turn (the images are imported first, so that they share cameras as
    `camera_mode` says; each image then takes one call, which shows progress and checks the cancel)."""
    pycolmap = _pycolmap()

    pycolmap.Database.open(database).close()  # import_images needs the file to exist
    pycolmap.import_images(database, images, camera_mode=camera_mode, image_names=names)
    options = pycolmap.FeatureExtractionOptions()
    options.num_threads = _threads(threads)
    for index, name in enumerate(names):
        _cancellable(pycolmap.extract_features, cancel, database_path=database, image_path=images,
                     image_names=[name], extraction_options=options, device=pycolmap.Device.cpu)
        progress(stage, index + 1, len(names))


def _match(database: Path, count: int, matcher: str, threads: int, cancel: threading.Event | None) -> str:
    pycolmap = _pycolmap()

    if matcher == "auto":
        matcher = "exhaustive" if count <= EXHAUSTIVE_MAX else "sequential"
    options = pycolmap.FeatureMatchingOptions()
    options.num_threads = _threads(threads)
    if matcher == "exhaustive":
        _cancellable(pycolmap.match_exhaustive, cancel, database_path=database, matching_options=options,
                     device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = SEQUENTIAL_OVERLAP
        _cancellable(pycolmap.match_sequential, cancel, database_path=database, matching_options=options,
                     pairing_options=pairing, device=pycolmap.Device.cpu)
    return matcher


# --- structure from motion ------------------------------------------------------------------------------------

def solved(out) -> bool:
    """Whether the dataset folder `out` holds a finished solve (which solve_poses reuses)."""
    out = Path(out)
    return (out / "sparse" / "0" / "cameras.bin").is_file() and (out / "sfm.json").is_file()


def solve_poses(photos: list[Path], out, matcher: str = "auto", threads: int = 0, seed: int = 0,
                progress: Progress = _no_progress, cancel: threading.Event | None = None) -> SfmResult:
    """Poses and points of `photos` by COLMAP's incremental SfM, into the dataset folder `out` (see the
    module's doc); a finished one there is reused. ValueError when fewer than half the usable photos register
    (naming those that did not), or too few photos are usable."""
    pycolmap = _pycolmap()

    if matcher not in MATCHERS:
        raise ValueError(f"matcher '{matcher}' is not one of {', '.join(MATCHERS)}")
    out = Path(out)
    model = out / "sparse" / "0"
    summary_path = out / "sfm.json"
    if solved(out):
        summary = json.loads(summary_path.read_text())
        return SfmResult(out, summary["registered"], summary["unregistered"], summary["points"],
                         summary["reprojection_error"], summary["seconds"], reused=True)
    seconds, clock = {}, time.monotonic()
    names, sizes, skipped = prepare_photos(photos, out / "images", progress, cancel)
    seconds["images"] = time.monotonic() - clock
    database = out / "database.db"
    database.unlink(missing_ok=True)  # a cancelled or failed solve's: features are extracted anew
    pycolmap.set_random_seed(seed)
    # One camera when every photo has the same size (a phone, a video); else one per size and EXIF focal length.
    mode = pycolmap.CameraMode.SINGLE if len(set(sizes.values())) == 1 else pycolmap.CameraMode.AUTO
    clock = time.monotonic()
    _extract_features(database, out / "images", names, mode, threads, progress, cancel)
    seconds["features"] = time.monotonic() - clock
    clock = time.monotonic()
    progress("matching", 0, 1)
    used_matcher = _match(database, len(names), matcher, threads, cancel)
    progress("matching", 1, 1)
    seconds["matching"] = time.monotonic() - clock

    clock = time.monotonic()
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = _threads(threads)
    options.random_seed = seed
    registered_count = [0]

    def next_image():
        registered_count[0] += 1
        progress("mapping", min(registered_count[0] + 1, len(names)), len(names))

    scratch = out / ".sparse.tmp"
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    progress("mapping", 0, len(names))
    reconstructions = _cancellable(pycolmap.incremental_mapping, cancel, database_path=database,
                                   image_path=out / "images", output_path=scratch, options=options,
                                   next_image_callback=next_image)
    seconds["mapping"] = time.monotonic() - clock
    best = max(reconstructions.values(), key=lambda r: r.num_reg_images(), default=None)
    registered = sorted(best.images[i].name for i in best.reg_image_ids()) if best is not None else []
    unregistered = sorted(set(names) - set(registered))
    if len(registered) < max(MIN_IMAGES, math.ceil(len(names) / 2)):
        shutil.rmtree(scratch, ignore_errors=True)
        raise ValueError(f"{photos[0].parent}: structure from motion registered {len(registered)} of {len(names)} "
                         f"photos (at least half are needed); not registered: {', '.join(unregistered)} (photos "
                         "of the same scene need to overlap, and be sharp)")
    final = scratch / "best"
    final.mkdir()
    best.write(final)
    shutil.rmtree(model, ignore_errors=True)
    model.parent.mkdir(parents=True, exist_ok=True)
    os.replace(final, model)
    shutil.rmtree(scratch, ignore_errors=True)
    progress("mapping", len(names), len(names))
    result = SfmResult(out, registered, unregistered, best.num_points3D(), best.compute_mean_reprojection_error(),
                       seconds)
    summary = {"registered": registered, "unregistered": unregistered, "skipped": skipped,
               "points": result.points, "reprojection_error": result.reprojection_error, "matcher": used_matcher,
               "cameras": best.num_cameras(), "seconds": seconds, "pycolmap": pycolmap.__version__}
    write_atomically(summary_path, lambda stream: stream.write((json.dumps(summary, indent=2) + "\n").encode()))
    return result


# --- points from known poses ----------------------------------------------------------------------------------

def pinhole_parameters(view: View) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy in pixels (COLMAP's PINHOLE: the top-left pixel's centre at 0.5, 0.5) of a view's ideal
    camera (a horizontal field of view and a lens shift in units of the larger image side)."""
    camera = view.camera
    half_x, half_y = camera.image_plane_half_extent()
    shift_scale = 2 * max(half_x, half_y)
    fx, fy = camera.width / (2 * half_x), camera.height / (2 * half_y)
    return fx, fy, camera.width / 2 - fx * camera.shift_x * shift_scale, camera.height / 2 + fy * camera.shift_y * shift_scale


def cam_from_world(view: View) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's world-to-camera rotation and translation (x right, y down, z forward) of a view."""
    matrix = view.camera.matrix
    rotation = matrix[:3, :3] / np.linalg.norm(matrix[:3, :3], axis=0)
    world_from_cam = rotation @ FLIP_YZ
    return world_from_cam.T, -world_from_cam.T @ matrix[:3, 3]


def triangulate_views(views: list[View], work, matcher: str = "auto", threads: int = 0,
                      progress: Progress = _no_progress,
                      cancel: threading.Event | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points (N,3) float64 and colours (N,3) float32 in 0..1 (the images' encoding) triangulated by COLMAP
    from the views' known cameras: the views' own images (undistorted, composited, as trained) are matched, and
    the matches triangulated with the poses held fixed. Points seen worse than MAX_REPROJECTION_ERROR pixels
    are left out. `work` receives COLMAP's files."""
    from PIL import Image

    pycolmap = _pycolmap()

    work = Path(work)
    shutil.rmtree(work, ignore_errors=True)
    images = work / "images"
    images.mkdir(parents=True)
    names = [f"{index:05d}.png" for index in range(len(views))]
    for name, view in zip(names, views):
        _check(cancel)
        pixels = np.clip(np.rint(view.image * 255), 0, 255).astype(np.uint8)
        Image.fromarray(pixels).save(images / name)
    database = work / "database.db"
    _extract_features(database, images, names, pycolmap.CameraMode.PER_IMAGE, threads, progress, cancel,
                      stage="triangulation features")
    reconstruction = pycolmap.Reconstruction()
    with pycolmap.Database.open(database) as db:
        by_name = {image.name: image for image in db.read_all_images()}
        for name, view in zip(names, views):
            record = by_name[name]
            camera = pycolmap.Camera(model="PINHOLE", width=view.camera.width, height=view.camera.height,
                                     params=list(pinhole_parameters(view)), camera_id=record.camera_id)
            db.update_camera(camera)
            reconstruction.add_camera_with_trivial_rig(camera)
            rotation, translation = cam_from_world(view)
            image = pycolmap.Image(name=name, camera_id=record.camera_id, image_id=record.image_id)
            pose = pycolmap.Rigid3d(pycolmap.Rotation3d(rotation), translation)
            reconstruction.add_image_with_trivial_frame(image, pose)
    progress("triangulation matching", 0, 1)
    _match(database, len(views), matcher, threads, cancel)
    progress("triangulation matching", 1, 1)
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = _threads(threads)
    output = work / "sparse"
    output.mkdir()
    progress("triangulation", 0, 1)
    reconstruction = _cancellable(pycolmap.triangulate_points, cancel, reconstruction=reconstruction,
                                  database_path=database, image_path=images, output_path=output,
                                  options=options)
    progress("triangulation", 1, 1)
    points = [p for p in reconstruction.points3D.values() if p.error <= MAX_REPROJECTION_ERROR]
    xyz = np.array([p.xyz for p in points], np.float64).reshape(-1, 3)
    colors = np.array([p.color for p in points], np.float32).reshape(-1, 3) / 255
    return xyz, colors


# --- comparing two solves -------------------------------------------------------------------------------------

def pose_errors(reference: dict[str, np.ndarray], estimate: dict[str, np.ndarray],
                reference_points: np.ndarray) -> dict:
    """Rotation (degrees) and centre errors (as a fraction of the scene's extent) of camera-to-world matrices
    `estimate` against `reference` (by image name), after the similarity that best maps the estimated centres
    onto the reference's (pycolmap's estimate_sim3d). The extent: the diagonal of the box holding the middle 98%
    of the reference points on each axis."""
    pycolmap = _pycolmap()

    names = sorted(set(reference) & set(estimate))
    if len(names) < 3:
        raise ValueError(f"pose_errors: {len(names)} images in common; a similarity needs at least 3")
    source = np.array([estimate[n][:3, 3] for n in names])
    target = np.array([reference[n][:3, 3] for n in names])
    similarity = pycolmap.estimate_sim3d(source, target)
    if similarity is None:
        raise ValueError("pose_errors: no similarity maps the estimated camera centres onto the reference's")
    aligned = similarity.matrix()
    scale = float(np.cbrt(np.linalg.det(aligned[:3, :3])))
    rotation = aligned[:3, :3] / scale
    low, high = np.percentile(reference_points, [1, 99], axis=0)
    extent = float(np.linalg.norm(high - low))
    rotation_errors, centre_errors = [], []
    for name, s, t in zip(names, source, target):
        mapped = rotation @ _unit_axes(estimate[name])
        cosine = (np.trace(mapped.T @ _unit_axes(reference[name])) - 1) / 2
        rotation_errors.append(math.degrees(math.acos(float(np.clip(cosine, -1, 1)))))
        centre_errors.append(float(np.linalg.norm(aligned[:3, :3] @ s + aligned[:3, 3] - t)) / extent)
    return {"images": names, "rotation_deg": rotation_errors, "centre_fraction": centre_errors,
            "max_rotation_deg": max(rotation_errors), "max_centre_fraction": max(centre_errors),
            "extent": extent, "scale": scale}


def _unit_axes(matrix: np.ndarray) -> np.ndarray:
    return matrix[:3, :3] / np.linalg.norm(matrix[:3, :3], axis=0)
