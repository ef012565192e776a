"""The Blender add-on's overheads: importing and syncing 1 M Gaussians, and the demo scene through Blender vs the
engine.

    .venv/bin/python bench/bench_blender.py            # 1 M Gaussians (SH degree 3), demo scene at 25 % (200x112)
    .venv/bin/python bench/bench_blender.py --quick    # 100 k Gaussians, demo at 12 %, into out/bench_quick/

Measured with Blender as the bpy module and the add-on loaded from this checkout:
  import   bpy.ops.splatray.import_splats of a 3DGS PLY (engine load + axis conversion + mesh attributes)
  display  the viewport's display modifier (a coloured tetrahedron per shown Gaussian) evaluated once
  sync     depsgraph -> splatray.Scene: cold (attributes read from the mesh, sanitized, built into the engine's
           Gaussian set) and after moving the object (the cached set placed again with the new matrix)
  viewport the viewport's update after moving the seal of the demo scene, until the first pixel (sync, BVH, a
           1x1 render): the scene of the last update kept and its instance moved (only the BVH's top level is
           rebuilt) against a new scene built (the code before; every BVH rebuilt); the ratio is old / new.
  render   F12 of demo_files/build_demo.py's scene through the SPLATRAY engine (sync, render, passes delivered,
           EXR written) against sr.render of the same synced scene and camera; the ratio is Blender's overhead.
Wall seconds, and CPU seconds beside them (on a shared machine the wall clock also measures the neighbours): the
process's, and for the syncs (single-threaded) this thread's. Writes bench_blender.json and bench_blender.md into docs/ (or --out).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import common
import splatray as sr

NAME = "bench_blender"
REPEATS = 3


def load_addon():
    import bpy  # noqa: F401 - Blender first
    name = "splatray_addon"
    if name not in sys.modules:
        root = common.REPO_ROOT
        spec = importlib.util.spec_from_file_location(name, root / "__init__.py",
                                                      submodule_search_locations=[str(root)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        module.register()
    return sys.modules[f"{name}.addon"]


def synthetic_ply(path: Path, n: int) -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    cloud = sr.GaussianCloud(rng.normal(size=(n, 3)), np.exp(rng.normal(-4, 0.5, (n, 3))),
                             q / np.linalg.norm(q, axis=1, keepdims=True), rng.uniform(0.05, 1, n),
                             rng.normal(0, 0.3, (n, 16, 3)))
    sr.save(cloud, path)


def timed_cpu(fn, *args, clock=time.process_time, **kwargs) -> tuple[object, float, float]:
    """(result, wall seconds, CPU seconds of `clock`: this process's, or time.thread_time for work done on this
    thread alone, which leaves out worker threads that spin idle after Blender's own parallel work)."""
    start, cpu = time.perf_counter(), clock()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - start, clock() - cpu


def row(step: str, gaussians: int, samples: list[tuple[float, float]]) -> dict:
    return {"step": step, "gaussians": gaussians, "seconds": common.median([s[0] for s in samples]),
            "cpu_seconds": common.median([s[1] for s in samples])}


def bench_import_and_sync(addon, n: int, workdir: Path) -> list[dict]:
    import bpy
    path = workdir / "gaussians.ply"
    synthetic_ply(path, n)
    rows = []
    _, load_s, load_cpu = timed_cpu(sr.load, path)
    imports, displays = [], []
    for _ in range(REPEATS):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon.sync.CLOUDS.clear()
        _, seconds, cpu = timed_cpu(bpy.ops.splatray.import_splats, filepath=str(path))
        imports.append((seconds, cpu))
        obj = bpy.context.active_object
        obj.data.update()  # tags the geometry: the next evaluation runs the display modifier again, on its own
        _, seconds, cpu = timed_cpu(bpy.context.evaluated_depsgraph_get)
        displays.append((seconds, cpu))
    rows.append(row("import (operator)", n, imports))
    rows.append(row("  of which sr.load", n, [(load_s, load_cpu)]))
    shown = int(min(1.0, addon.gaussian_object.DISPLAY_MAX_POINTS / n) * n)
    rows.append(row(f"display modifier evaluated ({shown:,} shown)", n, displays))
    obj = bpy.context.active_object
    cold, warm = [], []
    for _ in range(REPEATS):
        addon.sync.CLOUDS.clear()
        depsgraph = bpy.context.evaluated_depsgraph_get()
        _, seconds, cpu = timed_cpu(addon.sync.SceneSync().sync, depsgraph, clock=time.thread_time)
        cold.append((seconds, cpu))
        obj.location.x += 0.1
        depsgraph = bpy.context.evaluated_depsgraph_get()
        _, seconds, cpu = timed_cpu(addon.sync.SceneSync().sync, depsgraph, clock=time.thread_time)
        warm.append((seconds, cpu))
    rows.append(row("sync, cold (read the mesh, build the set)", n, cold))
    rows.append(row("sync, object moved (cached)", n, warm))
    return rows


def build_demo(workdir: Path) -> Path:
    out = workdir / "demo.blend"
    subprocess.run([sys.executable, str(common.REPO_ROOT / "demo_files" / "build_demo.py"),
                    str(common.data_path("splats/seal.splat")), str(out)], cwd=common.REPO_ROOT, check=True,
                   env=dict(os.environ, SPLATRAY_ADDON=str(common.REPO_ROOT)), capture_output=True)
    return out


def bench_viewport_move(addon, demo: Path) -> list[dict]:
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(demo))
    scene = bpy.context.scene
    seal = next(o for o in scene.objects if addon.gaussian_object.is_gaussian_object(o))
    options = scene.splatray.engine_settings(preview=True, film_transparent=scene.render.film_transparent)
    pixel = sr.Camera(np.array(scene.camera.matrix_world, dtype=np.float64), 1, 1, fov_x_deg=40)

    def update(previous):
        """What ViewportRender.update and its first level do, until the first pixel: sync, then the BVH."""
        synced = addon.sync.SceneSync().sync(bpy.context.evaluated_depsgraph_get(), previous=previous)
        sr.render(synced.scene, pixel, **options)
        return synced

    kept = update(None)
    rebuilt, moved = [], []
    for step in range(REPEATS):  # interleaved, so that a busy neighbour inflates both alike
        seal.location.x += 0.05 if step % 2 == 0 else -0.05
        _, seconds, cpu = timed_cpu(update, None)
        rebuilt.append((seconds, cpu))
        kept, seconds, cpu = timed_cpu(update, kept)
        assert kept.moved, "the viewport's scene must be moved, not rebuilt, when only a matrix changed"
        moved.append((seconds, cpu))
    gaussians = kept.scene.gaussian_count
    old, new = row("viewport update after a move, scene rebuilt (before)", gaussians, rebuilt), \
        row("viewport update after a move, instance moved (after)", gaussians, moved)
    ratio = {"step": "viewport update ratio (before / after, wall)", "gaussians": gaussians,
             "seconds": old["seconds"] / new["seconds"], "cpu_seconds": old["cpu_seconds"] / new["cpu_seconds"]}
    return [old, new, ratio]


def bench_render(addon, percentage: int, demo: Path) -> list[dict]:
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(demo))
    scene = bpy.context.scene
    scene.render.resolution_percentage = percentage
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(demo.parent / "frame.exr")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    window = addon.sync.frame_window(scene.render)
    camera = addon.sync.sync_camera(scene.camera.evaluated_get(depsgraph), scene.render, window)
    options = scene.splatray.engine_settings(film_transparent=scene.render.film_transparent)
    options["seed"] = scene.splatray.seed
    blender, direct = [], []
    gaussians = 0
    for _ in range(REPEATS):  # interleaved, so that a busy neighbour inflates both alike
        _, seconds, cpu = timed_cpu(bpy.ops.render.render, write_still=True)
        blender.append((seconds, cpu))
        synced = addon.sync.SceneSync().sync(depsgraph)
        gaussians = synced.scene.gaussian_count
        _, seconds, cpu = timed_cpu(sr.render, synced.scene, camera, **options)
        direct.append((seconds, cpu))
    size = f"{window.width}x{window.height}, {options['spp']} spp"
    b, d = row(f"demo {size} through Blender (F12, EXR written)", gaussians, blender), \
        row(f"demo {size} with sr.render", gaussians, direct)
    ratio = {"step": "overhead ratio (Blender / engine, wall)", "gaussians": gaussians,
             "seconds": b["seconds"] / d["seconds"], "cpu_seconds": b["cpu_seconds"] / d["cpu_seconds"]}
    return [b, d, ratio]


def main() -> int:
    quick, out = common.bench_arguments(__doc__, "100 k Gaussians, demo at 12 %% into out/bench_quick")
    n, percentage = (100_000, 12) if quick else (1_000_000, 25)
    load = common.cpu_load()
    common.warn_if_busy(load, len(__import__("os").sched_getaffinity(0)))
    addon = load_addon()
    with tempfile.TemporaryDirectory() as tmp:
        demo = build_demo(Path(tmp))
        rows = bench_import_and_sync(addon, n, Path(tmp)) + bench_viewport_move(addon, demo) \
            + bench_render(addon, percentage, demo)
    columns = ["step", "gaussians", "seconds", "cpu_seconds"]
    print(common.format_table(rows, columns))
    info = common.machine_info(packages=("splatray", "numpy", "bpy"))
    common.write_json(out / f"{NAME}.json", {"machine": info, "load": load, "rows": rows})
    (out / f"{NAME}.md").write_text(
        "# Blender add-on overheads\n\nMedian of {} runs; measured by `bench/bench_blender.py` on {} ({} cores), "
        "load average {:.2f} at the start. Wall and CPU seconds of this process; the last row is a ratio, not "
        "seconds.\n\n{}\n".format(
            REPEATS, info["cpu"], info["cores_available"], load["load_average_1min"],
            common.format_table(rows, columns, markdown=True)))
    print(f"wrote {out / (NAME + '.json')} and {out / (NAME + '.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
