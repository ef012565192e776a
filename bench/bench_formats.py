"""Every written format: bytes per Gaussian, load and save seconds at 1 M Gaussians, and the image it gives.

    .venv/bin/python bench/bench_formats.py           # 1 M synthetic Gaussians (SH 3), the seal for images
    .venv/bin/python bench/bench_formats.py --quick   # 100 k Gaussians, into out/bench_quick/

For each format of splatray.io.FORMATS that has a writer:
  bytes/G    file size / Gaussians, for the 1 M SH-3 cloud (random, so the entropy coders find little to share:
             an upper end) and for the seal (a real capture, SH 0)
  save, load wall seconds of sr.save / sr.load of the 1 M cloud (load includes sanitizing), the median of
             REPEATS runs, and the process's CPU seconds beside them: on a shared machine the wall clock also measures
             the neighbours, while CPU seconds of the (mostly single-threaded) readers stay what a quiet machine's
             wall clock would show. The floor of issue 20 is a load under 2 s in every format
  PSNR       of the seal saved in that format, loaded and rendered, against the same view of the seal written as
             PLY (lossless: PLY's own PSNR is infinite); 256x256, kbuffer, 4 spp, seeded
The baseline is PLY in the same run: load and save are also given as ratios to it. About 3 minutes on a quiet
machine. Writes bench_formats.{json,md,png} into docs/ (or --out).
"""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import common
import splatray as sr
from splatray.io import formats

NAME = "bench_formats"
SEAL = "splats/seal.splat"
REPEATS = 1  # 1 M Gaussians: one run of each (about 2 minutes on a quiet machine)
IMAGE = 256


def synthetic_cloud(n: int) -> sr.GaussianCloud:
    """n Gaussians in a unit-ish box with SH degree 3, seeded (the layout of bench_blender's)."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    return sr.GaussianCloud(rng.normal(size=(n, 3)), np.exp(rng.normal(-4, 0.5, (n, 3))),
                            q / np.linalg.norm(q, axis=1, keepdims=True), rng.uniform(0.05, 1, n),
                            rng.normal(0, 0.3, (n, 16, 3)), source="synthetic")


def target(folder: Path, format_: formats.Format, stem: str) -> Path:
    suffix = format_.suffixes[0]
    if not suffix.startswith("."):  # a loose SOG: a folder holding meta.json
        (folder / stem).mkdir(exist_ok=True)
        return folder / stem / suffix
    return folder / f"{stem}{suffix}"


def size_of(path: Path) -> int:
    return sum(f.stat().st_size for f in path.parent.iterdir()) if path.name == "meta.json" else path.stat().st_size


def psnr(image: np.ndarray, reference: np.ndarray) -> float:
    mse = float(np.mean((np.clip(image, 0, 1) - np.clip(reference, 0, 1)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1 / mse)


def timed_both(fn, *args) -> tuple[float, float]:
    """(wall seconds, this process's CPU seconds) of fn(*args)."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn(*args)
    return time.perf_counter() - wall, time.process_time() - cpu


def medians(fn, *args) -> tuple[float, float]:
    runs = [timed_both(fn, *args) for _ in range(REPEATS)]
    return common.median([r[0] for r in runs]), common.median([r[1] for r in runs])


def main() -> None:
    quick, out = common.bench_arguments(__doc__, "100 k Gaussians instead of 1 M")
    n = 100_000 if quick else 1_000_000
    big = synthetic_cloud(n)
    seal = sr.load(common.data_path(SEAL))
    camera = sr.Camera.framing(seal.means, IMAGE, IMAGE, 40.0)
    settings = dict(spp=4, seed=1)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_formats_") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", sr.DegenerateGaussiansWarning)
        folder = Path(tmp)
        reference = None
        for format_ in sorted(formats.writable(), key=lambda f: f.name != "ply"):  # PLY first: the baseline
            path = target(folder, format_, "big")
            save_s, save_cpu = medians(sr.save, big, path)
            load_s, load_cpu = medians(sr.load, path)
            big_bytes = size_of(path)
            seal_path = target(folder, format_, "seal")
            sr.save(seal, seal_path)
            image = sr.render(sr.load(seal_path), camera, **settings).rgba[..., :3]
            reference = image if reference is None else reference
            rows.append({"format": format_.label, "suffix": format_.suffixes[0],
                         "bytes/G (1M SH3)": big_bytes / n, "bytes/G (seal)": size_of(seal_path) / len(seal),
                         "save s": save_s, "save CPU s": save_cpu, "load s": load_s, "load CPU s": load_cpu,
                         "load under 2 s": load_s < 2.0,
                         "PSNR dB": psnr(image, reference)})
    baseline = rows[0]
    for row in rows:
        row["save / PLY"] = row["save s"] / baseline["save s"]
        row["load / PLY"] = row["load s"] / baseline["load s"]
    columns = ["format", "suffix", "bytes/G (1M SH3)", "bytes/G (seal)", "save s", "save CPU s", "save / PLY",
               "load s", "load CPU s", "load / PLY", "load under 2 s", "PSNR dB"]
    print(common.format_table(rows, columns))
    out.mkdir(parents=True, exist_ok=True)
    load = common.cpu_load()
    common.write_json(out / f"{NAME}.json", {"gaussians": n, "cpu_load": load, "seal_gaussians": len(seal), "image": IMAGE,
                                             "rows": rows, "machine": common.machine_info(("splatray", "numpy",
                                                                                             "pillow", "zstandard"))})
    (out / f"{NAME}.md").write_text(
        f"# Formats: size, speed and image\n\n`{Path(__file__).name}`: {n:,} synthetic Gaussians of SH degree 3 "
        f"for sizes and times ({REPEATS} run(s) each), the seal ({len(seal):,} Gaussians) rendered at "
        f"{IMAGE}x{IMAGE} against its PLY for PSNR. PLY is the baseline of the ratios. Load average during the "
        f"run: {load}.\n\n"
        + common.format_table(rows, columns, markdown=True) + "\n")
    fig = common.new_figure((11, 3.6))
    labels = [r["suffix"] for r in rows]
    for i, key in enumerate(("bytes/G (1M SH3)", "load s", "save s")):
        ax = fig.add_subplot(1, 3, i + 1)
        ax.bar(labels, [r[key] for r in rows])
        ax.set_title(key)
        ax.tick_params(axis="x", rotation=30)
    common.save_figure(fig, out / f"{NAME}.png")


if __name__ == "__main__":
    main()
