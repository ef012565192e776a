"""Rendering across machines: `python -m splatray.blender render scene.blend --frames 1-250 --out DIR
--cluster ADDRESS` (addon/batch.py parses it; splatray.cluster connects to Dask and submits the tasks).

The client opens the .blend once (for the frames and the output's extension), checks that every worker can write
into DIR, and submits either chunks of frames (each opens the .blend once and renders its frames into DIR, each
file written atomically) or, with --split N, slices of one frame (tiles: horizontal bands rendered as border
renders; samples: the samples divided, each slice with its own seed), which come back as pixels and are merged
here. The tasks are splatray_dask.render_chunk / render_slice (a package every worker can import): each runs the
function of the same name below on the worker's one bpy thread, the add-on loaded from the client's path.
"""

from __future__ import annotations

import os
from pathlib import Path

import bpy
import numpy as np

from . import batch
from .sync import frame_window

SLICE_SEED_STRIDE = 100_003  # slice i renders with the scene's seed + i * this (wrapped to the seed's range)


def addon_root() -> str:
    return str(Path(__file__).resolve().parents[1])


def frame_chunks(frames: list[int], chunk: int) -> list[list[int]]:
    return [frames[i:i + chunk] for i in range(0, len(frames), chunk)]


def render_on_cluster(blend, frames, out_dir, engine, image_format, spec: str, *, chunk: int = 1, split: int = 1,
                      split_by: str = "tiles", retries: int = 2, skip_existing: bool = False) -> None:
    """Renders `frames` of `blend` into `out_dir` on the Dask cluster `spec` (local:N or an address). Raises
    RuntimeError naming the frames that still failed after the retries (all the others are written)."""
    import uuid

    from splatray import cluster
    from tqdm import tqdm

    blend = os.path.abspath(blend)
    out_dir = Path(out_dir).resolve()
    scene = batch.open_scene(blend, engine, image_format)
    frames = frames or [scene.frame_current]
    if skip_existing:
        frames = [f for f in frames if not batch.frame_path(out_dir, blend, f, scene).is_file()]
    if not frames:
        print(f"splatray.blender: every frame is already in {out_dir}")
        return
    if split > 1 and split_by == "samples" and scene.splatray.samples < 2 * split:
        # A render of one sample traces each pixel's centre (no antialiasing): every slice takes two or more.
        raise ValueError(f"--split {split} --split-by samples: the scene renders {scene.splatray.samples} samples; "
                         f"each slice needs at least 2 ({2 * split} in all)")
    if split > 1 and split_by == "tiles" and split > frame_window(scene.render).full_height:
        raise ValueError(f"--split {split}: the frame has only {frame_window(scene.render).full_height} rows")
    tag = uuid.uuid4().hex[:8]
    with cluster.connect(spec) as client:
        cluster.check_folder(client, out_dir)
        with tqdm(total=len(frames), desc="render", unit="frame", dynamic_ncols=True) as bar:
            if split > 1:
                failures = render_split(client, bar, scene, blend, frames, out_dir, engine, split, split_by,
                                        retries, tag)
            else:
                failures = render_chunks(client, bar, blend, frames, out_dir, engine, image_format, chunk,
                                         retries, tag)
    for leftover in out_dir.glob(f".*.{tag}-*.partial*"):  # what a killed worker was writing
        leftover.unlink(missing_ok=True)
    if failures:
        raise RuntimeError("; ".join(f"frame{'s' if len(f) > 1 else ''} {', '.join(map(str, f))} failed: {error}"
                                     for f, error in failures))


def render_chunks(client, bar, blend, frames, out_dir, engine, image_format, chunk, retries, tag):
    """Frames in chunks, a task each, written by the workers; [(frames, error)] of the chunks that failed."""
    import splatray_dask
    from splatray import cluster

    def done(_item, results) -> None:
        for frame, path, seconds, worker in results:
            bar.update(1)
            bar.set_postfix_str(f"frame {frame}: {seconds:.2f} s on {worker}")
            bar.write(f"frame {frame}: {path} ({seconds:.2f} s, {worker})")

    items = [(addon_root(), blend, frames_, str(out_dir), engine, image_format, tag)
             for frames_ in frame_chunks(frames, chunk)]
    failed = cluster.run_tasks(client, splatray_dask.render_chunk, items, key="render-chunk", retries=retries,
                               on_result=done, bar=bar)
    return [(item[2], cluster.describe_error(error)) for item, error in failed]


def render_split(client, bar, scene, blend, frames, out_dir, engine, split, split_by, retries, tag):
    """Each frame as `split` slice tasks, merged and written here; [([frame], error)] of the frames that failed."""
    import splatray_dask
    from splatray import cluster

    if scene.splatray.use_denoising:
        bar.write("note: --split renders without the denoiser (the slices' noise is merged, not denoised)")
    slices: dict[int, list[dict]] = {frame: [] for frame in frames}

    def done(_item, piece: dict) -> None:
        frame = piece["frame"]
        slices[frame].append(piece)
        bar.set_postfix_str(f"frame {frame} slice {piece['index']}: {piece['seconds']:.2f} s on {piece['worker']}")
        if len(slices[frame]) == split:
            pieces = slices.pop(frame)
            path = batch.frame_path(out_dir, blend, frame, scene)
            write_merged(scene, merge_slices(pieces), path, tag)
            bar.update(1)
            bar.write(f"frame {frame}: {path} ({split} {split_by}: " + ", ".join(
                f"{p['seconds']:.2f} s on {p['worker']}" for p in sorted(pieces, key=lambda p: p["index"])) + ")")

    items = [(addon_root(), blend, frame, str(out_dir), engine, split_by, index, split, tag)
             for frame in frames for index in range(split)]
    failed = cluster.run_tasks(client, splatray_dask.render_slice, items, key="render-slice", retries=retries,
                               on_result=done, bar=bar)
    errors: dict[int, str] = {}
    for item, error in failed:
        errors.setdefault(item[2], f"slice {item[6]}: {cluster.describe_error(error)}")
    return [([frame], error) for frame, error in sorted(errors.items())]


# ------------------------------------------------------------------------------------------ on a worker

def render_chunk(blend, frames, out_dir, engine, image_format, tag, threads: int = 0, worker: str = "local") \
        -> list[tuple]:
    """A task: renders `frames` into out_dir with `threads`; [(frame, path, seconds, worker)]."""
    return [(frame, str(path), seconds, worker) for frame, path, seconds in
            batch.render_file(blend, frames, out_dir, engine, image_format, log=None, threads=threads, tag=tag)]


def configure_slice(scene, split_by: str, index: int, count: int) -> int:
    """Sets the scene up to render slice `index` of `count`; returns the samples it takes."""
    settings = scene.splatray
    settings.use_denoising = False
    if split_by == "tiles":
        window = frame_window(scene.render)
        rows = np.linspace(0, window.full_height, count + 1).round().astype(int)
        render = scene.render
        render.use_border, render.use_crop_to_border = True, True
        render.border_min_x, render.border_max_x = 0.0, 1.0
        # Half a pixel inside each edge, so that the window's rounding down lands on the band's first row.
        render.border_min_y = (rows[index] + 0.5) / window.full_height
        render.border_max_y = (rows[index + 1] + 0.5) / window.full_height if index + 1 < count else 1.0
        return settings.samples
    total = settings.samples
    samples = total // count + (1 if index < total % count else 0)
    limit = int(settings.bl_rna.properties["seed"].hard_max) + 1
    settings.seed = (settings.seed + index * SLICE_SEED_STRIDE) % limit
    settings.samples = samples
    return samples


def render_slice(blend, frame, out_dir, engine, split_by, index, count, tag, threads: int = 0,
                 worker: str = "local") -> dict:
    """A task: renders slice `index` of `count` of one frame; its Combined pixels (rows top-down, linear), the
    window they cover and the samples they took."""
    import time

    import OpenImageIO as oiio

    start = time.perf_counter()
    scene = batch.open_scene(blend, engine, "EXR")
    scene.render.image_settings.media_type = "IMAGE"  # one RGBA layer: the Combined pass
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_mode = "RGBA"
    if threads:
        scene.render.threads_mode, scene.render.threads = "FIXED", threads
    scene.frame_set(frame)
    samples = configure_slice(scene, split_by, index, count)
    window = frame_window(scene.render)
    path = batch.partial_path(Path(out_dir) / f"{Path(blend).stem}_{frame:04d}_slice{index}.exr", tag)
    try:
        batch.render_still(scene, path, tag)
        image = oiio.ImageInput.open(str(path))
        if image is None:
            raise RuntimeError(f"frame {frame} slice {index}: {oiio.geterror()}")
        try:
            spec = image.spec()
            pixels = image.read_image(0, 0, 0, 4, oiio.FLOAT).reshape(spec.height, spec.width, 4)
        finally:
            image.close()
    finally:
        path.unlink(missing_ok=True)
    return dict(frame=frame, index=index, samples=samples, pixels=pixels, seconds=time.perf_counter() - start,
                window=(window.full_width, window.full_height, window.x0, window.y0, window.width, window.height),
                worker=worker)


# ------------------------------------------------------------------------------------------ merging

def merge_slices(pieces: list[dict]) -> np.ndarray:
    """The full frame (rows top-down) from its slices: tiles pasted where they belong, sample slices averaged
    with their samples as weights (the mean of all the samples)."""
    full_w, full_h = pieces[0]["window"][:2]
    total = np.zeros((full_h, full_w, 4), np.float64)
    weight = np.zeros((full_h, full_w, 1), np.float64)
    for piece in pieces:
        _, _, x0, y0, w, h = piece["window"]
        top = full_h - (y0 + h)  # Blender counts rows from the bottom
        total[top:top + h, x0:x0 + w] += piece["samples"] * piece["pixels"]
        weight[top:top + h, x0:x0 + w] += piece["samples"]
    if (weight == 0).any():
        raise RuntimeError("the slices do not cover the frame")
    return (total / weight).astype(np.float32)


def write_merged(scene, rgba: np.ndarray, path: Path, tag: str) -> None:
    """Writes a merged frame (linear RGBA, rows top-down) in the scene's output format and colour management,
    atomically (the Combined pass alone: a multilayer EXR becomes an RGBA EXR)."""
    height, width = rgba.shape[:2]
    settings = scene.render.image_settings
    if settings.file_format == "OPEN_EXR_MULTILAYER":  # only a render result has layers: one RGBA EXR instead
        settings.media_type, settings.file_format, settings.color_mode = "IMAGE", "OPEN_EXR", "RGBA"
    image = bpy.data.images.new("splatray-merged", width, height, alpha=True, float_buffer=True)
    try:
        image.pixels.foreach_set(np.ascontiguousarray(rgba[::-1], np.float32).reshape(-1))
        temporary = batch.partial_path(path, tag)
        try:
            image.save_render(os.fspath(temporary), scene=scene)
            os.replace(temporary, path)
        finally:
            temporary.unlink(missing_ok=True)
    finally:
        bpy.data.images.remove(image)
