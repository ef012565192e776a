"""Scale: the seal tiled into clouds of 0.1M to 6M Gaussians at 1920x1080 on 2 threads, kbuffer defaults.

    nice -n 5 .venv/bin/python bench/bench_scale.py            # the full run (0.1M..6M; about 5-10 minutes)
    .venv/bin/python bench/bench_scale.py --quick              # a smoke run (0.1M and 0.3M at 480x270)

For each size N the seal (`splats/seal.splat`, 101,780 Gaussians) is copied round(N / 101,780) times, translated
on a square grid in its x-y plane (12 m apart; the seal is about 3 m across), copy 0 at the origin and the others
in rings around it. The tiled cloud is written once to a PLY in a temporary folder; a fresh Python process then
measures, for that N alone (so that its peak memory is its own):
- load: `sr.load` of the PLY;
- store: `Scene.add_cloud` (the engine's copy of the Gaussians, sorted along a Morton curve);
- BVH: `Scene.prepare` at kbuffer defaults (Embree's build over the Gaussians' bounds);
- render: `sr.render` of the prepared scene, rgba only, 2 threads, after a warm-up at a quarter of the resolution,
  once through each of two cameras: the "fixed view" (bench_render_seal's camera on the copy at the origin; the
  other copies lie outside its frustum, so every N composites the same Gaussians in every pixel) and the "overview"
  (the same direction, pulled back until the whole grid is in the frame: the whole capture at 1080p);
- memory: resident set (VmRSS) with the loaded cloud's arrays in memory, after the loader's temporaries are freed,
  and the peak (VmHWM, reset there through /proc/self/clear_refs) after the store and BVH, and after the renders.
  "Beyond the arrays" is (peak - resident with the arrays) / N; the engine's own count (`Scene.memory_bytes`,
  Gaussians and SH, the BVH excluded) beside it.
Then the time per ray against N: one process builds every size's scene (from the tiled arrays) and renders the
fixed view of each in turn, a few rounds, so that a machine whose speed drifts (other work on its two cores) slows
every N alike; the median of each N's rounds is its time, wall and CPU (this process's, both threads).

Why the fixed view isolates the BVH's log N: the picture, and so the Gaussians each ray composites, is identical for
every N (the run checks the composited counts), while the tree the rays descend grows with N; what changes in the
time is the depth of the descent. Tiling in depth behind an opaque front would not fix the work per ray: rays
through the gaps of the front copy reach the copies behind (more of them with more copies), and the time would then
measure how well the traversal culls what lies behind a full k-buffer, not the depth of the tree.

Writes bench_scale.json, .png and .md into docs/ (or --out; out/bench_quick/ with --quick).
"""

from __future__ import annotations

import gc
import json
import math
import resource
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import common
import splatray as sr
from splatray.render import RenderSettings

NAME = "bench_scale"
SEAL = "splats/seal.splat"
THREADS = 2
SPACING = 12.0  # metres between copies: a neighbour's every bound lies outside the fixed view's frustum
# bench_render_seal's camera (3DGS data is y-down: up is -Y), here at 16:9.
CAMERA = {"eye": (0.3, -1.1, -2.8), "target": (0.3, -0.1, 0.2), "up": (0.0, -1.0, 0.0), "fov_x_deg": 40.0}
FLOOR_BYTES_PER_GAUSSIAN = 150.0


@dataclass(frozen=True)
class Plan:
    sizes: tuple[float, ...]  # target Gaussian counts
    width: int
    height: int
    rounds: int  # interleaved rounds of fixed-view renders, one per size each, after a warm-up round


FULL = Plan(sizes=(0.1e6, 0.3e6, 1e6, 3e6, 6e6), width=1920, height=1080, rounds=5)
QUICK = Plan(sizes=(0.1e6, 0.3e6), width=480, height=270, rounds=1)


# --- the tiled capture -----------------------------------------------------------------------------------

def grid_offsets(copies: int) -> np.ndarray:
    """(copies, 3) translations: square-grid cells in the x-y plane, nearest the origin first (the origin itself
    first), so that every size holds the smaller sizes' copies."""
    r = math.ceil(math.sqrt(copies)) + 1
    cells = [(i, j) for i in range(-r, r + 1) for j in range(-r, r + 1)]
    cells.sort(key=lambda c: (c[0] ** 2 + c[1] ** 2, math.atan2(c[1], c[0])))
    return np.array([(i * SPACING, j * SPACING, 0.0) for i, j in cells[:copies]], np.float32)


def tiled(cloud: sr.GaussianCloud, copies: int) -> sr.GaussianCloud:
    offsets = grid_offsets(copies)
    means = (cloud.means[None, :, :] + offsets[:, None, :]).reshape(-1, 3)
    repeat = lambda a: np.tile(a, (copies,) + (1,) * (a.ndim - 1))  # noqa: E731
    return sr.GaussianCloud(means, repeat(cloud.scales), repeat(cloud.rotations), repeat(cloud.opacities),
                            repeat(cloud.sh), source=f"{cloud.source} x{copies}")


def fixed_camera(width: int, height: int) -> sr.Camera:
    c = CAMERA
    return sr.Camera.look_at(c["eye"], c["target"], c["up"], c["fov_x_deg"], width, height)


def overview_camera(copies: int, width: int, height: int) -> sr.Camera:
    """The fixed view's direction, pulled back along it until the grid's every copy is in the frame."""
    c = CAMERA
    eye, target = np.array(c["eye"]), np.array(c["target"])
    forward = (target - eye) / np.linalg.norm(target - eye)
    offsets = grid_offsets(copies)
    reach = np.abs(offsets[:, :2]).max() + 2.5  # the seal's half size and then some
    half_y = math.atan(math.tan(math.radians(c["fov_x_deg"] / 2)) * height / width)
    distance = max(np.linalg.norm(target - eye), 1.1 * reach / math.tan(half_y) + 2.5)
    centre = target + offsets.mean(0)
    return sr.Camera.look_at(centre - distance * forward, centre, c["up"], c["fov_x_deg"], width, height)


# --- one size, in a process of its own -------------------------------------------------------------------

def kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"/proc/self/status has no {field}")


def reset_peak() -> None:
    """VmHWM back to the current resident set (Linux: 5 into clear_refs)."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def render_stats(scene: sr.Scene, camera: sr.Camera) -> dict:
    """One render's wall seconds (the render alone), this process's CPU seconds over the call (all threads: less
    inflated than wall time by other work on the machine), and its counts."""
    cpu = cpu_seconds()
    image = sr.render(scene, camera, threads=THREADS, outputs="rgba")
    return {"seconds": image.stats["seconds"], "cpu_seconds": cpu_seconds() - cpu, "rays": int(image.stats["rays"]),
            "composited": int(image.stats["composited"]), "traversals": int(image.stats["traversals"])}


def warm_up(scene: sr.Scene, width: int, height: int) -> None:
    """First touches of the engine's arrays and the BVH, at a quarter of the resolution."""
    render_stats(scene, fixed_camera(width // 4, height // 4))


def measure(ply: str, copies: int, width: int, height: int) -> dict:
    """One size's load, build, renders and memory (run in a fresh process: see the module's docstring)."""
    cloud, load_seconds = common.timed(sr.load, ply)
    gc.collect()
    reset_peak()
    with_arrays = kib("VmRSS")
    settings = RenderSettings(method="kbuffer")
    scene = sr.Scene()
    _, store_seconds = common.timed(scene.add_cloud, cloud)
    _, bvh_seconds = common.timed(scene.prepare, settings)
    peak_build, resident_build = kib("VmHWM"), kib("VmRSS")
    warm_up(scene, width, height)
    fixed = render_stats(scene, fixed_camera(width, height))
    overview = render_stats(scene, overview_camera(copies, width, height))
    return {
        "gaussians": len(cloud), "file_bytes": Path(ply).stat().st_size, "array_bytes": cloud.nbytes,
        "load_seconds": load_seconds, "store_seconds": store_seconds, "bvh_seconds": bvh_seconds,
        "rss_with_arrays": with_arrays, "peak_after_build": peak_build, "peak_after_render": kib("VmHWM"),
        "resident_after_build": resident_build, "resident_after_render": kib("VmRSS"),
        "engine_memory_bytes": scene.memory_bytes,
        "fixed_view": fixed, "overview": overview,
    }


def measure_in_subprocess(ply: Path, copies: int, plan: Plan) -> dict:
    command = [sys.executable, str(Path(__file__).resolve()), "--measure",
               json.dumps([str(ply), copies, plan.width, plan.height])]
    done = subprocess.run(command, check=True, stdout=subprocess.PIPE, text=True, cwd=str(Path(__file__).parent))
    return json.loads(done.stdout.splitlines()[-1])


def interleaved_fixed_view(seal: sr.GaussianCloud, copies: list[int], plan: Plan) -> list[list[dict]]:
    """Every size's scene built in this process, then plan.rounds rounds of one fixed-view render of each."""
    settings = RenderSettings(method="kbuffer")
    scenes = []
    for count in copies:
        scene = sr.Scene()
        scene.add_cloud(tiled(seal, count))
        scene.prepare(settings)
        warm_up(scene, plan.width, plan.height)
        scenes.append(scene)
    camera = fixed_camera(plan.width, plan.height)
    runs = [[] for _ in scenes]
    for round_ in range(plan.rounds):
        for scene, count, done in zip(scenes, copies, runs):
            done.append(render_stats(scene, camera))
            print(f"round {round_ + 1}/{plan.rounds}, {count} copies: {done[-1]['seconds']:.3f} s", flush=True)
    return runs


# --- summaries, fits and verdicts ------------------------------------------------------------------------

def summary(copies: int, m: dict, runs: list[dict]) -> dict:
    """One size's figures: `m` from its own process, `runs` its interleaved fixed-view renders."""
    n = m["gaussians"]
    seconds = common.median(r["seconds"] for r in runs)
    rays = runs[0]["rays"]
    overview = m["overview"]
    return {
        "copies": copies, **{k: v for k, v in m.items() if k not in ("fixed_view", "overview")},
        "fixed_view_render_seconds": seconds, "fixed_view_runs": [r["seconds"] for r in runs],
        "fixed_view_cpu_runs": [r["cpu_seconds"] for r in runs],
        "fixed_view_ns_per_ray": 1e9 * seconds / rays,
        "fixed_view_ns_per_ray_range": [1e9 * min(r["seconds"] for r in runs) / rays,
                                        1e9 * max(r["seconds"] for r in runs) / rays],
        "fixed_view_cpu_ns_per_ray": 1e9 * common.median(r["cpu_seconds"] for r in runs) / rays,
        "fixed_view_cpu_ns_per_ray_min": 1e9 * min(r["cpu_seconds"] for r in runs) / rays,
        "fixed_view_composited_per_ray": runs[0]["composited"] / rays,
        "fixed_view_composited": runs[0]["composited"],
        "fixed_view_traversals_per_ray": runs[0]["traversals"] / rays,
        "fixed_view_own_process_seconds": m["fixed_view"]["seconds"],
        "fixed_view_own_process_composited": m["fixed_view"]["composited"],
        "overview_render_seconds": overview["seconds"],
        "overview_composited_per_ray": overview["composited"] / overview["rays"],
        "bytes_per_gaussian_beyond_arrays_build": (m["peak_after_build"] - m["rss_with_arrays"]) / n,
        "bytes_per_gaussian_beyond_arrays": (m["peak_after_render"] - m["rss_with_arrays"]) / n,
        "resident_bytes_per_gaussian_beyond_arrays": (m["resident_after_render"] - m["rss_with_arrays"]) / n,
        "engine_bytes_per_gaussian": m["engine_memory_bytes"] / n,
        "array_bytes_per_gaussian": m["array_bytes"] / n,
    }


def time_fit(n: np.ndarray, t: np.ndarray, fastest: np.ndarray) -> dict:
    """t (the medians) = a + b ln N (least squares), the power law t ~ N^alpha, and the growth from the smallest N
    to the largest, of the medians and of the fastest rounds (the least disturbed by other work)."""
    b, a = np.polyfit(np.log(n), t, 1)
    return {"a": a, "b_per_ln_n": b, "power_law_exponent": np.polyfit(np.log(n), np.log(t), 1)[0],
            "growth": t[-1] / t[0], "growth_of_fastest": fastest[-1] / fastest[0]}


def log_formula(fit: dict, digits: int) -> str:
    """'a + b ln N' of a time_fit, with b's sign in place of the plus."""
    b = fit["b_per_ln_n"]
    return f"{fit['a']:.{digits}f} {'+' if b >= 0 else '-'} {abs(b):.{digits}f} ln N"


def fits(rows: list[dict]) -> dict:
    """The fixed view's wall and CPU time per ray against N, the growth c ln N alone would give
    (ln N_max / ln N_min), and the memory beyond the arrays per added Gaussian (the slope over N)."""
    n = np.array([r["gaussians"] for r in rows], float)
    memory = np.array([r["peak_after_render"] - r["rss_with_arrays"] for r in rows], float)
    column = lambda key: np.array([r[key] for r in rows])  # noqa: E731
    return {"wall": time_fit(n, column("fixed_view_ns_per_ray"),
                             np.array([r["fixed_view_ns_per_ray_range"][0] for r in rows])),
            "cpu": time_fit(n, column("fixed_view_cpu_ns_per_ray"), column("fixed_view_cpu_ns_per_ray_min")),
            "pure_log_growth": math.log(n[-1]) / math.log(n[0]),
            "marginal_bytes_per_gaussian": np.polyfit(n, memory, 1)[0]}


SAME_WORK = 1e-5  # composited counts this close are the same picture (a handful of Gaussians in millions)


def composited_spread(rows: list[dict]) -> float:
    """The largest relative difference between the fixed view's composited counts over N."""
    counts = [r["fixed_view_composited"] for r in rows]
    return (max(counts) - min(counts)) / min(counts)


def floors(rows: list[dict], fit: dict) -> list[dict]:
    largest = rows[-1]
    same_work = composited_spread(rows) <= SAME_WORK
    return [
        {"floor": f"<= {FLOOR_BYTES_PER_GAUSSIAN:g} bytes per Gaussian resident beyond the file's arrays, at "
                  f"{largest['gaussians'] / 1e6:.2f}M (peak after build and renders)",
         "measured": f"{largest['bytes_per_gaussian_beyond_arrays']:.0f} (resident after the renders "
                     f"{largest['resident_bytes_per_gaussian_beyond_arrays']:.0f}; engine's count "
                     f"{largest['engine_bytes_per_gaussian']:.0f}; marginal slope over N "
                     f"{fit['marginal_bytes_per_gaussian']:.0f})",
         "met": largest["bytes_per_gaussian_beyond_arrays"] <= FLOOR_BYTES_PER_GAUSSIAN},
        {"floor": f"time per ray at a fixed composited count grows no faster than log N "
                  f"({rows[0]['gaussians'] / 1e6:.1f}M to {largest['gaussians'] / 1e6:.1f}M: at most "
                  f"ln N_max / ln N_min = {fit['pure_log_growth']:.3f}x)",
         "measured": f"wall {fit['wall']['growth']:.3f}x (power-law exponent "
                     f"{fit['wall']['power_law_exponent']:.3f}); CPU {fit['cpu']['growth']:.3f}x (exponent "
                     f"{fit['cpu']['power_law_exponent']:.3f}); composited counts within "
                     f"{composited_spread(rows):.1e} of each other over N",
         "met": same_work and fit["wall"]["growth"] <= fit["pure_log_growth"]},
    ]


# --- output ----------------------------------------------------------------------------------------------

COLUMNS = ["N", "copies", "PLY MB", "load s", "store s", "BVH s", "fixed render s", "ns/ray", "CPU ns/ray",
           "composited/ray", "overview render s", "overview composited/ray", "arrays MB", "peak MB",
           "B/G beyond arrays", "B/G resident after", "B/G engine"]


def table_row(r: dict) -> dict:
    mb = 1 / 2 ** 20
    return {"N": r["gaussians"], "copies": r["copies"], "PLY MB": r["file_bytes"] * mb,
            "load s": r["load_seconds"], "store s": r["store_seconds"], "BVH s": r["bvh_seconds"],
            "fixed render s": r["fixed_view_render_seconds"], "ns/ray": r["fixed_view_ns_per_ray"],
            "CPU ns/ray": r["fixed_view_cpu_ns_per_ray"],
            "composited/ray": r["fixed_view_composited_per_ray"],
            "overview render s": r["overview_render_seconds"],
            "overview composited/ray": r["overview_composited_per_ray"],
            "arrays MB": r["rss_with_arrays"] * mb, "peak MB": r["peak_after_render"] * mb,
            "B/G beyond arrays": r["bytes_per_gaussian_beyond_arrays"],
            "B/G resident after": r["resident_bytes_per_gaussian_beyond_arrays"],
            "B/G engine": r["engine_bytes_per_gaussian"]}


def tables(results: dict, markdown: bool) -> dict[str, str]:
    return {"sizes": common.format_table([table_row(r) for r in results["sizes"]], COLUMNS, markdown),
            "floors": common.format_table(results["floors"], ["floor", "measured", "met"], markdown)}


def draw_chart(path: Path, results: dict) -> None:
    rows, fit = results["sizes"], results["fits"]
    n = np.array([r["gaussians"] for r in rows], float)
    fig = common.new_figure(figsize=(16, 4.8))
    grid = fig.add_gridspec(1, 3, wspace=0.3)

    ax = fig.add_subplot(grid[0, 0])
    dense = np.geomspace(n[0], n[-1], 50)
    wall = np.array([r["fixed_view_ns_per_ray"] for r in rows])
    spread = np.abs(np.array([r["fixed_view_ns_per_ray_range"] for r in rows]).T - wall)
    for key, values, label, color in (("wall", wall, "wall time (median, min-max bars)", "tab:blue"),
                                      ("cpu", np.array([r["fixed_view_cpu_ns_per_ray"] for r in rows]),
                                       "CPU time, both threads (median)", "tab:green")):
        a, b = fit[key]["a"], fit[key]["b_per_ln_n"]
        ax.errorbar(n, values, yerr=spread if key == "wall" else None, fmt="o-", color=color, capsize=3,
                    label=label)
        ax.plot(dense, a + b * np.log(dense), "--", color=color, lw=1, label=f"fit {log_formula(fit[key], 0)} ns")
        ax.plot(dense, values[0] * np.log(dense) / np.log(n[0]), ":", color=color, lw=1,
                label="c ln N through the first point (the floor)")
    ax.set_xscale("log")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("Gaussians N (log scale)")
    ax.set_ylabel(f"render ns per ray ({THREADS} threads)")
    ax.set_title(f"fixed view, {results['width']}x{results['height']}, "
                 f"{rows[0]['fixed_view_composited_per_ray']:.1f} composited per ray", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)

    ax = fig.add_subplot(grid[0, 1])
    for key, label in (("load_seconds", "load (sr.load of the PLY)"), ("store_seconds", "store (add_cloud)"),
                       ("bvh_seconds", "BVH build (prepare)"), ("fixed_view_render_seconds", "render, fixed view"),
                       ("overview_render_seconds", "render, overview")):
        ax.plot(n, [r[key] for r in rows], "o-", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Gaussians N (log scale)")
    ax.set_ylabel("seconds (log scale)")
    ax.set_title("time per step", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)

    ax = fig.add_subplot(grid[0, 2])
    ax.plot(n, [r["bytes_per_gaussian_beyond_arrays"] for r in rows], "o-", label="peak after build and renders")
    ax.plot(n, [r["bytes_per_gaussian_beyond_arrays_build"] for r in rows], "s--", label="peak after build")
    ax.plot(n, [r["resident_bytes_per_gaussian_beyond_arrays"] for r in rows], "d-", label="resident after renders")
    ax.plot(n, [r["engine_bytes_per_gaussian"] for r in rows], "^-", label="engine's count (no BVH)")
    ax.axhline(FLOOR_BYTES_PER_GAUSSIAN, color="tab:red", lw=1, ls=":", label=f"floor {FLOOR_BYTES_PER_GAUSSIAN:g}")
    ax.set_xscale("log")
    ax.set_ylim(0, max(FLOOR_BYTES_PER_GAUSSIAN, *(r["bytes_per_gaussian_beyond_arrays"] for r in rows)) * 1.15)
    ax.set_xlabel("Gaussians N (log scale)")
    ax.set_ylabel("bytes per Gaussian resident beyond the arrays")
    ax.set_title("memory", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.suptitle(f"seal.splat tiled, {results['width']}x{results['height']}, {THREADS} threads, kbuffer defaults",
                 fontsize=12)
    common.save_figure(fig, path)


def write_markdown(path: Path, results: dict, text_tables: dict[str, str]) -> None:
    rows, fit, load = results["sizes"], results["fits"], results["load"]
    wall, cpu = fit["wall"], fit["cpu"]
    largest = rows[-1]
    verdicts = {f["floor"]: f["met"] for f in results["floors"]}
    memory_met, log_met = verdicts.values()
    path.write_text(f"""# Benchmark: scale

Generated by `bench/{NAME}.py` ({results['machine']['date']}, {results['machine']['cpu']}, {THREADS} threads).
Rerun with `nice -n 5 .venv/bin/python bench/{NAME}.py`; the raw numbers are in [{NAME}.json]({NAME}.json).
The machine is shared (two cores): load average {load['start']['load_average_1min']:.2f} at the start of the run,
{load['end']['load_average_1min']:.2f} at the end, so seconds are inflated and noisy.

![chart]({NAME}.png)

**Setup.** `seal.splat` ({results['seal_gaussians']:,} Gaussians, SH degree 0) copied 1 to {largest['copies']}
times on a square grid {SPACING:g} m apart in its x-y plane, copy 0 at the origin, the others in rings around it;
each tiled cloud written once to a PLY, then measured in a fresh process of its own: `sr.load`, `Scene.add_cloud`
("store": the engine's copy, Morton-sorted), `Scene.prepare` at kbuffer defaults (the BVH), and renders at
{results['width']}x{results['height']} of the rgba output, {THREADS} threads, kbuffer defaults: the fixed view
(bench_render_seal's camera, on copy 0) and one overview (the same direction, the whole grid in the frame), after
a warm-up at a quarter of the resolution. The table's fixed-view time is the median of {results['plan']['rounds']}
rounds in which one process rendered every N in turn (interleaved, so that drift in the machine's speed slows every
N alike); each N's own process also rendered it once (`fixed_view_own_process_seconds` in the JSON). "CPU ns/ray"
is the process's CPU time over the render (both threads), less inflated than wall time by other work.
"B/G beyond arrays" is the peak resident set after the build and the renders (VmHWM, reset once the loaded cloud's
arrays are in memory and the loader's temporaries are freed) less the resident set at that moment, per Gaussian;
"B/G resident after" the same with the resident set (VmRSS) after the renders in place of the peak (what stays,
the build's temporaries freed); "B/G engine" is `Scene.memory_bytes` per Gaussian (the engine's Gaussians and SH,
without Embree's BVH). The file's arrays are {largest['array_bytes_per_gaussian']:.0f} bytes per Gaussian (SH
degree 0).

**Why the fixed view.** It sees copy 0 alone: the other copies lie outside its frustum, so every N composites the
same Gaussians in every pixel (the runs' composited counts, {rows[0]['fixed_view_composited']:,} in all at the
smallest N, differ by at most {composited_spread(rows):.1e} of it across N)
and only the tree the rays descend grows. Tiling in depth behind an opaque front would not fix the work per ray:
rays through the front copy's gaps reach the copies behind, more of them as N grows, and the time would measure
how the traversal culls what lies behind a full k-buffer rather than the depth of the tree.

## Results

{text_tables['sizes']}

Fixed view, time per ray against N: wall time fit {log_formula(wall, 1)} ns, power law
N^{wall['power_law_exponent']:.3f}, grown {wall['growth']:.3f}x from the smallest N to the largest; the render's CPU
time (both threads; less inflated by the machine's other work) fit {log_formula(cpu, 1)} ns,
N^{cpu['power_law_exponent']:.3f}, grown {cpu['growth']:.3f}x. The fastest round of each N (the least disturbed)
grew {wall['growth_of_fastest']:.3f}x in wall time and {cpu['growth_of_fastest']:.3f}x in CPU time. c ln N alone
gives {fit['pure_log_growth']:.3f}x.
Memory beyond the arrays grows by {fit['marginal_bytes_per_gaussian']:.0f} bytes per added Gaussian (the slope of
peak less arrays over N: the fixed costs, such as the image, left out).

## Floors

{text_tables['floors']}

In words: memory, **{'met' if memory_met else 'not met'}**: {largest['bytes_per_gaussian_beyond_arrays']:.0f}
bytes per Gaussian at the peak for {largest['gaussians']:,} Gaussians
({largest['resident_bytes_per_gaussian_beyond_arrays']:.0f} still resident after the renders), of which the
engine's own store is {largest['engine_bytes_per_gaussian']:.0f} and the rest Embree's BVH, its build's
temporaries and the image. Log N growth,
**{'met' if log_met else 'not met'}** in this run on the median wall time ({wall['growth']:.3f}x against
{fit['pure_log_growth']:.3f}x; CPU time {cpu['growth']:.3f}x; fastest rounds {wall['growth_of_fastest']:.3f}x and
{cpu['growth_of_fastest']:.3f}x); the rounds' spread (the chart's bars) is of the order
of the differences between sizes on this shared machine.
""")


def main() -> None:
    parser = common.bench_parser(__doc__, "a smoke run: 0.1M and 0.3M Gaussians at 480x270, one render each")
    parser.add_argument("--measure", help=__import__("argparse").SUPPRESS)  # [ply, copies, width, height]
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(common.jsonable(measure(*json.loads(args.measure)))))
        return
    plan = QUICK if args.quick else FULL
    out = common.output_folder(args)

    load_at_start = common.cpu_load()
    common.warn_if_busy(load_at_start, THREADS)
    seal = sr.load(common.data_path(SEAL))
    copies = [max(1, round(size / len(seal))) for size in plan.sizes]
    own = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as folder:
        for count in copies:
            ply = Path(folder) / f"seal_x{count}.ply"
            sr.save(tiled(seal, count), ply)
            own.append(measure_in_subprocess(ply, count, plan))
            ply.unlink()
            print(f"{count} copies: {own[-1]}", flush=True)
    interleaved = interleaved_fixed_view(seal, copies, plan)
    rows = [summary(count, m, runs) for count, m, runs in zip(copies, own, interleaved)]

    fit = fits(rows)
    results = {
        "load": {"start": load_at_start, "end": common.cpu_load()},
        "benchmark": NAME, "machine": common.machine_info(("splatray", "numpy")), "plan": vars(plan),
        "threads": THREADS, "scene": SEAL, "seal_gaussians": len(seal), "spacing_m": SPACING, "camera": CAMERA,
        "width": plan.width, "height": plan.height, "sizes": rows, "fits": fit, "floors": floors(rows, fit),
    }
    text = tables(results, markdown=False)
    print(text["sizes"])
    print(text["floors"])
    common.write_json(out / f"{NAME}.json", results)
    draw_chart(out / f"{NAME}.png", results)
    write_markdown(out / f"{NAME}.md", results, tables(results, markdown=True))
    print(f"wrote {out / NAME}.json, .png, .md")


if __name__ == "__main__":
    main()
