"""python -m splatray sweep: a grid of trainings on a LocalCluster of 2 worker processes, its table and its
resumption (configurations done are kept)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

pytest.importorskip("distributed", reason="the sweep on a cluster needs Dask distributed (requirements.txt)")

from splatray.train.sweep import pareto_front  # noqa: E402


def sweep(data, out, *args) -> subprocess.CompletedProcess:
    run = subprocess.run([sys.executable, "-m", "splatray", "sweep", str(data), "--out", str(out), *args],
                         capture_output=True, text=True, timeout=240)
    return run


def test_a_two_by_two_sweep_and_its_resumption(data_dir, tmp_path):
    out = tmp_path / "sweep"
    grid = ["--grid", "sh-degree=0,1", "--grid", "patch=16,24", "--grid", "iterations=4"]
    run = sweep(data_dir / "hotdog_dummy", out, *grid, "--cluster", "local:2")
    assert run.returncode == 0, run.stderr[-3000:]
    document = json.loads((out / "sweep.json").read_text())
    rows = document["configurations"]
    assert document["grid"] == {"sh-degree": ["0", "1"], "patch": ["16", "24"], "iterations": ["4"]}
    assert sorted(r["configuration"] for r in rows) == [
        f"sh-degree-{d}_patch-{p}_iterations-4" for d in (0, 1) for p in (16, 24)]
    for r in rows:  # each row is its own training's held-out scores
        scores = json.loads((out / r["configuration"] / "eval.json").read_text())
        assert (r["psnr"], r["gaussians"], r["iterations"]) == (scores["psnr"], scores["gaussians"], 4)
        assert r["minutes"] == pytest.approx(scores["train_seconds"] / 60)
    with open(out / "sweep.csv", newline="") as stream:
        table = list(csv.DictReader(stream))
    assert [t["configuration"] for t in table] == [r["configuration"] for r in rows]
    assert len((out / "sweep.md").read_text().splitlines()) == 2 + 4
    assert any(r["pareto_gaussians"] for r in rows)

    trained = {r["configuration"]: (out / r["configuration"] / "eval.json").stat().st_mtime_ns for r in rows}
    again = sweep(data_dir / "hotdog_dummy", out, *grid, "--cluster", "local:2")
    assert again.returncode == 0, again.stderr[-3000:]
    assert "4 already trained, 0 to train" in again.stderr
    assert {name: (out / name / "eval.json").stat().st_mtime_ns for name in trained} == trained
    assert json.loads((out / "sweep.json").read_text())["configurations"] == rows


def test_a_grid_option_train_does_not_have_is_refused(data_dir, tmp_path):
    run = sweep(data_dir / "hotdog_dummy", tmp_path / "out", "--grid", "bogus=1,2")
    assert run.returncode == 1 and "--grid: splatray train has no option --bogus" in run.stderr
    assert not (tmp_path / "out").exists()


def test_pareto_front():
    rows = [dict(configuration=name, psnr=psnr, gaussians=count) for name, psnr, count in (
        ("small", 30.0, 1000), ("big", 32.0, 5000), ("worse", 29.0, 3000), ("tie", 32.0, 6000))]
    assert pareto_front(rows, "gaussians") == {"small", "big"}
