"""The hot path against a baseline engine in the same run: nanoseconds per composited Gaussian per core for the
k-buffer at its defaults (the seal and the donut at 512x512, the guitar, a real capture, at 1920x1080), and the
seconds of 600 lego training steps, which run the same traversal forward and backward.

    .venv/bin/python bench/bench_hot_path.py --baseline /tmp/old-venv/bin/python
    .venv/bin/python bench/bench_hot_path.py --baseline /tmp/old-venv/bin/python --quick   # into out/bench_quick/

The baseline is another build of the engine, in a venv as bench_render_seal.py's --baseline describes (issue 29
measures against 7f69eb5). Each measurement alternates between this code and the baseline (ABAB...), so that a
machine whose speed drifts slows both alike; the table holds the medians and the ratio of the medians. A Gaussian
counts where it is composited (`stats["composited"]`). The cost per core is the CPU seconds of a one-thread
render call over the Gaussians composited: with several threads, TBB's idle workers spin, and their CPU time (or
wall seconds x threads, on a machine where other work takes cores) counts waits as work. Training runs one thread
too. The clouds are rendered as their composite (a linear colour space), as bench_render_seal renders the seal.
The images of the two engines are compared (PSNR of premultiplied RGB): the hot path must not change what it
draws. Writes bench_hot_path.json, .png and .md into docs/ (or --out).
"""

from __future__ import annotations

import time

import numpy as np

import common
import splatray as sr
from splatray.metrics import psnr

NAME = "bench_hot_path"
THREADS = 1  # see the docstring: per-core cost without TBB's spinning
RENDER_RUNS, QUICK_RENDER_RUNS = 5, 1
# name: (file under the benchmark data, width, height, quick width, quick height, camera): the camera frames the
# cloud (Camera.framing along VIEW) unless it is bench_render_seal's, whose view of the seal crosses twice as many
# Gaussians per ray.
SCENES = {
    "seal": ("splats/seal.splat", 512, 512, 128, 128, "framing"),
    "seal, bench_render_seal's view": ("splats/seal.splat", 512, 512, 128, 128, "bench_render_seal"),
    "donut": ("splats/donut.ply", 512, 512, 128, 128, "framing"),
    "guitar (real capture)": ("splats/guitar.decoded.ply", 1920, 1080, 480, 270, "framing"),
}
TRAIN_STEPS, QUICK_TRAIN_STEPS = 600, 30
TRAIN_RUNS = 2
VIEW = {"view_direction": (0.0, 0.35, 1.0), "up": (0.0, -1.0, 0.0), "fov_x_deg": 40.0}  # 3DGS files: y down


def scene_camera(spec: str):
    """The cloud (as its composite) and camera of `spec`, "name|quick" with quick 0 or 1."""
    name, quick = spec.split("|")
    path, width, height, quick_width, quick_height, view = SCENES[name]
    if quick == "1":
        width, height = quick_width, quick_height
    cloud = sr.load(common.data_path(path))
    scene = sr.Scene()
    scene.add_cloud(cloud, color_space="linear")
    if view == "bench_render_seal":
        import bench_render_seal

        return scene, bench_render_seal.seal_camera(width)
    return scene, sr.Camera.framing(np.asarray(cloud.means), width, height, **VIEW)


def render_job(spec: str) -> dict:
    """One warm-up render, then one measured: its CPU and wall seconds, the Gaussians composited, and the image."""
    scene, camera = scene_camera(spec)
    sr.render(scene, camera, threads=THREADS)
    start = time.process_time()
    image = sr.render(scene, camera, threads=THREADS)
    return {"cpu_seconds": time.process_time() - start, "seconds": image.stats["seconds"],
            "composited": int(image.stats["composited"]), "rgb": (np.asarray(image.rgba)[..., :3]).tolist()}


def train_job(steps: str) -> dict:
    """`steps` lego training steps at TrainConfig's defaults: their CPU and wall seconds and the held-out PSNR
    after them."""
    from splatray.datasets import load_nerf_synthetic
    from splatray.train.trainer import TrainConfig, Trainer

    folder = common.data_path("lego_200")
    train_views, test_views = (load_nerf_synthetic(folder, split) for split in ("train", "test"))
    trainer = Trainer(train_views, TrainConfig(iterations=int(steps), seed=0, threads=THREADS))
    start, cpu_start = time.perf_counter(), time.process_time()
    trainer.run()
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    return {"seconds": seconds, "cpu_seconds": cpu_seconds, "psnr": trainer.evaluate(test_views)["psnr"]}


JOBS = {"render": render_job, "train": train_job}


def alternate(job: str, argument: str, runs: int, baseline: common.Baseline) -> tuple[list[dict], list[dict]]:
    ours, theirs = [], []
    for _ in range(runs):
        ours.append(JOBS[job](argument))
        theirs.append(baseline.run(job, argument))
    return ours, theirs


def render_row(name: str, ours: list[dict], theirs: list[dict]) -> dict:
    def ns(runs):
        return common.median([1e9 * r["cpu_seconds"] / r["composited"] for r in runs])

    image, reference = np.asarray(ours[-1]["rgb"], np.float32), np.asarray(theirs[-1]["rgb"], np.float32)
    this_ns, baseline_ns = ns(ours), ns(theirs)
    height, width = image.shape[:2]
    return {"scene": name, "size": f"{width}x{height}", "composited": ours[-1]["composited"],
            "composited_per_ray": ours[-1]["composited"] / (width * height),
            "this_ns": this_ns, "baseline_ns": baseline_ns, "speedup": baseline_ns / this_ns,
            "baseline_composited": theirs[-1]["composited"],
            "psnr_vs_baseline_db": float(psnr(image, reference)),
            "this_seconds": [r["seconds"] for r in ours], "baseline_seconds": [r["seconds"] for r in theirs],
            "this_cpu_seconds": [r["cpu_seconds"] for r in ours],
            "baseline_cpu_seconds": [r["cpu_seconds"] for r in theirs]}


def train_row(steps: int, ours: list[dict], theirs: list[dict]) -> dict:
    this_s = common.median([r["cpu_seconds"] for r in ours])
    baseline_s = common.median([r["cpu_seconds"] for r in theirs])
    return {"steps": steps, "this_cpu_seconds": this_s, "baseline_cpu_seconds": baseline_s,
            "speedup": baseline_s / this_s, "this_seconds": [r["seconds"] for r in ours],
            "baseline_seconds": [r["seconds"] for r in theirs],
            "this_psnr": [r["psnr"] for r in ours], "baseline_psnr": [r["psnr"] for r in theirs]}


def chart(rows: list[dict], training: dict, path) -> None:
    fig = common.new_figure((11, 4))
    left, right = fig.subplots(1, 2)
    x = np.arange(len(rows))
    left.bar(x - 0.2, [r["baseline_ns"] for r in rows], 0.4, label="baseline")
    left.bar(x + 0.2, [r["this_ns"] for r in rows], 0.4, label="this code")
    left.axhline(40, color="k", linestyle="--", linewidth=1, label="issue 29's floor (40 ns)")
    left.set_xticks(x, [f"{r['scene']}\n{r['size']}".replace(", ", "\n") for r in rows], fontsize=8)
    left.set_ylabel("ns per composited Gaussian per core")
    left.legend()
    right.bar([0, 1], [training["baseline_cpu_seconds"], training["this_cpu_seconds"]], color=["C0", "C1"])
    right.set_xticks([0, 1], ["baseline", "this code"])
    right.set_ylabel(f"CPU seconds for {training['steps']} lego steps")
    common.save_figure(fig, path)


def main() -> None:
    quick, out, baseline = common.baseline_arguments(__doc__, "small images, single runs, 30 steps", JOBS)
    if baseline is None:
        raise SystemExit("bench_hot_path compares against a baseline engine: pass --baseline PYTHON")
    load = common.cpu_load()
    runs = QUICK_RENDER_RUNS if quick else RENDER_RUNS
    rows = []
    for name in SCENES:
        spec = f"{name}|{int(quick)}"
        rows.append(render_row(name, *alternate("render", spec, runs, baseline)))
        print(f"{name}: baseline {rows[-1]['baseline_ns']:.1f} ns, this {rows[-1]['this_ns']:.1f} ns, "
              f"{rows[-1]['speedup']:.2f}x", flush=True)
    steps = QUICK_TRAIN_STEPS if quick else TRAIN_STEPS
    training = train_row(steps, *alternate("train", str(steps), 1 if quick else TRAIN_RUNS, baseline))
    baseline.close()
    load["end"] = common.cpu_load()
    results = {"machine": common.machine_info(), "threads": THREADS, "baseline": baseline.version,
               "load": load, "renders": rows, "training": training}
    common.write_json(out / f"{NAME}.json", results)
    chart(rows, training, out / f"{NAME}.png")
    columns = ["scene", "size", "composited_per_ray", "baseline_ns", "this_ns", "speedup", "psnr_vs_baseline_db"]
    table = common.format_table(rows, columns, markdown=True)
    print(common.format_table(rows, columns))
    print(f"{steps} lego steps: baseline {training['baseline_cpu_seconds']:.1f} CPU s, "
          f"this {training['this_cpu_seconds']:.1f} CPU s, "
          f"{training['speedup']:.2f}x; held-out PSNR {training['baseline_psnr']} -> {training['this_psnr']}")
    (out / f"{NAME}.md").write_text(f"""# Benchmark: the hot path against a baseline engine

Generated by `bench/bench_hot_path.py --baseline PYTHON` ({common.cpu_model()}, {THREADS} thread{'s' if THREADS != 1 else ''}); the raw
numbers are in [{NAME}.json]({NAME}.json). Baseline: `{baseline.version}`. Load average {load['load_average_1min']:.2f}
at the start, {load['end']['load_average_1min']:.2f} at the end (two cores, shared).

![chart]({NAME}.png)

Nanoseconds per composited Gaussian per core (the CPU seconds of a {THREADS}-thread render call over
`stats["composited"]`), the k-buffer at its defaults, medians of {runs} alternating runs of each engine. "psnr vs baseline" compares the two
engines' images (premultiplied RGB).

{table}

**Training:** {steps} lego steps (TrainConfig's defaults, seed 0, {THREADS} thread), CPU seconds, medians of alternating runs:
baseline {training['baseline_cpu_seconds']:.1f} s, this code {training['this_cpu_seconds']:.1f} s,
**{training['speedup']:.2f}x**;
held-out PSNR after them: baseline {', '.join(f'{p:.2f}' for p in training['baseline_psnr'])} dB, this code
{', '.join(f'{p:.2f}' for p in training['this_psnr'])} dB.
""")


if __name__ == "__main__":
    main()
