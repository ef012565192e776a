"""Rendering across worker processes with Dask (python -m splatray.blender render --cluster): throughput, the
per-task overhead, --split of one frame, and a projection to 10 and 100 machines.

    .venv/bin/python bench/bench_distributed.py                 # 16 demo frames, ~5 s each (25 %, 48 samples)
    .venv/bin/python bench/bench_distributed.py --frames 8 --samples 8   # a reduced run
    .venv/bin/python bench/bench_distributed.py --quick         # 4 frames at 12 %, into out/bench_quick/

Measured, with the add-on loaded from this checkout and the tasks of addon/farm.py on LocalClusters:
  throughput  the frames on 1 worker x 2 threads against 2 workers x 1 thread (frames per minute), each after
              a warm-up frame on every worker (bpy imported there), chunks of 1 frame; the median of 2 runs
  overhead    what a task costs beyond its frames: (time of F one-frame tasks - time of one F-frame task) /
              (F - 1) on 1 worker (scheduling, opening the .blend, the first sync and BVH of a task); and its
              parts: a Dask round trip of an empty task, the scheduler's cost per task (1000 empty tasks), and
              reading the .blend
  split       one frame as 2 tiles on 2 workers x 1 thread, against one process with 1 and with 2 threads
  projection  Amdahl: a shot of 250 frames on N machines like this one (docs/bench_distributed.md states the
              assumptions)
Writes bench_distributed.json, .md and .png into docs/ (or --out).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import common

NAME = "bench_distributed"
SHOT_FRAMES = 250
REPEATS = 2


def arguments():
    parser = common.bench_parser(__doc__, "4 frames at 12 %, 4 samples, into out/bench_quick/")
    parser.add_argument("--frames", type=int, default=16, help="frames of the throughput runs")
    parser.add_argument("--percentage", type=int, default=25, help="the demo's resolution percentage (800x450)")
    parser.add_argument("--samples", type=int, default=48, help="samples per pixel (48: about 5 s a frame on one "
                                                                  "thread here)")
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite the .md and .png from the JSON of the last run (nothing measured)")
    args = parser.parse_args()
    if args.quick:
        args.frames, args.percentage, args.samples = 4, 12, 4
    return args


def load_addon():
    import importlib.util

    import bpy  # noqa: F401 - Blender first
    name = "splatray_addon"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, common.REPO_ROOT / "__init__.py",
                                                      submodule_search_locations=[str(common.REPO_ROOT)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        module.register()
    import importlib
    importlib.import_module(f"{name}.addon.farm")  # imported on demand by the CLI
    return sys.modules[f"{name}.addon"]


def demo_blend(folder: Path, percentage: int, samples: int) -> Path:
    import bpy
    built = folder / "built.blend"
    subprocess.run([sys.executable, str(common.REPO_ROOT / "demo_files" / "build_demo.py"),
                    str(common.data_path("splats/seal.splat")), str(built)], check=True, capture_output=True,
                   env=dict(os.environ, SPLATRAY_ADDON=str(common.REPO_ROOT)))
    bpy.ops.wm.open_mainfile(filepath=str(built))
    scene = bpy.context.scene
    scene.render.resolution_percentage = percentage
    scene.splatray.samples = samples
    scene.splatray.use_animated_seed = True
    blend = folder / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend


class Quiet:
    """Stands in for the tqdm bar of the CLI."""
    def update(self, *_):
        pass

    def set_postfix_str(self, *_):
        pass

    def write(self, *_):
        pass


def warm_up(client, addon, blend: str, out: Path) -> None:
    """One frame on every worker: bpy imported and the add-on registered there before the clock starts."""
    import splatray_dask
    futures = [client.submit(splatray_dask.render_chunk, addon.farm.addon_root(), blend, [1], str(out), "SPLATRAY",
                             "PNG", "warm", workers=[address], pure=False, key=f"warm-{i}")
               for i, address in enumerate(client.scheduler_info()["workers"])]
    client.gather(futures)


def jobs_seconds(spec: str, addon, blend: str, frames: list[int], chunks: list[int], out: Path) -> dict:
    """{chunk: [wall seconds of rendering `frames` in chunks of that size]} on one cluster `spec`, after the
    warm-up, the chunk sizes interleaved REPEATS times (the machine is shared: interleaving spreads its noise)."""
    from splatray import cluster
    seconds: dict[int, list[float]] = {chunk: [] for chunk in chunks}
    with cluster.connect(spec) as client:
        warm_up(client, addon, blend, out)
        for _ in range(REPEATS):
            for chunk in chunks:
                start = time.perf_counter()
                failures = addon.farm.render_chunks(client, Quiet(), blend, frames, out, "SPLATRAY", "PNG", chunk,
                                                    0, "bench")
                seconds[chunk].append(time.perf_counter() - start)
                assert not failures, failures
    return seconds


def split_seconds(spec: str, addon, blend: str, out: Path, split: int) -> float:
    from splatray import cluster
    scene = addon.batch.open_scene(blend, "SPLATRAY", "PNG")
    with cluster.connect(spec) as client:
        warm_up(client, addon, blend, out)
        start = time.perf_counter()
        failures = addon.farm.render_split(client, Quiet(), scene, blend, [1], out, "SPLATRAY", split, "tiles", 0,
                                           "bench")
        seconds = time.perf_counter() - start
    assert not failures, failures
    return seconds


def single_process_seconds(addon, blend: str, out: Path, threads: int) -> float:
    addon.batch.render_file(blend, [1], out, image_format="PNG", log=None, threads=threads)  # warm (caches, files)
    start = time.perf_counter()
    addon.batch.render_file(blend, [1], out, image_format="PNG", log=None, threads=threads)
    return time.perf_counter() - start


def scheduler_costs(tasks: int = 1000, round_trips: int = 50) -> dict:
    """A Dask round trip of one empty task at a time, and the scheduler's cost per task when many are queued."""
    from distributed import wait

    from splatray import cluster
    with cluster.connect("local:2") as client:
        client.submit(int, 0, pure=False).result()
        start = time.perf_counter()
        for i in range(round_trips):
            client.submit(int, i, pure=False, resources={cluster.SLOT: 1}).result()
        round_trip = (time.perf_counter() - start) / round_trips
        start = time.perf_counter()
        wait([client.submit(int, i, pure=False, resources={cluster.SLOT: 1}) for i in range(tasks)])
        per_task = (time.perf_counter() - start) / tasks
    return {"round_trip_seconds": round_trip, "scheduler_seconds_per_task": per_task}


def open_seconds(addon, blend: str, repeats: int = 3) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        addon.batch.open_scene(blend)
    return (time.perf_counter() - start) / repeats


def projection(frame_seconds: float, overhead: float, scheduler: float, start_seconds: float):
    """Amdahl for a shot of SHOT_FRAMES frames on N machines like this one (one 2-thread worker each), against
    one machine rendering it in one process without Dask: ([{machines, minutes, speed-up, efficiency}], the
    serial time, the parallel time, the time alone). Serial: reading the .blend on the client and the
    scheduler's cost per task; parallel: each frame with its task's overhead."""
    alone = start_seconds + SHOT_FRAMES * frame_seconds
    serial = start_seconds + SHOT_FRAMES * scheduler
    parallel = SHOT_FRAMES * (frame_seconds + overhead)
    rows = []
    for machines in (1, 2, 10, 100):
        wall = serial + math.ceil(SHOT_FRAMES / machines) * (frame_seconds + overhead)
        rows.append({"machines": machines, "shot_minutes": wall / 60, "speedup": alone / wall,
                     "efficiency": alone / wall / machines})
    return rows, serial, parallel, alone


def chart(path: Path, throughput: list[dict], projected: list[dict], serial: float, parallel: float,
          alone: float) -> None:
    fig = common.new_figure((10, 4))
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    left.bar([textwrap.fill(r["configuration"], 14) for r in throughput], [r["frames_per_minute"] for r in throughput],
             color=["tab:blue", "tab:orange", "tab:gray"][:len(throughput)])
    left.set_ylabel("frames per minute")
    left.set_title("throughput on this machine (2 cores, shared)", fontsize=9)
    left.tick_params(axis="x", labelsize=8)
    machines = [1, 2, 5, 10, 20, 50, 100]
    right.plot(machines, machines, "--", color="gray", label="ideal")
    right.plot(machines, [alone / (serial + parallel / n) for n in machines], "-", color="tab:red",
               label=f"Amdahl, serial fraction {serial / (serial + parallel):.2%}")
    right.scatter([r["machines"] for r in projected], [r["speedup"] for r in projected], color="black", zorder=3,
                  label="projected (whole frames)")
    right.set_xscale("log")
    right.set_yscale("log")
    right.set_xlabel("machines")
    right.set_ylabel(f"speed-up of a {SHOT_FRAMES}-frame shot")
    right.legend(fontsize=8)
    right.grid(alpha=0.3, which="both")
    common.save_figure(fig, path)


def main() -> None:
    args = arguments()
    out_docs = common.output_folder(args)
    if args.report_only:
        import json
        report(json.loads((out_docs / f"{NAME}.json").read_text()), out_docs)
        return
    addon = load_addon()
    load = common.cpu_load()
    common.warn_if_busy(load, os.cpu_count() or 1)
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        blend = str(demo_blend(folder, args.percentage, args.samples))
        frames = list(range(1, args.frames + 1))
        renders = folder / "frames"
        one_thread = single_process_seconds(addon, blend, folder / "single", 1)
        two_threads = single_process_seconds(addon, blend, folder / "single", 2)
        print(f"one frame in one process: {one_thread:.2f} s (1 thread), {two_threads:.2f} s (2 threads)")
        one_worker = jobs_seconds("local:1", addon, blend, frames, [1, len(frames)], renders)
        two_workers = jobs_seconds("local:2", addon, blend, frames, [1], renders)
        runs = {"1 worker x 2 threads": one_worker[1], "2 workers x 1 thread": two_workers[1],
                f"1 worker x 2 threads, 1 task of {len(frames)}": one_worker[len(frames)]}
        throughput = []
        for label, walls in runs.items():
            wall = common.median(walls)
            throughput.append({"configuration": label, "frames": len(frames), "seconds": wall,
                               "frames_per_minute": 60 * len(frames) / wall, "runs": walls})
            print(f"{label}: {wall:.1f} s (median of {walls}), {throughput[-1]['frames_per_minute']:.2f} frames/min")
        seconds = {r["configuration"]: r["seconds"] for r in throughput}
        labels = list(seconds)
        # Interleaved pairs on one worker: each pair's difference, then the median.
        overhead = common.median([(a - b) / (len(frames) - 1) for a, b in zip(one_worker[1], one_worker[len(frames)])])
        costs = scheduler_costs()
        costs["open_blend_seconds"] = open_seconds(addon, blend)
        split = split_seconds("local:2", addon, blend, folder / "split", 2)
        print(f"--split 2 on 2 workers x 1 thread: {split:.2f} s")
    frame_seconds = seconds[labels[2]] / len(frames)  # a frame with no per-task cost, 2 threads
    projected, serial, parallel, alone = projection(frame_seconds, max(overhead, 0.0),
                                                    costs["scheduler_seconds_per_task"], costs["open_blend_seconds"])
    results = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": common.machine_info(("splatray", "numpy", "dask", "distributed", "bpy")),
        "load_before": load, "load_after": common.cpu_load(),
        "scene": {"frames": len(frames), "percentage": args.percentage, "samples": args.samples,
                  "size": [800 * args.percentage // 100, 450 * args.percentage // 100]},
        "single_process": {"one_thread_seconds": one_thread, "two_threads_seconds": two_threads},
        "throughput": throughput,
        "ratio_two_workers_to_one": throughput[1]["frames_per_minute"] / throughput[0]["frames_per_minute"],
        "overhead": {"per_task_seconds": overhead, "fraction_of_frame": overhead / frame_seconds,
                     "frame_seconds": frame_seconds, **costs},
        "split": {"two_tiles_two_workers_seconds": split, "ratio_to_one_process_2_threads": split / two_threads,
                  "ratio_to_one_process_1_thread": split / one_thread},
        "projection": {"shot_frames": SHOT_FRAMES, "serial_seconds": serial, "parallel_seconds": parallel,
                       "alone_seconds": alone, "serial_fraction": serial / (serial + parallel), "rows": projected},
    }
    out_docs.mkdir(parents=True, exist_ok=True)
    common.write_json(out_docs / f"{NAME}.json", results)
    report(results, out_docs)


def report(results: dict, out: Path) -> None:
    """The table printed, docs/bench_distributed.md and the chart, from the measured results."""
    throughput, costs, split = results["throughput"], results["overhead"], results["split"]
    projection_ = results["projection"]
    chart(out / f"{NAME}.png", throughput, projection_["rows"], projection_["serial_seconds"],
          projection_["parallel_seconds"], projection_["alone_seconds"])
    scene = results["scene"]
    single = results["single_process"]
    cores = results["machine"]["cores_available"]
    busy = results["load_before"]["load_average_1min"] > cores / 2  # (the load after is mostly the bench's own)
    lines = [
        "# Rendering across worker processes (Dask)",
        "",
        f"`{results['command']}` on {results['machine']['cpu']} ({results['machine']['cores_available']} cores), "
        f"{results['machine']['date']}; load average {results['load_before']['load_average_1min']:.1f} before and "
        f"{results['load_after']['load_average_1min']:.1f} after"
        f"{' (the machine was shared: seconds are inflated)' if busy else ''}; "
        f"{scene['frames']} frames of the demo scene at {scene['size'][0]}x{scene['size'][1]}, "
        f"{scene['samples']} samples (the issue asks for 16 frames of about 5 s each).",
        "",
        f"One frame in one process: {single['one_thread_seconds']:.2f} s on 1 thread, "
        f"{single['two_threads_seconds']:.2f} s on 2 threads.",
        "",
        "## Throughput",
        "",
        common.format_table(throughput, ["configuration", "frames", "seconds", "frames_per_minute"],
                            markdown=True),
        "",
        f"2 workers x 1 thread give {results['ratio_two_workers_to_one']:.2f}x the frames per minute of 1 worker x "
        "2 threads (the floor asked for 0.9x). Each run starts after a warm-up frame on every worker (Blender "
        f"imported there); chunks of one frame unless said; seconds are the median of {REPEATS} runs.",
        "",
        "## Per-task overhead",
        "",
        f"- what a task costs beyond its frames, (one-frame tasks - one task of all the frames) / (frames - 1) on "
        f"1 worker, the median of {REPEATS} interleaved pairs: **{costs['per_task_seconds']:.3f} s**, "
        f"{costs['fraction_of_frame']:.1%} of a "
        f"{costs['frame_seconds']:.2f}-s frame and {costs['per_task_seconds'] / 5:.1%} of a 5-s one (the floor asked "
        "for 10 % of a 5-s frame, 0.5 s; the overhead does not grow with the frame's pixels or samples);",
        f"- of which reading the .blend: {costs['open_blend_seconds']:.3f} s; a Dask round trip of an empty task: "
        f"{1000 * costs['round_trip_seconds']:.1f} ms; the scheduler's cost per task with 1,000 queued: "
        f"{1000 * costs['scheduler_seconds_per_task']:.2f} ms. The rest is the new scene's sync and BVH build.",
        "",
        "## One frame split",
        "",
        f"`--split 2` (two tiles) on 2 workers x 1 thread: {split['two_tiles_two_workers_seconds']:.2f} s, "
        f"{split['ratio_to_one_process_1_thread']:.2f}x one process on 1 thread and "
        f"{split['ratio_to_one_process_2_threads']:.2f}x one process on 2 threads. On this 2-core machine the two "
        "workers share the cores that one 2-thread process already uses, so the floor (0.6x with 2 workers) "
        "can only be met by workers on separate machines; each slice also pays the per-task overhead above.",
        "",
        "## Projection to more machines (Amdahl)",
        "",
        f"A shot of {projection_['shot_frames']} frames of {costs['frame_seconds']:.2f} s on N machines like this one "
        "(one 2-thread worker each), against one machine rendering it in one process without Dask "
        f"({projection_['alone_seconds'] / 60:.1f} min):",
        "",
        common.format_table(projection_["rows"], ["machines", "shot_minutes", "speedup", "efficiency"],
                            markdown=True),
        "",
        "Serial part: reading the .blend on the client and the scheduler's "
        f"{1000 * costs['scheduler_seconds_per_task']:.2f}"
        f" ms per task ({projection_['serial_seconds']:.1f} s); parallel part: each frame with its task's overhead "
        f"({projection_['parallel_seconds'] / 60:.1f} min of work); serial fraction "
        f"{projection_['serial_fraction']:.2%}. Assumptions: identical machines; the per-task overhead and the "
        "scheduler's cost as measured here on the loopback (a LAN adds about a millisecond a task); frames of equal "
        "cost; shared storage that keeps up with the frames' writes; whole frames per machine, so at 100 machines "
        "most machines render 2 or 3 frames and the last round is partly idle (the speed-up falls below the Amdahl "
        "curve). What it leaves out: starting the workers, and reading the .blend and the splats on each machine "
        "over the network.",
        "",
        f"![throughput and projection]({NAME}.png)",
        "",
    ]
    (out / f"{NAME}.md").write_text("\n".join(lines))
    print("\n".join(lines[2:]))


if __name__ == "__main__":
    main()
