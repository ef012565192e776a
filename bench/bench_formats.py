"""Every written format: bytes per Gaussian, load and save seconds at 1 M Gaussians, and the image it gives.

    .venv/bin/python bench/bench_formats.py           # 1 M synthetic Gaussians (SH 3), the seal for images
    .venv/bin/python bench/bench_formats.py --quick   # 100 k Gaussians, into out/bench_quick/
    BENCH_BASELINE_SPLATRAY=/tmp/old .venv/bin/python bench/bench_formats.py   # also time another build's loads

For each format of splatray.io.FORMATS that has a writer:
  bytes/G    file size / Gaussians, for the 1 M SH-3 cloud (random, so the entropy coders find little to share:
             an upper end) and for the seal (a real capture, SH 0)
  save, load wall seconds of sr.save / sr.load of the 1 M cloud (load includes sanitizing), the median of
             REPEATS runs, and the process's CPU seconds beside them: on a shared machine the wall clock also measures
             the neighbours, while CPU seconds of the (mostly single-threaded) readers stay what a quiet machine's
             wall clock would show. The floor of issue 20 is a load under 2 s in every format, judged here on CPU
             seconds, at SH degree 3 and (the same Gaussians saved with SH 0) at degree 0
  before     with BENCH_BASELINE_SPLATRAY set to a folder holding another build of the `splatray` package (e.g. a
             copy of main's .venv/lib/python3.11/site-packages/splatray), the CPU seconds of that build's sr.load of
             the same 1 M SH-3 file, timed the same way in a child process, and this build's speed-up over it
  PSNR       of the seal saved in that format, loaded and rendered, against the same view of the seal written as
             PLY (lossless: PLY's own PSNR is infinite); 256x256, kbuffer, 4 spp, seeded
The baseline is PLY in the same run: load and save are also given as ratios to it. About 3 minutes on a quiet
machine. Writes bench_formats.{json,md,png} into docs/ (or --out).
"""

from __future__ import annotations

import os
import subprocess
import sys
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


# Run by the baseline build: its CPU seconds of one sr.load, the last line of its output. Pillow (which the
# SOG reader imports on first use) is imported first, as it is in this process by the time it loads.
_BASELINE_LOAD = ("import sys, time, warnings; import PIL.Image; import splatray as sr; "
                  "warnings.simplefilter('ignore'); start = time.process_time(); sr.load(sys.argv[1]); print(time.process_time() - start)")


def baseline_load_cpu(build: str, path: Path) -> float:
    """CPU seconds of sr.load(path) by the splatray package in the folder `build`, in a child process."""
    environment = dict(os.environ, PYTHONPATH=build)
    result = subprocess.run([sys.executable, "-c", _BASELINE_LOAD, str(path)], env=environment, cwd=build,
                            capture_output=True, text=True, check=True)
    return float(result.stdout.split()[-1])


def main() -> None:
    quick, out = common.bench_arguments(__doc__, "100 k Gaussians instead of 1 M")
    n = 100_000 if quick else 1_000_000
    baseline_build = os.environ.get("BENCH_BASELINE_SPLATRAY")
    big = synthetic_cloud(n)
    big_sh0 = big.with_sh_degree(0)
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
            before = baseline_load_cpu(baseline_build, path) if baseline_build else None
            path_sh0 = target(folder, format_, "big_sh0")
            sr.save(big_sh0, path_sh0)
            _, load_cpu_sh0 = medians(sr.load, path_sh0)
            seal_path = target(folder, format_, "seal")
            sr.save(seal, seal_path)
            image = sr.render(sr.load(seal_path), camera, **settings).rgba[..., :3]
            reference = image if reference is None else reference
            rows.append({"format": format_.label, "suffix": format_.suffixes[0],
                         "bytes/G (1M SH3)": big_bytes / n, "bytes/G (seal)": size_of(seal_path) / len(seal),
                         "save s": save_s, "save CPU s": save_cpu, "load s": load_s, "load CPU s": load_cpu,
                         "load CPU s (SH 0)": load_cpu_sh0,
                         "load CPU under 2 s": max(load_cpu, load_cpu_sh0) < 2.0,
                         "PSNR dB": psnr(image, reference)})
            if before is not None:
                rows[-1] |= {"load CPU s before": before, "load speed-up": before / load_cpu}
    baseline = rows[0]
    for row in rows:
        row["save / PLY"] = row["save s"] / baseline["save s"]
        row["load / PLY"] = row["load s"] / baseline["load s"]
    columns = ["format", "suffix", "bytes/G (1M SH3)", "bytes/G (seal)", "save s", "save CPU s", "save / PLY",
               "load s", "load CPU s", "load / PLY", "load CPU s (SH 0)", "load CPU under 2 s", "PSNR dB"]
    if baseline_build:
        columns[columns.index("load / PLY") + 1:columns.index("load / PLY") + 1] = ["load CPU s before",
                                                                                  "load speed-up"]
    print(common.format_table(rows, columns))
    out.mkdir(parents=True, exist_ok=True)
    load = common.cpu_load()
    common.write_json(out / f"{NAME}.json", {"gaussians": n, "cpu_load": load, "baseline_build": baseline_build,
                                             "seal_gaussians": len(seal), "image": IMAGE,
                                             "rows": rows, "machine": common.machine_info(("splatray", "numpy",
                                                                                             "pillow", "zstandard"))})
    (out / f"{NAME}.md").write_text(
        f"# Formats: size, speed and image\n\n`{Path(__file__).name}`: {n:,} synthetic Gaussians of SH degree 3 "
        f"for sizes and times ({REPEATS} run(s) each), the seal ({len(seal):,} Gaussians) rendered at "
        f"{IMAGE}x{IMAGE} against its PLY for PSNR. PLY is the baseline of the ratios. Load average during the "
        f"run: {load}."
        + (f" 'before' is the build in `{baseline_build}`, loading the same files in a child process." if
           baseline_build else "") + "\n\n"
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
