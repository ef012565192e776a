"""Training benchmark: lego_200 (87 train / 13 test views, 200x200, white background) on this machine's cores.

Trains splatray for a fixed wall time and scores the held-out views along the way (evaluation time is not
counted as training time); then, in the same run, trains the peer for the same wall time from the same initial
Gaussians and scores it at the same times: Mitsuba 3's differentiable `ellipsoids` rendered by
`volprim_rf_basic`, optimised by Mitsuba's own Adam (bench/peers/mitsuba_train.py). Writes
bench_train_lego.{json,md,png} (into docs/ unless --out says otherwise): held-out PSNR / SSIM, Gaussian count,
wall time, and charts of PSNR against training time and against Gaussian count, both trainers on each. The
issues' floor: >= 32.5 dB within 20 minutes with at most 60,000 Gaussians (issue 22), and ahead of the peer.
`--method volume` trains (and scores) splatray through the volume method instead, into
bench_train_lego_volume.{json,md,png}, and then, in the same run and for the same time, kbuffer from the same
initial Gaussians as its baseline (issue 6: within 0.5 dB of kbuffer's held-out PSNR). The trained scenes are
saved to out/bench_train_lego[_volume].ply for the render benchmarks. `--iterations` other than the default
(7,000) adds `_<N>its` to every name, so that a longer schedule's record sits beside the default's.

Usage: python bench/bench_train_lego.py [--minutes 20] [--iterations 7000] [--eval-every 120] [--no-peer]
       [--out FOLDER] [--method kbuffer|volume]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import splatray as sr
from common import DOCS, REPO_ROOT, cpu_load, data_path, format_table, machine_info, save_figure, write_json
from splatray.datasets import load_nerf_synthetic
from splatray.metrics import psnr
from splatray.train.parameters import GaussianParameters
from splatray.train.trainer import TrainConfig, Trainer

FLOOR_DB, FLOOR_MINUTES, FLOOR_GAUSSIANS = 32.5, 20.0, 60_000  # issue 22 (issue 5 asked 28 dB, 100,000)
VOLUME_GAP_DB = 0.5  # issue 6: volume-trained lego within this of kbuffer's held-out PSNR
COLUMNS = ["train_seconds", "iterations", "gaussians", "psnr", "ssim"]
PEER_NAME = "Mitsuba 3 (ellipsoids, volprim_rf_basic)"


def scored_training(trainer, test_views: list, seconds: float, eval_every: float, label: str,
                    report=None) -> list[dict]:
    """Trains for `seconds` of training time, scoring the held-out views before the first step and after every
    `eval_every` seconds (and at the end); `report(step)` after each step. Works for splatray's Trainer and the
    peer's alike."""
    def score() -> dict:
        result = trainer.evaluate(test_views)
        print(f"{label:9s} {result['train_seconds']:7.0f} s  it {result['iterations']:6d}  "
              f"{result['gaussians']:6d} Gaussians  PSNR {result['psnr']:.2f}  SSIM {result['ssim']:.4f}",
              file=sys.stderr, flush=True)
        return result

    curve = [score()]
    next_eval = eval_every
    while not trainer.done():
        # a pause: the run's schedules span all `seconds`
        trainer.run(until_seconds=min(next_eval, seconds), **({} if report is None else {"report": report}))
        curve.append(score())
        next_eval += eval_every
    return curve


def peer_agreement(peer_trainer, trainer: Trainer, view) -> dict:
    """Mitsuba's render of splatray's trained Gaussians against splatray's own render of one held-out view:
    a check of the conversion (camera, axes, quaternions, SH, background) on a real model."""
    parameters = trainer.parameters
    peer = peer_trainer(parameters)
    theirs, ours = np.clip(peer.render([view.camera])[0], 0, 1), np.clip(trainer.render_image(view), 0, 1)
    return {"view": view.name, "gaussians": len(parameters), "psnr_mitsuba_vs_splatray": psnr(theirs, ours),
            "psnr_splatray_vs_target": psnr(ours, view.image), "psnr_mitsuba_vs_target": psnr(theirs, view.image)}


def ahead_line(result: dict) -> str:
    ours, theirs = result["final"], result["peer"]["final"]
    return (f"splatray is {'ahead of' if result['floor']['ahead_of_peer'] else 'NOT ahead of'} the peer: "
            f"{ours['psnr']:.2f} dB ({ours['gaussians']:,} Gaussians) against {theirs['psnr']:.2f} dB "
            f"({theirs['gaussians']:,}) after {result['minutes']:g} min of training each.")


def markdown(result: dict) -> str:
    text = "# Training on lego_200\n\n## splatray\n\n" + format_table(result["curve"], COLUMNS, markdown=True)
    peer = result.get("peer")
    if peer is not None:
        check = peer["agreement"]
        text += (f"\n\n## Peer: {PEER_NAME}\n\n"
                 "Mitsuba's own Adam (`mi.ad.Adam`) from the same initial Gaussians, the same learning rates and "
                 "loss (L1 + 0.2 D-SSIM) over white, one whole random view per iteration; no densification, "
                 "pruning or opacity reset (Mitsuba has none), so its Gaussian count stays the initial one. "
                 f"{peer['seconds_per_iteration']:.2f} s per iteration.\n\n"
                 + format_table(peer["curve"], COLUMNS, markdown=True) +
                 f"\n\nConversion check: Mitsuba's render of splatray's final {check['gaussians']:,} Gaussians "
                 f"(view {check['view']}) is {check['psnr_mitsuba_vs_splatray']:.2f} dB from splatray's "
                 f"({check['psnr_mitsuba_vs_target']:.2f} and {check['psnr_splatray_vs_target']:.2f} dB from the "
                 f"target).\n\n{ahead_line(result)}")
    versus = result.get("versus_kbuffer")
    if versus is not None:
        text += ("\n\n## Baseline: splatray (kbuffer), same run, same time\n\n"
                 + format_table(versus["curve"], COLUMNS, markdown=True) +
                 f"\n\nAgainst kbuffer ({versus['source']}): {result['final']['psnr']:.2f} dB against "
                 f"{versus['psnr']:.2f} dB, {result['final']['psnr'] - versus['psnr']:+.2f} dB (the issue asks for "
                 f"-0.5 dB or better: {'met' if versus['met'] else 'not met'}).")
    floor = result["floor"]
    text += (f"\n\nFloor (>= {FLOOR_DB} dB, <= {FLOOR_GAUSSIANS:,} Gaussians, {FLOOR_MINUTES:g} min, ahead of the "
             f"peer): {'met' if floor['met'] else 'not met'}{floor_notes(result, peer is not None)}.\n")
    return text


def floor_notes(result: dict, peer_ran: bool) -> str:
    """Why the floor line cannot say "met": a cap longer than the floor's minutes, a peer not run."""
    notes = []
    if result["minutes"] > FLOOR_MINUTES:
        notes.append(f"this run trained for up to {result['minutes']:g} min")
    if not peer_ran:
        notes.append("the peer was not run")
    return "".join(f" ({note})" for note in notes)


def chart(result: dict, path: Path) -> None:
    fig, (by_time, by_count) = plt.subplots(1, 2, figsize=(10, 4))
    curves = [(f"splatray ({result['method']})", result["curve"])]
    if result.get("versus_kbuffer") is not None:
        curves.append(("splatray (kbuffer)", result["versus_kbuffer"]["curve"]))
    if result.get("peer") is not None:
        curves.append((PEER_NAME, result["peer"]["curve"]))
    for label, curve in curves:
        by_time.plot([c["train_seconds"] / 60 for c in curve], [c["psnr"] for c in curve], "o-", label=label)
        by_count.plot([c["gaussians"] for c in curve], [c["psnr"] for c in curve], "o-", label=label)
    by_time.set(xlabel="training time (min)", ylabel="held-out PSNR (dB)", title="PSNR against time")
    by_count.set(xlabel="Gaussians", ylabel="held-out PSNR (dB)", title="PSNR against Gaussian count")
    for ax in (by_time, by_count):
        ax.axhline(FLOOR_DB, color="grey", linestyle="--", linewidth=1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, path)


def save_model(trainer: Trainer, name: str) -> None:
    """The trained scene, for the render benchmarks: out/NAME.ply."""
    model = REPO_ROOT / "out" / f"{name}.ply"
    model.parent.mkdir(parents=True, exist_ok=True)
    sr.save(trainer.parameters.to_cloud(source=str(model)), model)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=FLOOR_MINUTES, help="training wall time of each trainer")
    parser.add_argument("--iterations", type=int, default=TrainConfig.iterations,
                        help="iterations of each trainer (its schedules span them), if --minutes allows")
    parser.add_argument("--eval-every", type=float, default=120.0, help="seconds of training between scores")
    parser.add_argument("--no-peer", action="store_true", help="train splatray only")
    parser.add_argument("--out", type=Path, default=DOCS, help="folder for the JSON, PNG and Markdown (docs/)")
    parser.add_argument("--method", choices=("kbuffer", "volume"), default="kbuffer", help="render method trained")
    args = parser.parse_args()
    # A schedule other than the default gets its own files (and models), so that the default's record stays.
    schedule = "" if args.iterations == TrainConfig.iterations else f"_{args.iterations}its"
    name = "bench_train_lego" + ("" if args.method == "kbuffer" else f"_{args.method}") + schedule
    seconds = args.minutes * 60

    dataset = data_path("lego_200")
    train_views, test_views = (load_nerf_synthetic(dataset, split) for split in ("train", "test"))
    config = TrainConfig(method=args.method, iterations=args.iterations, max_seconds=seconds, budget=FLOOR_GAUSSIANS)
    trainer = Trainer(train_views, config)
    # The peer starts from these exact values; copies, because training updates the arrays in place.
    initial = GaussianParameters(**{name: a.copy() for name, a in trainer.parameters.arrays().items()})
    load_before = cpu_load()
    curve = scored_training(trainer, test_views, seconds, args.eval_every, "splatray")
    final = curve[-1]
    result = {"benchmark": "train_lego_200", "machine": machine_info(), "minutes": args.minutes,
              "method": args.method, "final": final, "curve": curve, "config": vars(config),
              "cpu_load_before": load_before}
    save_model(trainer, name)
    if args.method != "kbuffer":
        # The baseline, in the same run: the same initial Gaussians (the same seed) through kbuffer.
        baseline = Trainer(train_views, dataclasses.replace(config, method="kbuffer"))
        baseline_curve = scored_training(baseline, test_views, seconds, args.eval_every, "kbuffer")
        save_model(baseline, "bench_train_lego" + schedule)
        result["versus_kbuffer"] = {"source": "this run", "psnr": baseline_curve[-1]["psnr"],
                                    "curve": baseline_curve,
                                    "met": final["psnr"] >= baseline_curve[-1]["psnr"] - VOLUME_GAP_DB}

    ahead = True
    if not args.no_peer:
        from peers.mitsuba_ellipsoids import MAX_DEPTH, VARIANT
        from peers.mitsuba_train import MitsubaTrainer

        threads = len(os.sched_getaffinity(0))  # the cores splatray's trainer uses (threads=0: all)
        peer_config = dataclasses.replace(config, max_seconds=seconds)

        def peer_trainer(parameters: GaussianParameters) -> MitsubaTrainer:
            return MitsubaTrainer(train_views, parameters, trainer.extent, peer_config, threads=threads)

        agreement = peer_agreement(peer_trainer, trainer, test_views[0])
        peer_load_before = cpu_load()
        peer = peer_trainer(initial)
        peer_curve = scored_training(peer, test_views, seconds, args.eval_every, "mitsuba")
        peer_final = peer_curve[-1]
        ahead = final["psnr"] > peer_final["psnr"]
        result["peer"] = {
            "name": PEER_NAME, "variant": VARIANT, "max_depth": MAX_DEPTH, "threads": threads,
            "final": peer_final, "curve": peer_curve, "gaussians": peer_final["gaussians"],
            "iterations": peer_final["iterations"],
            "seconds_per_iteration": peer_final["train_seconds"] / max(peer_final["iterations"], 1),
            "agreement": agreement, "cpu_load_before": peer_load_before,
        }
    passed = (final["psnr"] >= FLOOR_DB and final["gaussians"] <= FLOOR_GAUSSIANS and ahead
              and args.minutes <= FLOOR_MINUTES)
    result["floor"] = {"psnr": FLOOR_DB, "minutes": FLOOR_MINUTES, "gaussians": FLOOR_GAUSSIANS,
                       "ahead_of_peer": None if args.no_peer else ahead, "met": passed}

    write_json(args.out / f"{name}.json", result)
    (args.out / f"{name}.md").write_text(markdown(result))
    chart(result, args.out / f"{name}.png")
    print(f"final: {final['psnr']:.2f} dB, SSIM {final['ssim']:.4f}, {final['gaussians']} Gaussians, "
          f"{final['train_seconds']:.0f} s; floor {'met' if passed else 'NOT met'}", file=sys.stderr)
    if "peer" in result:
        print(ahead_line(result), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
