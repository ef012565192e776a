"""The loader contract under a deterministic fuzz corpus: a few hundred seeded mutants of a small file of each
format, loaded in a child process (so an abort fails this test, not pytest), each giving a clean SplatFileError
or a cloud that renders to a finite image. The longer run is scripts/fuzz_formats.py (docs/reliability.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import splatray as sr

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
import fuzz_formats  # noqa: E402

MUTANTS_PER_FORMAT = 200
SEED = 21


@pytest.fixture(scope="module")
def seeds(data_dir, tmp_path_factory):
    cloud = sr.load(data_dir / "splats" / "sh3_generated.ply").subset(np.arange(64))
    return fuzz_formats.write_seeds(tmp_path_factory.mktemp("seeds"), cloud)


@pytest.mark.parametrize("name", fuzz_formats.SEED_NAMES)
def test_fuzzed_files_give_a_clean_error_or_a_finite_render(seeds, tmp_path, name):
    rng = np.random.default_rng([SEED, fuzz_formats.SEED_NAMES.index(name)])
    paths = fuzz_formats.mutants(name, seeds[name], MUTANTS_PER_FORMAT, rng, tmp_path)
    report = fuzz_formats.run_batch(paths)
    assert report["crash"] is None, f"the child died on {report['crash']}"
    assert report["bad"] == []
    assert report["ok"] + report["error"] == MUTANTS_PER_FORMAT
    # The corpus reaches both sides: mutants that still load, and mutants that are refused.
    assert report["error"] > MUTANTS_PER_FORMAT // 10
    assert report["ok"] > 0 or name == "meta.json"
