"""Where a k-buffer render's time goes: the seal from bench_render_seal's view, 1 thread, under `perf record`,
grouped by what the samples' functions do. Writes docs/hot_path_profile.json (or --out) with each group's samples
and share of the render's samples.

    # an unstripped build of the engine (symbols) in a venv of its own, as bench_render_seal.py's --baseline says,
    # installed with  --config-settings=install.strip=false ; then:
    perf record -o /tmp/seal.perf VENV/bin/python bench/profile_seal.py --render 4
    .venv/bin/python bench/profile_seal.py --summarize /tmp/seal.perf --label "this code"

perf samples the CPU clock (these VMs have no hardware counters). Python's start-up and the scene's load are left
out: only the groups below count. An insertion sort inlined into traverse_kbuffer or KBuffer::add (the code before
ranking) counts as bookkeeping here; `perf annotate` splits it out.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
from pathlib import Path

import common

# group: the symbols (or libraries) whose samples it counts, tested in this order
GROUPS = {
    "Embree's traversal": r"libembree",
    "profile evaluation and candidate tests": r"cloud_intersect|expf",
    "sorting a pass's hits": r"rank_peaks|sort_by_rank|__merge|introsort|insertion_sort",
    "k-buffer bookkeeping, compositing, SH": r"traverse_kbuffer|KBuffer::add|trace_kbuffer|Compositor",
    "pixels and tiles": r"render_block|render_tiles|start_for",
    "allocation": r"malloc|_int_free|cfree",
}


def render(times: int) -> None:
    import splatray as sr
    from bench_render_seal import SEAL, as_composited, seal_camera

    scene, camera = as_composited(sr.load(common.data_path(SEAL))), seal_camera(512)
    for _ in range(times):
        sr.render(scene, camera, threads=1)


def summarize(perf_data: Path) -> dict:
    report = subprocess.run(["perf", "report", "-i", str(perf_data), "--no-children", "--sort", "dso,symbol",
                             "-F", "sample,dso,sym", "--stdio"], capture_output=True, text=True, check=True).stdout
    samples = dict.fromkeys(GROUPS, 0)
    for line in report.splitlines():
        fields = line.split(None, 1)
        if len(fields) < 2 or not fields[0].isdigit():
            continue
        for group, pattern in GROUPS.items():
            if re.search(pattern, fields[1]):
                samples[group] += int(fields[0])
                break
    total = sum(samples.values())
    return {"samples": samples, "shares": {g: n / total for g, n in samples.items()}, "render_samples": total}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--render", type=int, metavar="TIMES", help="render the seal this many times (under perf)")
    parser.add_argument("--summarize", type=Path, metavar="PERF_DATA", help="group a perf.data file's samples")
    parser.add_argument("--label", default="this code", help="the key of this profile in the JSON")
    parser.add_argument("--out", type=Path, default=common.DOCS / "hot_path_profile.json")
    args = parser.parse_args()
    if args.render:
        render(args.render)
    if args.summarize:
        existing = json.loads(args.out.read_text()) if args.out.exists() else {}
        existing[args.label] = summarize(args.summarize)
        common.write_json(args.out, existing)
        for group, share in existing[args.label]["shares"].items():
            print(f"{100 * share:5.1f}%  {group}")


if __name__ == "__main__":
    main()
