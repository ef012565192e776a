"""Mutation fuzzing of splatray's readers: seeded mutants of small files of every format, each loaded in a child
process (an abort fails the run, not the caller), which must give a clean SplatFileError or a cloud that renders
to a finite image.

    python scripts/fuzz_formats.py --minutes 60 [--formats ply spz ...] [--out fuzz_report.json]

runs each format's parser for that many minutes (docs/reliability.md records the runs). The test corpus,
tests/native/test_fuzz_formats.py, uses the same mutator with a fixed seed and a few hundred mutants per format.

A child loads one batch of files and prints one line per file: "try NAME" before, then "ok NAME", "error NAME"
(a SplatFileError) or "bad NAME TYPE: MESSAGE" (any other exception, or a non-finite image). A child that dies
(signal, timeout, memory cap) is reported with the file it was trying.
"""

from __future__ import annotations

import argparse
import base64
import gzip
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

# Each child's address space: enough for every honest small file, far below what a lying count would take.
MEMORY_LIMIT = 4 << 30
BATCH_TIMEOUT_S = 120
_INTERESTING_NUMBERS = (b"0", b"-1", b"-5", b"1", b"255", b"65536", b"100000000", b"4294967296",
                        b"9223372036854775808", b"1e308", b"nan", b"-0")
_INTERESTING_BYTES = (0x00, 0xFF, 0x7F, 0x80, 0x01, 0xFE)
_PLY_TYPES = (b"float", b"double", b"short", b"uchar", b"int", b"char", b"list uchar int")


# ------------------------------------------------------------------------------------------------ seeds

def write_seeds(folder: Path, cloud) -> dict[str, Path]:
    """One small seed file per format (name: path), written by splatray's writers from `cloud`."""
    import plyfile
    import splatray as sr

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "native"))
    from io_fixtures import encode_ksplat, encode_spz  # the encoders of formats splatray does not write

    folder.mkdir(parents=True, exist_ok=True)
    seeds = {}
    for name in ("ply", "compressed.ply", "spz", "sog", "glb"):
        seeds[name] = folder / f"seed.{name}"
        sr.save(cloud, seeds[name])
    seeds["spz3"] = folder / "seed3.spz"
    sr.save(cloud, seeds["spz3"], version=3)
    seeds["spz3_raw"] = folder / "seed3_raw.spz"  # version 3 without its gzip stream
    seeds["spz3_raw"].write_bytes(gzip.decompress(seeds["spz3"].read_bytes()))
    seeds["spz2_raw"] = folder / "seed2_raw.spz"
    seeds["spz2_raw"].write_bytes(encode_spz(cloud, 2, uncompressed=True))
    seeds["glb_spz"] = folder / "seed_spz.glb"
    sr.save(cloud, seeds["glb_spz"], compress="spz")
    seeds["gltf"] = folder / "seed.gltf"  # the glb's document, its binary chunk as a data URI
    glb = seeds["glb"].read_bytes()
    json_length = int.from_bytes(glb[12:16], "little")
    document = json.loads(glb[20:20 + json_length])
    document["buffers"][0]["uri"] = "data:application/octet-stream;base64," + \
        base64.b64encode(glb[28 + json_length:]).decode()
    seeds["gltf"].write_text(json.dumps(document))
    for level in (0, 1, 2):
        seeds[f"ksplat{level}"] = folder / f"seed{level}.ksplat"
        seeds[f"ksplat{level}"].write_bytes(encode_ksplat(cloud.with_sh_degree(min(cloud.sh_degree, 2)), level,
                                                          sections=2, bucket_size=16, block_size=1.0)[0])
    ascii_ply = folder / "seed_ascii.ply"
    data = plyfile.PlyData.read(seeds["ply"])
    plyfile.PlyData(data.elements, text=True).write(ascii_ply)
    seeds["ascii.ply"] = ascii_ply
    records = np.zeros(len(cloud), [("p", "<f4", 3), ("s", "<f4", 3), ("c", "u1", 4), ("r", "u1", 4)])
    records["p"], records["s"], records["c"], records["r"] = cloud.means, cloud.scales, 200, [200, 100, 128, 60]
    seeds["splat"] = folder / "seed.splat"
    seeds["splat"].write_bytes(records.tobytes())
    loose = folder / "loose"
    loose.mkdir(exist_ok=True)
    sr.save(cloud, loose / "meta.json")
    seeds["meta.json"] = loose / "meta.json"
    return seeds


# ------------------------------------------------------------------------------------------------ mutator

def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One mutant of `data`: one to three edits chosen among truncation, byte flips, interesting bytes, chunk
    deletion or duplication, and (in text: PLY headers, JSON) numbers and type names replaced."""
    data = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        kind = int(rng.integers(0, 7))
        if not data:
            break
        if kind == 0:
            del data[int(rng.integers(0, len(data))):]
        elif kind == 1:
            for _ in range(int(rng.integers(1, 9))):
                data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
        elif kind == 2:
            data[int(rng.integers(0, min(len(data), 256)))] = _INTERESTING_BYTES[int(rng.integers(0, 6))]
        elif kind == 3:
            start = int(rng.integers(0, len(data)))
            del data[start:start + int(rng.integers(1, 64))]
        elif kind == 4:
            start = int(rng.integers(0, len(data)))
            data[start:start] = data[start:start + int(rng.integers(1, 64))]
        else:
            data = bytearray(_mutate_text(bytes(data), rng, types=kind == 6))
    return bytes(data)


def _mutate_text(data: bytes, rng: np.random.Generator, types: bool) -> bytes:
    """Replace one number (or, in a PLY header, one type name) of the text part of `data`."""
    text_end = data.find(b"end_header")
    text_end = len(data) if text_end < 0 else text_end
    pattern = rb"\b(" + b"|".join(re.escape(t) for t in _PLY_TYPES[:6]) + rb")\b" if types else rb"-?\d+(\.\d+)?"
    matches = list(re.finditer(pattern, data[:min(text_end, 1 << 16)]))
    if not matches:
        return data
    match = matches[int(rng.integers(0, len(matches)))]
    choices = _PLY_TYPES if types else _INTERESTING_NUMBERS
    return data[:match.start()] + choices[int(rng.integers(0, len(choices)))] + data[match.end():]


def mutants(seed_name: str, seed: Path, count: int, rng: np.random.Generator, folder: Path) -> list[Path]:
    """`count` mutant files of `seed` in `folder`. A loose SOG's mutants are folders: its meta.json mutated, or
    one of its images."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(count):
        if seed_name == "meta.json":
            target = folder / f"loose_{i:05d}"
            target.mkdir(exist_ok=True)
            files = sorted(seed.parent.iterdir())
            victim = files[int(rng.integers(0, len(files)))] if rng.random() < 0.4 else seed
            for file in files:
                data = file.read_bytes()
                (target / file.name).write_bytes(mutate(data, rng) if file == victim else data)
            out.append(target)
        elif seed_name == "sog" and rng.random() < 0.5:
            target = folder / f"m_{i:05d}.sog"  # a well-formed zip with one mutated member
            with zipfile.ZipFile(seed) as source, zipfile.ZipFile(target, "w") as archive:
                names = source.namelist()
                victim = names[int(rng.integers(0, len(names)))]
                for name in names:
                    data = source.read(name)
                    archive.writestr(name, mutate(data, rng) if name == victim else data)
            out.append(target)
        else:
            target = folder / f"m_{i:05d}{_suffix(seed_name)}"
            target.write_bytes(mutate(seed.read_bytes(), rng))
            out.append(target)
    return out


def _suffix(seed_name: str) -> str:
    return {"spz3": ".spz", "spz3_raw": ".spz", "spz2_raw": ".spz", "ascii.ply": ".ply", "glb_spz": ".glb",
            "ksplat0": ".ksplat", "ksplat1": ".ksplat", "ksplat2": ".ksplat"}.get(seed_name, "." + seed_name)


# ------------------------------------------------------------------------------------------------ child

def child(paths: list[str]) -> None:
    """Load each file; render what loads at 16x16 from a fixed camera; print one verdict line per file."""
    import warnings

    import splatray as sr
    from splatray.io import SplatFileError

    warnings.simplefilter("ignore")
    camera = sr.Camera.look_at((0, 0, -4), (0, 0, 0), (0, -1, 0), 60.0, 16, 16)
    for path in paths:
        name = Path(path).name
        print(f"try {name}", flush=True)
        try:
            cloud = sr.load(path)
        except SplatFileError:
            print(f"error {name}", flush=True)
            continue
        except BaseException as error:  # noqa: BLE001 - the verdict is the point
            print(f"bad {name} {type(error).__name__}: {error}", flush=True)
            continue
        try:
            image = sr.render(cloud, camera, spp=1, threads=1)
            finite = bool(np.isfinite(image.rgba).all())
        except (ValueError, sr.RenderCancelled) as error:
            # A cloud the engine refuses with a clear error (say, absurd bounds) is within the contract.
            print(f"error {name} render refused: {error}", flush=True)
            continue
        print(f"ok {name}" if finite else f"bad {name} non-finite image", flush=True)


def run_batch(paths: list[Path], timeout: float = BATCH_TIMEOUT_S) -> dict:
    """Run one child over `paths`: counts of ok / error, the bad verdicts, and the crash (file, status) if any."""
    def limit_memory():
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    command = [sys.executable, __file__, "--child", *map(str, paths)]
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=timeout, preexec_fn=limit_memory)
        status, lines = result.returncode, result.stdout.splitlines()
        stderr = result.stderr[-2000:]
    except subprocess.TimeoutExpired as expired:
        status, lines = "timeout", (expired.stdout or b"").decode(errors="replace").splitlines()
        stderr = ""
    verdicts = [line.split(" ", 2) for line in lines]
    report = {"files": len(paths), "ok": sum(v[0] == "ok" for v in verdicts),
              "error": sum(v[0] == "error" for v in verdicts),
              "bad": [" ".join(v[1:]) for v in verdicts if v[0] == "bad"], "crash": None}
    done = {v[1] for v in verdicts if v[0] != "try"}
    tried = [v[1] for v in verdicts if v[0] == "try"]
    if status != 0:
        unfinished = next((name for name in tried if name not in done), None)
        report["crash"] = {"file": unfinished, "status": status, "stderr": stderr}
    return report


# ------------------------------------------------------------------------------------------------ long run

def long_run(minutes: float, names: list[str], out: Path, seed: int) -> dict:
    import splatray as sr

    project = Path(__file__).resolve().parent.parent
    base = sr.load(project / "tests" / "data" / "splats" / "sh3_generated.ply")
    cloud = base.subset(np.arange(64))
    rng = np.random.default_rng(seed)
    summary = {}
    with tempfile.TemporaryDirectory(prefix="splatray_fuzz_") as tmp:
        seeds = write_seeds(Path(tmp) / "seeds", cloud)
        for name in names:
            start, totals = time.monotonic(), {"files": 0, "ok": 0, "error": 0, "bad": [], "crashes": []}
            batch = 0
            bar = tqdm(total=round(minutes * 60), desc=f"fuzz {name}", unit="s",
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining}{postfix}")
            while time.monotonic() - start < minutes * 60:
                folder = Path(tmp) / f"{name}_{batch}"
                paths = mutants(name, seeds[name], 200, rng, folder)
                report = run_batch(paths)
                for key in ("files", "ok", "error"):
                    totals[key] += report[key]
                totals["bad"] += report["bad"]
                if report["crash"]:
                    # A child that died between files (at start-up or exit) names none: the crash is kept unnamed.
                    victim = report["crash"]["file"]
                    kept = out.parent / f"crash_{name}_{batch}_{victim}" if victim else None
                    if kept is not None and (folder / victim).is_file():
                        kept.write_bytes((folder / victim).read_bytes())
                    totals["crashes"].append(report["crash"] | {"kept": str(kept) if kept else None})
                subprocess.run(["rm", "-rf", str(folder)], check=False)
                batch += 1
                _write_report(out, minutes, seed, summary | {name: totals})  # a stopped run keeps its findings
                bar.update(min(round(time.monotonic() - start), bar.total) - bar.n)
                bar.set_postfix_str(f"{totals['files']} mutants, {len(totals['bad'])} bad, "
                                    f"{len(totals['crashes'])} crashes", refresh=True)
            bar.close()
            totals["seconds"] = round(time.monotonic() - start, 1)
            summary[name] = totals
            _write_report(out, minutes, seed, summary)
            print(f"{name:16s} {totals['files']:7d} mutants in {totals['seconds']:6.0f} s: {totals['ok']} loaded "
                  f"and rendered, {totals['error']} SplatFileError, {len(totals['bad'])} bad, "
                  f"{len(totals['crashes'])} crashes", flush=True)
    return summary


def _write_report(out: Path, minutes: float, seed: int, summary: dict) -> None:
    partial = out.with_name(out.name + ".tmp")
    partial.write_text(json.dumps({"minutes_per_format": minutes, "seed": seed, "formats": summary}, indent=1))
    os.replace(partial, out)


SEED_NAMES = ("ply", "ascii.ply", "compressed.ply", "splat", "spz3", "spz3_raw", "spz2_raw", "spz", "sog",
              "meta.json", "glb", "glb_spz", "gltf", "ksplat0", "ksplat1", "ksplat2")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="per format")
    parser.add_argument("--formats", nargs="*", default=list(SEED_NAMES), choices=SEED_NAMES)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", type=Path, default=Path("fuzz_report.json"))
    parser.add_argument("--child", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        child(args.child)
        return 0
    summary = long_run(args.minutes, args.formats, args.out, args.seed)
    return 1 if any(s["bad"] or s["crashes"] for s in summary.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
