"""Helpers shared by the benchmarks: where data lives, timing, tables, JSON results and charts."""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import statistics
import sys
import time
from importlib import metadata
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: charts are written to files, never shown
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parent.parent
# The shared data beside the project, else the copies the tests ship (a subset of it).
DATA_ROOTS = (REPO_ROOT.parent / "shared" / "data", REPO_ROOT / "tests" / "data")
DOCS = REPO_ROOT / "docs"


def bench_parser(doc: str, quick_help: str):
    import argparse

    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for the JSON, PNG and Markdown (docs/; out/bench_quick/ with --quick)")
    return parser


def output_folder(args) -> Path:
    return args.out or (REPO_ROOT / "out" / "bench_quick" if args.quick else DOCS)


def bench_arguments(doc: str, quick_help: str):
    """The options every benchmark takes: --quick (a smoke run) and --out. Returns (quick, output folder):
    docs/ for a full run, out/bench_quick/ (ignored by git) for a quick one, unless --out says otherwise."""
    args = bench_parser(doc, quick_help).parse_args()
    return args.quick, output_folder(args)


def baseline_arguments(doc: str, quick_help: str, jobs: dict):
    """bench_arguments, and --baseline PYTHON: an interpreter with another build of the engine (the old code),
    which runs the benchmark's `jobs` ({name: callable(str) -> dict of seconds}) on request, interleaved with
    this run's renders. Returns (quick, output folder, Baseline or None). Started as a baseline's worker (the
    hidden --baseline-worker), it serves the jobs and exits."""
    import argparse

    parser = bench_parser(doc, quick_help)
    parser.add_argument("--baseline", metavar="PYTHON",
                        help="a Python whose splatray is the code to compare against, e.g. main's engine in "
                             "another venv: its renders interleave with this run's and the JSON holds the ratios")
    parser.add_argument("--baseline-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.baseline_worker:
        serve_baseline(jobs)
        raise SystemExit(0)
    baseline = Baseline(args.baseline, Path(sys.argv[0]).resolve()) if args.baseline else None
    return args.quick, output_folder(args), baseline


class Baseline:
    """The benchmark script run by another Python as a worker: run(job, argument) renders there and returns the
    job's dict (its seconds), so that old and new code take turns on the same machine in the same run."""

    def __init__(self, python: str, script: Path):
        import subprocess

        self.python = python
        self.process = subprocess.Popen([python, str(script), "--baseline-worker"], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, text=True, cwd=str(script.parent))
        self.version = self.run("version", "")["splatray"]

    def run(self, job: str, argument: str) -> dict:
        self.process.stdin.write(json.dumps([job, argument]) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the baseline worker ({self.python}) stopped")
        return json.loads(line)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=60)


def serve_baseline(jobs: dict) -> None:
    """The worker's loop: one [job, argument] JSON line in, the job's result as one JSON line out."""
    import splatray

    jobs = dict(jobs, version=lambda _argument: {"splatray": str(Path(splatray.__file__).parent)})
    real_stdout = sys.stdout
    sys.stdout = sys.stderr  # anything the jobs print stays off the protocol
    for line in sys.stdin:
        job, argument = json.loads(line)
        real_stdout.write(json.dumps(jsonable(jobs[job](argument))) + "\n")
        real_stdout.flush()


def baseline_comparison(version: str, ours: list[dict], theirs: list[dict]) -> dict:
    """Interleaved runs of this code and the baseline (dicts with render_seconds and call_seconds), and for each
    the median and spread of this / baseline over the pairs (below 1: this code is faster)."""
    comparison = {"baseline": version, "runs": len(ours), "this": ours, "baseline_runs": theirs}
    for key in ("render_seconds", "call_seconds"):
        ratios = [a[key] / b[key] for a, b in zip(ours, theirs)]
        comparison[f"{key}_ratio"] = {"median": median(ratios), "min": min(ratios), "max": max(ratios),
                                      "runs": ratios}
    return comparison


def baseline_text(comparison: dict | None, what: str) -> str:
    """The comparison with the baseline in a sentence (empty without one)."""
    if comparison is None:
        return ""
    render, call = comparison["render_seconds_ratio"], comparison["call_seconds_ratio"]
    return (f"Against the baseline engine (`--baseline`, {comparison['baseline']}), {comparison['runs']} "
            f"interleaved pairs of {what}, this code / baseline: render alone median **{render['median']:.3f}** "
            f"(range {render['min']:.3f} to {render['max']:.3f}), whole call median **{call['median']:.3f}** "
            f"(range {call['min']:.3f} to {call['max']:.3f}).")


def data_path(relative: str) -> Path:
    """A file of the benchmark data (read-only): ../shared/data, else tests/data. Missing: one line, and exit."""
    for root in DATA_ROOTS:
        if (root / relative).exists():
            return root / relative
    raise SystemExit(f"benchmark data '{relative}' not found in ../shared/data nor in tests/data: skipped")


# --- timing -----------------------------------------------------------------------------------------------

def timed(fn, *args, **kwargs):
    """(result of fn(*args, **kwargs), wall-clock seconds it took)."""
    start = time.perf_counter()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - start


def median(values) -> float:
    return float(statistics.median(values))


# --- reporting --------------------------------------------------------------------------------------------

def format_value(value) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
            return f"{value:.3g}"
        return f"{value:.4g}"
    return str(value)


def format_table(rows: list[dict], columns: list[str], markdown: bool = False) -> str:
    """Rows (dicts) as an aligned text table, or as a Markdown table."""
    cells = [[format_value(row.get(c, "")) for c in columns] for row in rows]
    if markdown:
        lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in cells])
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in cells]
    return "\n".join(lines)


def package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info(packages=("splatray", "numpy", "mitsuba", "drjit")) -> dict:
    """What the numbers were measured on."""
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "cpu": cpu_model(),
        "cores_available": len(os.sched_getaffinity(0)),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": {name: package_version(name) for name in packages},
    }


def cpu_load() -> dict:
    """How busy the machine is now: the 1-minute load average and, where the kernel reports it, the share of
    the last 60 s in which some task waited for a CPU."""
    load = {"load_average_1min": os.getloadavg()[0]}
    try:
        with open("/proc/pressure/cpu") as f:
            some = f.readline().split()
        load["cpu_pressure_some_avg60_percent"] = float(dict(kv.split("=") for kv in some[1:])["avg60"])
    except (OSError, KeyError, ValueError):
        pass
    return load


def warn_if_busy(load: dict, cores: int) -> None:
    if load["load_average_1min"] > 0.5 * cores:
        print(f"warning: the machine is busy (load average {load['load_average_1min']:.2f} on {cores} cores); "
              "seconds will be inflated, interleaved ratios less so")


def jsonable(value):
    """numpy scalars/arrays to Python, non-finite floats to the strings 'inf' / '-inf' / 'nan'."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(data), indent=2) + "\n")


# --- charts -----------------------------------------------------------------------------------------------

def display_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear RGB to sRGB-encoded values in 0..1 for showing an image (the sRGB transfer function)."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def show_image(ax, rgb: np.ndarray, title: str) -> None:
    ax.imshow(display_srgb(rgb), interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.set_axis_off()


def new_figure(figsize: tuple[float, float]):
    return plt.figure(figsize=figsize)


def save_figure(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
