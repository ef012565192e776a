""".ksplat (GaussianSplats3D's SplatBuffer) read at its three compression levels: small files written byte by byte
from the layout, their values computed by hand; files written by GaussianSplats3D's own generator
(tests/data/splats/ksplat), against their source; real data through an encoder written from the same layout
(tests/native/io_fixtures.py), within each level's quantisation; and malformed headers."""

from __future__ import annotations

import struct

import numpy as np
import pytest

import splatray as sr
from splatray.cloud import SH_C0, GaussianCloud
from splatray.io import format_of, load
from io_fixtures import encode_ksplat

HEADER, SECTION_HEADER = 4096, 1024


def _file(level: int, sections: list[tuple[dict, bytes]], sh_range=(0.0, 0.0), version=(0, 1)) -> bytes:
    """A .ksplat: its header, then per section a 1024-byte header of `fields` and its `body` (bucket lengths,
    bucket centres, splats), as GaussianSplats3D lays them out."""
    count = sum(fields["count"] for fields, _ in sections)
    head = struct.pack("<BB2x", *version) + struct.pack("<4I", len(sections), len(sections), count, count)
    head += struct.pack("<H2x", level) + struct.pack("<3f", 0, 0, 0) + struct.pack("<2f", *sh_range)
    out = head.ljust(HEADER, b"\0")
    for fields, body in sections:
        section = struct.pack("<4If", fields["count"], fields["count"], fields.get("bucket_size", 0),
                              fields.get("buckets", 0), fields.get("block", 0.0))
        section += struct.pack("<H2x", fields.get("bucket_bytes", 0))
        section += struct.pack("<4I", fields.get("range", 0), len(body), fields.get("full", 0),
                               fields.get("partial", 0))
        section += struct.pack("<H", fields["sh_degree"])
        out += section.ljust(SECTION_HEADER, b"\0")
    return out + b"".join(body for _, body in sections)


def _write(tmp_path, data: bytes, name="scene.ksplat"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _unsanitized(path) -> GaussianCloud:
    return format_of(path).read(str(path), str(path)).cloud


def test_level_0_values_from_hand_written_bytes(tmp_path):
    # Splat 1, SH degree 2: centre, scale, rotation w x y z (f32), colour r g b a (u8), then 24 f32: band 1 as
    # r r r g g g b b b, band 2 as 5 r, 5 g, 5 b; here the values 0..23 in file order.
    splat = struct.pack("<3f", 1.0, -2.0, 3.5) + struct.pack("<3f", 0.5, 0.25, 2.0)
    splat += struct.pack("<4f", 0.5, 0.5, 0.5, 0.5) + bytes([255, 0, 128, 51])
    splat += struct.pack("<24f", *range(24))
    path = _write(tmp_path, _file(0, [({"count": 1, "sh_degree": 2}, splat)]))
    cloud = load(path)
    assert format_of(path).name == "ksplat"
    np.testing.assert_array_equal(cloud.means, [[1.0, -2.0, 3.5]])
    np.testing.assert_array_equal(cloud.scales, [[0.5, 0.25, 2.0]])
    np.testing.assert_array_equal(cloud.rotations, [[0.5, 0.5, 0.5, 0.5]])
    np.testing.assert_allclose(cloud.opacities, [0.2], rtol=1e-7)
    np.testing.assert_allclose(cloud.sh[0, 0], [0.5 / SH_C0, -0.5 / SH_C0, (128 / 255 - 0.5) / SH_C0], rtol=1e-6)
    expected = np.zeros((8, 3))
    for k in range(3):  # band 1: coefficient k of channel c is value 3c + k
        expected[k] = [k, 3 + k, 6 + k]
    for k in range(5):  # band 2: coefficient k of channel c is value 9 + 5c + k
        expected[3 + k] = [9 + k, 14 + k, 19 + k]
    np.testing.assert_array_equal(cloud.sh[0, 1:], expected)


def _half(value: float) -> bytes:
    return np.float16(value).tobytes()


def test_level_1_buckets_and_half_floats_from_hand_written_bytes(tmp_path):
    # Section 0: bucket size 2, a full bucket centred at (10, 20, 30) then a partially filled one (1 splat) at
    # (-1, 0, 1), block size 5, the default scale range 32767 (0 in the header): a centre u16 code u means
    # (u - 32767) * 2.5 / 32767 + its bucket's centre.
    def splat(centre, sh):
        return (struct.pack("<3H", *centre) + _half(1.0) + _half(0.5) + _half(2.0)
                + _half(1.0) + _half(0.0) + _half(0.0) + _half(0.0) + bytes([0, 255, 0, 255]) + sh)
    sh = b"".join(_half(v) for v in (1.0, -1.0, 1 / 3, 0.0, 0.5, -0.25, 2.0, 0.125, -4.0))
    middle = (32767, 32767, 32767)
    first = (struct.pack("<I", 1) + struct.pack("<6f", 10, 20, 30, -1, 0, 1) + splat((32767, 65534, 0), sh)
             + splat(middle, sh) + splat(middle, sh))
    # Section 1: one partially filled bucket holding 1 splat (its length first), scale range 1000, block size 2.
    second = struct.pack("<I", 1) + struct.pack("<3f", 5, 5, 5) + splat((1500, 500, 1000), sh)
    data = _file(1, [({"count": 3, "sh_degree": 1, "bucket_size": 2, "buckets": 2, "block": 5.0, "bucket_bytes": 12,
                       "full": 1, "partial": 1}, first),
                     ({"count": 1, "sh_degree": 1, "bucket_size": 256, "buckets": 1, "block": 2.0,
                       "bucket_bytes": 12, "range": 1000, "partial": 1}, second)])
    cloud = load(_write(tmp_path, data))
    np.testing.assert_allclose(cloud.means, [[10, 22.5, 27.5], [10, 20, 30], [-1, 0, 1], [5.5, 4.5, 5]], atol=1e-6)
    np.testing.assert_array_equal(cloud.scales, np.tile([1.0, 0.5, 2.0], (4, 1)))
    np.testing.assert_array_equal(cloud.rotations, np.tile([1.0, 0, 0, 0], (4, 1)))
    np.testing.assert_array_equal(cloud.opacities, [1.0] * 4)
    np.testing.assert_allclose(cloud.sh[:, 0], np.tile([-0.5 / SH_C0, 0.5 / SH_C0, -0.5 / SH_C0], (4, 1)), rtol=1e-6)
    # 1/3 as a half float is 0x3555 = 0.333251953125; the rest are exact.
    np.testing.assert_array_equal(cloud.sh[0, 1:], [[1.0, 0.0, 2.0], [-1.0, 0.5, 0.125], [0.333251953125, -0.25, -4.0]])


def test_level_2_eight_bit_sh_in_the_header_range_or_the_default(tmp_path):
    def splat(codes):
        return (struct.pack("<3H", 32767, 32767, 32767) + _half(1.0) * 3 + _half(0.0) * 3 + _half(1.0)
                + bytes([128, 128, 128, 128]) + bytes(codes))
    body = struct.pack("<I", 1) + struct.pack("<3f", 0, 0, 0) + splat([0, 255, 51, 170, 0, 0, 0, 0, 0])
    section = {"count": 1, "sh_degree": 1, "bucket_size": 256, "buckets": 1, "block": 5.0, "bucket_bytes": 12,
               "partial": 1}
    ranged = load(_write(tmp_path, _file(2, [(section, body)], sh_range=(-2.0, 2.0)), "ranged.ksplat"))
    # u / 255 * (max - min) + min: 0 -> -2, 255 -> 2, 51 -> -1.2, 170 -> 2/3.
    np.testing.assert_allclose(ranged.sh[0, 1:, 0], [-2.0, 2.0, -1.2], rtol=1e-6)
    np.testing.assert_allclose(ranged.sh[0, 1, 1], 2 / 3, rtol=1e-6)
    # A range of 0 stands for -1.5..1.5: 170 -> 0.5.
    default = load(_write(tmp_path, _file(2, [(section, body)]), "default.ksplat"))
    np.testing.assert_allclose(default.sh[0, 1:, 0], [-1.5, 1.5, -0.9], rtol=1e-6)
    np.testing.assert_allclose(default.sh[0, 1, 1], 0.5, rtol=1e-6)
    # The rotation was written as w x y z = 0, 0, 0, 1.
    np.testing.assert_array_equal(ranged.rotations, [[0.0, 0.0, 0.0, 1.0]])


def _source_of_the_reference_files(data_dir) -> GaussianCloud:
    """The 240 Gaussians of sh3_generated.ply nearest its median position, at SH 2: what GaussianSplats3D's generator
    was given to write tests/data/splats/ksplat/ (its README)."""
    cloud = load(data_dir / "splats" / "sh3_generated.ply")
    distance = np.linalg.norm(cloud.means - np.median(cloud.means, axis=0), axis=1)
    return cloud.subset(np.sort(np.argsort(distance)[:240])).with_sh_degree(2)


@pytest.mark.parametrize("level", [0, 1, 2])
def test_files_written_by_gaussiansplats3d_hold_their_source(data_dir, level):
    """An independent writer: GaussianSplats3D's own generator. Each Gaussian is found in the source by its
    position, and every field must be the source's within what the level keeps."""
    path = data_dir / "splats" / "ksplat" / f"sh3_240_level{level}.ksplat"
    got, source = _unsanitized(path), _source_of_the_reference_files(data_dir)
    # The generator drops Gaussians whose opacity byte floor(255 opacity) is 0.
    kept = np.floor(source.opacities.astype(np.float64) * 255) >= 1
    assert len(got) == kept.sum() == 230 and got.sh_degree == 2
    distance = np.linalg.norm(got.means[:, None].astype(np.float64) - source.means[None], axis=2)
    want = source.subset(distance.argmin(axis=1))
    assert len(set(distance.argmin(axis=1))) == len(got)
    # Level 0 keeps float32 positions and scales exactly; 1-2 a 16-bit grid of block 100 / 2 / 32767 in their bucket
    # and half-float scales.
    np.testing.assert_allclose(got.means, want.means, rtol=0, atol=0 if level == 0 else 50 / 32767 / 2 + 1e-4)
    np.testing.assert_allclose(got.scales, want.scales, rtol=0 if level == 0 else 2 ** -11)
    unit = want.rotations / np.linalg.norm(want.rotations.astype(np.float64), axis=1, keepdims=True)
    np.testing.assert_allclose(got.rotations, unit, atol=1e-7 if level == 0 else 2 ** -11)
    # Colour and opacity bytes: floor(255 (0.5 + SH_C0 f_dc)) and floor(255 opacity), clamped to 0..255.
    colour = np.clip(np.floor((0.5 + SH_C0 * want.sh[:, 0].astype(np.float64)) * 255), 0, 255)
    np.testing.assert_allclose(got.sh[:, 0], (colour / 255 - 0.5) / SH_C0, atol=1e-5)
    np.testing.assert_allclose(got.opacities, np.floor(want.opacities.astype(np.float64) * 255) / 255, atol=1e-7)
    if level == 0:
        np.testing.assert_array_equal(got.sh[:, 1:], want.sh[:, 1:])
    elif level == 1:
        np.testing.assert_allclose(got.sh[:, 1:], want.sh[:, 1:], rtol=2 ** -11, atol=2 ** -24)
    else:  # 8 bits over the header's minSH..maxSH, floored
        low, high = struct.unpack_from("<2f", path.read_bytes(), 36)
        clipped = np.clip(want.sh[:, 1:].astype(np.float64), low, high)
        error = clipped - got.sh[:, 1:]
        assert error.min() > -1e-5 and error.max() < (high - low) / 255 + 1e-5


@pytest.fixture(scope="module")
def sh2(data_dir):
    cloud = load(data_dir / "splats" / "sh3_generated.ply").with_sh_degree(2)
    return GaussianCloud(cloud.means, cloud.scales, cloud.rotations, cloud.opacities, np.clip(cloud.sh, -1.4, 1.4),
                         source=cloud.source)


@pytest.mark.parametrize("level", [0, 1, 2])
def test_real_data_within_each_levels_quantisation(sh2, tmp_path, level):
    block = 4.0
    data, order = encode_ksplat(sh2, level, sections=3, block_size=block, bucket_size=64)
    got = _unsanitized(_write(tmp_path, data))
    want = sh2.subset(order)
    assert len(got) == len(sh2) and got.sh_degree == 2
    # Positions: exact at level 0; else within half a step of the bucket grid, (block / 2) / 32767.
    np.testing.assert_allclose(got.means, want.means, atol=0 if level == 0 else block / 2 / 32767 * 0.51 + 1e-4)
    half = level >= 1
    np.testing.assert_allclose(got.scales, want.scales, rtol=2 ** -11 if half else 0)
    unit = want.rotations / np.linalg.norm(want.rotations, axis=1, keepdims=True)
    np.testing.assert_allclose(got.rotations, unit, atol=2 ** -11 if half else 1e-7)
    # Colour and opacity are floored to 8 bits: decoded at most one step below.
    step = 1 / 255 / SH_C0
    assert (want.sh[:, 0] - got.sh[:, 0]).min() > -1e-5 and (want.sh[:, 0] - got.sh[:, 0]).max() < step + 1e-5
    assert (want.opacities - got.opacities).min() > -1e-6 and (want.opacities - got.opacities).max() < 1 / 255
    rest = want.sh[:, 1:] - got.sh[:, 1:]
    if level == 0:
        np.testing.assert_array_equal(rest, 0)
    elif level == 1:
        np.testing.assert_allclose(got.sh[:, 1:], want.sh[:, 1:], rtol=2 ** -11, atol=2 ** -24)
    else:
        assert rest.min() > -1e-6 and rest.max() < 3 / 255 + 1e-6
    # And the cloud renders.
    image = sr.render(load(tmp_path / "scene.ksplat"), sr.Camera.look_at((0, 0, -40), (0, 0, 0), (0, -1, 0), 60.0,
                                                                         16, 16), spp=1)
    assert np.isfinite(image.rgba).all() and image.rgba[..., 3].max() > 0


def test_empty_and_sh_0_files(sh2, tmp_path):
    empty, _ = encode_ksplat(sh2.subset(np.arange(0)).with_sh_degree(0), 1)
    assert len(load(_write(tmp_path, empty, "empty.ksplat"))) == 0
    data, order = encode_ksplat(sh2.subset(np.arange(50)).with_sh_degree(0), 2)
    got = load(_write(tmp_path, data, "sh0.ksplat"))
    assert got.sh_degree == 0 and len(got) == 50


@pytest.mark.parametrize("change, message", [
    ({"header": {"versionMinor": 0}}, r"header field 'version': 0\.0 is not supported"),
    ({"header": {"compressionLevel": 3}}, r"header field 'compressionLevel': 3 is not one of 0, 1, 2"),
    ({"header": {"maxSectionCount": 100000}}, r"header field 'maxSectionCount': 100000 section headers need"),
    ({"header": {"maxSplatCount": 99}}, r"header field 'maxSplatCount': 99, the sections hold 200 splats"),
    ({"section_header": {"shDegree": 3}}, r"section 0 field 'shDegree': 3 is not supported \(0\.\.2\)"),
    ({"section_header": {"maxSplatCount": 10 ** 8}}, r"section 0: 100000000 splats of 33 bytes and \d+ buckets "
                                                     r"end at byte \d+, the file holds \d+ \(truncated"),
    ({"section_header": {"bucketStorageSizeBytes": 16}}, r"section 0 field 'bucketStorageSizeBytes': 16, expected 12"),
    ({"section_header": {"fullBucketCount": 7}}, r"section 0 field 'bucketCount': \d+, but 7 full and \d+ partially"),
    ({"section_header": {"bucketSize": 3}}, r"section 0: its buckets hold \d+ splats, its field 'maxSplatCount' "
                                            r"says 200"),
])
def test_malformed_headers_name_the_file_and_field(sh2, tmp_path, change, message):
    data, _ = encode_ksplat(sh2.subset(np.arange(200)).with_sh_degree(1), 2, bucket_size=16, block_size=1e4,
                            **change)
    with pytest.raises(ValueError, match=r"bad\.ksplat: " + message):
        load(_write(tmp_path, data, "bad.ksplat"))


def test_truncated_file(sh2, tmp_path):
    data, _ = encode_ksplat(sh2.subset(np.arange(200)), 1)
    with pytest.raises(ValueError, match=r"cut\.ksplat: section 0: 200 splats .* the file holds"):
        load(_write(tmp_path, data[:-1], "cut.ksplat"))
    with pytest.raises(ValueError, match=r"cut\.ksplat: header: the file holds 100 bytes, the header needs 4096"):
        load(_write(tmp_path, data[:100], "cut.ksplat"))
