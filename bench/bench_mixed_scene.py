"""The mixed scene (the seal on a mesh floor, a mirror, a glass sphere, a sun, an area light) on 2 threads: splatray
beside Cycles, which renders the mesh part of it and, the way Blender splat add-ons do, the seal's splats.

    .venv/bin/python bench/bench_mixed_scene.py            # the full run (about ten minutes on a loaded machine)
    .venv/bin/python bench/bench_mixed_scene.py --quick    # a smoke run at small sizes, into out/bench_quick/

Two comparisons, each run interleaved (round i of every renderer before round i+1 of any):
- the mixed scene at 512x512, 16 spp: splatray's seconds and camera rays (paths) per second; Cycles (CPU, the same
  thread count and bounce limits, Russian roulette off on both sides) rendering the mesh-only part of the scene,
  and splatray rendering that mesh-only part too (like with like);
- the seal's splats alone through the same camera: Cycles rendering them as icospheres instanced by geometry
  nodes with an emission + transparent shader (bench/peers/cycles_splats.py) against splatray's `exact` (and its
  default `kbuffer`) at the same resolution and samples; accuracy is the PSNR of premultiplied RGB against
  splatray's `exact` at many samples per pixel. The icosphere scene costs Cycles about a hundred times splatray's
  time, so this part runs at a smaller resolution and fewer samples (see Plan).

Ratios are splatray / Cycles (below 1: splatray is faster). Writes bench_mixed_scene.json, .png and .md into docs/
(or --out).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import common

sys.path.insert(0, str(common.REPO_ROOT / "tests" / "native"))  # the scene description shared with the tests

import splatray as sr  # noqa: E402
from peers import cycles_splats  # noqa: E402
from scene_fixtures import MeshSpec, SceneSpec, build_scene, plane, quad, uv_sphere  # noqa: E402
from splatray.metrics import psnr  # noqa: E402
from splatray.transform import RDF_TO_BLENDER  # noqa: E402

NAME = "bench_mixed_scene"
SEAL = "splats/seal.splat"
THREADS = 2
# Cycles' defaults, which are splatray's too; Russian roulette off on both sides (the same paths, the same work).
BOUNCES = {"max_bounces": 12, "diffuse_bounces": 4, "glossy_bounces": 4, "transmission_bounces": 12,
           "transparent_bounces": 8}
SPLATRAY_NO_ROULETTE = {"russian_roulette_after": BOUNCES["max_bounces"]}
# demo_files/build_demo.py's camera: 30 mm lens on Blender's 36 mm sensor, here with a square image.
CAMERA = {"eye": (4.2, -4.6, 1.6), "target": (0.1, 0.1, 0.05), "up": (0.0, 0.0, 1.0),
          "fov_x_deg": math.degrees(2 * math.atan(18 / 30))}


@dataclass(frozen=True)
class Plan:
    size: int  # the mixed scene
    spp: int
    rounds: int  # interleaved rounds of the mixed-scene renderers
    splat_size: int  # the splats-only view
    splat_spp: int
    splat_rounds: int  # interleaved rounds of the splats-only renderers (each has one Cycles icosphere render)
    reference_spp: int  # splatray exact, the splats-only reference


FULL = Plan(size=512, spp=16, rounds=3, splat_size=256, splat_spp=4, splat_rounds=2, reference_spp=64)
QUICK = Plan(size=96, spp=4, rounds=1, splat_size=64, splat_spp=1, splat_rounds=1, reference_spp=8)


# --- the scene -------------------------------------------------------------------------------------------

def euler_xyz(degrees) -> np.ndarray:
    """Blender's XYZ Euler rotation (X first) as a 3x3 matrix."""
    x, y, z = (math.radians(a) for a in degrees)
    rx = np.array([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]])
    ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    rz = np.array([[math.cos(z), -math.sin(z), 0], [math.sin(z), math.cos(z), 0], [0, 0, 1]])
    return rz @ ry @ rx


def placement(location, rotation_deg) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = euler_xyz(rotation_deg), location
    return m


def camera(size: int) -> sr.Camera:
    c = CAMERA
    return sr.Camera.look_at(c["eye"], c["target"], c["up"], c["fov_x_deg"], size, size)


def mesh_spec(size: int) -> SceneSpec:
    """The mesh part of demo_files/build_demo.py's scene: floor, mirror, glass sphere, sun, area light, world."""
    floor = plane((0, 0, -0.45), 14)
    mirror = quad(placement((-2.0, 0.6, 0.45), (90, 0, -70)), 3.2, 1.8)
    glass = uv_sphere((1.9, -1.3, -0.05), 0.4, 64, 32)
    def mesh(parts, material, name):
        vertices, triangles, normals, uvs = parts
        return MeshSpec(vertices, triangles, material, normals, uvs, name=name)

    meshes = [mesh(floor, sr.Material(base_color=(0.55, 0.52, 0.48), roughness=0.8), "floor"),
              mesh(mirror, sr.Material(base_color=(0.95, 0.95, 0.95), metallic=1.0, roughness=0.0), "mirror"),
              mesh(glass, sr.Material(base_color=(1, 1, 1), transmission=1.0, roughness=0.0, ior=1.45), "glass")]
    lights = [sr.Light.sun(euler_xyz((40, 0, -35)) @ (0, 0, -1), strength=2.5, angle=math.radians(3)),
              sr.Light.area(placement((2.5, -3.0, 3.0), (45, 0, 40)), power=150.0, size=2.0)]
    return SceneSpec(camera(size), meshes, lights, sr.World(color=(0.35, 0.42, 0.55)))


def splatray_scene(spec: SceneSpec, seal: sr.GaussianCloud | None) -> sr.Scene:
    scene = build_scene(spec)
    if seal is not None:
        scene.add_cloud(seal, matrix=RDF_TO_BLENDER, name="seal")
    return scene


def splats_spec(size: int) -> SceneSpec:
    """The splats-only view: the same camera, nothing else, a black world (the film is transparent)."""
    return SceneSpec(camera(size), world=sr.World(color=(0.0, 0.0, 0.0)))


# --- measuring -------------------------------------------------------------------------------------------

def rgb(rgba: np.ndarray) -> np.ndarray:
    """Premultiplied RGB, i.e. the image over black (over the world's colour for an opaque render)."""
    return np.asarray(rgba)[..., :3]


def splatray_run(spec: SceneSpec, seal, spp: int, **settings) -> tuple[dict, np.ndarray]:
    """One splatray render from scratch: the scene built, the BVH built, the image rendered."""
    scene, construct = common.timed(splatray_scene, spec, seal)
    image, call = common.timed(sr.render, scene, spec.camera, spp=spp, threads=THREADS, **settings)
    stats = image.stats
    return {"render_seconds": stats["seconds"], "build_seconds": stats["build_seconds"],
            "call_seconds": construct + call, "rays": int(stats["rays"]), "composited": int(stats["composited"]),
            "rays_per_second": stats["rays"] / stats["seconds"]}, image.rgba


def cycles_run(spec: SceneSpec, spp: int, seal=None, **settings) -> tuple[dict, np.ndarray]:
    """One Cycles render from scratch through cycles_reference.render_cycles (with the seal as icospheres)."""
    stats: dict = {}
    rgba = cycles_splats.render_cycles(spec, cloud=seal, matrix=RDF_TO_BLENDER if seal is not None else None,
                                       threads=THREADS, samples=spp, stats=stats, **settings)
    if stats["sampling_seconds"] is None:  # no "Sample" status line seen: count the whole call as sampling
        stats.update(sync_seconds=0.0, sampling_seconds=stats["seconds"])
    return {"render_seconds": stats["sampling_seconds"], "sync_seconds": stats["sync_seconds"],
            "render_call_seconds": stats["seconds"], "build_seconds": stats["build_seconds"],
            "call_seconds": stats["build_seconds"] + stats["seconds"],
            "rays_per_second": spec.camera.width * spec.camera.height * spp / stats["sampling_seconds"],
            "instances": stats["instances"], "threads": stats["threads_seen_at_render"]}, rgba


def summarise(runs: list[dict]) -> dict:
    """Medians of every timed key over the runs, and the runs themselves."""
    keys = [k for k in runs[0] if isinstance(runs[0][k], float)]
    out = {f"{k}_median": common.median(r[k] for r in runs) for k in keys}
    out.update({k: v for k, v in runs[-1].items() if not isinstance(v, float)})
    out["runs"] = runs
    return out


def paired_ratio(ours: list[dict], theirs: list[dict], our_key: str, their_key: str) -> float:
    """Median over rounds of splatray / Cycles, each round's two renders run back to back."""
    return common.median(a[our_key] / b[their_key] for a, b in zip(ours, theirs))


MIXED_SETTINGS = dict(**BOUNCES, **SPLATRAY_NO_ROULETTE, transparent_background=False)


def baseline_job(argument: str) -> dict:
    """The mixed scene's splatray render at `size spp` (run by either engine: the baseline's job)."""
    size, spp = (int(x) for x in argument.split())
    return splatray_run(mesh_spec(size), sr.load(common.data_path(SEAL)), spp, **MIXED_SETTINGS)[0]


def run_mixed(seal, plan: Plan, baseline: common.Baseline | None = None) -> tuple[dict, dict]:
    """The mixed scene (splatray; and the baseline engine's, if given), its mesh-only part (splatray and Cycles),
    interleaved; returns results, images."""
    spec = mesh_spec(plan.size)
    settings = MIXED_SETTINGS
    runs = {"splatray mixed": [], "splatray mesh only": [], "Cycles mesh only": []}
    if baseline is not None:
        runs["baseline splatray mixed"] = []
    images, loads = {}, []
    for i in range(plan.rounds):
        loads.append(common.cpu_load())
        m, images["splatray mixed"] = splatray_run(spec, seal, plan.spp, **settings)
        runs["splatray mixed"].append(m)
        if baseline is not None:
            runs["baseline splatray mixed"].append(baseline.run("mixed", f"{plan.size} {plan.spp}"))
        m, images["splatray mesh only"] = splatray_run(spec, None, plan.spp, **settings)
        runs["splatray mesh only"].append(m)
        m, images["Cycles mesh only"] = cycles_run(spec, plan.spp, **BOUNCES, russian_roulette=False)
        runs["Cycles mesh only"].append(m)
        print(f"mixed scene, round {i + 1}/{plan.rounds}: " + ", ".join(
            f"{label} {r[-1]['render_seconds']:.2f} s" for label, r in runs.items()), flush=True)
    ours_mesh, theirs = rgb(images["splatray mesh only"]), rgb(images["Cycles mesh only"])
    results = {label: summarise(r) for label, r in runs.items()}
    results["ratios"] = {
        "mixed_render_vs_cycles_mesh_render": paired_ratio(runs["splatray mixed"], runs["Cycles mesh only"],
                                                           "render_seconds", "render_seconds"),
        "mixed_call_vs_cycles_mesh_call": paired_ratio(runs["splatray mixed"], runs["Cycles mesh only"],
                                                       "call_seconds", "call_seconds"),
        "mesh_render_vs_cycles_mesh_render": paired_ratio(runs["splatray mesh only"], runs["Cycles mesh only"],
                                                          "render_seconds", "render_seconds"),
        "mesh_call_vs_cycles_mesh_call": paired_ratio(runs["splatray mesh only"], runs["Cycles mesh only"],
                                                      "call_seconds", "call_seconds"),
    }
    if baseline is not None:
        results["against_baseline"] = common.baseline_comparison(baseline.version, runs["splatray mixed"],
                                                                 runs["baseline splatray mixed"])
    clipped = [np.clip(x, 0.0, 1.0) for x in (ours_mesh, theirs)]
    results["mesh_only_agreement"] = {
        "psnr_rgb_splatray_vs_cycles": psnr(ours_mesh, theirs),
        "psnr_rgb_clipped_0_1": psnr(*clipped),
        "mean_ratio_splatray_over_cycles": float(ours_mesh.mean() / theirs.mean()),
        "median_ratio_splatray_over_cycles": float(np.median(ours_mesh) / np.median(theirs)),
        "max_value": {"splatray": float(ours_mesh.max()), "cycles": float(theirs.max())},
        "note": f"both at {plan.spp} spp: the PSNR is mostly the two renderers' noise (and, unclipped, their "
                "fireflies); the mean and median ratios are not",
    }
    results["load_per_round"] = loads
    return results, images


def run_splats(seal, plan: Plan) -> tuple[dict, dict]:
    """The seal alone: splatray exact (reference, many spp), then rounds of splatray exact, kbuffer and Cycles'
    icospheres at the same resolution and spp."""
    spec = splats_spec(plan.splat_size)
    reference_run, reference = splatray_run(spec, seal, plan.reference_spp, method="exact")
    reference_rgb = rgb(reference)
    print(f"splats-only reference: exact at {plan.reference_spp} spp, {reference_run['render_seconds']:.2f} s",
          flush=True)
    # Emission and transparency only: no bounce but the transparent ones matters.
    cycles_settings = dict(transparent_background=True, transparent_bounces=cycles_splats.MAX_TRANSPARENT_BOUNCES,
                           russian_roulette=False)
    runs = {"splatray exact": [], "splatray kbuffer": [], "Cycles icospheres": []}
    images, loads = {}, []
    for i in range(plan.splat_rounds):
        loads.append(common.cpu_load())
        m, images["splatray exact"] = splatray_run(spec, seal, plan.splat_spp, method="exact")
        runs["splatray exact"].append(m)
        m, images["splatray kbuffer"] = splatray_run(spec, seal, plan.splat_spp, method="kbuffer")
        runs["splatray kbuffer"].append(m)
        m, images["Cycles icospheres"] = cycles_run(spec, plan.splat_spp, seal, **cycles_settings)
        runs["Cycles icospheres"].append(m)
        print(f"splats only, round {i + 1}/{plan.splat_rounds}: " + ", ".join(
            f"{label} {r[-1]['render_seconds']:.2f} s" for label, r in runs.items()), flush=True)
    results = {label: summarise(r) for label, r in runs.items()}
    for label in runs:
        results[label]["psnr_rgb_vs_exact_reference"] = psnr(rgb(images[label]), reference_rgb)
    results["reference"] = {"method": "exact", "spp": plan.reference_spp, **reference_run}
    results["ratios"] = {
        "exact_render_vs_cycles_render": paired_ratio(runs["splatray exact"], runs["Cycles icospheres"],
                                                      "render_seconds", "render_seconds"),
        "exact_call_vs_cycles_call": paired_ratio(runs["splatray exact"], runs["Cycles icospheres"],
                                                  "call_seconds", "call_seconds"),
        "kbuffer_render_vs_cycles_render": paired_ratio(runs["splatray kbuffer"], runs["Cycles icospheres"],
                                                        "render_seconds", "render_seconds"),
    }
    results["load_per_round"] = loads
    images["reference"] = reference
    return results, images


# --- output ----------------------------------------------------------------------------------------------

COLUMNS = ["part", "renderer", "size", "spp", "render s", "call s", "rays/s", "PSNR dB vs exact"]


def rows(results: dict) -> list[dict]:
    plan = results["plan"]
    out = []
    for label in ("splatray mixed", "splatray mesh only", "Cycles mesh only"):
        r = results["mixed"][label]
        out.append({"part": "mixed scene" if label == "splatray mixed" else "mesh-only part", "renderer": label,
                    "size": f"{plan['size']}^2", "spp": plan["spp"], "render s": r["render_seconds_median"],
                    "call s": r["call_seconds_median"], "rays/s": r["rays_per_second_median"]})
    reference = results["splats"]["reference"]
    out.append({"part": "splats only", "renderer": "splatray exact (reference)", "size": f"{plan['splat_size']}^2",
                "spp": reference["spp"], "render s": reference["render_seconds"], "call s": reference["call_seconds"],
                "rays/s": reference["rays_per_second"], "PSNR dB vs exact": "reference"})
    for label in ("splatray exact", "splatray kbuffer", "Cycles icospheres"):
        r = results["splats"][label]
        out.append({"part": "splats only", "renderer": label, "size": f"{plan['splat_size']}^2",
                    "spp": plan["splat_spp"], "render s": r["render_seconds_median"],
                    "call s": r["call_seconds_median"], "rays/s": r["rays_per_second_median"],
                    "PSNR dB vs exact": r["psnr_rgb_vs_exact_reference"]})
    return out


def ratio_rows(results: dict) -> list[dict]:
    m, s = results["mixed"]["ratios"], results["splats"]["ratios"]

    def row(what, value):
        return {"splatray / Cycles": what, "ratio": value,
                "reads": f"splatray {1 / value:.1f}x faster" if value < 1 else f"splatray {value:.1f}x slower"}

    return [row("mixed scene (splatray) vs mesh-only part (Cycles), render", m["mixed_render_vs_cycles_mesh_render"]),
            row("mixed scene (splatray) vs mesh-only part (Cycles), whole call", m["mixed_call_vs_cycles_mesh_call"]),
            row("mesh-only part, both, render", m["mesh_render_vs_cycles_mesh_render"]),
            row("mesh-only part, both, whole call", m["mesh_call_vs_cycles_mesh_call"]),
            row("splats only: exact vs icospheres, render", s["exact_render_vs_cycles_render"]),
            row("splats only: exact vs icospheres, whole call", s["exact_call_vs_cycles_call"]),
            row("splats only: kbuffer vs icospheres, render", s["kbuffer_render_vs_cycles_render"])]


def tables(results: dict, markdown: bool) -> dict[str, str]:
    return {"measurements": common.format_table(rows(results), COLUMNS, markdown),
            "ratios": common.format_table(ratio_rows(results), ["splatray / Cycles", "ratio", "reads"], markdown)}


def plot_seconds(ax, bars: list[tuple[str, float, str]], title: str) -> None:
    labels, values, colors = zip(*bars)
    y = np.arange(len(bars))
    ax.barh(y, values, color=colors)
    for yi, v in zip(y, values):
        ax.annotate(f"{v:.3g} s", (v, yi), textcoords="offset points", xytext=(3, -3), fontsize=7)
    ax.set_yticks(y, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlim(min(values) / 3, max(values) * 4)
    ax.set_xlabel(f"seconds (median, {THREADS} threads, log scale)")
    ax.set_title(title, fontsize=10)


def draw_chart(path: Path, results: dict, mixed_images: dict, splat_images: dict) -> None:
    plan = results["plan"]
    fig = common.new_figure(figsize=(18, 9))
    grid = fig.add_gridspec(2, 5, height_ratios=[1, 0.9], wspace=0.3, hspace=0.3)
    reference = rgb(splat_images["reference"])
    shown = [(f"splatray, mixed scene ({plan['spp']} spp)", rgb(mixed_images["splatray mixed"])),
             (f"Cycles, mesh-only part ({plan['spp']} spp)", rgb(mixed_images["Cycles mesh only"])),
             (f"splatray exact, splats only ({plan['reference_spp']} spp)", reference),
             (f"Cycles icospheres ({plan['splat_spp']} spp), "
              f"{results['splats']['Cycles icospheres']['psnr_rgb_vs_exact_reference']:.1f} dB",
              rgb(splat_images["Cycles icospheres"])),
             ("|Cycles icospheres - exact| x4", np.abs(rgb(splat_images["Cycles icospheres"]) - reference) * 4)]
    for i, (title, image) in enumerate(shown):
        common.show_image(fig.add_subplot(grid[0, i]), image, title)
    m, s = results["mixed"], results["splats"]
    blue, red = "tab:blue", "tab:red"
    plot_seconds(fig.add_subplot(grid[1, :2]), [
        ("splatray mixed, render", m["splatray mixed"]["render_seconds_median"], blue),
        ("splatray mixed, whole call", m["splatray mixed"]["call_seconds_median"], blue),
        ("splatray mesh only, render", m["splatray mesh only"]["render_seconds_median"], blue),
        ("Cycles mesh only, sampling", m["Cycles mesh only"]["render_seconds_median"], red),
        ("Cycles mesh only, whole call", m["Cycles mesh only"]["call_seconds_median"], red)],
        f"mixed scene, {plan['size']}x{plan['size']}, {plan['spp']} spp")
    plot_seconds(fig.add_subplot(grid[1, 3:]), [
        (f"splatray exact, render ({s['splatray exact']['psnr_rgb_vs_exact_reference']:.1f} dB)",
         s["splatray exact"]["render_seconds_median"], blue),
        (f"splatray kbuffer, render ({s['splatray kbuffer']['psnr_rgb_vs_exact_reference']:.1f} dB)",
         s["splatray kbuffer"]["render_seconds_median"], blue),
        ("splatray exact, whole call", s["splatray exact"]["call_seconds_median"], blue),
        (f"Cycles icospheres, sampling ({s['Cycles icospheres']['psnr_rgb_vs_exact_reference']:.1f} dB)",
         s["Cycles icospheres"]["render_seconds_median"], red),
        ("Cycles icospheres, sync (geometry nodes, BVH)", s["Cycles icospheres"]["sync_seconds_median"], red),
        ("Cycles icospheres, whole call", s["Cycles icospheres"]["call_seconds_median"], red)],
        f"splats only, {plan['splat_size']}x{plan['splat_size']}, {plan['splat_spp']} spp")
    fig.suptitle(f"mixed scene on seal.splat, {THREADS} threads (splatray blue, Cycles red)", fontsize=12)
    common.save_figure(fig, path)


def describe_load(results: dict) -> str:
    load = results["load"]
    rounds = [x["load_average_1min"] for part in ("mixed", "splats") for x in results[part]["load_per_round"]]
    pressure = load["start"].get("cpu_pressure_some_avg60_percent")
    text = (f"load average {load['start']['load_average_1min']:.2f} at the start, "
            f"{min(rounds):.2f} to {max(rounds):.2f} at the start of the rounds, "
            f"{load['end']['load_average_1min']:.2f} at the end")
    if pressure is not None:
        text += f" (CPU pressure at the start: some task waited {pressure:.0f}% of the last minute)"
    return text


def write_markdown(path: Path, results: dict, text: dict[str, str], command: str) -> None:
    plan, machine = results["plan"], results["machine"]
    agreement = results["mixed"]["mesh_only_agreement"]
    icos = results["splats"]["Cycles icospheres"]
    scale = (plan["size"] / plan["splat_size"]) ** 2 * plan["spp"] / plan["splat_spp"]
    full_minutes = icos["render_seconds_median"] * scale / 60
    path.write_text(f"""# Benchmark: the mixed scene, splatray beside Cycles

Generated by `bench/{NAME}.py` ({machine['date']}, {machine['cpu']}, {THREADS} threads, bpy
{machine['packages']['bpy']}). Command: `{command}`; the raw numbers are in [{NAME}.json]({NAME}.json).

![chart]({NAME}.png)

**Machine load.** The machine has {machine['cores_available']} cores, shared with other work: {describe_load(results)}.
Seconds are inflated by it; the ratios compare renders run back to back and travel better.

**Scene.** `seal.splat` ({results['gaussians']:,} Gaussians) placed Z-up (`splatray.transform.RDF_TO_BLENDER`
as its instance matrix), standing on a 14 m floor at z = -0.45 (roughness 0.8), a metal mirror quad
(3.2 x 1.8 m, roughness 0), a glass sphere (radius 0.4, IOR 1.45), a sun (2.5 W/m^2, 3 degrees) and a 2 m area
light (150 W), a world colour: the scene of `demo_files/build_demo.py`, through its camera (30 mm lens, square
image). Bounce limits as Cycles' defaults on both sides (total 12, diffuse 4, glossy 4, transmission 12,
transparent 8), Russian roulette off on both sides (the same paths: the same work), no denoising, no adaptive
sampling; Cycles on the CPU with {THREADS} threads, the same scene built by `tests/native/cycles_reference.py`.

**Timings.** splatray "render s" is `stats["seconds"]` (the render alone); "call s" adds building the
`sr.Scene` and its BVH. Cycles "render s" is its sampling (from its first "Sample" status line to the end of the
render call); "call s" is building the bpy scene plus the whole render call (scene sync, BVH, sampling, EXR
write). rays/s is camera paths per second of render (`stats["rays"] / seconds`; Cycles: pixels x spp over its
sampling seconds). Medians of {plan['rounds']} interleaved rounds (mixed scene) and {plan['splat_rounds']}
(splats only).

## Results

{text['measurements']}

{text['ratios']}
{common.baseline_text(results['mixed'].get('against_baseline'), 'the mixed-scene render')}

Mesh-only part, splatray against Cycles at {plan['spp']} spp, as a check that both render the same scene:
mean brightness ratio {agreement['mean_ratio_splatray_over_cycles']:.4f}, median ratio
{agreement['median_ratio_splatray_over_cycles']:.4f}; PSNR {agreement['psnr_rgb_clipped_0_1']:.2f} dB on values
clipped to [0, 1], {agreement['psnr_rgb_splatray_vs_cycles']:.2f} dB unclipped (largest value: splatray
{agreement['max_value']['splatray']:.3g}, Cycles {agreement['max_value']['cycles']:.3g}; caustics are on and nothing
is clamped, so a rare path through the mirror or the glass to the sun makes a firefly). At this sample count the
PSNR is mostly the two renderers' noise; the ratios are not.

## Splats only: Cycles rendering the seal as instanced icospheres

Cycles renders the seal the way Blender splat add-ons do (`bench/peers/cycles_splats.py`): a vertex-only mesh of
the means with the Gaussians' attributes, a geometry-nodes modifier that puts an icosahedron (icosphere, 1
subdivision, 20 triangles) on every point, rotated by the Gaussian's quaternion and scaled by its standard
deviations so that its inscribed sphere holds the ellipsoid where alpha can reach 1/255; a material mixing
emission (the Gaussian's colour) with transparency, alpha = min(0.99, o exp(-D^2/2)) computed in the shader from
the incoming ray in the instance's object space (the peak response along the ray, exact per Gaussian), back faces
fully transparent. Transparent bounces {cycles_splats.MAX_TRANSPARENT_BOUNCES} (Cycles' maximum), Russian
roulette off (with it on, the add-on way speckles). Its scene sync (geometry nodes, {icos['instances']:,}
instances, BVH) took {icos['sync_seconds_median']:.1f} s of its {icos['render_call_seconds_median']:.1f} s render call.

It differs from the model in the order of compositing (by where the ray enters each proxy, not by peak) and in
never stopping a ray at low transmittance: every proxy on the ray is crossed, front and back face, each a
transparent bounce. The icosphere scene costs Cycles far more than splatray, so this part runs at
{plan['splat_size']}x{plan['splat_size']} and {plan['splat_spp']} spp (not {plan['size']}x{plan['size']} at
{plan['spp']} spp, which would take Cycles about {full_minutes:.0f} minutes of sampling here); the time ratio is
per sample and does not depend much on it. Accuracy: PSNR of premultiplied RGB against splatray `exact` at
{plan['reference_spp']} spp, the same view, so the renders at {plan['splat_spp']} spp include their own
pixel-sampling noise, alike for both renderers.
""")


def main() -> None:
    quick, out, baseline = common.baseline_arguments(__doc__, "a smoke run at small sizes with single rounds",
                                                     {"mixed": baseline_job})
    plan = QUICK if quick else FULL
    command = f".venv/bin/python bench/{NAME}.py" + (" --quick" if quick else "")

    load_at_start = common.cpu_load()
    common.warn_if_busy(load_at_start, THREADS)
    seal = sr.load(common.data_path(SEAL))
    print(f"{seal}; mixed scene {plan.size}x{plan.size} at {plan.spp} spp, splats only {plan.splat_size}x"
          f"{plan.splat_size} at {plan.splat_spp} spp, {THREADS} threads", flush=True)

    mixed, mixed_images = run_mixed(seal, plan, baseline)
    if baseline is not None:
        baseline.close()
    splats, splat_images = run_splats(seal, plan)
    results = {
        "benchmark": NAME, "command": command,
        "machine": common.machine_info(packages=("splatray", "numpy", "bpy")),
        "load": {"start": load_at_start, "end": common.cpu_load()},
        "plan": vars(plan), "threads": THREADS, "scene": SEAL, "gaussians": len(seal), "camera": CAMERA,
        "bounces": BOUNCES, "russian_roulette": False,
        "accuracy": "PSNR of premultiplied RGB against method='exact' at reference_spp, splats-only view",
        "mixed": mixed, "splats": splats,
    }
    text = tables(results, markdown=False)
    print(text["measurements"])
    print(text["ratios"])
    agreement = mixed["mesh_only_agreement"]
    print(f"mesh-only part, splatray vs Cycles at {plan.spp} spp: mean ratio "
          f"{agreement['mean_ratio_splatray_over_cycles']:.4f}, median ratio "
          f"{agreement['median_ratio_splatray_over_cycles']:.4f}, PSNR {agreement['psnr_rgb_clipped_0_1']:.2f} dB "
          f"clipped to [0, 1] ({agreement['psnr_rgb_splatray_vs_cycles']:.2f} dB unclipped, max "
          f"{agreement['max_value']['splatray']:.3g} vs {agreement['max_value']['cycles']:.3g})")

    common.write_json(out / f"{NAME}.json", results)
    draw_chart(out / f"{NAME}.png", results, mixed_images, splat_images)
    write_markdown(out / f"{NAME}.md", results, tables(results, markdown=True), command)
    print(f"wrote {out / NAME}.json, .png, .md")


if __name__ == "__main__":
    main()
