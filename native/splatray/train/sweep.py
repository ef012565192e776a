"""`python -m splatray sweep DATA --grid budget=20000,40000 --grid patch=64,96 --max-minutes 10 --out DIR
[--cluster ADDRESS]`: trains every combination of the grid's values, each as one run of `splatray train` (into
DIR/<configuration>/), on a Dask cluster or one after another here, to find how few Gaussians a scene needs.

DIR receives sweep.json, sweep.csv and sweep.md (one row per configuration: held-out PSNR and SSIM, Gaussians,
minutes) and, where matplotlib is installed, sweep.png (PSNR against Gaussians and against minutes, the Pareto
front marked). A configuration whose eval.json is there is kept, not retrained; one that was stopped resumes from
its checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import sys
from pathlib import Path

from ..io.files import write_atomically
from .cli import CHECKPOINT, add_train_parser

RESULT = "eval.json"
COLUMNS = ("configuration", "psnr", "ssim", "gaussians", "minutes", "iterations")


def add_sweep_parser(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="train a grid of configurations (on a Dask cluster)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="dataset folder, as for train")
    p.add_argument("--out", required=True, help="output folder (one subfolder per configuration)")
    p.add_argument("--grid", action="append", default=[], metavar="OPTION=V1,V2,...",
                   help="a train option and its values (repeat for more options; e.g. budget=20000,40000)")
    p.add_argument("--max-minutes", type=float, help="each configuration's training time")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="local:N (N worker processes here) or tcp://host:8786; default: one after another here")
    p.add_argument("--retries", type=int, default=1, help="reruns of a training that failed")
    p.set_defaults(run=run_sweep)


def parse_grid(items: list[str]) -> dict[str, list[str]]:
    grid: dict[str, list[str]] = {}
    for item in items:
        name, _, values = item.partition("=")
        name = name.strip().lstrip("-").replace("_", "-")
        values = [v.strip() for v in values.split(",") if v.strip()]
        if not name or not values:
            raise ValueError(f"--grid {item}: expected OPTION=V1,V2,...")
        if name in ("out", "resume", "progress", "quiet", "threads") or name in grid:
            raise ValueError(f"--grid {item}: '{name}' cannot be swept" + (" twice" if name in grid else ""))
        grid[name] = values
    if not grid:
        raise ValueError("--grid: give at least one OPTION=V1,V2,...")
    return grid


def configurations(grid: dict[str, list[str]]) -> list[dict[str, str]]:
    return [dict(zip(grid, values)) for values in itertools.product(*grid.values())]


def configuration_name(settings: dict[str, str]) -> str:
    return "_".join(f"{name}-{value}" for name, value in settings.items()).replace("/", "-")


def train_argv(data: str, out: Path, settings: dict[str, str], max_minutes: float | None, threads: int = 0) \
        -> list[str]:
    """The `splatray train` command line of one configuration."""
    argv = ["train", data, "--out", str(out), "--progress", "none", "--threads", str(threads)]
    for name, value in settings.items():
        argv += [f"--{name}", value]
    if max_minutes is not None:
        argv += ["--max-minutes", str(max_minutes)]
    if (out / CHECKPOINT).is_file():
        argv.append("--resume")
    return argv


def _train_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m splatray", exit_on_error=False)
    add_train_parser(parser.add_subparsers(required=True))
    return parser


def parse_train(argv: list[str]) -> argparse.Namespace:
    try:
        args, unknown = _train_parser().parse_known_args(argv)
    except argparse.ArgumentError as error:
        raise ValueError(f"--grid: {error}") from None
    if unknown:
        raise ValueError(f"--grid: splatray train has no option {unknown[0]}")
    return args


def train_configuration(data: str, out: str, settings: dict[str, str], max_minutes: float | None) -> dict:
    """A task: trains one configuration through the train command's own entry point; its eval.json."""
    from .. import cluster
    out_path = Path(out)
    args = parse_train(train_argv(data, out_path, settings, max_minutes, cluster.worker_threads()))
    try:
        status = args.run(args)
    except SystemExit as error:  # the train command's way to report a diverged or interrupted run
        raise RuntimeError(f"{out}: {error}") from None
    if status != 0:
        raise RuntimeError(f"{out}: training stopped (status {status})")
    return json.loads((out_path / RESULT).read_text())


def row(name: str, scores: dict) -> dict:
    return dict(configuration=name, psnr=scores["psnr"], ssim=scores["ssim"], gaussians=scores["gaussians"],
                minutes=scores["train_seconds"] / 60, iterations=scores["iterations"])


def pareto_front(rows: list[dict], cost: str) -> set[str]:
    """The configurations no other beats on both held-out PSNR (higher) and `cost` (lower)."""
    return {r["configuration"] for r in rows
            if not any(o["psnr"] >= r["psnr"] and o[cost] <= r[cost] and (o["psnr"], o[cost]) != (r["psnr"], r[cost])
                       for o in rows)}


def run_sweep(args) -> int:
    from tqdm import tqdm

    grid = parse_grid(args.grid)
    out = Path(args.out)
    todo, rows, names = [], {}, {}
    for settings in configurations(grid):
        name = configuration_name(settings)
        names[name] = settings
        parse_train(train_argv(args.data, out / name, settings, args.max_minutes))  # a bad option fails here
        result = out / name / RESULT
        if result.is_file():
            rows[name] = row(name, json.loads(result.read_text()))
        else:
            todo.append((args.data, str(out / name), settings, args.max_minutes))
    out.mkdir(parents=True, exist_ok=True)
    print(f"sweep: {len(names)} configurations, {len(rows)} already trained, {len(todo)} to train", file=sys.stderr)
    failures = []
    with tqdm(total=len(names), initial=len(rows), desc="sweep", unit="config", dynamic_ncols=True) as bar:
        def done(item, scores) -> None:
            name = Path(item[1]).name
            rows[name] = row(name, scores)
            bar.update(1)
            bar.write(f"{name}: {scores['psnr']:.2f} dB, {scores['gaussians']:,} Gaussians, "
                      f"{scores['train_seconds'] / 60:.1f} min")
            write_reports(out, grid, [rows[n] for n in names if n in rows])
        if args.cluster and todo:
            from .. import cluster
            with cluster.connect(args.cluster) as client:
                cluster.check_folder(client, out)
                failures = cluster.run_tasks(client, train_configuration, todo, key="train", retries=args.retries,
                                             on_result=done, bar=bar)
        else:
            for item in todo:
                try:
                    done(item, train_configuration(*item))
                except RuntimeError as error:
                    failures.append((item, error))
    if not write_reports(out, grid, [rows[n] for n in names if n in rows]):
        print(f"sweep: {out / 'sweep.png'} not drawn: matplotlib is not installed (pip install -r "
              "bench/requirements.txt)", file=sys.stderr)
    if failures:
        from ..cluster import describe_error
        raise RuntimeError("; ".join(f"{Path(item[1]).name} failed: {describe_error(error)}"
                                     for item, error in failures))
    return 0


def write_reports(out: Path, grid: dict, rows: list[dict]) -> bool:
    """sweep.json, sweep.csv, sweep.md and (with matplotlib) sweep.png, each written atomically; False when the
    chart could not be drawn."""
    fronts = {cost: pareto_front(rows, cost) for cost in ("gaussians", "minutes")}
    for r in rows:
        r["pareto_gaussians"] = r["configuration"] in fronts["gaussians"]
        r["pareto_minutes"] = r["configuration"] in fronts["minutes"]
    document = {"grid": grid, "configurations": rows}
    write_atomically(out / "sweep.json", lambda s: s.write((json.dumps(document, indent=2) + "\n").encode()))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=[*COLUMNS, "pareto_gaussians", "pareto_minutes"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(out / "sweep.csv", lambda s: s.write(text.getvalue().encode()))
    lines = ["| configuration | held-out PSNR (dB) | SSIM | Gaussians | minutes | iterations | Pareto front |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for r in sorted(rows, key=lambda r: r["gaussians"]):
        front = ", ".join(f"vs {cost}" for cost in ("gaussians", "minutes") if r[f"pareto_{cost}"]) or ""
        lines.append(f"| {r['configuration']} | {r['psnr']:.2f} | {r['ssim']:.4f} | {r['gaussians']:,} | "
                     f"{r['minutes']:.2f} | {r['iterations']} | {front} |")
    write_atomically(out / "sweep.md", lambda s: s.write(("\n".join(lines) + "\n").encode()))
    return write_chart(out / "sweep.png", rows)


def write_chart(path: Path, rows: list[dict]) -> bool:
    """PSNR against Gaussians and against minutes, the Pareto fronts drawn; False when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    figure, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for axis, cost, label in ((axes[0], "gaussians", "Gaussians"), (axes[1], "minutes", "training minutes")):
        axis.scatter([r[cost] for r in rows], [r["psnr"] for r in rows], color="tab:blue", label="configuration")
        front = sorted((r for r in rows if r[f"pareto_{cost}"]), key=lambda r: r[cost])
        axis.plot([r[cost] for r in front], [r["psnr"] for r in front], "o-", color="tab:red", mfc="none", ms=10,
                  label="Pareto front")
        for r in rows:
            axis.annotate(r["configuration"], (r[cost], r["psnr"]), fontsize=7, xytext=(3, 3),
                          textcoords="offset points")
        axis.set_xlabel(label)
        axis.set_ylabel("held-out PSNR (dB)")
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    write_atomically(path, lambda s: s.write(buffer.getvalue()))
    return True
