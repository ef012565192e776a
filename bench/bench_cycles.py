"""Splatray against the peer users have: Blender 5.3's Cycles rendering its native Gaussian splats (issue 17).

Runs under .venv-py313 (Blender 5.3.1 as the bpy module, the engine built in; `make bench-cycles`), on the CPU,
both renderers on THREADS threads. Two parts:

Splats alone (seal, donut, guitar; SIZE x SIZE pixels). Each file is imported by Blender's own PLY importer (a
GAUSSIAN_SPLAT point cloud; the seal's .splat is first written as a 3DGS PLY by the engine) and rendered by
Cycles at LADDER_SPP samples per pixel. Splatray renders the same PLY with its defaults (`splatray.render`,
method kbuffer, one ray through each pixel centre). Both are scored in display space against the exact composite
of the trained colours as a viewer shows it: the engine's `exact` method (every Gaussian on the ray sorted by its
peak and composited; tests/native/test_render*.py hold it to tests/native/reference.py, float64), over black.
- 3DGS colours are display-referred: the composite of the SH colours is the displayed image. So Splatray's
  displayed image of a splat-only view is its `rgba` itself, and the reference is `exact`'s `rgba`.
- Blender 5.3 decodes each splat's colour from sRGB, renders linear and the Standard view transform encodes the
  result to sRGB: Cycles' displayed image is its linear render through the sRGB encoding (`to_display`, checked
  here against Blender's own Standard view on a ramp, `display_transform_check`).
- Cycles' pixel filter is a box 0.01 pixels wide, so that its samples converge to the pixel-centre composite the
  reference and Splatray compute (its default, Blackman-Harris 1.5 px, would blur and be scored for the blur);
  no adaptive sampling, no denoising. Seconds are the render call alone on each side (Cycles: scene sync, BVH and
  sampling; Splatray: BVH and render), after the import.

The mixed scene (the demo: demo_files/build_demo.py, the seal as native splats, a mirror, a glass sphere, a sun
and an area light; MIXED_PERCENT of 800x450). Each engine renders it at MIXED_SPP and is scored against its own
converged render (MIXED_CONVERGED_SPP) in display space: at equal samples, and at equal wall time (against the
best PSNR the other engine reached within that time).

Floors (issue 17): on splats alone Splatray's default render is faster than Cycles at 1 spp and at least 30 dB
more accurate than Cycles at 64 spp; on the mixed scene, at equal wall time, Splatray's error is the lower.

Writes docs/bench_cycles.{md,json,png} and the pictures docs/bench_cycles_<scene>.png. About 20 minutes on two
shared cores; --quick is a smoke run (small images, few samples) into out/bench_quick/.

Usage: nice -n 10 .venv-py313/bin/python bench/bench_cycles.py [--quick] [--out DIR]
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "native"))

import bpy  # noqa: E402  (the peer is Blender's own renderer)

import splatray as sr  # noqa: E402
from common import (REPO_ROOT, bench_arguments, cpu_load, data_path, display_srgb, format_table,  # noqa: E402
                    machine_info, new_figure, save_figure, timed, warn_if_busy, write_json)
from peers import cycles_splats  # noqa: E402
from scene_fixtures import SceneSpec  # noqa: E402

THREADS = 2
SIZE = 128
LADDER_SPP = (1, 4, 16, 64)
SPLATRAY_RUNS = 3  # Splatray's seconds are the median of these (its renders take about a second)
SCENES = {"seal": "splats/seal.splat", "donut": "splats/donut.ply", "guitar": "splats/guitar.decoded.ply"}
# Views of each cloud in its file's axes (3DGS: y down): Camera.framing's direction and field of view.
VIEW = {"view_direction": (0.0, 0.35, 1.0), "up": (0.0, -1.0, 0.0), "fov_x_deg": 40.0}
PIXEL_CENTRES = {"pixel_filter": "BOX", "filter_width": 0.01}  # Cycles' narrowest filter
MIXED_PERCENT = 10
MIXED_SPP = (1, 4, 16, 64)
MIXED_CONVERGED_SPP = 256
FLOOR_ACCURACY_DB = 30.0
QUICK = {"size": 64, "ladder": (1, 4), "mixed_percent": 8, "mixed_spp": (1, 4), "mixed_converged": 16}


@dataclass
class Plan:
    size: int
    ladder: tuple
    mixed_percent: int
    mixed_spp: tuple
    mixed_converged: int


# --- display space ----------------------------------------------------------------------------------------

def to_display(linear_rgb: np.ndarray) -> np.ndarray:
    """Blender's Standard view transform on an sRGB display: the sRGB encoding of the clipped linear value."""
    return display_srgb(linear_rgb)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(1.0 / mse)


def display_transform_check() -> float:
    """Largest difference, in 8-bit steps, between `to_display` and Blender's Standard view writing a linear
    ramp to an 8-bit PNG (1 or less: the same transform, up to rounding)."""
    import OpenImageIO as oiio

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.view_settings.view_transform, scene.view_settings.look = "Standard", "None"
    ramp = np.linspace(0.0, 1.0, 256, dtype=np.float32)
    image = bpy.data.images.new("ramp", 256, 1, float_buffer=True)
    image.pixels.foreach_set(np.column_stack([ramp, ramp, ramp, np.ones_like(ramp)]).reshape(-1))
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_depth = "8"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ramp.png"
        image.save_render(str(path), scene=scene)
        shown = np.asarray(oiio.ImageBuf(str(path)).get_pixels(oiio.UINT8), np.float64).reshape(-1, 4)[:, 0]
    return float(np.max(np.abs(shown - np.round(255 * to_display(ramp)))))


# --- splats alone -----------------------------------------------------------------------------------------

def scene_ply(name: str, folder: Path) -> Path:
    """The scene as a 3DGS PLY Blender's importer reads (the seal's .splat written by the engine's writer)."""
    source = data_path(SCENES[name])
    if source.suffix == ".ply":
        return source
    ply = folder / f"{name}.ply"
    sr.save(sr.load(source), ply)
    return ply


def splats_alone(name: str, plan: Plan, folder: Path) -> tuple[list[dict], dict]:
    ply = scene_ply(name, folder)
    cloud = sr.load(ply)
    camera = sr.Camera.framing(cloud.means, plan.size, plan.size, **VIEW)
    exact = to_display(sr.render(cloud, camera, method="exact").rgba[..., :3])
    pictures = {"exact": exact}
    rows = []

    seconds = []
    for _ in range(SPLATRAY_RUNS):
        image, elapsed = timed(sr.render, cloud, camera)
        seconds.append(elapsed)
    shown = to_display(image.rgba[..., :3])
    pictures["Splatray"] = shown
    rows.append({"scene": name, "renderer": "Splatray kbuffer (defaults)", "spp": 1,
                 "seconds": float(np.median(seconds)), "psnr_db": psnr(shown, exact)})

    spec = SceneSpec(camera=camera)
    for spp in plan.ladder:
        stats: dict = {}
        linear = cycles_splats.render_cycles(spec, native_ply=ply, threads=THREADS, stats=stats, samples=spp,
                                             **PIXEL_CENTRES)
        shown = to_display(linear[..., :3])
        pictures[f"Cycles {spp} spp"] = shown
        rows.append({"scene": name, "renderer": "Cycles (native splats)", "spp": spp, "seconds": stats["seconds"],
                     "sync_seconds": stats["sync_seconds"], "psnr_db": psnr(shown, exact)})
        print(f"  {name}: Cycles {spp} spp {stats['seconds']:.1f} s, {rows[-1]['psnr_db']:.2f} dB", flush=True)
    return rows, {"gaussians": len(cloud), "camera": camera.matrix.tolist(), "pictures": pictures}


def splats_alone_floors(rows: list[dict], top_spp: int) -> list[dict]:
    floors = []
    for name in SCENES:
        own = [r for r in rows if r["scene"] == name]
        splatray = next(r for r in own if r["renderer"].startswith("Splatray"))
        cycles = {r["spp"]: r for r in own if r["renderer"].startswith("Cycles")}
        floors.append({"scene": name, "floor": "Splatray faster than Cycles at 1 spp",
                       "splatray": splatray["seconds"], "cycles": cycles[1]["seconds"],
                       "met": splatray["seconds"] < cycles[1]["seconds"]})
        margin = splatray["psnr_db"] - cycles[top_spp]["psnr_db"]
        floors.append({"scene": name, "floor": f"Splatray >= {FLOOR_ACCURACY_DB:g} dB above Cycles at {top_spp} spp",
                       "splatray": splatray["psnr_db"], "cycles": cycles[top_spp]["psnr_db"],
                       "margin_db": margin, "met": margin >= FLOOR_ACCURACY_DB})
    return floors


# --- the mixed scene --------------------------------------------------------------------------------------

def build_mixed_scene(folder: Path) -> Path:
    """The demo scene with the seal as native splats (Blender's PLY importer when Splatray's own importer does
    not make them, placed by the same RDF-to-Blender matrix), saved once as a .blend both engines render."""
    sys.path.insert(0, str(REPO_ROOT / "demo_files"))
    import build_demo
    from splatray.transform import RDF_TO_BLENDER

    blend = folder / "mixed.blend"
    build_demo.build(str(scene_ply("seal", folder)), str(blend))
    seal = bpy.data.objects["Seal"]
    if not (seal.type == "POINTCLOUD" and seal.data.type == "GAUSSIAN_SPLAT"):
        bpy.data.objects.remove(seal)
        cycles_splats.add_native_splats(bpy, folder / "seal.ply", RDF_TO_BLENDER).name = "Seal"
        bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend


def render_mixed(blend: Path, engine: str, spp: int, percent: int) -> tuple[np.ndarray, float]:
    """Display RGB of `blend` rendered by `engine` at `spp`, and the render call's seconds."""
    import OpenImageIO as oiio

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.render.engine = engine
    scene.render.threads_mode, scene.render.threads = "FIXED", THREADS
    scene.render.resolution_percentage = percent
    if engine == "CYCLES":
        c = scene.cycles
        c.device, c.samples, c.use_adaptive_sampling, c.use_denoising, c.seed = "CPU", spp, False, False, 0
    else:  # the same terms: no denoising (Splatray's other defaults are Cycles' own, e.g. the indirect clamp)
        scene.splatray.samples, scene.splatray.use_denoising = spp, False
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.color_depth = "OPEN_EXR", "RGB", "32"
    with tempfile.TemporaryDirectory() as tmp:
        scene.render.filepath = str(Path(tmp) / "frame.exr")
        _, seconds = timed(bpy.ops.render.render, write_still=True)
        image = oiio.ImageBuf(scene.render.filepath)
        linear = np.asarray(image.get_pixels(oiio.FLOAT), np.float32).reshape(image.spec().height,
                                                                                 image.spec().width, -1)
    return to_display(linear[..., :3]), seconds


def splatray_renders_native_splats() -> bool:
    """Whether the add-on takes GAUSSIAN_SPLAT point clouds (issue 17 item 2: gaussian_object's own test)."""
    from splatray.blender import find_addon, load_addon
    objects = sys.modules.get(load_addon(find_addon()).__name__ + ".addon.gaussian_object")
    return objects is not None and getattr(objects, "native_splats_supported", lambda: False)()


def mixed_scene(plan: Plan, folder: Path) -> tuple[list[dict], dict]:
    blend = build_mixed_scene(folder)
    engines = {"CYCLES": "Cycles (native splats)"}
    if splatray_renders_native_splats():
        engines["SPLATRAY"] = "Splatray"
    else:
        print("  the add-on does not render native splats yet (branch blender): the mixed scene is Cycles only")
    rows, pictures = [], {}
    for engine, label in engines.items():
        converged, converged_seconds = render_mixed(blend, engine, plan.mixed_converged, plan.mixed_percent)
        pictures[f"{label} {plan.mixed_converged} spp"] = converged
        print(f"  mixed: {label} converged ({plan.mixed_converged} spp) {converged_seconds:.1f} s", flush=True)
        for spp in plan.mixed_spp:
            shown, seconds = render_mixed(blend, engine, spp, plan.mixed_percent)
            pictures[f"{label} {spp} spp"] = shown
            rows.append({"scene": "mixed", "renderer": label, "spp": spp, "seconds": seconds,
                         "psnr_db": psnr(shown, converged), "converged_spp": plan.mixed_converged,
                         "converged_seconds": converged_seconds})
            print(f"  mixed: {label} {spp} spp {seconds:.1f} s, {rows[-1]['psnr_db']:.2f} dB", flush=True)
    return rows, {"pictures": pictures, "engines": list(engines.values())}


def at_equal_time(rows: list[dict], seconds: float) -> float | None:
    """The best PSNR an engine's ladder reached within `seconds` (more samples only lower the error, so it does
    at least as well at equal wall time); None if none of its renders was that fast."""
    within = [r["psnr_db"] for r in rows if r["seconds"] <= seconds]
    return max(within) if within else None


def mixed_floors(rows: list[dict]) -> list[dict]:
    cycles = [r for r in rows if r["renderer"].startswith("Cycles")]
    splatray = [r for r in rows if r["renderer"] == "Splatray"]
    floors = []
    for row in splatray:
        other = at_equal_time(cycles, row["seconds"])
        floors.append({"scene": "mixed", "floor": f"equal wall time ({row['seconds']:.1f} s): Splatray's error lower",
                       "splatray": row["psnr_db"], "cycles": other,
                       "met": None if other is None else row["psnr_db"] > other})
    for row in cycles:
        other = at_equal_time(splatray, row["seconds"]) if splatray else None
        floors.append({"scene": "mixed", "floor": f"equal wall time ({row['seconds']:.1f} s): Splatray's error lower",
                       "splatray": other, "cycles": row["psnr_db"],
                       "met": None if other is None else other > row["psnr_db"]})
    return floors


# --- report -----------------------------------------------------------------------------------------------

def chart(rows: list[dict], path: Path) -> None:
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig = new_figure((4.2 * len(scenes), 3.6))
    for i, name in enumerate(scenes):
        ax = fig.add_subplot(1, len(scenes), i + 1)
        for renderer in dict.fromkeys(r["renderer"] for r in rows if r["scene"] == name):
            own = sorted((r for r in rows if r["scene"] == name and r["renderer"] == renderer),
                         key=lambda r: r["seconds"])
            colour = "tab:blue" if renderer.startswith("Splatray") else "tab:orange"
            for r in own:
                if not math.isfinite(r["psnr_db"]):  # identical to the reference: no point to plot
                    ax.axvline(r["seconds"], color=colour, linestyle="--",
                               label=f"{renderer}: {r['seconds']:.2f} s, identical to exact")
            finite = [r for r in own if math.isfinite(r["psnr_db"])]
            if finite:
                ax.plot([r["seconds"] for r in finite], [r["psnr_db"] for r in finite], "o-", color=colour,
                        label=renderer)
            for r in finite:
                ax.annotate(f"{r['spp']}", (r["seconds"], r["psnr_db"]), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel("seconds (render call, 2 threads)")
        ax.set_ylabel("PSNR, dB (display)" + (" vs own converged" if name == "mixed" else " vs exact"))
        ax.set_title(name, fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(fig, path)


def side_by_side(pictures: dict, title: str, path: Path) -> None:
    fig = new_figure((2.6 * len(pictures), 3.0))
    for i, (label, rgb) in enumerate(pictures.items()):
        ax = fig.add_subplot(1, len(pictures), i + 1)
        ax.imshow(np.clip(rgb, 0, 1), interpolation="nearest")  # already display-encoded
        ax.set_title(label, fontsize=8)
        ax.set_axis_off()
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def markdown(result: dict, columns: list[str], floor_columns: list[str]) -> str:
    plan = result["plan"]
    lines = [
        "# Splatray against Blender 5.3's Cycles (native Gaussian splats)",
        "",
        f"Written by `bench/bench_cycles.py` on {result['machine']['date']} ({result['machine']['cpu']}, "
        f"{THREADS} threads each, Blender {result['blender']}). Rerun: `make bench-cycles` "
        f"(`nice -n 10 .venv-py313/bin/python bench/bench_cycles.py`, {result['total_minutes']:.0f} minutes here).",
        "",
        "![seconds against PSNR](bench_cycles.png)",
        "",
        f"Splats alone: {plan['size']}x{plan['size']} pixels; Cycles at {', '.join(map(str, plan['ladder']))} spp "
        "(CPU, box filter 0.01 px so that it converges to the pixel-centre composite, no adaptive sampling, no "
        "denoising) on the files imported by Blender's own PLY importer; Splatray's defaults (kbuffer, one ray per "
        "pixel centre). Both scored in display space against the engine's `exact` method (every Gaussian sorted by "
        "its peak; held to the float64 tests/native/reference.py by the tests), the composite of the trained "
        "colours, which is what a viewer displays: Splatray's displayed image is its composite, Cycles' is its "
        "linear render (colours decoded from sRGB) through the Standard view (the sRGB encoding; checked against "
        f"Blender's own view transform: {result['display_transform_check_8bit']:g} 8-bit steps at most). Seconds: "
        "the render call (Cycles: sync, BVH and sampling; Splatray: BVH and render; Splatray's the median of "
        f"{SPLATRAY_RUNS}).",
        "",
        f"Mixed scene: the demo (demo_files/build_demo.py) with the seal as native splats, at {plan['mixed_percent']}% "
        f"of 800x450; each engine at {', '.join(map(str, plan['mixed_spp']))} spp against its own "
        f"{plan['mixed_converged']}-spp render (display space), each engine's defaults otherwise (Cycles: no "
        "adaptive sampling, no denoising). At equal wall time, each rung is compared with the best PSNR the other "
        "engine reached within that time. Engines measured: " + ", ".join(result["mixed_engines"]) + ".",
        "",
        format_table(result["rows"], columns, markdown=True),
        "",
        "## Floors",
        "",
        format_table(result["floors"], floor_columns, markdown=True),
        "",
    ]
    for name in result["pictures"]:
        lines += [f"![{name}](bench_cycles_{name}.png)", ""]
    if "SPLATRAY" not in " ".join(result["mixed_engines"]).upper():
        lines += ["The add-on does not yet render native splats (issue 17 item 2, branch `blender`), so the mixed "
                  "scene's Splatray side and its floor are not measured in this run.", ""]
    return "\n".join(lines)


def main() -> None:
    quick, out = bench_arguments(__doc__, "small images and few samples: a smoke run")
    plan = Plan(**QUICK) if quick else Plan(SIZE, LADDER_SPP, MIXED_PERCENT, MIXED_SPP, MIXED_CONVERGED_SPP)
    load = cpu_load()
    warn_if_busy(load, THREADS)
    start = time.perf_counter()
    result = {"machine": machine_info(("splatray", "numpy", "bpy")), "load_before": load,
              "blender": bpy.app.version_string, "plan": plan.__dict__, "threads": THREADS,
              "display_transform_check_8bit": display_transform_check()}
    rows, pictures, scenes = [], {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name in SCENES:
            own, info = splats_alone(name, plan, folder)
            rows += own
            pictures[name] = info.pop("pictures")
            scenes[name] = info
        floors = splats_alone_floors(rows, plan.ladder[-1])
        mixed_rows, mixed_info = mixed_scene(plan, folder)
    rows += mixed_rows
    pictures["mixed"] = mixed_info["pictures"]
    floors += mixed_floors(mixed_rows)
    result.update(rows=rows, floors=floors, scenes=scenes, mixed_engines=mixed_info["engines"],
                  pictures=list(pictures), total_minutes=(time.perf_counter() - start) / 60, load_after=cpu_load())

    columns = ["scene", "renderer", "spp", "seconds", "psnr_db"]
    floor_columns = ["scene", "floor", "splatray", "cycles", "met"]
    print(format_table(rows, columns))
    print(format_table(floors, floor_columns))
    out.mkdir(parents=True, exist_ok=True)
    chart(rows, out / "bench_cycles.png")
    for name, images in pictures.items():
        side_by_side(images, f"{name}: display space", out / f"bench_cycles_{name}.png")
    write_json(out / "bench_cycles.json", result)
    (out / "bench_cycles.md").write_text(markdown(result, columns, floor_columns))
    print(f"wrote {out / 'bench_cycles.md'}")


if __name__ == "__main__":
    main()
