"""The volume method's speed-accuracy trade-offs on lego-trained scenes, beside the particle methods.

    .venv/bin/python bench/bench_volume.py            # 200x200, a held-out lego view (several minutes)
    .venv/bin/python bench/bench_volume.py --quick    # 64x64, into out/bench_quick/

The scenes are lego_200 trained for 20 minutes through kbuffer and through volume: out/bench_train_lego.ply and
out/bench_train_lego_volume.ply, which `bench/bench_train_lego.py --method volume` writes (both, in one run).
Each method is scored against its own exact reference (the two image-formation models differ): the volume
variants against a converged fixed-step march (step REFERENCE_STEP, proven against tests/native/volume_reference.py
by tests/native/test_volume.py; its own convergence, against half that step, is reported), kbuffer and
stochastic against `exact`. Variants: fixed step (no skipping, no adaptive step) at several steps, + empty-space
skipping, + adaptive step (the default) at several beta, kbuffer, stochastic at several spp. Writes
bench_volume.json, .png and .md into docs/ (or --out).
"""

from __future__ import annotations

import numpy as np

import common
import splatray as sr
from splatray.datasets import load_nerf_synthetic
from splatray.metrics import psnr

NAME = "bench_volume"
SCENES = {"trained with kbuffer": "bench_train_lego.ply", "trained with volume": "bench_train_lego_volume.ply"}
THREADS = 2
FIXED_STEPS = [0.016, 0.008, 0.004]
REFERENCE_STEP = 2.5e-4
BETAS = [250, 500, 1000]
SPPS = [1, 4, 16, 64]


def trained_scene(file: str) -> sr.GaussianCloud:
    path = common.REPO_ROOT / "out" / file
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trained lego scene; `.venv/bin/python bench/bench_train_lego.py "
                                "--method volume` trains both (20 minutes each)")
    return sr.io.load(path)


def measure(cloud, camera, runs: int, reference, **settings) -> dict:
    sr.render(cloud, camera, threads=THREADS, **settings)  # warm: the BVH is built once per bound settings
    seconds = []
    for _ in range(runs):
        img = sr.render(cloud, camera, threads=THREADS, **settings)
        seconds.append(img.stats["seconds"])
    rays = img.stats["rays"]
    return {"settings": settings, "seconds": common.median(seconds), "all_seconds": seconds,
            "psnr_db": psnr(img.rgba, reference.rgba), "samples_per_ray": img.stats["composited"] / rays,
            "traversals_per_ray": img.stats["traversals"] / rays}


def scene_series(cloud, camera, runs: int) -> tuple[dict, dict[str, list[dict]]]:
    """Every variant on one scene, and its references' convergence."""
    fine = dict(method="volume", volume_adaptive_step=False, threads=THREADS)
    volume_ref = sr.render(cloud, camera, volume_step_min=REFERENCE_STEP, **fine)
    finer = sr.render(cloud, camera, volume_step_min=REFERENCE_STEP / 2, **fine)
    exact_ref = sr.render(cloud, camera, method="exact", threads=THREADS)
    references = {"volume_step": REFERENCE_STEP, "volume_psnr_against_half_step": psnr(volume_ref.rgba, finer.rgba)}
    series: dict[str, list[dict]] = {"volume fixed step": [], "volume + skipping": [], "volume + adaptive (default)": [],
                                     "kbuffer": [], "stochastic": []}
    for step in FIXED_STEPS:
        fixed = dict(method="volume", volume_adaptive_step=False, volume_step_min=step)
        series["volume fixed step"].append(measure(cloud, camera, runs, volume_ref, volume_skip_empty=False, **fixed))
        series["volume + skipping"].append(measure(cloud, camera, runs, volume_ref, **fixed))
    for beta in BETAS:
        series["volume + adaptive (default)"].append(measure(cloud, camera, runs, volume_ref, method="volume",
                                                             volume_beta=beta))
    series["kbuffer"].append(measure(cloud, camera, runs, exact_ref, method="kbuffer"))
    for spp in SPPS:
        series["stochastic"].append(measure(cloud, camera, runs, exact_ref, method="stochastic", spp=spp))
    return references, series


def main() -> int:
    quick, out = common.bench_arguments(__doc__, "a smoke run at 64x64 with single runs")
    size, runs = (64, 1) if quick else (200, 3)
    clouds = {label: trained_scene(file) for label, file in SCENES.items()}
    load = common.cpu_load()
    common.warn_if_busy(load, THREADS)
    view = load_nerf_synthetic(common.data_path("lego_200"), "test")[0]
    camera = view.camera.with_resolution(size, size)

    scenes, rows = {}, []
    columns = ["scene", "series", "settings", "seconds", "psnr_db", "samples/ray", "traversals/ray"]
    for label, cloud in clouds.items():
        references, series = scene_series(cloud, camera, runs)
        scenes[label] = {"gaussians": len(cloud), "references": references, "series": series}
        for name, points in series.items():
            for p in points:
                settings = {k: v for k, v in p["settings"].items() if k != "method"}
                rows.append({"scene": label, "series": name,
                             "settings": ", ".join(f"{k}={v}" for k, v in settings.items()) or "defaults",
                             "seconds": p["seconds"], "psnr_db": p["psnr_db"], "samples/ray": p["samples_per_ray"],
                             "traversals/ray": p["traversals_per_ray"]})
    print(common.format_table(rows, columns))

    common.write_json(out / f"{NAME}.json", {"machine": common.machine_info(), "cpu_load": load, "size": size,
                                             "threads": THREADS, "runs": runs, "view": view.name, "scenes": scenes})
    fig = common.new_figure((12, 4.8))
    for k, (label, scene) in enumerate(scenes.items()):
        ax = fig.add_subplot(1, len(scenes), k + 1)
        for name, points in scene["series"].items():
            ax.plot([p["seconds"] for p in points], [min(p["psnr_db"], 100) for p in points], "o-", label=name)
        ax.set(xscale="log", xlabel=f"seconds ({size}x{size}, {THREADS} threads)",
               ylabel="PSNR against the method's own exact reference (dB)",
               title=f"lego {label} ({scene['gaussians']:,} Gaussians)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    common.save_figure(fig, out / f"{NAME}.png")
    convergence = "; ".join(f"{label}: {s['references']['volume_psnr_against_half_step']:.1f} dB"
                            for label, s in scenes.items())
    (out / f"{NAME}.md").write_text(
        f"# {NAME}\n\nHeld-out lego view {view.name} at {size}x{size} on {THREADS} threads, median of {runs} runs "
        f"(load average when started: {load['load_average_1min']:.2f}), through the two 20-minute lego models of "
        f"bench_train_lego_volume.md. Each method against its own exact reference; the volume reference (fixed "
        f"step {REFERENCE_STEP:g}) against half its step: {convergence}. See bench/{NAME}.py.\n\n"
        f"![chart]({NAME}.png)\n\n" + common.format_table(rows, columns, markdown=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
