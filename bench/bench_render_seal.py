"""The seal at 512x512 on 2 threads: splatray's k-buffer, its speed-accuracy trade-offs, and Mitsuba 3 beside it.

    .venv/bin/python bench/bench_render_seal.py            # the full run (a few minutes)
    .venv/bin/python bench/bench_render_seal.py --quick    # a smoke run at 128x128, into out/bench_quick/
    .venv/bin/python bench/bench_render_seal.py --baseline /tmp/old-venv/bin/python  # also old code vs this

The baseline is another build of the engine in a venv of its own that borrows .venv's dependencies:
    git archive OLD native | tar -x -C /tmp/old-src && python3.11 -m venv /tmp/old-venv
    echo "$PWD/.venv/lib/python3.11/site-packages" > /tmp/old-venv/lib/python3.11/site-packages/deps.pth
    /tmp/old-venv/bin/python -m pip install --no-build-isolation --no-deps --ignore-installed /tmp/old-src/native

Accuracy is the PSNR of premultiplied RGB (the image over black) against splatray's `exact` method, the
reference of the rendering model, all of the SH colours' composite itself (not sRGB-decoded: what Mitsuba's
ellipsoids render). The old-against-new comparison renders the file as each engine shows it. Writes bench_render_seal.json, .png and .md into docs/ (or --out).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.ticker
import numpy as np

import common
import splatray as sr
from peers import mitsuba_ellipsoids
from splatray.metrics import psnr
from splatray.render import RenderSettings

NAME = "bench_render_seal"
SEAL = "splats/seal.splat"
THREADS = 2
# 3DGS data is y-down: up is -Y. The seal on its pedestal, from above and in front (see the chart's images).
CAMERA = {"eye": (0.3, -1.1, -2.8), "target": (0.3, -0.1, 0.2), "up": (0.0, -1.0, 0.0), "fov_x_deg": 40.0}

# Each setting is varied alone; the engine's default value is added to its list when missing.
SWEEP_VALUES = {
    "k": [1, 2, 4, 8, 16, 32, 64, 128, 512],
    "alpha_min": [1 / 255, 0.01, 0.02, 0.05],
    "transmittance_min": [1e-4, 1e-3, 1e-2, 0.05],
    "bound_scale": [0.6, 0.7, 0.8, 0.9, 1.0],
}
DEFAULTS = {name: getattr(RenderSettings(), name) for name in SWEEP_VALUES}
SWEEPS = {name: sorted(set(values) | {DEFAULTS[name]}) for name, values in SWEEP_VALUES.items()}

FLOOR_SECONDS = 0.5  # the seal at 512x512 on 2 cores
FLOOR_SPEEDUP = 20.0  # times faster than Mitsuba, at a PSNR at least as high as Mitsuba's
PSNR_DISPLAY_CAP = 100.0  # where an infinite PSNR (bit-identical image) is drawn


@dataclass(frozen=True)
class Plan:
    size: int
    default_runs: int
    sweep_runs: int
    mitsuba_warm_runs: int


FULL = Plan(size=512, default_runs=7, sweep_runs=3, mitsuba_warm_runs=3)
QUICK = Plan(size=128, default_runs=2, sweep_runs=1, mitsuba_warm_runs=1)


@dataclass
class Measurement:
    """Repeated renders with one set of settings: every run's seconds, the last run's counts and accuracy."""

    label: str
    settings: dict
    call_seconds: list[float]  # the whole sr.render call from a cloud: BVH build + render
    render_seconds: list[float]  # stats["seconds"]: the render alone
    build_seconds: list[float]  # stats["build_seconds"]
    rays: int
    composited: int
    traversals: int  # BVH traversals over all rays (a k-buffer ray needs one per k hits)
    psnr_rgb: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def seconds(self) -> float:
        """Median render seconds: the number the chart and the ratios use."""
        return common.median(self.render_seconds)

    def summary(self) -> dict:
        return {
            "label": self.label,
            "settings": self.settings,
            "render_seconds_median": self.seconds,
            "call_seconds_median": common.median(self.call_seconds),
            "build_seconds_median": common.median(self.build_seconds),
            "rays_per_second": self.rays / self.seconds,
            "composited_per_second": self.composited / self.seconds,
            "composited_per_ray": self.composited / self.rays,
            "traversals_per_ray": self.traversals / self.rays,
            "psnr_rgb_vs_exact": self.psnr_rgb,
            "runs": {"render_seconds": self.render_seconds, "call_seconds": self.call_seconds,
                     "build_seconds": self.build_seconds},
            "rays": self.rays,
            "composited": self.composited,
            "traversals": self.traversals,
            **self.extra,
        }


def rgb(image: sr.Image) -> np.ndarray:
    """Premultiplied RGB, i.e. the image over black."""
    return image.rgba[..., :3]


@dataclass(frozen=True)
class Variant:
    """One way of rendering: a cloud and the settings of sr.render."""

    label: str
    cloud: sr.GaussianCloud | sr.Scene
    settings: dict


def render_composite(target, camera, **settings) -> sr.Image:
    """sr.render of a cloud's composite (as_composited; a fresh scene, so that the call includes its BVH build, as
    sr.render of a cloud does), or of a prepared Scene."""
    return sr.render(as_composited(target) if isinstance(target, sr.GaussianCloud) else target, camera, **settings)


def render_once(variant: Variant, camera) -> tuple[sr.Image, float]:
    """The image and the wall seconds of the whole render call."""
    return common.timed(render_composite, variant.cloud, camera, threads=THREADS, **variant.settings)


def measurement(variant: Variant, samples: list[tuple[sr.Image, float]], reference) -> tuple[Measurement, sr.Image]:
    images, calls = zip(*samples)
    last = images[-1]
    m = Measurement(
        label=variant.label, settings=variant.settings, call_seconds=list(calls),
        render_seconds=[im.stats["seconds"] for im in images],
        build_seconds=[im.stats["build_seconds"] for im in images],
        rays=int(last.stats["rays"]), composited=int(last.stats["composited"]),
        traversals=int(last.stats["traversals"]),
        psnr_rgb=None if reference is None else psnr(rgb(last), reference),
    )
    return m, last


def measure_interleaved(variants: list[Variant], camera, runs: int, reference=None,
                        warmup: int = 0) -> list[tuple[Measurement, sr.Image]]:
    """Renders every variant `runs` times, round robin, after `warmup` untimed rounds.

    Run i of every variant comes before run i+1 of any, so that a machine whose speed drifts (other work on
    its two cores) slows each variant alike and the comparison between them holds.
    """
    for _ in range(warmup):
        for variant in variants:
            render_once(variant, camera)
    samples = {variant.label: [] for variant in variants}
    for _ in range(runs):
        for variant in variants:
            samples[variant.label].append(render_once(variant, camera))
    return [measurement(variant, samples[variant.label], reference) for variant in variants]


def seal_camera(size: int) -> sr.Camera:
    c = CAMERA
    return sr.Camera.look_at(c["eye"], c["target"], c["up"], c["fov_x_deg"], size, size)


# --- the camera convention, checked on one Gaussian ------------------------------------------------------

def brightest_and_centroid(image: np.ndarray) -> tuple[tuple[int, int], np.ndarray]:
    weight = image.sum(-1)
    rows, cols = np.mgrid[:weight.shape[0], :weight.shape[1]]
    centroid = np.array([(weight * rows).sum(), (weight * cols).sum()]) / weight.sum()
    return tuple(int(i) for i in np.unravel_index(np.argmax(weight), weight.shape)), centroid


def one_gaussian_in_view(camera: sr.Camera) -> sr.GaussianCloud:
    """An anisotropic, rotated Gaussian up and to the right of the image centre, 3 m in front of the camera."""
    right, up, backward, eye = (camera.matrix[:3, i] for i in range(4))
    centre = eye - 3.0 * backward + 0.45 * right + 0.25 * up
    q = np.array([0.9, 0.2, -0.3, 0.25])
    return sr.GaussianCloud.from_colors([centre], [[0.12, 0.04, 0.02]], [q / np.linalg.norm(q)], [0.8],
                                        [[0.9, 0.5, 0.2]])


def as_composited(cloud) -> sr.Scene:
    """The cloud whose SH colours' composite is the image, not sRGB-decoded (a linear colour space): what Mitsuba's
    ellipsoids render, so the two renderers are compared on the same picture."""
    scene = sr.Scene()
    scene.add_cloud(cloud, color_space="linear")
    return scene


def check_camera_convention(camera: sr.Camera, size: int = 128) -> dict:
    """Renders one off-centre Gaussian in both renderers and checks that it lands on the same pixels.

    Mitsuba composites only the first hit here (max_depth 1): see the note on double hits in the peer's
    write-up. Its cut at 3 sigma leaves differences of at most 0.8 * exp(-4.5) * 0.9 = 0.008 at the rim.
    """
    small = camera.with_resolution(size, size)
    cloud = one_gaussian_in_view(small)
    ours = rgb(sr.render(as_composited(cloud), small, method="exact", threads=THREADS))
    theirs = mitsuba_ellipsoids.render(cloud, small, threads=THREADS, warm_runs=0, max_depth=1).rgb
    (ours_px, ours_c), (theirs_px, theirs_c) = brightest_and_centroid(ours), brightest_and_centroid(theirs)
    result = {
        "brightest_pixel_splatray": ours_px, "brightest_pixel_mitsuba": theirs_px,
        "centroid_offset_px": float(np.linalg.norm(ours_c - theirs_c)),
        "max_abs_difference": float(np.abs(ours - theirs).max()),
    }
    if ours_px != theirs_px or result["centroid_offset_px"] > 0.05 or result["max_abs_difference"] > 0.02:
        raise RuntimeError(f"Mitsuba's camera does not match splatray's: {result}")
    return result


# --- the runs --------------------------------------------------------------------------------------------

def run_reference(cloud, camera) -> tuple[Measurement, np.ndarray]:
    [(m, image)] = measure_interleaved([Variant("exact", cloud, {"method": "exact"})], camera, runs=1)
    return m, rgb(image)


def defaults_variant(cloud) -> Variant:
    return Variant("kbuffer defaults", cloud, {"method": "kbuffer"})


def run_defaults(cloud, camera, plan: Plan, reference):
    """The k-buffer at defaults (the engine stores the Gaussians along a Morton curve of their means), interleaved
    with the same render from a scene that keeps the file's order (the ablation of that ordering; a prepared
    Scene, so its call excludes the BVH build). Returns (defaults, its RGB image, the file-order measurement)."""
    unordered = sr.Scene()
    unordered.add_cloud(cloud, spatial_order=False, color_space="linear")
    variants = [defaults_variant(cloud), Variant("kbuffer defaults, engine storage in the file's order", unordered,
                                                 {"method": "kbuffer"})]
    (defaults, image), (file_order, _) = measure_interleaved(variants, camera, plan.default_runs, reference, warmup=1)
    return defaults, rgb(image), file_order


def run_sweeps(cloud, camera, plan: Plan, reference) -> dict[str, list[Measurement]]:
    """Each setting varied alone from the defaults, the values of one setting interleaved."""
    return {
        name: [m for m, _ in measure_interleaved(
            [Variant(f"{name}={value:g}", cloud, {"method": "kbuffer", name: value}) for value in values],
            camera, plan.sweep_runs, reference)]
        for name, values in SWEEPS.items()
    }


REPEAT_COUNT_SIZE = 128  # resolution of the double-hit count (it traces step by step from Python: slow)


def count_mitsuba_repeats(cloud, camera) -> dict:
    small = camera.with_resolution(REPEAT_COUNT_SIZE, REPEAT_COUNT_SIZE)
    counts = mitsuba_ellipsoids.count_repeated_hits(cloud, small, threads=THREADS)
    return {"resolution": REPEAT_COUNT_SIZE, "hits": counts.hits, "repeats": counts.repeats,
            "repeat_fraction": counts.repeats / max(counts.hits, 1)}


def run_mitsuba(cloud, camera, plan: Plan, reference) -> dict:
    """Mitsuba's first render, then warm renders each paired with a splatray render at defaults."""
    renderer = mitsuba_ellipsoids.MitsubaRenderer(cloud, camera, threads=THREADS)
    image, first_seconds = renderer.render()
    ours = defaults_variant(cloud)
    pairs = []
    for _ in range(plan.mitsuba_warm_runs):
        theirs_seconds = renderer.render()[1]
        our_image, our_call = render_once(ours, camera)
        pairs.append({"mitsuba_warm_render": theirs_seconds, "splatray_render": our_image.stats["seconds"],
                      "splatray_call": our_call})
    warm = [p["mitsuba_warm_render"] for p in pairs]
    return {
        "image": image,
        "summary": {
            "variant": mitsuba_ellipsoids.VARIANT, "extent_sigma": mitsuba_ellipsoids.EXTENT,
            "max_depth": mitsuba_ellipsoids.MAX_DEPTH,
            "scene_seconds": renderer.scene_seconds, "first_render_seconds": first_seconds,
            "warm_render_seconds": warm, "warm_render_seconds_median": common.median(warm),
            "paired_runs": pairs,
            "psnr_rgb_vs_exact": psnr(image, reference),
            "repeated_hits": count_mitsuba_repeats(cloud, camera),
        },
    }


# --- verdicts --------------------------------------------------------------------------------------------

def ratios(defaults: Measurement, mitsuba: dict) -> dict:
    """splatray time / Mitsuba time, like with like (the machine is noisy; ratios travel better than seconds).

    Render alone against warm render: the median over pairs of renders run back to back. Whole call against
    scene construction plus first render: one Mitsuba sample against the median splatray call.
    """
    pairs = mitsuba["paired_runs"]
    return {
        "render_vs_warm_render": common.median(p["splatray_render"] / p["mitsuba_warm_render"] for p in pairs),
        "call_vs_scene_plus_first_render": common.median(defaults.call_seconds)
        / (mitsuba["scene_seconds"] + mitsuba["first_render_seconds"]),
    }


def fastest_at_mitsuba_accuracy(candidates: list[Measurement], mitsuba: dict) -> Measurement:
    """The fastest measured setting whose PSNR against exact is at least Mitsuba's (the floor's comparison)."""
    good = [m for m in candidates if m.psnr_rgb is not None and m.psnr_rgb >= mitsuba["psnr_rgb_vs_exact"]]
    return min(good, key=lambda m: m.seconds)


def floors(defaults: Measurement, mitsuba: dict, ratio: dict, size: int, sweeps: dict) -> list[dict]:
    call = common.median(defaults.call_seconds)
    speedup = 1 / ratio["render_vs_warm_render"]
    fastest = fastest_at_mitsuba_accuracy([defaults] + [m for ms in sweeps.values() for m in ms], mitsuba)
    matched_speedup = mitsuba["warm_render_seconds_median"] / fastest.seconds
    return [
        {"floor": f"seal {size}x{size} on {THREADS} cores under {FLOOR_SECONDS} s (whole sr.render call)",
         "measured": f"{call:.3f} s (render alone {defaults.seconds:.3f} s)", "met": call < FLOOR_SECONDS},
        {"floor": f"at least {FLOOR_SPEEDUP:g}x faster than Mitsuba, default settings (render vs warm render)",
         "measured": f"{speedup:.1f}x", "met": speedup >= FLOOR_SPEEDUP},
        {"floor": f"at least {FLOOR_SPEEDUP:g}x faster than Mitsuba at a PSNR at least Mitsuba's "
                  "(fastest swept setting that keeps it, medians)",
         "measured": f"{matched_speedup:.1f}x with {fastest.label} ({displayed_psnr(fastest.psnr_rgb):.2f} dB)",
         "met": matched_speedup >= FLOOR_SPEEDUP},
        {"floor": "PSNR vs exact at least Mitsuba's (default settings)",
         "measured": f"{defaults.psnr_rgb:.2f} dB vs {mitsuba['psnr_rgb_vs_exact']:.2f} dB",
         "met": defaults.psnr_rgb >= mitsuba["psnr_rgb_vs_exact"]},
    ]


# --- output ----------------------------------------------------------------------------------------------

MEASUREMENT_COLUMNS = ["label", "render s", "call s", "build s", "rays/s", "composited/s", "composited/ray",
                       "traversals/ray", "PSNR dB"]


def measurement_row(m: Measurement) -> dict:
    s = m.summary()
    return {"label": m.label, "render s": s["render_seconds_median"], "call s": s["call_seconds_median"],
            "build s": s["build_seconds_median"], "rays/s": s["rays_per_second"],
            "composited/s": s["composited_per_second"], "composited/ray": s["composited_per_ray"],
            "traversals/ray": s["traversals_per_ray"],
            "PSNR dB": "reference" if m.psnr_rgb is None else m.psnr_rgb}


def mitsuba_row(mitsuba: dict) -> dict:
    return {"label": "Mitsuba volprim_rf_basic", "render s": mitsuba["warm_render_seconds_median"],
            "call s": mitsuba["scene_seconds"] + mitsuba["first_render_seconds"],
            "build s": mitsuba["scene_seconds"], "PSNR dB": mitsuba["psnr_rgb_vs_exact"]}


def tables(results: dict, measurements: list[Measurement], markdown: bool) -> dict[str, str]:
    rows = [measurement_row(m) for m in measurements] + [mitsuba_row(results["mitsuba"])]
    return {
        "measurements": common.format_table(rows, MEASUREMENT_COLUMNS, markdown),
        "floors": common.format_table(results["floors"], ["floor", "measured", "met"], markdown),
    }


def displayed_psnr(value: float) -> float:
    return min(value, PSNR_DISPLAY_CAP)


def plot_speed_accuracy(ax, sweeps: dict[str, list[Measurement]], defaults: Measurement, mitsuba: dict) -> None:
    for name, points in sweeps.items():
        xs, ys = [p.seconds for p in points], [displayed_psnr(p.psnr_rgb) for p in points]
        ax.plot(xs, ys, marker="o", markersize=4, label=f"kbuffer, {name} varied")
        for p, x, y in zip(points, xs, ys):
            if p.settings[name] != DEFAULTS[name]:  # the defaults are the star
                ax.annotate(f"{p.settings[name]:.3g}", (x, y), textcoords="offset points", xytext=(3, 3),
                            fontsize=6)
    ax.plot([defaults.seconds], [displayed_psnr(defaults.psnr_rgb)], "k*", markersize=12, label="kbuffer defaults")
    ax.plot([mitsuba["warm_render_seconds_median"]], [mitsuba["psnr_rgb_vs_exact"]], "rX", markersize=10,
            label="Mitsuba (warm render)")
    ax.set_xscale("log")
    ax.set_xlabel(f"render seconds (median, {THREADS} threads, log scale)")
    ax.set_ylabel(f"PSNR vs exact, RGB (dB; inf drawn at {PSNR_DISPLAY_CAP:g})")
    ax.set_title("speed vs accuracy", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3)


def plot_seconds(ax, bars: list[tuple[str, float]]) -> None:
    labels, values = zip(*bars)
    y = np.arange(len(bars))
    ax.barh(y, values, color=["tab:blue" if not label.startswith("Mitsuba") else "tab:red" for label in labels])
    for yi, v in zip(y, values):
        ax.annotate(f"{v:.3g} s", (v, yi), textcoords="offset points", xytext=(3, -3), fontsize=7)
    ax.set_yticks(y, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlim(min(values) / 3, max(values) * 3)  # every bar visibly long, every label inside
    ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("seconds (median, log scale)")
    ax.set_title("time per image", fontsize=10)


def timing_bars(results: dict, defaults: Measurement, reference: Measurement, file_order: Measurement | None):
    mitsuba = results["mitsuba"]
    bars = [("splatray exact, render", reference.seconds), ("splatray kbuffer, render", defaults.seconds),
            ("splatray kbuffer, whole call", common.median(defaults.call_seconds))]
    if file_order is not None:
        bars.append(("splatray kbuffer, file-order storage, render", file_order.seconds))
    bars += [("Mitsuba, warm render", mitsuba["warm_render_seconds_median"]),
             ("Mitsuba, first render", mitsuba["first_render_seconds"]),
             ("Mitsuba, scene + first render", mitsuba["scene_seconds"] + mitsuba["first_render_seconds"])]
    return bars


def draw_chart(path: Path, images: dict[str, np.ndarray], results: dict, sweeps, defaults, reference, file_order):
    fig = common.new_figure(figsize=(16, 10))
    grid = fig.add_gridspec(2, 4, height_ratios=[1, 1.25], wspace=0.35)
    for i, (title, image) in enumerate(images.items()):
        common.show_image(fig.add_subplot(grid[0, i]), image, title)
    plot_speed_accuracy(fig.add_subplot(grid[1, :2]), sweeps, defaults, results["mitsuba"])
    plot_seconds(fig.add_subplot(grid[1, 2:]), timing_bars(results, defaults, reference, file_order))
    fig.suptitle(f"seal.splat at {results['width']}x{results['height']}, {THREADS} threads", fontsize=12)
    common.save_figure(fig, path)


def difference_image(a: np.ndarray, b: np.ndarray, gain: float = 4.0) -> np.ndarray:
    return np.abs(a - b) * gain


def describe_camera() -> str:
    c = CAMERA
    return f"eye {c['eye']}, target {c['target']}, up {c['up']}, horizontal field of view {c['fov_x_deg']:g} degrees"


def describe_defaults() -> str:
    return ", ".join(f"`{name}={value:g}`" for name, value in DEFAULTS.items())


def write_markdown(path: Path, results: dict, text_tables: dict[str, str]) -> None:
    mitsuba, ratio, check = results["mitsuba"], results["ratios"], results["camera_check"]
    repeats, load = mitsuba["repeated_hits"], results["load"]
    file_order = results["file_order"]
    order_text = (f"Storage order: render {results['kbuffer_defaults']['render_seconds_median']:.3f} s with the "
                  "engine storing the Gaussians along a Morton curve of their means (the default) against "
                  f"{file_order['render_seconds_median']:.3f} s in the file's order (spatial_order=False).")
    path.write_text(f"""# Benchmark: rendering the seal

Generated by `bench/{NAME}.py` ({results['machine']['date']}, {results['machine']['cpu']},
{THREADS} threads). Rerun with `make bench` or `.venv/bin/python bench/{NAME}.py`; the raw numbers are in
[{NAME}.json]({NAME}.json).

![chart]({NAME}.png)

**Setup.** `seal.splat` ({results['gaussians']:,} Gaussians, SH degree 0) at {results['width']}x{results['height']},
one ray per pixel, camera {describe_camera()}. The k-buffer's defaults: {describe_defaults()}. Accuracy is the PSNR of premultiplied RGB (the image over black)
against splatray's `exact` method, the reference of [the rendering model](rendering_model.md), on the SH colours'
composite itself (not sRGB-decoded), which is what Mitsuba renders.
"render s" is `stats["seconds"]`, the render alone; "call s" is the whole `sr.render` call from a cloud (BVH
build included); "build s" is the BVH build. Rates are per second of render. splatray rows are medians of
{results['plan']['default_runs']} runs (defaults, after one warm-up) or {results['plan']['sweep_runs']} (sweeps);
the runs of the variants compared with each other (defaults and file order; the values of one sweep;
Mitsuba and splatray) are interleaved, so that a machine whose speed drifts slows them alike. The machine is
shared (two cores): load average {load['start']['load_average_1min']:.2f} at the start of the run,
{load['end']['load_average_1min']:.2f} at the end.

## Results

{text_tables['measurements']}

For Mitsuba, "render s" is the median warm render (the kernels already compiled), "build s" the scene
construction (data upload and BVH build) and "call s" scene construction plus the first render (which
includes Dr.Jit's kernel compilation, or loading it from Dr.Jit's on-disk cache if an earlier run compiled
it). The chart uses the warm render.

Ratios, splatray / Mitsuba (the machine is noisy; ratios travel better than seconds): render alone vs warm
render, median over {len(mitsuba['paired_runs'])} pairs run back to back, **{ratio['render_vs_warm_render']:.4f}** ({1 / ratio['render_vs_warm_render']:.1f}x
faster); whole call vs scene + first render **{ratio['call_vs_scene_plus_first_render']:.4f}**
({1 / ratio['call_vs_scene_plus_first_render']:.1f}x faster).

{order_text}

{common.baseline_text(results['against_baseline'], 'the default render')}

## Floors

{text_tables['floors']}

## The peer: Mitsuba 3

`mitsuba=={results['machine']['packages']['mitsuba']}` with `drjit=={results['machine']['packages']['drjit']}`,
variant `{mitsuba['variant']}` on the system LLVM, shape `ellipsoids` (std-devs as scales, cut at
{mitsuba['extent_sigma']:g} sigma), integrator `volprim_rf_basic` (`max_depth` {mitsuba['max_depth']},
`srgb_primitives` off), one unjittered sample per pixel centre with a box filter
(`bench/peers/mitsuba_ellipsoids.py`). The camera conversion was checked in this run on one rotated,
anisotropic, off-centre Gaussian: brightest pixel {check['brightest_pixel_splatray']} in both, centroids
{check['centroid_offset_px']:.4f} px apart, largest difference {check['max_abs_difference']:.4f} (the 3-sigma cut).

How it differs from the rendering model, and so where its PSNR goes:
- hits are ordered by where the ray enters each 3-sigma shell, not by the peak; Gaussians beyond 3 sigma are
  cut (splatray's bound is opacity-dependent, 3.33 sigma at opacity 1), and a ray stops once its throughput
  is below 0.01 (splatray: 1e-4); alpha is capped at 0.9999 (splatray: 0.99);
- **thin Gaussians are often composited twice.** After a hit the integrator restarts the ray 1e-4 past
  the intersection it was given, but the float32 ray-ellipsoid intersection of the AD variants is off by
  more than that for flat ellipsoids seen at an angle: the restarted ray finds the same shell again just
  ahead of it and composites the same Gaussian a second time (a ray that is really inside a shell does not
  hit it: the shape culls back faces). Tracing
  the seal's rays the same way at {repeats['resolution']}x{repeats['resolution']} (every hit up to
  `max_depth`, no throughput cut), {repeats['repeats']:,} of {repeats['hits']:,} hits
  ({100 * repeats['repeat_fraction']:.1f}%) were the ray's previous Gaussian once more. Trained scenes are
  full of flat Gaussians.
""")


BASELINE_RUNS = 7  # interleaved pairs of this code's and the baseline's default render


def render_plain(cloud, camera) -> tuple[sr.Image, float]:
    """sr.render of the cloud at defaults, each engine showing its colours its own way (an older engine knows no
    colour spaces): the render a user of either gets, for the comparison of the two."""
    return common.timed(sr.render, cloud, camera, threads=THREADS, method="kbuffer")


def baseline_job(size: str) -> dict:
    """The default render of the seal at size x size, whole call and render alone (run by either engine)."""
    image, call = render_plain(sr.load(common.data_path(SEAL)), seal_camera(int(size)))
    return {"render_seconds": image.stats["seconds"], "call_seconds": call}


def run_against_baseline(cloud, camera, baseline: common.Baseline, runs: int) -> dict:
    """This code's default render and the baseline's, in turns."""
    ours, theirs = [], []
    baseline.run("render", str(camera.width))  # warm-up
    for _ in range(runs):
        image, call = render_plain(cloud, camera)
        ours.append({"render_seconds": image.stats["seconds"], "call_seconds": call})
        theirs.append(baseline.run("render", str(camera.width)))
    return common.baseline_comparison(baseline.version, ours, theirs)


def all_measurements(reference, defaults, file_order, sweeps) -> list[Measurement]:
    rows = [reference, defaults] + ([file_order] if file_order is not None else [])
    return rows + [m for points in sweeps.values() for m in points]


def main() -> None:
    quick, out, baseline = common.baseline_arguments(__doc__, "a smoke run at 128x128 with single runs",
                                                     {"render": baseline_job})
    plan = QUICK if quick else FULL

    load_at_start = common.cpu_load()
    common.warn_if_busy(load_at_start, THREADS)
    cloud = sr.load(common.data_path(SEAL))
    camera = seal_camera(plan.size)
    print(f"{cloud}; {plan.size}x{plan.size}, {THREADS} threads")

    check = check_camera_convention(camera)
    print(f"camera check (one Gaussian, splatray vs Mitsuba): {check}")
    reference, exact_rgb = run_reference(cloud, camera)
    defaults, kbuffer_rgb, file_order = run_defaults(cloud, camera, plan, exact_rgb)
    sweeps = run_sweeps(cloud, camera, plan, exact_rgb)
    mitsuba = run_mitsuba(cloud, camera, plan, exact_rgb)
    comparison = None
    if baseline is not None:
        comparison = run_against_baseline(cloud, camera, baseline, 1 if quick else BASELINE_RUNS)
        baseline.close()
        print(common.baseline_text(comparison, 'the default render'))

    ratio = ratios(defaults, mitsuba["summary"])
    results = {
        "load": {"start": load_at_start, "end": common.cpu_load()},
        "benchmark": NAME, "machine": common.machine_info(), "plan": vars(plan), "threads": THREADS,
        "scene": SEAL, "gaussians": len(cloud), "width": plan.size, "height": plan.size, "camera": CAMERA,
        "accuracy": "PSNR of premultiplied RGB against method='exact'",
        "camera_check": check,
        "exact": reference.summary(), "kbuffer_defaults": defaults.summary(),
        "file_order": None if file_order is None else file_order.summary(),
        "sweeps": {name: [m.summary() for m in points] for name, points in sweeps.items()},
        "mitsuba": mitsuba["summary"], "ratios": ratio, "against_baseline": comparison,
        "floors": floors(defaults, mitsuba["summary"], ratio, plan.size, sweeps),
    }

    measurements = all_measurements(reference, defaults, file_order, sweeps)
    print(tables(results, measurements, markdown=False)["measurements"])
    print(f"ratios splatray/Mitsuba: {ratio}")
    print(tables(results, measurements, markdown=False)["floors"])

    common.write_json(out / f"{NAME}.json", results)
    images = {"splatray exact": exact_rgb, "splatray kbuffer (defaults)": kbuffer_rgb,
              "Mitsuba volprim_rf_basic": mitsuba["image"],
              "|Mitsuba - exact| x4": difference_image(mitsuba["image"], exact_rgb)}
    draw_chart(out / f"{NAME}.png", images, results, sweeps, defaults, reference, file_order)
    write_markdown(out / f"{NAME}.md", results, tables(results, measurements, markdown=True))
    print(f"wrote {out / NAME}.json, .png, .md")


if __name__ == "__main__":
    main()
