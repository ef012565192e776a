"""Fireflies and the denoiser on the demo frame (demo_files/build_demo.py: the seal, a floor, a mirror, a glass
sphere, a sun and an area light), against a converged reference.

Renders a window of the demo frame at the demo's own 800x450, through Blender's border render: the glass sphere,
its shadow and caustic, the floor and the seal's plinth (a 1,024-spp reference of the whole frame would take
hours on two cores; a smaller frame of the same view would give the denoiser fewer pixels per feature than a
user's render has):
  reference   1,024 spp, Splatray's defaults (Cycles': sample_clamp_indirect 10, blur_glossy 1, caustics on, MIS
              for every light of some size), another seed than the 16-spp renders
  before      16 spp without the firefly remedies (sample_clamp_indirect 0, blur_glossy 0)
  after       16 spp, the defaults
  denoised    `after` through OpenImageDenoise (albedo and normal guides, Cycles' Accurate prefilter)
and a splat-only view of the seal at 16 spp, denoised and not. PSNR is taken on the displayed image (sRGB, 0..1),
and the errors the remedies remove are shown as the fraction of pixels more than 0.25 off the reference ("speckles").
Floors (issue 18): denoised at least 8 dB closer to the reference than `after`; the splat-only view denoised at least
45 dB from itself not denoised.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time

import numpy as np

from common import (REPO_ROOT, bench_arguments, display_srgb, format_table, machine_info, new_figure, save_figure,
                    show_image, write_json)

import splatray as sr
from splatray.denoise import denoise
from splatray.metrics import psnr

DENOISE_FLOOR_DB = 8.0
SPLAT_ONLY_FLOOR_DB = 45.0
SPECKLE = 0.25  # displayed-value error that reads as a speckle
NO_REMEDIES = dict(sample_clamp_indirect=0.0, blur_glossy=0.0)


FRAME = (800, 450)  # the demo's resolution (demo_files/build_demo.py)
# The window, in pixels of FRAME: x0, x1, y0, y1 with y from the bottom, as Blender's border.
WINDOW = (340, 580, 50, 185)  # 240x135: the sphere, its shadow, the floor, the seal's plinth
QUICK_WINDOW = (432, 496, 90, 126)  # 64x36


def demo_scene(width: int, height: int, window: tuple[int, int, int, int]):
    """(scene, camera, settings) of the demo .blend at width x height, its `window` alone (Blender's border),
    synced through the add-on."""
    import importlib

    import bpy
    from splatray.blender import find_addon, load_addon

    blend = tempfile.mkdtemp(prefix="bench_denoise_") + "/demo.blend"
    subprocess.run([sys.executable, str(REPO_ROOT / "demo_files" / "build_demo.py"),
                    str(REPO_ROOT / "demo_files" / "seal.splat"), blend], check=True, capture_output=True)
    addon = load_addon(find_addon())
    if not hasattr(bpy.types.Scene, "splatray"):
        addon.register()
    bpy.ops.wm.open_mainfile(filepath=blend)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    scene.render.use_border = True
    x0, x1, y0, y1 = window  # half a pixel in, so that Blender's rounding down lands on these pixels
    (scene.render.border_min_x, scene.render.border_max_x, scene.render.border_min_y,
     scene.render.border_max_y) = ((x0 + 0.5) / width, (x1 + 0.5) / width, (y0 + 0.5) / height, (y1 + 0.5) / height)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    sync = importlib.import_module(f"{addon.__name__}.addon.sync")
    synced = sync.SceneSync().sync(depsgraph)
    camera = sync.sync_camera(scene.camera.evaluated_get(depsgraph), scene.render, sync.frame_window(scene.render))
    settings = scene.splatray.engine_settings(film_transparent=scene.render.film_transparent)
    return synced.scene, camera, settings


def shown(rgba: np.ndarray) -> np.ndarray:
    return display_srgb(rgba[..., :3])


def main() -> int:
    quick, out = bench_arguments(__doc__, "64x36, a 128-spp reference: a smoke run")
    window, reference_spp = (QUICK_WINDOW, 128) if quick else (WINDOW, 1024)
    scene, camera, settings = demo_scene(*FRAME, window)
    width, height = camera.width, camera.height
    settings.pop("spp")

    def render(spp, **overrides):
        start = time.perf_counter()
        image = sr.render(scene, camera, spp=spp, **{**settings, **overrides})
        return image, time.perf_counter() - start

    # Another seed: the reference's first samples are not the 16-spp renders' own.
    reference, reference_seconds = render(reference_spp, seed=settings.get("seed", 0) + 1)
    before, before_seconds = render(16, **NO_REMEDIES)
    after, after_seconds = render(16)
    start = time.perf_counter()
    denoised = denoise(after)
    denoise_seconds = time.perf_counter() - start
    target = shown(reference.rgba)

    rows = []
    for name, rgba, seconds in (("before (no remedies)", before.rgba, before_seconds),
                                ("after (Cycles' remedies)", after.rgba, after_seconds),
                                ("after, denoised", denoised, after_seconds + denoise_seconds)):
        image = shown(rgba)
        rows.append({"image": name, "spp": 16, "psnr_db": psnr(image, target),
                     "speckles": float((np.abs(image - target).max(-1) > SPECKLE).mean()), "seconds": seconds})
    gain = rows[2]["psnr_db"] - rows[1]["psnr_db"]

    # The splat-only view: the seal alone, 16 samples per pixel.
    cloud = sr.load(REPO_ROOT / "demo_files" / "seal.splat")
    splat_view = sr.render(cloud, sr.Camera.framing(cloud.means, 160, 120, 50.0, up=(0, -1, 0)), spp=16)
    splat_db = psnr(denoise(splat_view), splat_view.rgba)

    columns = ["image", "spp", "psnr_db", "speckles", "seconds"]
    table = format_table(rows, columns)
    print(f"demo frame {FRAME[0]}x{FRAME[1]}, a {width}x{height} window, against {reference_spp} spp "
          f"({reference_seconds:.0f} s):\n{table}")
    print(f"denoised vs noisy: {gain:+.2f} dB (floor +{DENOISE_FLOOR_DB}); splat-only view denoised vs not: "
          f"{splat_db:.1f} dB (floor {SPLAT_ONLY_FLOOR_DB})")
    results = {"machine": machine_info(("splatray", "numpy", "pyoidn")), "frame": FRAME, "window": window,
               "width": width, "height": height,
               "reference_spp": reference_spp, "reference_seconds": reference_seconds, "rows": rows,
               "denoise_gain_db": gain, "splat_only_db": splat_db,
               "floors": {"denoise_gain_db": DENOISE_FLOOR_DB, "splat_only_db": SPLAT_ONLY_FLOOR_DB},
               "floors_met": bool(gain >= DENOISE_FLOOR_DB and splat_db >= SPLAT_ONLY_FLOOR_DB)}
    write_json(out / "bench_denoise.json", results)
    (out / "bench_denoise.md").write_text(
        f"# Fireflies and the denoiser (bench/bench_denoise.py)\n\nThe demo frame at {FRAME[0]}x{FRAME[1]}, its "
        f"{width}x{height} window around the glass sphere (pixels x {window[0]}..{window[1]}, y {window[2]}.."
        f"{window[3]} from the bottom), 16 spp, against {reference_spp} spp with the defaults ({reference_seconds:.0f} s). PSNR of the displayed image "
        f"(sRGB); speckles: pixels more than {SPECKLE} off.\n\n{format_table(rows, columns, markdown=True)}\n\n"
        f"Denoised vs noisy: {gain:+.2f} dB (floor +{DENOISE_FLOOR_DB}). Splat-only view (the seal, 160x120, "
        f"16 spp) denoised vs not: {splat_db:.1f} dB (floor {SPLAT_ONLY_FLOOR_DB}).\n\n"
        f"![before, after, denoised, reference](bench_denoise.png)\n")
    fig = new_figure((12, 2.4))
    for i, (title, rgba) in enumerate((("before: no remedies", before.rgba), ("after: Cycles' remedies", after.rgba),
                                       ("after, denoised", denoised), (f"reference, {reference_spp} spp",
                                                                       reference.rgba))):
        show_image(fig.add_subplot(1, 4, i + 1), rgba[..., :3], title)
    save_figure(fig, out / "bench_denoise.png")
    return 0 if results["floors_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
