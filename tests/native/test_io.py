"""splatray.io: every format in the test data, PLY variants, lossless round trips, malformed files, SPZ."""

from __future__ import annotations

import gzip
import hashlib
import math
import struct
import warnings

import numpy as np
import numpy.lib.recfunctions as rfn
import plyfile
import pytest

from splatray.cloud import MIN_SCALE, DegenerateGaussiansWarning, GaussianCloud
from splatray.io import SplatFileError, load, save
from splatray.io.encodings import exp_f32, log_f32, logit_f32, sigmoid_f32
from splatray.transform import quaternions_to_matrices
from io_fixtures import RUB_SH_SIGNS, encode_spz, rewrite_header, spz_extension_record, write_ply_variant

FIELDS = ("means", "scales", "rotations", "opacities", "sh")

# file, Gaussians after sanitizing, SH degree
SPLAT_FILES = [
    ("donut.ply", 45624, 0),
    ("sh3_generated.ply", 9080, 3),
    ("guitar.compressed.ply", 90854, 0),
    ("guitar.decoded.ply", 90854, 0),
    ("seal.splat", 101780, 0),
]


def load_quietly(path) -> GaussianCloud:
    """Load, ignoring the DegenerateGaussiansWarning that the guitar's 266 sub-1e-7 scales raise."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateGaussiansWarning)
        return load(path)


def assert_bit_equal(a: GaussianCloud, b: GaussianCloud, fields=FIELDS):
    for field in fields:
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape, field
        assert np.array_equal(x.view(np.uint32), y.view(np.uint32)), f"{field}: {(x != y).sum()} values differ"


@pytest.fixture(scope="module")
def splats(data_dir):
    return data_dir / "splats"


@pytest.fixture(scope="module")
def sh3_cloud(splats):
    return load(splats / "sh3_generated.ply")


# ---------------------------------------------------------------------------------------------- real files

@pytest.mark.parametrize("name, count, degree", SPLAT_FILES)
def test_every_splat_file_loads_sane(splats, name, count, degree):
    path = splats / name
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    cloud = load_quietly(path)
    assert len(cloud) == count and cloud.sh_degree == degree
    assert cloud.source == str(path)
    for field in FIELDS:
        assert getattr(cloud, field).dtype == np.float32 and np.isfinite(getattr(cloud, field)).all()
    assert np.allclose(np.linalg.norm(cloud.rotations, axis=1), 1, atol=1e-6)
    assert (cloud.scales >= np.float32(MIN_SCALE)).all()
    assert ((cloud.opacities >= 0) & (cloud.opacities <= 1)).all()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest, "the source file was modified"


def test_guitar_tiny_scales_are_clamped_with_a_warning(splats):
    with pytest.warns(DegenerateGaussiansWarning, match=r"guitar\.decoded\.ply.*266 .*scales clamped"):
        load(splats / "guitar.decoded.ply")


def test_compressed_ply_matches_independent_decode(splats):
    """Our decode of the compressed guitar against a third-party decode of it (guitar.decoded.ply).

    Both compute the same fixed-point lerps, so they agree to float32 rounding, far inside the quantisation
    step: positions to 1e-6 of a 1-unit scene (an 11-bit step over a chunk is ~1e-4), log scales to 1e-6,
    rotations to 1e-6, colours exactly. The one real difference is opacity 255/255: the third-party file
    stores it as logit 13.81551 (clamped from +inf), which decodes to 1 - 1e-6.
    """
    ours, theirs = load_quietly(splats / "guitar.compressed.ply"), load_quietly(splats / "guitar.decoded.ply")
    np.testing.assert_allclose(ours.means, theirs.means, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ours.scales, theirs.scales, rtol=2e-6)
    aligned = np.abs(np.sum(ours.rotations.astype(np.float64) * theirs.rotations, axis=1))
    assert (1 - aligned).max() < 1e-6
    np.testing.assert_allclose(ours.opacities, theirs.opacities, rtol=0, atol=2e-6)
    np.testing.assert_array_equal(ours.sh, theirs.sh)


def _without(array: np.ndarray, names) -> np.ndarray:
    """A structured array without the named fields, packed (plyfile needs no gaps between fields)."""
    return rfn.repack_fields(array[[n for n in array.dtype.names if n not in names]])


def test_compressed_ply_colour_bounds_and_sh_element(splats, tmp_path):
    """The optional parts of the compressed layout: colour bytes are fractions between the chunk's colour
    bounds when it has them (the guitar does) and plain fractions when not; an `sh` element of bytes decodes as
    v -> ((v + 0.5)/256 - 0.5) * 8, with 0 and 255 at the ends of the range."""
    source = plyfile.PlyData.read(splats / "guitar.compressed.ply")
    chunk, vertex = source["chunk"].data, source["vertex"].data
    n = len(vertex)
    red = ((vertex["packed_color"] >> 24) & 255) / 255.0
    owner = np.arange(n) // 256
    with_bounds = load_quietly(splats / "guitar.compressed.ply")
    expected = chunk["min_r"][owner] * (1 - red) + chunk["max_r"][owner] * red
    np.testing.assert_allclose(with_bounds.colors[:, 0], np.maximum(expected, 0), atol=2e-6)

    codes = np.random.default_rng(3).integers(0, 256, size=(n, 45)).astype(np.uint8)
    codes[0], codes[1] = 0, 255
    sh = np.empty(n, dtype=[(f"f_rest_{i}", "u1") for i in range(45)])
    for i in range(45):
        sh[f"f_rest_{i}"] = codes[:, i]
    colour_bounds = [f"{side}_{c}" for side in ("min", "max") for c in "rgb"]
    path = tmp_path / "guitar_sh.compressed.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(_without(chunk, colour_bounds), "chunk"), source["vertex"],
                     plyfile.PlyElement.describe(sh, "sh")]).write(path)
    extended = load_quietly(path)
    np.testing.assert_allclose(extended.colors[:, 0], red, atol=2e-6)
    assert extended.sh_degree == 3
    expected_rest = (np.where(codes == 0, 0, np.where(codes == 255, 1, (codes + 0.5) / 256)) - 0.5) * 8
    np.testing.assert_allclose(extended.sh[:, 1:, :], expected_rest.reshape(n, 3, 15).transpose(0, 2, 1), atol=1e-6)
    assert extended.sh[0, 1:].min() == -4 and extended.sh[1, 1:].max() == 4


# ---------------------------------------------------------------------------------------------- PLY variants

@pytest.mark.parametrize("variant", [
    dict(byte_order=">"),
    dict(text=True),
    dict(order="reversed", extra=[("confidence", "<f4"), ("label", "u1")]),
    dict(drop=("nx", "ny", "nz")),
])
def test_ply_variants_load_identically(splats, tmp_path, variant):
    """Big-endian, ASCII, shuffled order with unknown properties, and no normals: the same Gaussians."""
    source = splats / "sh3_generated.ply"
    rows = np.arange(0, 9080, 31)
    reference, other = tmp_path / "reference.ply", tmp_path / "variant.ply"
    write_ply_variant(source, reference, rows)
    if variant.get("order") == "reversed":
        variant = dict(variant, order=list(reversed(plyfile.PlyData.read(source)["vertex"].data.dtype.names)))
    write_ply_variant(source, other, rows, **variant)
    assert_bit_equal(load(reference), load(other))


def test_sh_degree_follows_f_rest_count(sh3_cloud, tmp_path):
    for degree in range(4):
        truncated = sh3_cloud.with_sh_degree(degree)
        save(truncated, tmp_path / "out.ply")
        names = [p.name for p in plyfile.PlyData.read(tmp_path / "out.ply")["vertex"].properties]
        assert sum(name.startswith("f_rest_") for name in names) == 3 * ((degree + 1) ** 2 - 1)
        loaded = load(tmp_path / "out.ply")
        assert loaded.sh_degree == degree
        assert_bit_equal(loaded, truncated, ("sh",))


def test_sh_layout_is_channel_major(splats):
    vertices = plyfile.PlyData.read(splats / "sh3_generated.ply")["vertex"].data
    cloud = load(splats / "sh3_generated.ply")
    # f_rest_(15c + k - 1) is coefficient k of channel c
    assert cloud.sh[5, 4, 2] == vertices["f_rest_33"][5]
    assert cloud.sh[5, 15, 0] == vertices["f_rest_14"][5]
    assert cloud.sh[5, 0, 1] == vertices["f_dc_1"][5]


# ---------------------------------------------------------------------------------------------- round trips

def test_log_and_logit_codes_are_exact_inverses():
    """Every scale or opacity that some float32 code decodes to is encoded to a code decoding to it exactly,
    across the whole range; the ends 0 and 1 of opacity get finite codes."""
    codes = np.random.default_rng(11).uniform(-40, 40, size=200_000).astype(np.float32)
    scales, opacities = exp_f32(codes), sigmoid_f32(codes)
    assert np.array_equal(exp_f32(log_f32(scales)), scales)
    assert np.array_equal(sigmoid_f32(logit_f32(opacities)), opacities)
    ends = np.array([0, 1], np.float32)
    assert np.isfinite(logit_f32(ends)).all() and np.array_equal(sigmoid_f32(logit_f32(ends)), ends)


@pytest.mark.parametrize("name", ["donut.ply", "sh3_generated.ply", "guitar.decoded.ply"])
def test_ply_round_trip_is_bit_exact(splats, tmp_path, name):
    """PLY -> load -> save -> load gives the same float32 arrays, bit for bit.

    The one exception is a value that loading clamped: the guitar's 266 scales below MIN_SCALE become 1e-7,
    which no float32 log code decodes to exactly; save writes the nearest code above (1 - 2e-7 relative away),
    so that the saved file loads without clamping or a warning.
    """
    first = load_quietly(splats / name)
    save(first, tmp_path / "saved.ply")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DegenerateGaussiansWarning)
        second = load(tmp_path / "saved.ply")
    clamped = first.scales == np.float32(MIN_SCALE)
    assert clamped.sum() == (266 if name.startswith("guitar") else 0)
    np.testing.assert_allclose(second.scales[clamped], first.scales[clamped], rtol=3e-7)
    second.scales[clamped] = first.scales[clamped]
    assert_bit_equal(first, second)


@pytest.mark.parametrize("name", ["seal.splat", "guitar.compressed.ply"])
def test_other_formats_survive_saving_as_ply(splats, tmp_path, name):
    """Scales and opacities from other encodings may have no exact log / logit code: they come back within
    a float32 ulp of their code (relative 3e-7 for opacities, 2e-6 for scales, whose log codes near -16 are
    2^-19 apart). The saved file is then a fixed point: saving it again is bit-exact."""
    first = load_quietly(splats / name)
    save(first, tmp_path / "once.ply")
    second = load(tmp_path / "once.ply")
    assert_bit_equal(first, second, ("means", "rotations", "sh"))
    np.testing.assert_allclose(second.scales, first.scales, rtol=2e-6, atol=0)
    np.testing.assert_allclose(second.opacities, first.opacities, rtol=0, atol=1.2e-7)
    save(second, tmp_path / "twice.ply")
    assert_bit_equal(second, load(tmp_path / "twice.ply"))


def test_saved_file_is_canonical_3dgs_ply(sh3_cloud, tmp_path):
    save(sh3_cloud, tmp_path / "out.ply")
    ply = plyfile.PlyData.read(tmp_path / "out.ply")
    assert not ply.text and ply.byte_order == "<"
    expected = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                + [f"f_rest_{i}" for i in range(45)] + ["opacity", "scale_0", "scale_1", "scale_2"]
                + [f"rot_{i}" for i in range(4)])
    assert [p.name for p in ply["vertex"].properties] == expected
    assert all(ply["vertex"].data.dtype[name] == np.dtype("<f4") for name in expected)


def test_save_replaces_atomically(sh3_cloud, tmp_path, monkeypatch):
    target = tmp_path / "scene.ply"
    target.write_bytes(b"previous contents")

    def failing_write(self, stream):
        stream.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(plyfile.PlyData, "write", failing_write)
    with pytest.raises(OSError, match="disk full"):
        save(sh3_cloud, target)
    assert target.read_bytes() == b"previous contents"
    assert [p.name for p in tmp_path.iterdir()] == ["scene.ply"], "temporary file left behind"

    monkeypatch.undo()
    save(sh3_cloud, target)
    assert [p.name for p in tmp_path.iterdir()] == ["scene.ply"]
    assert len(load(target)) == len(sh3_cloud)


def test_save_rejects_what_no_format_can_encode(sh3_cloud, tmp_path):
    bad = sh3_cloud.subset(np.arange(10))
    bad.scales[3, 1] = 0
    bad.means[4, 0] = np.nan
    with pytest.raises(ValueError, match=r"sh3_generated\.ply.*'means' has 1 non-finite.*'scales' has 1 values <= 0"):
        save(bad, tmp_path / "bad.ply")
    with pytest.raises(SplatFileError, match=r"out\.splat.*cannot save as 'out\.splat'.*\.ply"):
        save(sh3_cloud, tmp_path / "out.splat")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------- malformed

def _copy(splats, tmp_path, name, size=None):
    data = (splats / name).read_bytes()
    path = tmp_path / name
    path.write_bytes(data if size is None else data[:size])
    return path


def test_truncated_ply(splats, tmp_path):
    path = _copy(splats, tmp_path, "donut.ply", size=100_000)
    with pytest.raises(SplatFileError, match=r"donut\.ply: element 'vertex': the header declares 45624 rows, which "
                                             r"need at least 2554944 bytes of data; the file holds 99639 \(truncated"):
        load(path)


def test_truncated_ply_header(splats, tmp_path):
    path = _copy(splats, tmp_path, "donut.ply", size=120)
    with pytest.raises(ValueError, match=r"donut\.ply: PLY header: no 'end_header' line"):
        load(path)


def test_ply_header_count_that_lies(splats, tmp_path):
    path = _copy(splats, tmp_path, "sh3_generated.ply")
    rewrite_header(path, b"element vertex 9080\n", b"element vertex 9090\n")
    with pytest.raises(SplatFileError, match=r"sh3_generated\.ply: element 'vertex': the header declares 9090 "
                                             r"rows, which need at least 2254320 bytes"):
        load(path)


def test_truncated_ascii_ply(splats, tmp_path):
    path = tmp_path / "ascii.ply"
    write_ply_variant(splats / "donut.ply", path, np.arange(20), text=True)
    data = path.read_bytes()
    path.write_bytes(data[:data.rindex(b"\n", 0, len(data) - 1) + 1])
    with pytest.raises(ValueError, match=r"ascii\.ply: element 'vertex': the header declares 20 rows but the "
                                         r"data ends after 19"):
        load(path)


@pytest.mark.parametrize("dropped, message", [
    ("scale_1", r"element 'vertex': property 'scale_1' is missing"),
    ("opacity", r"element 'vertex': property 'opacity' is missing"),
    ("f_rest_44", r"element 'vertex': 44 f_rest_\* properties; expected 0, 9, 24 or 45"),
    ("f_rest_3", r"element 'vertex': 44 f_rest_\* properties"),
])
def test_ply_missing_property(splats, tmp_path, dropped, message):
    path = tmp_path / "missing.ply"
    write_ply_variant(splats / "sh3_generated.ply", path, np.arange(10), drop=[dropped])
    with pytest.raises(ValueError, match=r"missing\.ply: " + message):
        load(path)


def test_ply_f_rest_numbering_gap(splats, tmp_path):
    path = tmp_path / "gap.ply"
    write_ply_variant(splats / "sh3_generated.ply", path, np.arange(10), drop=["f_rest_4"],
                      extra=[("f_rest_45", "<f4")])
    with pytest.raises(ValueError, match=r"gap\.ply: element 'vertex': property 'f_rest_4' is missing"):
        load(path)


def test_ply_without_vertex_element(tmp_path):
    path = tmp_path / "faces.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(np.zeros(3, dtype=[("x", "<f4")]), "face")]).write(path)
    with pytest.raises(ValueError, match=r"faces\.ply: element 'vertex' is missing \(elements present: 'face'\)"):
        load(path)


@pytest.mark.parametrize("broken, message", [
    ("drop_packed_rotation", r"element 'vertex': property 'packed_rotation' is missing"),
    ("drop_max_scale_y", r"element 'chunk': property 'max_scale_y' is missing"),
    ("chunk_count", r"element 'chunk': 354 rows, but 90854 vertices need 355 chunks of 256"),
])
def test_malformed_compressed_ply(splats, tmp_path, broken, message):
    source = plyfile.PlyData.read(splats / "guitar.compressed.ply")
    chunk, vertex = source["chunk"].data, source["vertex"].data

    elements = {"drop_packed_rotation": (chunk, _without(vertex, ["packed_rotation"])),
                "drop_max_scale_y": (_without(chunk, ["max_scale_y"]), vertex),
                "chunk_count": (chunk[:-1], vertex)}[broken]
    path = tmp_path / "broken.compressed.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(np.array(elements[0]), "chunk"),
                     plyfile.PlyElement.describe(np.array(elements[1]), "vertex")]).write(path)
    with pytest.raises(ValueError, match=r"broken\.compressed\.ply: " + message):
        load(path)


def test_truncated_compressed_ply(splats, tmp_path):
    path = _copy(splats, tmp_path, "guitar.compressed.ply", size=1_000_000)
    with pytest.raises(SplatFileError, match=r"guitar\.compressed\.ply: element 'vertex': the header declares "
                                             r"90854 rows, which need at least"):
        load(path)


def test_splat_size_not_a_multiple_of_32(splats, tmp_path):
    path = _copy(splats, tmp_path, "seal.splat", size=32 * 1000 + 12)
    with pytest.raises(ValueError, match=r"seal\.splat: size 32012 bytes is not a multiple of the 32-byte splat "
                                         r"record \(truncated by 12 bytes"):
        load(path)
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"seal\.splat: the file is empty"):
        load(path)


def test_not_a_ply_and_unknown_formats(tmp_path):
    fake = tmp_path / "fake.ply"
    fake.write_bytes(b"solid cube\nfacet normal 0 0 1\n")
    with pytest.raises(ValueError, match=r"fake\.ply: PLY header"):
        load(fake)
    unknown = tmp_path / "scene.xyz"
    unknown.write_bytes(b"1 2 3\n")
    with pytest.raises(ValueError, match=r"scene\.xyz: unrecognised format"):
        load(unknown)


# ---------------------------------------------------------------------------------------------- degenerate

def test_degenerate_gaussians_are_dropped_or_clamped(splats, tmp_path):
    vertices = plyfile.PlyData.read(splats / "sh3_generated.ply")["vertex"].data[:100].copy()
    vertices["x"][3] = np.nan                  # dropped: non-finite
    vertices["f_rest_20"][4] = np.inf          # dropped: non-finite
    vertices["scale_2"][5] = 200.0             # exp overflows to inf: dropped
    for i in range(4):
        vertices[f"rot_{i}"][6] = 0.0          # dropped: zero quaternion
    vertices["scale_0"][7] = -np.inf           # scale 0: clamped to MIN_SCALE
    vertices["scale_1"][8] = -30.0             # scale 1e-13: clamped to MIN_SCALE
    path = tmp_path / "degenerate.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vertices, "vertex")]).write(path)

    with pytest.warns(DegenerateGaussiansWarning,
                      match=r"degenerate\.ply: of 100 Gaussians, 3 with non-finite values dropped; 1 with a zero "
                            r"quaternion dropped; 2 with zero, negative or tiny scales clamped"):
        cloud = load(path)
    assert len(cloud) == 96
    kept = np.delete(np.arange(100), [3, 4, 5, 6])
    np.testing.assert_array_equal(cloud.means[:, 0], vertices["x"][kept])
    assert cloud.scales[3, 0] == np.float32(MIN_SCALE) and cloud.scales[4, 1] == np.float32(MIN_SCALE)


def test_splat_zero_quaternion_is_dropped(splats, tmp_path):
    records = np.fromfile(splats / "seal.splat", dtype=np.uint8)[:32 * 10].reshape(10, 32).copy()
    records[2, 28:32] = 128                    # quaternion bytes 128 = (0, 0, 0, 0)
    path = tmp_path / "zero.splat"
    path.write_bytes(records.tobytes())
    with pytest.warns(DegenerateGaussiansWarning, match=r"zero\.splat: of 10 Gaussians, 1 with a zero quaternion"):
        assert len(load(path)) == 9


def test_splat_decoding(splats):
    raw = np.fromfile(splats / "seal.splat", dtype=np.uint8, count=32 * 5).reshape(5, 32)
    cloud = load(splats / "seal.splat")
    np.testing.assert_array_equal(cloud.means[:5], raw[:, :12].copy().view("<f4"))
    np.testing.assert_array_equal(cloud.scales[:5], raw[:, 12:24].copy().view("<f4"))
    np.testing.assert_allclose(cloud.colors[:5], raw[:, 24:27] / 255, atol=1e-6)
    np.testing.assert_allclose(cloud.opacities[:5], raw[:, 27] / 255, atol=1e-7)
    q = (raw[:, 28:32] - 128.0) / 128.0
    np.testing.assert_allclose(cloud.rotations[:5], q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-6)


# ---------------------------------------------------------------------------------------------- SPZ

def _column_agreement(a, b) -> np.ndarray:
    """Per Gaussian, the smallest |cos| between corresponding axes of two rotations: 1 when each axis agrees
    up to sign (RUB <-> RDF may flip the sign of two axes of a Gaussian's frame without changing it)."""
    ra, rb = quaternions_to_matrices(a), quaternions_to_matrices(b)
    return np.abs(np.einsum("nij,nij->nj", ra, rb)).min(axis=1)


@pytest.mark.parametrize("version", [2, 3, 4])
@pytest.mark.parametrize("name", ["donut.ply", "sh3_generated.ply"])
def test_spz_round_trip_within_quantisation(splats, tmp_path, version, name):
    """Real data through the spec encoder (in RUB) and the reader (back to RDF), within each field's step."""
    original = load(splats / name)
    path = tmp_path / "scene.spz"
    path.write_bytes(encode_spz(original, version))
    decoded = load(path)
    assert len(decoded) == len(original) and decoded.sh_degree == original.sh_degree

    # 24-bit fixed point with 12 fraction bits: half a step; float32 rounding of values up to 2048 adds ~1e-4.
    np.testing.assert_allclose(decoded.means, original.means, rtol=0, atol=0.5 / 4096 + 1.3e-4)
    np.testing.assert_allclose(decoded.opacities, original.opacities, rtol=0, atol=0.5 / 255 + 1e-7)
    # log scale in 1/16 steps over -10..5.94
    expected_log = np.clip(np.log(original.scales.astype(np.float64)), -10, 255 / 16 - 10)
    np.testing.assert_allclose(np.log(decoded.scales), expected_log, rtol=0, atol=1 / 32 + 1e-6)
    # colour byte: f_dc * 0.15 * 255 + 127.5, half a step, within the byte's range
    step = 1 / (0.15 * 255)
    expected_dc = np.clip(original.sh[:, 0], -127.5 * step, 127.5 * step)
    np.testing.assert_allclose(decoded.sh[:, 0], expected_dc, rtol=0, atol=0.5 * step + 1e-6)
    # SH: rounding to 1/128, then to buckets of 8 (band 1, 5 bits) or 16 (bands 2-3, 4 bits)
    if original.sh_degree:
        bucket = np.where(np.arange(1, 16) <= 3, 8, 16)[None, :, None]
        bound = (0.5 + bucket / 2) / 128 + 1e-6
        assert (np.abs(decoded.sh[:, 1:] - np.clip(original.sh[:, 1:], -1, 127 / 128)) <= bound).all()
    # rotations: v3+ store three components to 1/511 of 1/sqrt(2), so each axis is within ~3e-3 rad. v2 stores
    # x y z to 1/127.5 and rebuilds w = sqrt(1 - |xyz|^2): where w is near 0, errors of 0.004 in x y z move w
    # by up to sqrt(2 * sqrt(3) * 0.004) = 0.12, so axes agree only to ~0.23 rad (1 - cos = 0.027).
    tolerance = 1e-5 if version >= 3 else 0.03
    assert (1 - _column_agreement(decoded.rotations, original.rotations)).max() < tolerance


def _uncompressed_spz(version: int, rotation: bytes) -> bytes:
    """One point, SH degree 1, written byte by byte as SPZ versions 2-3 lay it out, without gzip."""
    header = struct.pack("<3I4B", 0x5053474E, version, 1, 1, 12, 0, 0)
    # 24-bit fixed point, 12 fraction bits: 4096 = 1.0, -2048 = -0.5 (0xfff800), 6144 = 1.5
    positions = bytes([0x00, 0x10, 0x00, 0x00, 0xF8, 0xFF, 0x00, 0x18, 0x00])
    alpha = bytes([204])  # 204 / 255 = 0.8
    colors = bytes([255, 0, 153])  # (c / 255 - 0.5) / 0.15: 10/3, -10/3, 2/3
    scales = bytes([160, 144, 176])  # c / 16 - 10: log scales 0, -1, 1
    sh = bytes([128, 192, 64, 0, 255, 128, 64, 64, 192])  # (c - 128) / 128, coefficient-major, colour inner
    return header + positions + alpha + colors + scales + rotation + sh


@pytest.mark.parametrize("version, rotation, xyzw", [
    # version 2: x y z as (q + 1) * 127.5, w rebuilt: 204 -> 0.6, 51 -> -0.6, 102 -> -0.2, w = sqrt(0.24)
    (2, bytes([204, 51, 102]), (0.6, -0.6, -0.2, math.sqrt(0.24))),
    # version 3: smallest three, w (index 3) the largest; x = +0, y = -511/511 of 1/sqrt(2), z = +0
    (3, struct.pack("<I", 3 << 30 | (1 << 9 | 511) << 10), (0.0, -math.sqrt(0.5), 0.0, math.sqrt(0.5))),
])
def test_uncompressed_spz_versions_2_and_3_from_hand_written_bytes(tmp_path, version, rotation, xyzw):
    data = _uncompressed_spz(version, rotation)
    path = tmp_path / "raw.spz"
    path.write_bytes(data)
    cloud = load(path)
    # RUB -> RDF negates y and z (positions, the rotation's frame, and the SH of odd functions of y, z).
    np.testing.assert_allclose(cloud.means, [[1.0, 0.5, -1.5]], rtol=1e-7)
    np.testing.assert_allclose(cloud.opacities, [0.8], rtol=1e-7)
    np.testing.assert_allclose(cloud.scales, [[1.0, math.exp(-1), math.e]], rtol=1e-6)
    np.testing.assert_allclose(cloud.sh[0, 0], [10 / 3, -10 / 3, 2 / 3], rtol=1e-6)
    coefficients = np.array([[0, 0.5, -0.5], [-1, 127 / 128, 0], [-0.5, -0.5, 0.5]])
    np.testing.assert_allclose(cloud.sh[0, 1:], coefficients * RUB_SH_SIGNS[1:4, None], atol=1e-7)
    # The covariance R S^2 R^T turns with the frame: T C T (a quaternion may differ by flipping two of its axes).
    x, y, z, w = xyzw
    turn, squares = np.diag([1.0, -1.0, -1.0]), np.diag(np.exp([0.0, -2.0, 2.0]))
    stored = quaternions_to_matrices(np.array([[w, x, y, z]]))[0]
    got = quaternions_to_matrices(cloud.rotations.astype(np.float64))[0]
    np.testing.assert_allclose(got @ squares @ got.T, turn @ stored @ squares @ stored.T @ turn, atol=1e-5)
    # The same bytes in a gzip stream are the same file.
    path.write_bytes(gzip.compress(data))
    assert_bit_equal(load(path), cloud)


def test_uncompressed_spz_truncated_and_the_v4_layout_under_version_3(sh3_cloud, tmp_path):
    path = tmp_path / "raw.spz"
    path.write_bytes(encode_spz(sh3_cloud.subset(np.arange(100)), 3, uncompressed=True)[:-1])
    with pytest.raises(ValueError, match=r"raw\.spz: header field 'numPoints': 100 points need 6500 bytes of "
                                         r"attributes, the file holds 6499 after its header \(truncated"):
        load(path)
    path.write_bytes(encode_spz(sh3_cloud.subset(np.arange(100)), 3, uncompressed=True)[:10])
    with pytest.raises(ValueError, match=r"raw\.spz: header: the file holds 10 bytes, the header needs 16"):
        load(path)


def test_spz_stores_rub_axes(sh3_cloud, tmp_path):
    """The file's y and z are negated positions: the reader must undo it (and the SH signs with it)."""
    path = tmp_path / "axes.spz"
    path.write_bytes(encode_spz(sh3_cloud, 3))
    payload = gzip.decompress(path.read_bytes())
    raw = np.frombuffer(payload[16:16 + 9 * 3], np.uint8).reshape(3, 3, 3).astype(np.int64)
    fixed = raw[..., 0] | raw[..., 1] << 8 | raw[..., 2] << 16
    stored = np.where(fixed >= 1 << 23, fixed - (1 << 24), fixed) / 4096
    np.testing.assert_allclose(stored, sh3_cloud.means[:3] * [1, -1, -1], atol=1e-3)
    np.testing.assert_allclose(load(path).means[:3], sh3_cloud.means[:3], atol=1e-3)


def test_spz_v4_with_extensions_and_sh_degree_0(splats, tmp_path):
    """Vendor extension records between the header and the table of contents are skipped; SH degree 0 has 5
    streams (no SH stream)."""
    original = load(splats / "donut.ply")
    extension = spz_extension_record(0xADBE0002, np.array([0.1, 0.9, 2.0], "<f4").tobytes())
    path = tmp_path / "ext.spz"
    path.write_bytes(encode_spz(original, 4, extension=extension))
    assert path.read_bytes()[15] == 5
    plain = tmp_path / "plain.spz"
    plain.write_bytes(encode_spz(original, 4))
    assert_bit_equal(load(path), load(plain))


@pytest.mark.parametrize("version, header, message", [
    (3, {"magic": 0x12345678}, r"header field 'magic': 0x12345678, expected 0x5053474e"),
    (3, {"version": 1}, r"header field 'version': 1 is not supported in a gzip SPZ \(supported: 2, 3\)"),
    (3, {"version": 5}, r"header field 'version': 5 is not supported"),
    # A version-4 layout whose header says 3 is read as an uncompressed version 3, whose attributes it lacks.
    (4, {"version": 3}, r"header field 'numPoints': 1000 points need 65000 bytes of attributes, the file holds "
                        r"\d+ after its header"),
    (4, {"version": 1}, r"header field 'version': 1 is not supported in an NGSP SPZ \(supported: 2 and 3 "
                        r"uncompressed, 4 with zstd streams\)"),
    (4, {"version": 5}, r"header field 'version': 5 is not supported in an NGSP SPZ"),
    (3, {"shDegree": 4}, r"header field 'shDegree': 4 is not supported \(0..3\)"),
    (3, {"numPoints": 2000}, r"header field 'numPoints': 2000 points need 130000 bytes of attributes, the stream "
                             r"holds 65000 \(truncated, or the count is wrong\)"),
    (4, {"numPoints": 2000}, r"stream 'positions': the table of contents gives 9000 bytes, 2000 points need 18000"),
    (4, {"numStreams": 5}, r"header field 'numStreams': 5, expected 6"),
    (4, {"tocByteOffset": 10 ** 6}, r"header field 'tocByteOffset': 1000000 puts the table of contents outside"),
])
def test_malformed_spz_header(sh3_cloud, tmp_path, version, header, message):
    path = tmp_path / "bad.spz"
    path.write_bytes(encode_spz(sh3_cloud.subset(np.arange(1000)), version, header=header))
    with pytest.raises(ValueError, match=r"bad\.spz: " + message):
        load(path)


def test_spz_wrong_magic_outside_gzip(tmp_path):
    path = tmp_path / "bad.spz"
    path.write_bytes(b"PK\x03\x04 not an spz file at all")
    with pytest.raises(ValueError, match=r"bad\.spz: wrong magic bytes 504b0304"):
        load(path)


@pytest.mark.parametrize("version, message", [
    (3, r"header field 'numPoints': 1000 points need 65000 bytes of attributes, the stream holds \d+ \(trunc"),
    (4, r"stream '\w+': ends at byte \d+, past the end of the file \(\d+ bytes\): truncated"),
])
def test_truncated_spz(sh3_cloud, tmp_path, version, message):
    data = encode_spz(sh3_cloud.subset(np.arange(1000)), version)
    path = tmp_path / "cut.spz"
    path.write_bytes(data[: len(data) - 100])
    with pytest.raises(ValueError, match=r"cut\.spz: " + message):
        load(path)
    path.write_bytes(data[:20])
    with pytest.raises(ValueError, match=r"cut\.spz: header: the (stream|file) holds \d+ bytes"):
        load(path)
