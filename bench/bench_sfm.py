"""Captures without poses or points, on lund_door (12 real photos and the COLMAP model shipped with them).

1. Structure from motion: the 12 photos alone through `solve_capture` (pycolmap: SIFT, exhaustive matching,
   incremental mapping), timed by stage; every image must register, and after the similarity that best maps
   the solved camera centres onto the shipped model's, the rotation error must be <= 1 degree and the centre
   error <= 2% of the scene's extent (the diagonal of the box of the middle 98% of the shipped points).
2. Training from each start, `--train-minutes` of training time each (the issue's floors are for 20): the
   shipped model (poses and points); the photos alone (poses and points from step 1); the shipped poses with
   the points withheld (points triangulated from the training views' poses). Held-out views: every 8th image
   by name (DSC_0001, DSC_0009), scored in each run's own world.

Writes bench_sfm.{json,md,png} into docs/ (or --out). Usage:
    python bench/bench_sfm.py [--train-minutes 20] [--eval-every 120] [--out FOLDER]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from bench_train_lego import scored_training
from common import DOCS, cpu_load, data_path, format_table, machine_info, save_figure, write_json
from splatray.datasets import load_dataset
from splatray.datasets.capture import initial_points, solve_capture
from splatray.datasets.colmap import camera_to_world, read_model
from splatray.datasets.sfm import find_photos, pose_errors
from splatray.train.trainer import TrainConfig, Trainer

DATASET = "real_capture/lund_door"
FLOORS = {"rotation_deg": 1.0, "centre_fraction": 0.02, "sfm_seconds": 180.0, "photos_db": 20.0,
          "photos_gap_db": 1.5, "withheld_gap_db": 1.0}
COLUMNS = ["train_seconds", "iterations", "gaussians", "psnr", "ssim"]
STARTS = ("shipped model", "photos alone", "points withheld")


def solve(folder: Path, work: Path) -> dict:
    clock = time.monotonic()
    result = solve_capture(folder / "images", work / "colmap", threads=0)
    seconds = time.monotonic() - clock
    _, shipped, points, _, _ = read_model(folder / "sparse" / "0")
    _, solved, _, _, _ = read_model(result.folder / "sparse" / "0")
    errors = pose_errors({i.name: camera_to_world(i) for i in shipped}, {i.name: camera_to_world(i) for i in solved},
                         points)
    errors["images_compared"] = errors.pop("images")
    return {"seconds": seconds, "stage_seconds": result.seconds, "registered": len(result.registered),
            "images": len(result.registered) + len(result.unregistered), "points": result.points,
            "reprojection_error_px": result.reprojection_error, "folder": str(result.folder), **errors}


def train(label: str, dataset, points, colors, minutes: float, eval_every: float) -> dict:
    trainer = Trainer(dataset.train, TrainConfig(max_seconds=60 * minutes), points, colors)
    curve = scored_training(trainer, dataset.test, 60 * minutes, eval_every, label[:9])
    return {"start": label, "initial_points": 0 if points is None else len(points), "curve": curve,
            "final": curve[-1]}


def markdown(result: dict) -> str:
    sfm = result["sfm"]
    rows = [{"image": n, "rotation_deg": r, "centre_pct": 100 * c}
            for n, r, c in zip(sfm["images_compared"], sfm["rotation_deg"], sfm["centre_fraction"])]
    text = (f"# Captures without poses or points: lund_door\n\nMeasured {result['machine']['date']} on "
            f"{result['machine']['cpu']} ({result['machine']['cores_available']} cores), nice {result['nice']}; "
            f"load average before {result['load_before']}, after {result['load_after']}.\n\n"
            f"## Structure from motion (12 photos alone)\n\n"
            f"{sfm['registered']} of {sfm['images']} photos registered, {sfm['points']:,} points, mean reprojection "
            f"error {sfm['reprojection_error_px']:.2f} px, {sfm['seconds']:.1f} s in all (images "
            f"{sfm['stage_seconds']['images']:.1f} s, features {sfm['stage_seconds']['features']:.1f} s, matching "
            f"{sfm['stage_seconds']['matching']:.1f} s, mapping {sfm['stage_seconds']['mapping']:.1f} s).\n\n"
            f"Against the shipped model after a similarity (scale {sfm['scale']:.4f}): rotation error at most "
            f"{sfm['max_rotation_deg']:.3f} deg (floor {FLOORS['rotation_deg']:g}), centre error at most "
            f"{100 * sfm['max_centre_fraction']:.3f}% of the extent {sfm['extent']:.2f} (floor "
            f"{100 * FLOORS['centre_fraction']:g}%).\n\n" + format_table(rows, ["image", "rotation_deg", "centre_pct"],
                                                                        markdown=True) + "\n")
    if result["runs"]:
        text += (f"\n## Training from each start ({result['train_minutes']:g} min of training time each)\n\n")
        for run in result["runs"]:
            text += (f"### {run['start']} ({run['initial_points']:,} initial points)\n\n"
                     + format_table(run["curve"], COLUMNS, markdown=True) + "\n\n")
        text += "Floors: " + "; ".join(f"{name}: {'met' if ok else 'NOT met'}" for name, ok in
                                       result["floors"].items()) + ".\n"
    return text


def chart(result: dict, path: Path) -> None:
    sfm = result["sfm"]
    fig, axes = plt.subplots(1, 2 if result["runs"] else 1, figsize=(11 if result["runs"] else 6, 4), squeeze=False)
    ax = axes[0, 0]
    x = np.arange(len(sfm["images_compared"]))
    ax.bar(x - 0.2, sfm["rotation_deg"], 0.4, label="rotation error (deg)")
    ax.bar(x + 0.2, 100 * np.asarray(sfm["centre_fraction"]), 0.4, label="centre error (% of extent)")
    ax.axhline(FLOORS["rotation_deg"], color="grey", linestyle="--", linewidth=1)
    ax.set(xticks=x, xticklabels=[n.split(".")[0][-4:] for n in sfm["images_compared"]], xlabel="photo",
           title=f"SfM vs the shipped model ({sfm['seconds']:.0f} s)")
    ax.legend(fontsize=8)
    if result["runs"]:
        ax = axes[0, 1]
        for run in result["runs"]:
            ax.plot([c["train_seconds"] / 60 for c in run["curve"]], [c["psnr"] for c in run["curve"]], "o-",
                    label=run["start"])
        ax.set(xlabel="training time (min)", ylabel="held-out PSNR (dB)", title="lund_door: training from each start")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--train-minutes", type=float, default=20.0, help="0: structure from motion only")
    parser.add_argument("--eval-every", type=float, default=120.0)
    parser.add_argument("--starts", nargs="+", choices=STARTS, default=STARTS, help="the training runs made")
    parser.add_argument("--out", type=Path, default=DOCS)
    args = parser.parse_args()
    folder = data_path(DATASET)
    work = Path(tempfile.mkdtemp(prefix="bench_sfm_"))
    load_before = cpu_load()
    sfm = solve(folder, work)
    print(f"SfM: {sfm['registered']}/{len(find_photos(folder))} registered in {sfm['seconds']:.1f} s; rotation "
          f"<= {sfm['max_rotation_deg']:.3f} deg, centre <= {100 * sfm['max_centre_fraction']:.3f}%", file=sys.stderr)
    runs = []
    if args.train_minutes > 0:
        shipped = load_dataset(folder)
        if STARTS[0] in args.starts:
            runs.append(train(STARTS[0], shipped, shipped.points, shipped.colors, args.train_minutes,
                              args.eval_every))
        if STARTS[1] in args.starts:
            solved = load_dataset(sfm["folder"])
            runs.append(train(STARTS[1], solved, solved.points, solved.colors, args.train_minutes, args.eval_every))
        if STARTS[2] in args.starts:
            shipped.points = shipped.points[:0]
            points, colors, start = initial_points(shipped, work / "triangulation")
            runs.append(train(STARTS[2], shipped, points, colors, args.train_minutes, args.eval_every))
    result = {"dataset": DATASET, "nice": os.nice(0), "machine": machine_info(("splatray", "numpy", "pycolmap")),
              "load_before": load_before, "load_after": cpu_load(), "sfm": sfm, "train_minutes": args.train_minutes,
              "runs": runs}
    floors = {"every photo registered": sfm["registered"] == sfm["images"],
              f"rotation <= {FLOORS['rotation_deg']:g} deg": sfm["max_rotation_deg"] <= FLOORS["rotation_deg"],
              f"centre <= {100 * FLOORS['centre_fraction']:g}% of the extent":
                  sfm["max_centre_fraction"] <= FLOORS["centre_fraction"],
              f"SfM <= {FLOORS['sfm_seconds']:g} s": sfm["seconds"] <= FLOORS["sfm_seconds"]}
    if len(runs) == len(STARTS):
        shipped_db, photos_db, withheld_db = (run["final"]["psnr"] for run in runs)
        floors.update({f"photos alone >= {FLOORS['photos_db']:g} dB": photos_db >= FLOORS["photos_db"],
                       f"photos alone within {FLOORS['photos_gap_db']:g} dB of the shipped model":
                           photos_db >= shipped_db - FLOORS["photos_gap_db"],
                       f"points withheld within {FLOORS['withheld_gap_db']:g} dB of the shipped model":
                           withheld_db >= shipped_db - FLOORS["withheld_gap_db"]})
    result["floors"] = floors
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "bench_sfm.json", result)
    (args.out / "bench_sfm.md").write_text(markdown(result))
    chart(result, args.out / "bench_sfm.png")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
