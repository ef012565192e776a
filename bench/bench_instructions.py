"""Instructions one render executes, counted by Valgrind's callgrind, for this code and a baseline build: the seal
alone (k-buffer, 1 spp) and the mixed scene of bench_mixed_scene.py (the seal among meshes and lights, path traced).

    .venv/bin/python bench/bench_instructions.py --baseline /tmp/old-venv/bin/python
    .venv/bin/python bench/bench_instructions.py --quick      # smaller images, into out/bench_quick/

Seconds on these shared machines move 10-20% between interleaved runs of the same code, which hides a change of a
few percent; the count of instructions does not move. Each interpreter runs a child twice under callgrind: once
building the scene and rendering it once (warm), once doing the same and then rendering it again; the difference is
the instructions of one render call (scene build, traversal, shading, film), the Python around it included.
Instructions are not time: cache misses and long-latency operations are not in them, so the seconds of
bench_render_seal.py and bench_mixed_scene.py stay the measure of speed, and this bench says what a change added or
removed. The baseline is a venv as bench_render_seal.py's --baseline describes. Needs valgrind (Debian's package;
installed if missing). Writes bench_instructions.json, .png and .md into docs/ (or --out).
"""

from __future__ import annotations

import concurrent.futures
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import common

# name: (what it renders, its size, its quick size, the child's lines that make `render()`)
SCENES = {
    "seal": ("the seal alone, kbuffer, 1 spp", 192, 64,
             "from bench_render_seal import seal_camera\n"
             "cloud, camera = sr.load(SEAL), seal_camera(SIZE)\n"
             "render = lambda: sr.render(cloud, camera, threads=1, method='kbuffer')"),
    "mixed": ("the mixed scene, 4 spp", 64, 32,
              "import bench_mixed_scene as m\n"
              "m.THREADS, seal = 1, sr.load(SEAL)\n"
              "render = lambda: m.splatray_run(m.mesh_spec(SIZE), seal, 4, **m.MIXED_SETTINGS)"),
}
CHILD = """
import sys, warnings
warnings.simplefilter("ignore")
sys.path.insert(0, {bench!r})
import splatray as sr
SEAL, SIZE = {seal!r}, {size}
{setup}
for _ in range({renders}):
    render()
"""


def instructions(python: str, scene: str, size: int, renders: int) -> int:
    """Instructions the child executes (callgrind's 'Collected'), from start to exit."""
    script = CHILD.format(bench=str(Path(__file__).parent), seal=str(common.data_path("splats/seal.splat")),
                          size=size, setup=SCENES[scene][3], renders=renders)
    with tempfile.TemporaryDirectory() as folder:
        run = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={folder}/out",
                              python, "-c", script], capture_output=True, text=True)
    found = re.search(r"Collected : (\d+)", run.stderr)
    if run.returncode != 0 or not found:
        raise SystemExit(f"callgrind of {python} failed (exit {run.returncode}): {run.stderr[-800:]}")
    return int(found.group(1))


def one_render(python: str, scene: str, size: int) -> int:
    """The two children run side by side (each is one thread: callgrind serialises a process's threads)."""
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        twice, once = pool.map(lambda renders: instructions(python, scene, size, renders), (2, 1))
    return twice - once


def main() -> None:
    parser = common.bench_parser(__doc__, "a smoke run at smaller sizes")
    parser.add_argument("--baseline", metavar="PYTHON", help="a Python whose splatray is the code to compare against")
    args = parser.parse_args()
    out = common.output_folder(args)
    subprocess.run(["bash", str(common.REPO_ROOT / "scripts" / "install_system_packages.sh"), "valgrind"], check=True)

    codes = {"this": sys.executable, **({"baseline": args.baseline} if args.baseline else {})}
    rows = []
    for scene, (what, size, quick_size, _) in SCENES.items():
        size = quick_size if args.quick else size
        counts = {code: one_render(python, scene, size) for code, python in codes.items()}
        for code, count in counts.items():
            rows.append({"scene": f"{scene}, {size}x{size}", "code": code, "instructions": count,
                         "ratio to baseline": count / counts.get("baseline", counts["this"]), "python": codes[code],
                         "what": what})
    columns = ["scene", "code", "instructions", "ratio to baseline", "python"]
    print(common.format_table(rows, columns))

    result = {"machine": common.machine_info(), "threads": 1, "rows": rows}
    common.write_json(out / "bench_instructions.json", result)
    figure, ax = common.plt.subplots(figsize=(6, 2.8))
    ax.barh([f"{r['scene']}: {r['code']}" for r in rows], [r["instructions"] / 1e9 for r in rows])
    ax.invert_yaxis()
    ax.set_xlabel("billion instructions, one render (callgrind)")
    figure.tight_layout()
    figure.savefig(out / "bench_instructions.png", dpi=100)
    (out / "bench_instructions.md").write_text(
        "# Instructions of one render\n\n"
        + "".join(f"- {name}: {what}, 1 thread\n" for name, (what, *_) in SCENES.items())
        + f"\nCounted by callgrind (`bench/bench_instructions.py`, {result['machine']['date']}).\n\n"
        + common.format_table(rows, columns, markdown=True) + "\n\n![instructions](bench_instructions.png)\n")
    print(f"wrote {out / 'bench_instructions'}.json, .png, .md")


if __name__ == "__main__":
    main()
