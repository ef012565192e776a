"""Training benchmark on a real photo capture: lund_door (12 photos of a church portal, 486x726, COLMAP model; 10
train / 2 held-out views, every 8th image by name) at its shipped resolution, for a fixed training time.

Trains splatray, scoring the held-out views along the way (evaluation time is not training time), and watches
the Gaussian count at every step (the floor: it never falls below half its peak). The peer, OpenSplat's CPU
build (bench/peers/opensplat.py; built by hand, see docs/training.md), then trains for the same wall time on the
same training images, both at the bench's priority (run it with `nice -n 10`), each with the load average before
and after it;
its saved PLYs (every --peer-save-every steps) are scored on the same held-out views by splatray's kbuffer
renderer, over black like ours. Writes bench_train_real.{json,md,png} (into docs/ unless --out says otherwise):
held-out PSNR / SSIM, Gaussian count, time, the load average before and after, and a chart of PSNR against time.

Usage: python bench/bench_train_real.py [--minutes 20] [--eval-every 120] [--opensplat PATH [--peer-only]]
       [--out FOLDER]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import splatray as sr
from bench_train_lego import scored_training
from common import DOCS, cpu_load, data_path, format_table, machine_info, save_figure, write_json
from peers import opensplat
from splatray.datasets import load_dataset
from splatray.metrics import psnr
from splatray.train.losses import ssim
from splatray.train.trainer import TrainConfig, Trainer

DATASET = "real_capture/lund_door"
FLOOR_DB, FLOOR_MINUTES, COUNT_FLOOR = 20.0, 20.0, 0.5
COLUMNS = ["train_seconds", "iterations", "gaussians", "psnr", "ssim"]
PEER_NAME = "OpenSplat (CPU build)"


class CountWatch:
    """The Gaussian count's peak, and its lowest share of the peak reached so far, over every step."""

    def __init__(self, count: int):
        self.peak, self.lowest_share = count, 1.0

    def __call__(self, step) -> None:
        self.peak = max(self.peak, step.gaussians)
        self.lowest_share = min(self.lowest_share, step.gaussians / self.peak)


def score_cloud(cloud, views) -> dict:
    """Held-out PSNR and SSIM of a PLY rendered by splatray (kbuffer, over black) as the trainer scores its own
    Gaussians: the composite of the SH colours itself, which 3DGS trainers compare with the photos. So the PLY's
    display-referred colours are not sRGB-decoded (a linear colour space), which would show them about half as
    bright as the photos."""
    scene = sr.Scene()
    scene.add_cloud(cloud, color_space="linear")
    scores = []
    for view in views:
        image = np.clip(sr.render(scene, view.camera, method="kbuffer").rgba[..., :3], 0, 1)
        scores.append((psnr(image, view.image), ssim(image, view.image)))
    return {"psnr": float(np.mean([s[0] for s in scores])), "ssim": float(np.mean([s[1] for s in scores])),
            "gaussians": len(cloud)}


def scored_records(records: list[dict], every: float) -> list[dict]:
    """The peer's last PLY before each multiple of `every` seconds, and its last PLY (what the chart shows)."""
    chosen = {}
    for record in records:
        chosen[int(record["seconds"] // every)] = record
    picked = list(chosen.values())
    return picked if not records or picked[-1] is records[-1] else picked + [records[-1]]


def markdown(result: dict) -> str:
    final = result["final"]
    text = (f"# Training on a real capture: lund_door\n\n{result['views']} training and {result['test_views']} "
            f"held-out views ({', '.join(result['test_names'])}), {result['size']}, "
            f"{result['minutes']:g} min of training, nice {result['nice']}. Load average before: {result['load_before']}, "
            f"after: {result['load_after']}.\n\n## splatray\n\n" + format_table(result["curve"], COLUMNS, markdown=True)
            + f"\n\nGaussian count: peak {result['count']['peak']:,}, lowest after it "
            f"{result['count']['lowest_share']:.0%} of the peak (floor: {COUNT_FLOOR:.0%}).\n")
    peer = result.get("peer")
    if peer is not None:
        text += (f"\n## Peer: {PEER_NAME}\n\nTrained after splatray, for the same wall time (from its start, "
                 f"loading included) on the same {result['views']} training images (a COLMAP binary model of them "
                 f"alone), at the same nice; its PLYs are scored by splatray's kbuffer renderer on the same held-out views. "
                 f"Load average before: {peer['load_before']}, after: {peer['load_after']}. Command:\n\n"
                 f"```\n{peer['command']}\n```\n\n" + format_table(peer["curve"], COLUMNS, markdown=True) + "\n")
    if result.get("at_peer_time") is not None:
        ours, theirs = result["at_peer_time"], peer["final"]
        text += (f"\nAt the peer's last PLY ({theirs['train_seconds']:.0f} s): splatray {ours['psnr']:.2f} dB (at "
                 f"{ours['train_seconds']:.0f} s), {PEER_NAME} {theirs['psnr']:.2f} dB.\n")
    floor = result["floor"]
    text += (f"\nFloors: held-out PSNR {final['psnr']:.2f} dB (>= {FLOOR_DB:g} dB: "
             f"{'met' if floor['psnr'] else 'not met'}); ahead of the peer at equal time: "
             f"{ {True: 'met', False: 'not met', None: 'peer not run'}[floor['ahead_of_peer']] }; Gaussian count "
             f"never below {COUNT_FLOOR:.0%} of its peak: {'met' if floor['count'] else 'not met'}.\n")
    return text


def chart(result: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    curves = [("splatray", result["curve"])]
    if result.get("peer") is not None:
        curves.append((PEER_NAME, result["peer"]["curve"]))
    for label, curve in curves:
        ax.plot([c["train_seconds"] / 60 for c in curve], [c["psnr"] for c in curve], "o-", label=label)
    ax.axhline(FLOOR_DB, color="grey", linestyle="--", linewidth=1)
    ax.set(xlabel="training time (min)", ylabel="held-out PSNR (dB)", title="lund_door: PSNR against time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=FLOOR_MINUTES)
    parser.add_argument("--eval-every", type=float, default=120.0, help="seconds of training between scores")
    parser.add_argument("--opensplat", type=Path, help="the OpenSplat executable (no peer without it)")
    parser.add_argument("--peer-save-every", type=int, default=50, help="OpenSplat steps between saved PLYs")
    parser.add_argument("--peer-only", action="store_true",
                        help="train only the peer and add it to OUT/bench_train_real.json (needs --opensplat)")
    parser.add_argument("--out", type=Path, default=DOCS)
    args = parser.parse_args()
    folder = data_path(DATASET)
    seconds = 60 * args.minutes
    dataset = load_dataset(folder)
    args.out.mkdir(parents=True, exist_ok=True)
    record_path = args.out / "bench_train_real.json"
    if args.peer_only:
        if args.opensplat is None:
            parser.error("--peer-only needs --opensplat")
        result = json.loads(record_path.read_text())
    else:
        load_before = cpu_load()
        trainer = Trainer(dataset.train, TrainConfig(max_seconds=seconds), dataset.points, dataset.colors)
        watch = CountWatch(len(trainer.parameters))
        curve = scored_training(trainer, dataset.test, seconds, args.eval_every, "splatray", report=watch)
        result = {"dataset": DATASET, "minutes": args.minutes, "nice": os.nice(0), "views": len(dataset.train),
                  "test_views": len(dataset.test), "test_names": [v.name for v in dataset.test],
                  "size": f"{dataset.train[0].camera.width}x{dataset.train[0].camera.height}",
                  "load_before": load_before, "load_after": cpu_load(), "machine": machine_info(),
                  "curve": curve, "final": curve[-1],
                  "count": {"peak": watch.peak, "lowest_share": watch.lowest_share}}
        write_json(record_path, result)  # kept should the peer fail
    peer_final = None
    if args.opensplat is not None and not args.opensplat.is_file():
        print(f"{args.opensplat}: no such executable: the peer is not run (add it later with --peer-only)",
              file=sys.stderr)
    elif args.opensplat is not None:
        # After splatray, on the same images, for the same time, niced the same (its load average beside it).
        work = Path(tempfile.mkdtemp(prefix="bench_train_real_"))
        project = opensplat.write_training_model(folder, {v.name for v in dataset.train}, work / "project")
        peer_load_before = cpu_load()
        records = opensplat.train(args.opensplat, project, work / "out", seconds, args.peer_save_every,
                                  work / "log.txt")
        peer_load_after = cpu_load()
        peer_curve = []
        for record in scored_records(records, args.eval_every):
            scores = score_cloud(sr.load(record["ply"]), dataset.test)
            peer_curve.append({"train_seconds": record["seconds"], "iterations": record["iterations"], **scores})
            print(f"peer      {record['seconds']:7.0f} s  it {record['iterations']:6d}  {scores['gaussians']:6d} "
                  f"Gaussians  PSNR {scores['psnr']:.2f}  SSIM {scores['ssim']:.4f}", file=sys.stderr, flush=True)
        peer_final = peer_curve[-1] if peer_curve else None
        result["peer"] = {"curve": peer_curve, "final": peer_final, "load_before": peer_load_before,
                          "load_after": peer_load_after, "command": (work / "log.txt").read_text().splitlines()[0],
                          "log_tail": (work / "log.txt").read_text()[-2000:]}
    final = result["final"]
    ahead = None
    if peer_final is not None:
        # At equal time: splatray's last score by the peer's last PLY (the peer may have run for less, --minutes).
        ours = [c for c in result["curve"] if c["train_seconds"] <= peer_final["train_seconds"] + 1] or result["curve"][:1]
        result["at_peer_time"] = ours[-1]
        ahead = ours[-1]["psnr"] >= peer_final["psnr"]
    result["floor"] = {"psnr": final["psnr"] >= FLOOR_DB, "count": result["count"]["lowest_share"] >= COUNT_FLOOR,
                       "ahead_of_peer": ahead}
    write_json(record_path, result)
    (args.out / "bench_train_real.md").write_text(markdown(result))
    chart(result, args.out / "bench_train_real.png")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
