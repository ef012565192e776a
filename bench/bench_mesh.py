"""Splats to a textured mesh on lego_200 (docs/bench_mesh.{md,json,png}): the mesh that `splatray.meshing` makes of
a trained cloud, rendered by Splatray showing its texture (the denoising_albedo output: the base colour of the first
surface, no light), at the held-out views, against the photos and against the cloud's own render; the silhouette
IoU (the mesh's coverage against the cloud's alpha > 0.5); the time of each stage.

    python bench/bench_mesh.py --cloud out/bench_mesh/lego/point_cloud.ply   # or, without --cloud, trains one:
    python bench/bench_mesh.py --train-minutes 10

--quick: a small mesh (64^3 voxels, 20k triangles, 512^2 texture) of the same cloud.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import splatray as sr
from common import REPO_ROOT, bench_parser, cpu_load, data_path, format_table, machine_info, output_folder, \
    save_figure, write_json
from splatray.datasets import load_nerf_synthetic
from splatray.meshing import STAGES, MeshSettings, mesh_cloud, save_mesh
from splatray.metrics import psnr

WHITE = np.ones(3, np.float32)
FLOORS = {"psnr_photos": 26.0, "psnr_cloud": 28.0, "silhouette_iou": 0.97, "seconds": 300.0}


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    linear = np.clip(linear, 0, 1)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)


def cloud_view(cloud, camera, spp: int) -> tuple[np.ndarray, np.ndarray]:
    """The cloud's display image over white (its sRGB composite, read raw) and its alpha."""
    scene = sr.Scene()
    scene.add_cloud(cloud, color_space="linear")  # an sRGB cloud's raw composite is what the photo shows
    rgba = sr.render(scene, camera, outputs=("rgba",), spp=spp).rgba
    return rgba[..., :3] + (1 - rgba[..., 3:]) * WHITE, rgba[..., 3]


def mesh_scene(mesh, texture_path: Path) -> sr.Scene:
    scene = sr.Scene()
    material = scene.add_material(sr.Material(base_color_texture=str(texture_path)))
    scene.add_mesh(mesh.vertices, mesh.faces, normals=mesh.normals, uvs=mesh.uvs,
                   material_ids=np.full(len(mesh.faces), material, np.int32))
    return scene


def mesh_view(scene, camera, spp: int) -> tuple[np.ndarray, np.ndarray]:
    """The mesh showing its texture (no light) over white, sRGB, and its coverage."""
    image = sr.render(scene, camera, outputs=("denoising_albedo", "surface_coverage"), spp=spp)
    coverage = image.surface_coverage[..., None]
    # The albedo guide is the coverage-weighted mean of the base colour over the pixel's samples.
    return srgb_encode(image.denoising_albedo) + (1 - coverage) * WHITE, image.surface_coverage


def train(data: Path, folder: Path, minutes: float) -> Path:
    cloud = folder / "point_cloud.ply"
    if not cloud.exists():
        subprocess.run([sys.executable, "-m", "splatray", "train", str(data), "--out", str(folder), "--max-minutes",
                        str(minutes), "--progress", "none"], check=True)
    return cloud


def markdown(result: dict) -> str:
    m = result["mesh"]
    lines = [
        "# Splats to a textured mesh: lego_200", "",
        f"Cloud: `{result['cloud']}` ({result['gaussians']:,} Gaussians; {result['cloud_note']}).",
        f"Mesh: {m['triangles']:,} triangles, {m['vertices']:,} vertices, a {m['texture']}² texture, voxel "
        f"{m['voxel']:.4g}, made in {m['seconds']:.1f} s on a shared 2-core machine (load "
        f"{result['load']['load_average_1min']:.1f} at the start).", "",
        "Each held-out view is rendered by Splatray twice: the cloud (its composite over white) and the mesh "
        "showing its texture (the `denoising_albedo` output: the base colour of the first surface, unlit) over "
        f"white, {result['spp']} samples per pixel; PSNR in sRGB.", "",
        format_table(result["views"], ["view", "psnr_photos", "psnr_cloud", "psnr_cloud_vs_photos",
                                       "silhouette_iou"], markdown=True), "",
        "| measure | measured | floor (issue 32) |", "|---|---|---|",
        f"| PSNR mesh vs photos | {result['mean']['psnr_photos']:.2f} dB | ≥ {FLOORS['psnr_photos']} dB |",
        f"| PSNR mesh vs the cloud's render | {result['mean']['psnr_cloud']:.2f} dB | ≥ {FLOORS['psnr_cloud']} dB |",
        f"| silhouette IoU | {result['mean']['silhouette_iou']:.4f} | ≥ {FLOORS['silhouette_iou']} |",
        f"| time, cloud to textured mesh | {m['seconds']:.1f} s | ≤ {FLOORS['seconds']:.0f} s |",
        f"| (the cloud itself vs photos) | {result['mean']['psnr_cloud_vs_photos']:.2f} dB | |", "",
        "Seconds per stage: " + ", ".join(f"{k} {v:.1f}" for k, v in m["stage_seconds"].items()) + ".", "",
        f"Command: `{result['command']}`.", ""]
    return "\n".join(lines)


def chart(result: dict, views: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
    for axis, (title, image) in zip(axes, views.items()):
        axis.imshow(np.clip(image, 0, 1))
        axis.set_title(title)
        axis.axis("off")
    fig.suptitle(f"lego_200 {result['views'][0]['view']}: mesh {result['mean']['psnr_photos']:.2f} dB vs photos, "
                 f"{result['mean']['psnr_cloud']:.2f} dB vs the cloud (means over the held-out views)")
    save_figure(fig, path)


def main() -> int:
    parser = bench_parser(__doc__, "a small mesh (64^3 voxels, 20k triangles, 512^2 texture)")
    parser.add_argument("--cloud", type=Path, help="a cloud trained on lego_200 (default: train one)")
    parser.add_argument("--train-minutes", type=float, default=10.0)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--resolution", type=int, help="voxels along the longest side (default MeshSettings')")
    parser.add_argument("--views", type=int, help="depth views (default MeshSettings')")
    parser.add_argument("--truncation", type=float, help="the TSDF's band in voxels (default MeshSettings')")
    args = parser.parse_args()
    out = output_folder(args)
    data = data_path("lego_200")
    work = REPO_ROOT / "out" / "bench_mesh"
    cloud_path = args.cloud or train(data, work / "lego", args.train_minutes)
    cloud = sr.load(cloud_path)
    settings = MeshSettings(resolution=64, triangles=20_000, texture=512) if args.quick else MeshSettings()
    settings = replace(settings, **{k: getattr(args, k) for k in ("resolution", "views", "truncation")
                                  if getattr(args, k)})
    load = cpu_load()

    stage_start = {}

    def progress(stage, fraction):
        stage_start.setdefault(stage, time.perf_counter())

    start = time.perf_counter()
    mesh = mesh_cloud(cloud, settings, "srgb", progress)
    end = time.perf_counter()
    seconds = end - start
    starts = list(stage_start.values()) + [end]  # a stage lasts until the next one begins
    stage_seconds = {stage: starts[i + 1] - starts[i] for i, stage in enumerate(stage_start)}
    work.mkdir(parents=True, exist_ok=True)
    save_mesh(mesh, work / "lego.obj")  # and lego.png, the texture the scene below reads
    scene = mesh_scene(mesh, work / "lego.png")

    rows, first = [], None
    for view in load_nerf_synthetic(data, "test"):
        cloud_rgb, alpha = cloud_view(cloud, view.camera, args.spp)
        mesh_rgb, coverage = mesh_view(scene, view.camera, args.spp)
        photo = view.image[..., :3]
        union = ((alpha > 0.5) | (coverage > 0.5)).sum()
        rows.append({"view": view.name, "psnr_photos": psnr(mesh_rgb, photo), "psnr_cloud": psnr(mesh_rgb, cloud_rgb),
                     "psnr_cloud_vs_photos": psnr(cloud_rgb, photo),
                     "silhouette_iou": float(((alpha > 0.5) & (coverage > 0.5)).sum() / max(union, 1))})
        if first is None:
            first = {"photo": photo, "cloud": cloud_rgb, "mesh (texture)": mesh_rgb}
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "view"}
    evaluation = cloud_path.parent / "eval.json"  # what the trainer recorded beside the cloud
    trained = json.loads(evaluation.read_text()) if evaluation.exists() else None
    result = {
        "cloud": str(cloud_path), "gaussians": len(cloud),
        "cloud_note": f"{trained['train_seconds'] / 60:.0f} minutes of training, {trained['psnr']:.2f} dB held out"
        if trained else "trained elsewhere",
        "settings": settings.__dict__,
        "mesh": {"triangles": len(mesh.faces), "vertices": len(mesh.vertices), "texture": mesh.texture.shape[0],
                 "voxel": mesh.voxel, "seconds": seconds, "stage_seconds": stage_seconds},
        "spp": args.spp, "views": rows, "mean": mean, "floors": FLOORS, "load": load, "machine": machine_info(),
        "command": "python bench/bench_mesh.py " + " ".join(sys.argv[1:]),
    }
    print(format_table(rows, ["view", "psnr_photos", "psnr_cloud", "psnr_cloud_vs_photos", "silhouette_iou"]))
    print(f"mean: {mean}; mesh {seconds:.1f} s {stage_seconds}")
    write_json(out / "bench_mesh.json", result)
    (out / "bench_mesh.md").write_text(markdown(result))
    chart(result, first, out / "bench_mesh.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
