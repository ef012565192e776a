"""splatray.io's FORMATS table and its formats beyond PLY: SOG, glTF / glb, the SPZ / compressed PLY / SOG / glb
writers (round trips Gaussian by Gaussian within each stated quantisation), `convert` and `info`, malformed files
of every format, and the save contract (empty clouds, missing folders, full disks)."""

from __future__ import annotations

import errno
import io
import json
import math
import warnings
import zipfile

import numpy as np
import pytest
from PIL import Image

import splatray as sr
from splatray.cli import describe, main
from splatray.cloud import SH_C0, DegenerateGaussiansWarning, GaussianCloud, morton_order
from splatray.io import FORMATS, SplatFileError, format_of, load, read, save
from splatray.io import files as io_files
from splatray.io import formats
from splatray.transform import matrices_to_quaternions, quaternions_to_matrices
from io_fixtures import RUB_SH_SIGNS, build_glb, encode_ksplat, encode_spz, gltf_quantise

SOG_LOGO = "playcanvas-logo-sog"
SOG_LOGO_COUNT = 307_128
RUB = np.array([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def splats(data_dir):
    return data_dir / "splats"


@pytest.fixture(scope="module")
def sh3(splats):
    """The SH-3 fixture, its values brought inside every format's range (SPZ: log scales -10..5.9, SH -1..1)."""
    cloud = load(splats / "sh3_generated.ply")
    scales = np.exp(np.clip(np.log(cloud.scales), -9.5, 5.5))
    return GaussianCloud(cloud.means, scales, cloud.rotations, cloud.opacities, np.clip(cloud.sh, -0.99, 0.99),
                         source=cloud.source)


def covariance_error(a: GaussianCloud, b: GaussianCloud) -> float:
    """The largest difference between the Gaussians' covariances, relative to each one's largest variance: the
    comparison that does not depend on which of the equivalent quaternions a format picks (a turn of the
    Gaussian's own axes by 180 degrees leaves it unchanged)."""
    def covariances(cloud):
        r = quaternions_to_matrices(cloud.rotations.astype(np.float64))
        return r * cloud.scales[:, None, :].astype(np.float64) ** 2 @ r.transpose(0, 2, 1)
    ca, cb = covariances(a), covariances(b)
    return float((np.abs(ca - cb).max((1, 2)) / np.abs(ca).max((1, 2))).max())


def rotation_error_degrees(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle between the rotations of quaternions a and b (N,4), robust near zero (no arccos of ~1)."""
    a = a / np.linalg.norm(a.astype(np.float64), axis=1, keepdims=True)
    b = b / np.linalg.norm(b.astype(np.float64), axis=1, keepdims=True)
    b = b * np.where((a * b).sum(1) < 0, -1.0, 1.0)[:, None]
    return np.degrees(4 * np.arcsin(np.minimum(np.linalg.norm(a - b, axis=1) / 2, 1.0)))


# ---------------------------------------------------------------------------------------------- the table

def test_formats_table_drives_suffixes_help_and_addon_filters():
    names = {f.name for f in FORMATS}
    assert {"ply", "compressed_ply", "splat", "spz", "sog", "sog_loose", "glb", "gltf", "ksplat"} <= names
    glob = formats.file_glob()
    for format_ in FORMATS:
        for suffix in format_.suffixes:
            assert formats.by_suffix(f"scene{suffix}" if suffix.startswith(".") else suffix) is format_
            assert (f"*{suffix}" if suffix.startswith(".") else suffix) in glob.split(";")
    assert formats.by_suffix("guitar.COMPRESSED.PLY").name == "compressed_ply"
    assert formats.stem("guitar.compressed.ply") == "guitar" and formats.stem("a/seal.splat") == "seal"
    assert formats.stem("scenes/logo/meta.json") == "logo" and formats.stem("scenes/logo/") == "logo"
    assert {f.name for f in formats.writable()} == {"ply", "compressed_ply", "spz", "sog", "sog_loose", "glb"}
    assert ".splat" in formats.file_extensions() and "meta.json" not in formats.file_extensions()
    help_text = io.StringIO()
    with pytest.raises(SystemExit), _redirect(help_text):
        main(["convert", "--help"])
    for format_ in formats.writable():
        assert format_.label in help_text.getvalue()
        for option in format_.options:
            assert f"--{format_.name.replace('_', '-')}-{option.name.replace('_', '-')}" in help_text.getvalue()
            assert option.alias in help_text.getvalue()


def _redirect(stream):
    import contextlib
    return contextlib.redirect_stdout(stream)


# ---------------------------------------------------------------------------------------------- WebP

def test_sog_webp_codec_is_bit_exact_and_openimageio_is_not():
    """SOG stores data in alpha (sh0's opacity, quats' mode): the WebP codec must keep RGB exactly under every
    alpha, 0 included. Pillow's lossless WebP does (libwebp's `exact`); OpenImageIO 3.0.6.1's reader does not
    (it changes RGB wherever alpha < 255), which is why SOG uses Pillow."""
    import OpenImageIO as oiio

    from splatray.io.sog import decode_webp, encode_webp
    rng = np.random.default_rng(3)
    pixels = rng.integers(0, 256, (61, 47, 4), dtype=np.uint8)
    pixels[:5, :, 3] = 0
    pixels[5:10, :, 3] = 255
    data = encode_webp(pixels)
    assert data[12:16] == b"VP8L"  # the lossless bitstream
    assert np.array_equal(decode_webp(data, "test image", "memory"), pixels)

    import tempfile
    with tempfile.NamedTemporaryFile(suffix=".webp") as file:
        file.write(data)
        file.flush()
        config = oiio.ImageSpec()
        config.attribute("oiio:UnassociatedAlpha", 1)
        reader = oiio.ImageInput.open(file.name, config)
        by_oiio = reader.read_image(oiio.UINT8)
        reader.close()
    assert by_oiio.shape == pixels.shape
    opaque = pixels[..., 3] == 255
    assert np.array_equal(by_oiio[opaque], pixels[opaque])
    assert not np.array_equal(by_oiio[~opaque][:, :3], pixels[~opaque][:, :3])


# ---------------------------------------------------------------------------------------------- SOG

def _independent_sog_v1(folder, index: np.ndarray) -> dict:
    """The v1 decoding of Gaussians `index`, written from PlayCanvas's description (meta.json's min/max ranges,
    symmetric log positions, smallest-three quaternions with the mode in alpha, logit opacity in sh0's alpha)."""
    meta = json.loads((folder / "meta.json").read_text())
    px = {name: np.asarray(Image.open(folder / f"{name}.webp").convert("RGBA")).reshape(-1, 4)[index].astype(float)
          for name in ("means_l", "means_u", "quats", "scales", "sh0")}
    lo, hi = np.array(meta["means"]["mins"]), np.array(meta["means"]["maxs"])
    n = lo + (hi - lo) * (px["means_u"][:, :3] * 256 + px["means_l"][:, :3]) / 65535
    means = np.sign(n) * (np.exp(np.abs(n)) - 1)
    lo, hi = np.array(meta["scales"]["mins"]), np.array(meta["scales"]["maxs"])
    scales = np.exp(lo + (hi - lo) * px["scales"][:, :3] / 255)
    lo, hi = np.array(meta["sh0"]["mins"]), np.array(meta["sh0"]["maxs"])
    sh0 = lo + (hi - lo) * px["sh0"] / 255
    three = (px["quats"][:, :3] / 255 - 0.5) * math.sqrt(2)
    rotations = []
    for kept, mode in zip(three, px["quats"][:, 3].astype(int) - 252):
        q = list(kept)
        q.insert(mode, math.sqrt(max(0.0, 1 - (kept ** 2).sum())))
        rotations.append(q)
    return {"means": means, "scales": scales, "dc": sh0[:, :3], "opacities": 1 / (1 + np.exp(-sh0[:, 3])),
            "rotations": np.array(rotations)}


def test_shared_sog_loads_as_playcanvas_describes(splats):
    folder = splats / SOG_LOGO
    decoded = read(folder)
    cloud = decoded.cloud
    assert len(cloud) == SOG_LOGO_COUNT and cloud.sh_degree == 0
    assert decoded.colour_space == "srgb_rec709_display"
    assert format_of(folder).name == "sog_loose" and format_of(folder / "meta.json").name == "sog_loose"
    index = np.random.default_rng(0).choice(SOG_LOGO_COUNT, 500, replace=False)
    expected = _independent_sog_v1(folder, index)
    np.testing.assert_allclose(cloud.means[index], expected["means"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(cloud.scales[index], expected["scales"], rtol=1e-5)
    np.testing.assert_allclose(cloud.sh[index, 0], expected["dc"], atol=1e-5)
    np.testing.assert_allclose(cloud.opacities[index], expected["opacities"], atol=1e-6)
    assert rotation_error_degrees(cloud.rotations[index], expected["rotations"]).max() < 0.01
    # A PlayCanvas logo: wider than tall, flat in z.
    extent = np.percentile(cloud.means, 98, axis=0) - np.percentile(cloud.means, 2, axis=0)
    assert extent[0] > extent[2] * 2


def test_shared_sog_renders_as_the_same_scene_written_as_ply(splats, tmp_path):
    sog_cloud = load(splats / SOG_LOGO)
    save(sog_cloud, tmp_path / "logo.ply")
    bundled = tmp_path / "logo.sog"
    with zipfile.ZipFile(bundled, "w") as archive:  # the bundled form of the same files
        for file in (splats / SOG_LOGO).iterdir():
            archive.write(file, file.name)
    camera = sr.Camera.framing(sog_cloud.means, 48, 32, 45.0)
    images = [sr.render(load(path), camera, spp=1).rgba for path in (splats / SOG_LOGO, tmp_path / "logo.ply", bundled)]
    assert images[0][..., 3].mean() > 0.05  # the logo is in view
    assert np.array_equal(images[0], images[2])  # bundled and loose: the same Gaussians
    # PLY stores logits and log scales: within a few float32 ulps of SOG's decoded values.
    assert np.abs(images[0] - images[1]).max() < 1e-4


def _sog_v2_meta(meta: dict) -> None:
    assert meta["version"] == 2 and len(meta["scales"]["codebook"]) == 256


@pytest.mark.parametrize("bundled", [True, False])
def test_sog_writer_round_trip_within_codebooks(sh3, tmp_path, bundled):
    cloud = sh3.subset(np.arange(3000))
    target = tmp_path / ("scene.sog" if bundled else "meta.json")
    save(cloud, target)
    out = load(target)
    if bundled:
        with zipfile.ZipFile(target) as archive:
            meta = json.loads(archive.read("meta.json"))
    else:
        meta = json.loads(target.read_text())
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["meta.json", "means_l.webp", "means_u.webp",
                                                                     "quats.webp", "scales.webp", "sh0.webp",
                                                                     "shN_centroids.webp", "shN_labels.webp"])
    _sog_v2_meta(meta)
    assert len(out) == len(cloud) and out.sh_degree == 3
    # Positions: 16 bits of sign(p) log(1 + |p|) over each axis's range.
    logs = np.sign(cloud.means) * np.log1p(np.abs(cloud.means.astype(np.float64)))
    step = (np.array(meta["means"]["maxs"]) - meta["means"]["mins"]) / 65535
    out_logs = np.sign(out.means) * np.log1p(np.abs(out.means.astype(np.float64)))
    assert (np.abs(out_logs - logs) <= step / 2 + 1e-5 * (1 + np.abs(logs))).all()
    # Codebooks: every value decodes to the codebook entry nearest to it.
    for field, original, decoded in (("scales", np.log(cloud.scales), np.log(out.scales)),
                                     ("sh0", cloud.sh[:, 0], out.sh[:, 0])):
        book = np.array(meta[field]["codebook"])
        nearest = book[np.abs(original.astype(np.float64)[..., None] - book).argmin(-1)]
        np.testing.assert_allclose(decoded, nearest, atol=2e-6, rtol=1e-6, err_msg=field)
    book = np.array(meta["shN"]["codebook"])
    rest = cloud.sh[:, 1:].astype(np.float64)
    np.testing.assert_allclose(out.sh[:, 1:], book[np.abs(rest[..., None] - book).argmin(-1)], atol=1e-6)
    assert np.abs(out.opacities - cloud.opacities).max() <= 0.5 / 255 + 1e-6
    # 8-bit smallest three: each kept component within sqrt(2)/255/2.
    assert rotation_error_degrees(out.rotations, cloud.rotations).max() < 1.2


def _webp_declaring(width: int, height: int) -> bytes:
    """A small lossless WebP whose header declares width x height pixels (VP8L: 14 bits each, less one)."""
    from splatray.io.sog import encode_webp
    data = bytearray(encode_webp(np.zeros((4, 4, 4), np.uint8)))
    assert data[12:16] == b"VP8L" and data[20] == 0x2F
    rest = int.from_bytes(data[21:25], "little") & ~((1 << 28) - 1)
    data[21:25] = (rest | (width - 1) | (height - 1) << 14).to_bytes(4, "little")
    return bytes(data)


@pytest.mark.parametrize("damage, message", [
    ("image of 14000x14000 pixels", r"image 'means_l\.webp': not a readable WebP image \(Image size \(196000000 pixels\)"),
    ("encrypted member", r"file 'meta\.json': .*encrypted"),
    ("zip version 14.8", r"zip container: zip file version 14\.8"),
    ("deflated member that does not inflate", r"file 'meta\.json': Error -3 while decompressing data"),
    ("lzma member that does not decompress", r"file 'meta\.json': Invalid or unsupported options"),
])
def test_sog_archive_damage_names_the_file_and_member(sh3, tmp_path, damage, message):
    """Found by an hour of fuzzing: what zipfile, zlib, lzma and Pillow raise here is neither ValueError nor OSError."""
    good = tmp_path / "good.sog"
    save(sh3.subset(np.arange(64)), good)
    broken = tmp_path / "broken.sog"
    with zipfile.ZipFile(good) as source, zipfile.ZipFile(broken, "w") as archive:
        for info in source.infolist():
            data = source.read(info)
            if damage.startswith("image") and info.filename == "means_l.webp":
                data = _webp_declaring(14000, 14000)  # over Pillow's decompression-bomb cap (179M pixels)
            elif damage.startswith("zip version"):
                info.extract_version = 148
            elif damage.endswith("compress") or damage.endswith("inflate"):
                info.compress_type = zipfile.ZIP_DEFLATED if damage.startswith("deflated") else zipfile.ZIP_LZMA
            archive.writestr(info, data)
    if damage.endswith("compress") or damage.endswith("inflate"):  # garble meta.json's compressed bytes
        with zipfile.ZipFile(broken) as archive:
            info = archive.getinfo("meta.json")
        data = bytearray(broken.read_bytes())
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        data[start + 4:start + info.compress_size] = b"\xff" * (info.compress_size - 4)
        broken.write_bytes(bytes(data))
    if damage == "encrypted member":  # zipfile writes no encrypted member: set the flag in meta.json's entry
        data = bytearray(broken.read_bytes())
        entry = data.find(b"PK\x01\x02")  # the central directory's entries
        while data[entry + 46:entry + 55] != b"meta.json":
            entry = data.find(b"PK\x01\x02", entry + 1)
        data[entry + 8] |= 0x1  # general purpose bit 0: encrypted
        broken.write_bytes(bytes(data))
    with pytest.raises(SplatFileError, match=r"broken\.sog: .*(" + message + ")"):
        load(broken)


def test_sog_palette_for_more_gaussians_than_labels():
    from splatray.io.sog import sh_palette
    rng = np.random.default_rng(1)
    centres = rng.normal(size=(64, 15, 3))
    rest = centres[rng.integers(0, 64, 200_000)] + rng.normal(scale=1e-3, size=(200_000, 15, 3))
    palette, labels = sh_palette(rest, size=1024)
    assert palette.shape == (1024, 15, 3) and labels.max() < 1024
    assert np.bincount(labels, minlength=1024).min() > 0  # a balanced tree: no cell empty
    # Far better than one palette entry (the mean) for all: the cells follow the 64 clusters.
    error = np.abs(palette[labels] - rest).mean()
    assert error < 0.05 * np.abs(rest - rest.mean(0)).mean()


@pytest.mark.parametrize("version", [1, 2])
def test_sog_higher_bands_versions_1_and_2(tmp_path, version):
    """A hand-made SOG of four Gaussians with SH degree 1 in each version's layout."""
    from splatray.io.sog import encode_webp
    codebook = np.linspace(-1, 1, 256)

    def image(rgba, width=2):
        rgba = np.asarray(rgba, np.uint8).reshape(-1, 4)
        return encode_webp(rgba.reshape(-1, width, 4))
    grey = [[0, 0, 0, 255]] * 4
    quats = [[128, 128, 128, 252]] * 4  # identity
    labels = [[i, 0, 0, 255] for i in range(4)]
    centroids = np.zeros((1, 64 * 3, 4), np.uint8)
    centroids[..., 3] = 255
    centroids[0, :12, :3] = np.arange(36).reshape(12, 3) * 7
    files = {"means_l.webp": image([[0, 128, 255, 255]] * 4), "means_u.webp": image(grey),
             "quats.webp": image(quats), "scales.webp": image(grey), "sh0.webp": image([[10, 20, 30, 255]] * 4),
             "centroids.webp": encode_webp(centroids), "labels.webp": image(labels)}
    if version == 2:
        meta = {"version": 2, "count": 4, "means": {"mins": [0, 0, 0], "maxs": [1, 1, 1],
                                                    "files": ["means_l.webp", "means_u.webp"]},
                "scales": {"codebook": codebook.tolist(), "files": ["scales.webp"]}, "quats": {"files": ["quats.webp"]},
                "sh0": {"codebook": codebook.tolist(), "files": ["sh0.webp"]},
                "shN": {"count": 4, "bands": 1, "codebook": codebook.tolist(),
                        "files": ["centroids.webp", "labels.webp"]}}
        expected_rest = codebook[centroids[0, :12, :3].reshape(4, 3, 3)]
    else:
        meta = {"means": {"shape": [4, 3], "mins": [0, 0, 0], "maxs": [1, 1, 1],
                          "files": ["means_l.webp", "means_u.webp"]},
                "scales": {"mins": [-1, -1, -1], "maxs": [1, 1, 1], "files": ["scales.webp"]},
                "quats": {"encoding": "quaternion_packed", "files": ["quats.webp"]},
                "sh0": {"mins": [-1, -1, -1, 0], "maxs": [1, 1, 1, 0], "files": ["sh0.webp"]},
                "shN": {"shape": [4, 9], "mins": -1, "maxs": 1, "files": ["centroids.webp", "labels.webp"]}}
        expected_rest = -1 + 2 * centroids[0, :12, :3].reshape(4, 3, 3).astype(float) / 255
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    cloud = load(tmp_path)
    assert cloud.sh_degree == 1
    np.testing.assert_allclose(cloud.sh[:, 1:], expected_rest, atol=1e-6)
    np.testing.assert_allclose(cloud.means[:, 1], np.expm1(128 / 65535), rtol=1e-6)
    np.testing.assert_allclose(cloud.rotations, [[1, 0, 0, 0]] * 4, atol=0.01)


# ---------------------------------------------------------------------------------------------- glTF

def _gltf_attributes(cloud, types=None, sh_degree=None):
    """The cloud's attributes in glTF's axes (an explicit turn about x, independent of the reader) and the values
    a reader must return for them, for the component types `types` {attribute: (component, normalized)}."""
    types = types or {}
    means = cloud.means * RUB
    w, x, y, z = cloud.rotations.T
    xyzw = np.stack([x, -y, -z, w], axis=1)
    sh = cloud.sh * RUB_SH_SIGNS[: cloud.sh.shape[1], None]
    columns = {"POSITION": means, "KHR_gaussian_splatting:ROTATION": xyzw,
               "KHR_gaussian_splatting:SCALE": cloud.scales,
               "KHR_gaussian_splatting:OPACITY": cloud.opacities[:, None]}
    for k in range(sh.shape[1] if sh_degree is None else (sh_degree + 1) ** 2):
        degree = int(math.isqrt(k))
        columns[f"KHR_gaussian_splatting:SH_DEGREE_{degree}_COEF_{k - degree * degree}"] = sh[:, k]
    attributes, decoded = {}, {}
    for name, values in columns.items():
        component, normalized = types.get(name, ("f4", False))
        stored, decoded[name] = gltf_quantise(values, component, normalized)
        attributes[name] = (stored, normalized)
    return attributes, decoded


def _expected_from_gltf(decoded, matrix=np.eye(4)):
    """RDF means and scales of the decoded glTF values under the node matrix (uniform scale times rotation)."""
    means = decoded["POSITION"] @ matrix[:3, :3].T + matrix[:3, 3]
    scale = np.cbrt(np.linalg.det(matrix[:3, :3]))
    return means * RUB, decoded["KHR_gaussian_splatting:SCALE"] * scale


def test_glb_float_accessors_read_exactly(sh3, tmp_path):
    cloud = sh3.subset(np.arange(500))
    attributes, _ = _gltf_attributes(cloud)
    (tmp_path / "scene.glb").write_bytes(build_glb(attributes, stride_padding=4))
    decoded = read(tmp_path / "scene.glb")
    out = decoded.cloud
    assert decoded.colour_space == "srgb_rec709_display" and out.sh_degree == 3
    np.testing.assert_array_equal(out.means, cloud.means)
    np.testing.assert_allclose(out.sh, cloud.sh, atol=1e-7)
    np.testing.assert_array_equal(out.scales, cloud.scales)
    assert covariance_error(out, cloud) < 1e-5


def test_gltf_normalised_integers_sparse_and_node_transform(sh3, tmp_path):
    cloud = sh3.subset(np.arange(300))
    cloud = GaussianCloud(cloud.means / np.abs(cloud.means).max(), cloud.scales, cloud.rotations, cloud.opacities,
                          cloud.sh, source="fixture")
    types = {"POSITION": ("i2", True), "KHR_gaussian_splatting:ROTATION": ("i1", True),
             "KHR_gaussian_splatting:OPACITY": ("u1", True), "KHR_gaussian_splatting:SCALE": ("u2", False)}
    cloud = GaussianCloud(cloud.means, np.round(cloud.scales * 100) / 100 + 1, cloud.rotations, cloud.opacities,
                          cloud.sh[:, :4], source="fixture")
    attributes, decoded = _gltf_attributes(cloud, types)
    # Rows 3 and 7 of POSITION come from a sparse block.
    replacement = np.array([[100, -200, 300], [-400, 500, -600]], np.int16)
    decoded["POSITION"][[3, 7]] = replacement / 32767
    angle = 0.7
    node = {"translation": [1.0, 2.0, 3.0], "rotation": [0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2)],
            "scale": [2.0, 2.0, 2.0]}
    matrix = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    matrix[:3, :3] = 2 * np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    matrix[:3, 3] = [1, 2, 3]
    data = build_glb(attributes, node=node, colour_space="lin_rec709_display",
                     sparse={"POSITION": ([3, 7], replacement)})
    (tmp_path / "q.glb").write_bytes(data)
    got = read(tmp_path / "q.glb")
    assert got.colour_space == "lin_rec709_display"
    means, scales = _expected_from_gltf(decoded, matrix)
    np.testing.assert_allclose(got.cloud.means, means, atol=1e-5)
    np.testing.assert_allclose(got.cloud.scales, scales, rtol=1e-6)
    np.testing.assert_allclose(got.cloud.opacities, decoded["KHR_gaussian_splatting:OPACITY"][:, 0], atol=1e-7)
    assert got.cloud.sh_degree == 1
    # The same document as .gltf with its buffer in a data URI.
    (tmp_path / "q.gltf").write_bytes(build_glb(attributes, node=node, sparse={"POSITION": ([3, 7], replacement)},
                                                as_gltf_uri=True))
    np.testing.assert_array_equal(load(tmp_path / "q.gltf").means, got.cloud.means)


# The half turn about y, (x, y, z) -> (-x, y, -z), between SPZ's RUB and the LUF in which the SPZ stream of a glTF
# is unpacked (KHR_gaussian_splatting_compression_spz_2): the sign each real SH basis function of the 3DGS convention
# takes under it (band 1: -y, z, -x; band 2: xy, yz, 3zz-1, xz, xx-yy; band 3: y(3xx-yy), xyz, y(5zz-1), z(5zz-3),
# x(5zz-1), z(xx-yy), x(xx-3yy)).
Y_TURN = np.array([-1.0, 1.0, -1.0])
Y_TURN_SH_SIGNS = np.array([1, 1, -1, -1, -1, -1, 1, 1, 1, 1, 1, 1, -1, -1, -1, -1], dtype=np.float64)


def _luf_unpacked(spz_cloud: GaussianCloud) -> GaussianCloud:
    """The RDF cloud a glTF holds when its SPZ stream, read alone as `spz_cloud` (RDF), is unpacked in LUF: RUB ->
    LUF turns half about y, and in RDF (y, z negated) that is the same half turn about y."""
    r = quaternions_to_matrices(spz_cloud.rotations.astype(np.float64))
    turned = np.diag(Y_TURN) @ r
    return GaussianCloud(spz_cloud.means * Y_TURN, spz_cloud.scales, matrices_to_quaternions(turned),
                         spz_cloud.opacities, spz_cloud.sh * Y_TURN_SH_SIGNS[:spz_cloud.sh.shape[1], None])


@pytest.mark.parametrize("name", ["KHR_gaussian_splatting_compression_spz", "KHR_gaussian_splatting_compression_spz_2"])
def test_gltf_with_spz_compression_unpacks_in_luf(sh3, tmp_path, name):
    cloud = sh3.subset(np.arange(400))
    spz = encode_spz(cloud, 3)
    (tmp_path / "compressed.glb").write_bytes(build_glb({"POSITION": (np.zeros((400, 3), "<f4"), False)},
                                                        spz_bytes=spz, spz_extension=name))
    (tmp_path / "plain.spz").write_bytes(spz)
    out, expected = load(tmp_path / "compressed.glb"), _luf_unpacked(load(tmp_path / "plain.spz"))
    np.testing.assert_array_equal(out.means, expected.means)
    np.testing.assert_array_equal(out.sh, expected.sh)
    np.testing.assert_array_equal(out.opacities, expected.opacities)
    assert covariance_error(out, expected) < 1e-6


def test_gltf_spz_accessor_count_must_match_the_stream(sh3, tmp_path):
    spz = encode_spz(sh3.subset(np.arange(50)), 3)
    (tmp_path / "bad.glb").write_bytes(build_glb({"POSITION": (np.zeros((49, 3), "<f4"), False)}, spz_bytes=spz))
    with pytest.raises(SplatFileError, match=r"bad\.glb: mesh 0 primitive 0 attribute 'POSITION': accessor count 49, "
                                             r"the SPZ stream holds 50 points"):
        load(tmp_path / "bad.glb")


def test_glb_writer_with_spz_compression(sh3, tmp_path):
    """`convert --compress spz` writes the KHR_gaussian_splatting_compression_spz_2 document the extension
    describes; its stream, read alone and unpacked in LUF, is what the glb loads; and that is the cloud within
    SPZ version 3's quantisation."""
    source = tmp_path / "in.ply"
    save(sh3, source)
    assert main(["convert", str(source), str(tmp_path / "out.glb"), "--compress", "spz"]) == 0
    data = (tmp_path / "out.glb").read_bytes()
    json_length = int.from_bytes(data[12:16], "little")
    document = json.loads(data[20:20 + json_length])
    binary = data[28 + json_length:]
    name = "KHR_gaussian_splatting_compression_spz_2"
    assert name in document["extensionsUsed"] and name in document["extensionsRequired"]
    primitive = document["meshes"][0]["primitives"][0]
    view = document["bufferViews"][primitive["extensions"]["KHR_gaussian_splatting"]["extensions"][name]["bufferView"]]
    stream = binary[view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]]
    assert stream[:2] == b"\x1f\x8b"  # SPZ version 3: one gzip stream
    for index in primitive["attributes"].values():
        accessor = document["accessors"][index]
        assert accessor["count"] == len(sh3) and "bufferView" not in accessor
    (tmp_path / "stream.spz").write_bytes(stream)
    got = load(tmp_path / "out.glb")
    expected = _luf_unpacked(load(tmp_path / "stream.spz"))
    np.testing.assert_array_equal(got.means, expected.means)
    np.testing.assert_array_equal(got.sh, expected.sh)
    position = document["accessors"][primitive["attributes"]["POSITION"]]
    gltf_means = got.means * RUB  # glTF's own axes
    np.testing.assert_array_equal(position["min"], gltf_means.min(0))
    np.testing.assert_array_equal(position["max"], gltf_means.max(0))
    # Within SPZ's quantisation of the original (as the SPZ writer's round trip states it).
    np.testing.assert_allclose(got.means, sh3.means, atol=0.5 / 4096 + 1.3e-4)
    np.testing.assert_allclose(got.opacities, sh3.opacities, atol=0.5 / 255 + 1e-7)
    assert covariance_error(got, sh3) < 0.2
    empty = GaussianCloud(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0), np.zeros((0, 4, 3)))
    save(empty, tmp_path / "empty.glb", compress="spz")
    assert len(load(tmp_path / "empty.glb")) == 0


def test_glb_writer_round_trip_is_lossless(sh3, tmp_path):
    save(sh3, tmp_path / "scene.glb", colour_space="lin_rec709_display")
    decoded = read(tmp_path / "scene.glb")
    assert decoded.colour_space == "lin_rec709_display"
    np.testing.assert_array_equal(decoded.cloud.means, sh3.means)
    np.testing.assert_array_equal(decoded.cloud.scales, sh3.scales)
    np.testing.assert_array_equal(decoded.cloud.opacities, sh3.opacities)
    np.testing.assert_allclose(decoded.cloud.sh, sh3.sh, atol=1e-7)
    assert covariance_error(decoded.cloud, sh3) < 1e-5
    document = json.loads((tmp_path / "scene.glb").read_bytes()[20:20 + int.from_bytes(
        (tmp_path / "scene.glb").read_bytes()[12:16], "little")])
    primitive = document["meshes"][0]["primitives"][0]
    assert primitive["mode"] == 0 and "KHR_gaussian_splatting:SH_DEGREE_3_COEF_6" in primitive["attributes"]


# ---------------------------------------------------------------------------------------------- SPZ, compressed PLY

@pytest.mark.parametrize("version", [3, 4])
def test_spz_writer_round_trip_within_quantisation(sh3, tmp_path, version):
    target = tmp_path / "scene.spz"
    save(sh3, target, version=version, sh1_bits=8, sh_rest_bits=6)
    head = target.read_bytes()[:4]
    assert head[:2] == b"\x1f\x8b" if version == 3 else head == b"NGSP"
    out = load(target)
    fraction = 2.0 ** -12
    assert np.abs(out.means - sh3.means).max() <= fraction / 2 + 1e-4 * fraction
    assert np.abs(out.opacities - sh3.opacities).max() <= 0.5 / 255 + 1e-6
    assert np.abs(out.sh[:, 0] - sh3.sh[:, 0]).max() <= 0.5 / (0.15 * 255) + 1e-6
    assert np.abs(np.log(out.scales) - np.log(sh3.scales)).max() <= 0.5 / 16 + 1e-5
    assert np.abs(out.sh[:, 1:4] - sh3.sh[:, 1:4]).max() <= 0.5 / 128 + 1e-6  # 8 bits
    assert np.abs(out.sh[:, 4:] - sh3.sh[:, 4:]).max() <= 2 / 128 + 1e-6  # 6 bits: levels 4/128 apart
    assert rotation_error_degrees(out.rotations, sh3.rotations).max() < 0.25


def test_spz_writer_refuses_positions_beyond_its_fixed_point(sh3, tmp_path):
    far = GaussianCloud(sh3.means * 10, sh3.scales, sh3.rotations, sh3.opacities, sh3.sh, source="far")
    with pytest.raises(SplatFileError, match=r"far\.spz: field 'means': positions beyond \+-2048"):
        save(far, tmp_path / "far.spz")
    save(far, tmp_path / "far.spz", fractional_bits=8)
    assert list(tmp_path.iterdir()) == [tmp_path / "far.spz"]


def test_compressed_ply_writer_round_trip_within_chunk_bounds(sh3, tmp_path):
    save(sh3, tmp_path / "scene.compressed.ply")
    out = load(tmp_path / "scene.compressed.ply")
    ordered = sh3.subset(morton_order(sh3.means))
    n = len(ordered)
    chunk = np.arange(n) // 256

    def chunk_step(values, bits):
        low = np.array([values[chunk == c].min(0) for c in range(chunk.max() + 1)])[chunk]
        high = np.array([values[chunk == c].max(0) for c in range(chunk.max() + 1)])[chunk]
        return (high - low) / (2 ** np.asarray(bits) - 1)
    bits = [11, 10, 11]
    assert (np.abs(out.means - ordered.means) <= chunk_step(ordered.means, bits) / 2 + 1e-4).all()
    log_scales = np.log(ordered.scales.astype(np.float64))
    assert (np.abs(np.log(out.scales) - log_scales) <= chunk_step(log_scales, bits) / 2 + 1e-5).all()
    colour = 0.5 + SH_C0 * ordered.sh[:, 0].astype(np.float64)
    assert (np.abs(0.5 + SH_C0 * out.sh[:, 0] - colour) <= chunk_step(colour, [8] * 3) / 2 + 1e-6).all()
    assert np.abs(out.opacities - ordered.opacities).max() <= 0.5 / 255 + 1e-6
    assert np.abs(out.sh[:, 1:] - ordered.sh[:, 1:]).max() <= 8 / 256 + 1e-6
    assert rotation_error_degrees(out.rotations, ordered.rotations).max() < 0.3


# ---------------------------------------------------------------------------------------------- convert, info

def test_convert_and_info(sh3, tmp_path, capsys):
    source = tmp_path / "in.ply"
    save(sh3, source)
    assert main(["convert", str(source), str(tmp_path / "out.spz"), "--sh-degree", "1", "--spz-version", "3",
                 "--spz-fractional-bits", "10"]) == 0
    out = load(tmp_path / "out.spz")
    assert out.sh_degree == 1 and len(out) == len(sh3)
    assert np.abs(out.means - sh3.means).max() <= 2.0 ** -10 / 2 + 1e-6
    lines = describe(tmp_path / "out.spz")
    text = "\n".join(lines)
    assert "Niantic SPZ" in text and f"{len(sh3):,}" in text and "SH degree:    1" in text
    assert "srgb_rec709_display" in text
    size = (tmp_path / "out.spz").stat().st_size
    assert f"{size / len(sh3):.2f} per Gaussian" in text
    low = sh3.means.min(0)
    assert f"({low[0]:.4g}, " in text
    assert main(["convert", str(source), str(tmp_path / "out.xyz")]) == 1
    assert "out.xyz" in capsys.readouterr().err and not (tmp_path / "out.xyz").exists()


# ---------------------------------------------------------------------------------------------- saving contract

@pytest.mark.parametrize("name", ["e.ply", "e.compressed.ply", "e.spz", "e.sog", "meta.json", "e.glb"])
def test_empty_cloud_saves_as_an_empty_valid_file(tmp_path, name):
    empty = GaussianCloud(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0), np.zeros((0, 4, 3)))
    save(empty, tmp_path / name)
    back = load(tmp_path / name if name != "meta.json" else tmp_path)
    assert len(back) == 0


def test_save_into_a_missing_folder_names_the_target(sh3, tmp_path):
    target = tmp_path / "missing" / "scene.spz"
    with pytest.raises(FileNotFoundError) as caught:
        save(sh3, target)
    assert caught.value.filename == str(target) and ".tmp" not in str(caught.value)


def test_full_disk_names_the_target_and_leaves_nothing(sh3, tmp_path, monkeypatch):
    def full(_descriptor):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(io_files.os, "fsync", full)
    for name in ("scene.ply", "scene.glb", "scene.sog"):
        with pytest.raises(OSError, match=rf"No space left on device: '.*{name}'"):
            save(sh3, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------- malformed

def _every_format_file(sh3, folder):
    """One small file of each readable format."""
    small = sh3.subset(np.arange(200))
    paths = {}
    for name in ("s.ply", "s.compressed.ply", "s.spz", "s.sog", "s.glb"):
        save(small, folder / name)
        paths[name] = folder / name
    records = np.zeros(200, [("p", "<f4", 3), ("s", "<f4", 3), ("c", "u1", 4), ("r", "u1", 4)])
    records["s"], records["r"] = 0.01, [255, 128, 128, 128]
    (folder / "s.splat").write_bytes(records.tobytes())
    paths["s.splat"] = folder / "s.splat"
    save(small, folder / "s_spz.glb", compress="spz")
    paths["s_spz.glb"] = folder / "s_spz.glb"
    (folder / "s_raw.spz").write_bytes(encode_spz(small, 3, uncompressed=True))
    paths["s_raw.spz"] = folder / "s_raw.spz"
    (folder / "s.ksplat").write_bytes(encode_ksplat(small.with_sh_degree(2), 1)[0])
    paths["s.ksplat"] = folder / "s.ksplat"
    return paths


def test_truncated_and_corrupted_files_of_every_format(sh3, tmp_path):
    paths = _every_format_file(sh3, tmp_path)
    rng = np.random.default_rng(11)
    cases = 0
    for name, path in paths.items():
        data = path.read_bytes()
        for cut in (0, 3, 17, len(data) // 3, len(data) - 5):
            broken = tmp_path / f"cut{cut}_{name}"
            broken.write_bytes(data[:cut])
            with pytest.raises(SplatFileError, match=rf"cut{cut}_{name}: \S"):
                load(broken)
            assert not main(["convert", str(broken), str(tmp_path / f"never_{cut}_{name}.ply")]) == 0
            assert not (tmp_path / f"never_{cut}_{name}.ply").exists()
            cases += 1
        header = bytearray(data)
        for position in rng.integers(0, min(len(data), 64), 4):
            header[position] ^= 0xFF
        (tmp_path / f"bad_{name}").write_bytes(bytes(header))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DegenerateGaussiansWarning)
                load(tmp_path / f"bad_{name}")
        except SplatFileError as error:
            assert f"bad_{name}" in str(error)
        cases += 1
    assert cases == 6 * 9


@pytest.mark.parametrize("header, message", [
    (b"element vertex -5\n", r"element count -5 is outside"),
    (b"element vertex 9223372036854775808\n", r"element count 9223372036854775808 is outside"),
    (b"element vertex 100000000\n", r"element 'vertex': the header declares 100000000 rows, which need at least"),
    (b"element vertex 1\nproperty float x\n", r"property 'x' is declared twice"),
    (b"element vertex 1\nelement vertex 1\n", r"element 'vertex' is declared twice"),
    (b"comment caf\xe9\nelement vertex 1\n", r"PLY header line 3: byte 0xe9 is not ASCII"),
])
def test_ply_header_contract(tmp_path, header, message):
    body = b"ply\nformat ascii 1.0\n" + header + b"property float x\nproperty float y\nend_header\n" + b"1 2\n" * 50
    path = tmp_path / "h.ply"
    path.write_bytes(body)
    import tracemalloc
    tracemalloc.start()
    with pytest.raises(SplatFileError, match=r"h\.ply: .*" + message):
        load(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20e6  # refused before allocating 100,000,000 rows


def test_ascii_ply_declaring_1e8_vertices_in_90_kb_is_refused_before_allocating(splats, tmp_path):
    from io_fixtures import write_ply_variant
    path = tmp_path / "big.ply"
    write_ply_variant(splats / "donut.ply", path, np.arange(300), text=True)
    data = path.read_bytes().replace(b"element vertex 300\n", b"element vertex 100000000\n", 1)
    path.write_bytes(data)
    import tracemalloc
    tracemalloc.start()
    with pytest.raises(SplatFileError, match=r"big\.ply: element 'vertex': the header declares 100000000 rows"):
        load(path)
    assert tracemalloc.get_traced_memory()[1] < 20e6
    tracemalloc.stop()


def test_ascii_declared_over_binary_data(sh3, tmp_path):
    path = tmp_path / "lie.ply"
    save(sh3.subset(np.arange(100)), path)
    data = path.read_bytes()
    path.write_bytes(data.replace(b"format binary_little_endian 1.0", b"format ascii 1.0", 1))
    with pytest.raises(SplatFileError, match=r"lie\.ply: (PLY data|element 'vertex')"):
        load(path)
