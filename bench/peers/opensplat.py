"""The OpenSplat peer (pierotofy/OpenSplat, C++ on libtorch, its CPU build) for bench_train_real.py.

OpenSplat is not installed by the project: it is built by hand (docs/bench_train_real.md gives the commands) and
its executable passed with --opensplat. This module only drives it: it writes a COLMAP binary model of the
training images alone (OpenSplat reads .bin models and trains on every image it lists), runs it at a lower
priority (the bench's) for a fixed wall time, saving its PLY every few steps, and stops it; the saved PLYs (in the input's
world: --keep-crs) are then scored by the bench.
"""

from __future__ import annotations

import os
import re
import signal
import struct
import subprocess
import time
from pathlib import Path

import numpy as np

from splatray.datasets.colmap import colmap_model_folder, read_model

COLMAP_MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "OPENCV": 4}


def write_training_model(dataset: Path, train_names: set[str], out: Path) -> Path:
    """A COLMAP project at `out` (sparse/0/*.bin, images/ linked to the dataset's) holding the training images
    only, with the dataset's cameras and points; returns `out`."""
    cameras, images, points, colors, _ = read_model(colmap_model_folder(dataset))
    model = out / "sparse" / "0"
    model.mkdir(parents=True, exist_ok=True)
    with open(model / "cameras.bin", "wb") as f:
        f.write(struct.pack("<Q", len(cameras)))
        for camera in cameras.values():
            f.write(struct.pack("<iiQQ", camera.camera_id, COLMAP_MODEL_IDS[camera.model], camera.width,
                                camera.height))
            f.write(struct.pack(f"<{len(camera.params)}d", *camera.params))
    kept = [image for image in images if image.name in train_names]
    with open(model / "images.bin", "wb") as f:
        f.write(struct.pack("<Q", len(kept)))
        for image in kept:
            f.write(struct.pack("<i4d3di", image.image_id, *image.qvec, *image.tvec, image.camera_id))
            f.write(image.name.encode() + b"\0")
            f.write(struct.pack("<Q", 0))  # no 2D points: OpenSplat skips them
    with open(model / "points3D.bin", "wb") as f:
        f.write(struct.pack("<Q", len(points)))
        for i, (xyz, rgb) in enumerate(zip(points, np.round(colors * 255).astype(np.uint8))):
            f.write(struct.pack("<Q3d3BdQ", i + 1, *xyz, *rgb, 0.0, 0))
    link = out / "images"
    if not link.exists():
        link.symlink_to((dataset / "images").resolve())
    return out


def train(executable: Path, project: Path, out: Path, seconds: float, save_every: int, log: Path) -> list[dict]:
    """Runs OpenSplat on `project` for `seconds` of wall time (on the CPU, at the bench's own priority, full
    resolution from the first step: --num-downscales 0), then stops it. Returns [{'seconds', 'iterations', 'ply'}] for the PLYs it saved,
    each with the wall time at which it appeared."""
    out.mkdir(parents=True, exist_ok=True)
    command = [os.fspath(executable), os.fspath(project), "-o", os.fspath(out / "splat.ply"),
               "--cpu", "--keep-crs", "--num-downscales", "0", "-n", "1000000", "-s", str(save_every)]
    saved: dict[Path, float] = {}
    with open(log, "w") as stream:
        stream.write(" ".join(command) + "\n")
        stream.flush()
        start = time.monotonic()
        process = subprocess.Popen(command, stdout=stream, stderr=subprocess.STDOUT)
        try:
            while process.poll() is None and time.monotonic() - start < seconds:
                time.sleep(1.0)
                for ply in out.glob("splat_*.ply"):
                    saved.setdefault(ply, time.monotonic() - start)
        finally:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
    # A PLY is complete once the next one appeared, or once the process was stopped well after it appeared.
    records = sorted(({"seconds": t, "iterations": int(re.search(r"_(\d+)\.ply$", p.name).group(1)), "ply": p}
                      for p, t in saved.items() if t < seconds - 2), key=lambda r: r["iterations"])
    return records
