"""Fixture writers for the io tests: PLY variants of real data, an SPZ encoder written from the format
description (independent of the reader: it converts RDF -> RUB with explicit sign flips, not via transform), a
.ksplat encoder written from GaussianSplats3D's SplatBuffer layout (splatray writes no .ksplat), and a glTF
builder."""

from __future__ import annotations

import gzip
import struct

import numpy as np
import plyfile
import zstandard

SPZ_MAGIC = 0x5053474E
SPZ_COLOR_SCALE = 0.15
SPZ_FRACTIONAL_BITS = 12

# RDF <-> RUB is the 180-degree turn about x, (x, y, z) -> (x, -y, -z). Under it each real SH basis function of
# the 3DGS convention keeps or flips its sign (band 1: -y, z, -x; band 2: xy, yz, 3zz-1, xz, xx-yy; band 3: ...).
RUB_SH_SIGNS = np.array([1, -1, -1, 1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1, 1], dtype=np.float64)


# ---------------------------------------------------------------------------------------------- PLY variants

def write_ply_variant(source, path, rows=None, *, text=False, byte_order="<", order=None, drop=(), extra=()):
    """Write the vertex rows `rows` of the PLY `source` to `path` with another encoding or property layout.

    `order`: property names in the order to write (default: the source's); `drop`: properties to leave out;
    `extra`: (name, dtype) properties to add, filled with noise.
    """
    vertices = plyfile.PlyData.read(source)["vertex"].data
    if rows is not None:
        vertices = vertices[rows]
    names = [n for n in (order or vertices.dtype.names) if n not in drop]
    out = np.empty(len(vertices), dtype=[(n, vertices.dtype[n]) for n in names] + list(extra))
    for name in names:
        out[name] = vertices[name]
    noise = np.random.default_rng(7)
    for name, _ in extra:
        out[name] = noise.normal(size=len(out))
    plyfile.PlyData([plyfile.PlyElement.describe(out, "vertex")], text=text, byte_order=byte_order).write(path)


def rewrite_header(path, old: bytes, new: bytes) -> None:
    """Replace one header line of the PLY file at `path` (a copy made by the test)."""
    data = path.read_bytes()
    end = data.index(b"end_header")
    assert data[:end].count(old) == 1
    path.write_bytes(data[:end].replace(old, new) + data[end:])


# ---------------------------------------------------------------------------------------------- SPZ encoder

def encode_spz(cloud, version=3, *, sh1_bits=5, sh_rest_bits=4, extension=b"", header=None,
               uncompressed=False) -> bytes:
    """SPZ bytes of an RDF GaussianCloud; `header` overrides header fields (to make malformed files); versions 2-3
    `uncompressed` are the header and attributes without the gzip stream."""
    attributes = _spz_attributes(cloud, version, sh1_bits, sh_rest_bits)
    fields = {"magic": SPZ_MAGIC, "version": version, "numPoints": len(cloud), "shDegree": cloud.sh_degree,
              "fractionalBits": SPZ_FRACTIONAL_BITS, "flags": 2 if extension else 0}
    if version >= 4:
        streams = [zstandard.ZstdCompressor(level=3).compress(a) for a in attributes if a]
        fields |= {"numStreams": len(streams), "tocByteOffset": 32 + len(extension)} | (header or {})
        head = struct.pack("<3I4BI12x", *(fields[k] for k in ("magic", "version", "numPoints", "shDegree",
                                                              "fractionalBits", "flags", "numStreams",
                                                              "tocByteOffset")))
        toc = b"".join(struct.pack("<2Q", len(s), len(a)) for s, a in zip(streams, [a for a in attributes if a]))
        return head + extension + toc + b"".join(streams)
    fields |= header or {}
    head = struct.pack("<3I4B", *(fields[k] for k in ("magic", "version", "numPoints", "shDegree",
                                                      "fractionalBits", "flags")), 0)
    payload = head + b"".join(attributes) + extension
    return payload if uncompressed else gzip.compress(payload)


def spz_extension_record(kind: int, payload: bytes) -> bytes:
    return struct.pack("<2I", kind, len(payload)) + payload


def _spz_attributes(cloud, version, sh1_bits, sh_rest_bits) -> list[bytes]:
    means = cloud.means.astype(np.float64) * [1, -1, -1]
    w, x, y, z = (cloud.rotations.astype(np.float64) / np.linalg.norm(cloud.rotations, axis=1, keepdims=True)).T
    xyzw = np.stack([x, -y, -z, w], axis=1)
    sh = cloud.sh.astype(np.float64) * RUB_SH_SIGNS[: cloud.sh.shape[1], None]

    fixed = np.round(means * 2 ** SPZ_FRACTIONAL_BITS).astype(np.int64) & 0xFFFFFF
    positions = np.stack([fixed & 0xFF, (fixed >> 8) & 0xFF, fixed >> 16], axis=-1)
    alphas = _u8(cloud.opacities * 255.0)
    colors = _u8(sh[:, 0, :] * (SPZ_COLOR_SCALE * 255) + 127.5)
    scales = _u8((np.log(cloud.scales.astype(np.float64)) + 10) * 16)
    rotations = _first_three(xyzw) if version == 2 else _smallest_three(xyzw)
    bits = np.where(np.arange(sh.shape[1] - 1) < 3, sh1_bits, sh_rest_bits)[None, :, None]
    rest = _quantize_sh(sh[:, 1:, :], 1 << (8 - bits))
    return [a.astype(np.uint8).tobytes() for a in (positions, alphas, colors, scales)] + [rotations, rest.tobytes()]


def _u8(values) -> np.ndarray:
    return np.clip(np.round(values), 0, 255).astype(np.uint8)


def _quantize_sh(values, bucket) -> np.ndarray:
    q = np.round(values * 128).astype(np.int64) + 128
    q = (q + bucket // 2) // bucket * bucket
    return np.clip(q, 0, 255).astype(np.uint8)


def _first_three(xyzw) -> bytes:
    q = np.where(xyzw[:, 3:] < 0, -xyzw, xyzw)
    return _u8(q[:, :3] * 127.5 + 127.5).tobytes()


def _smallest_three(xyzw) -> bytes:
    largest = np.argmax(np.abs(xyzw), axis=1)
    rows = np.arange(len(xyzw))
    q = np.where(xyzw[rows, largest][:, None] < 0, -xyzw, xyzw)
    words = largest.astype(np.uint32)
    for i in range(4):
        # Components in index order, each shifted in below the previous ones.
        other = largest != i
        magnitude = np.floor(511 * np.abs(q[:, i]) / np.sqrt(0.5) + 0.5).astype(np.uint32)
        field = ((q[:, i] < 0).astype(np.uint32) << 9) | magnitude
        words = np.where(other, (words << 10) | field, words)
    return words.astype("<u4").tobytes()


# ---------------------------------------------------------------------------------------------- .ksplat encoder

SH_C0 = 0.28209479177387814
KSPLAT_SH_RANGE = (-1.5, 1.5)


def encode_ksplat(cloud, level, *, sections=1, block_size=5.0, bucket_size=256, sh_range=None, version=(0, 1),
                  header=None, section_header=None) -> tuple[bytes, np.ndarray]:
    """.ksplat bytes of a GaussianCloud (SH degree <= 2) at compression `level`, its Gaussians split into
    `sections` in order, quantised as GaussianSplats3D's generator does (floor for colour, opacity and 8-bit SH;
    positions rounded to their bucket's grid); and the order of the cloud's rows in the file (levels 1-2 store
    them bucket by bucket). `sh_range` (min, max) is written to the header ((0, 0) stands for the defaults);
    `header` / `section_header` override fields by name (to make malformed files)."""
    degree = int(np.sqrt(cloud.sh.shape[1])) - 1
    assert degree <= 2
    rest = 3 * (cloud.sh.shape[1] - 1)
    written_range = sh_range if sh_range is not None else KSPLAT_SH_RANGE
    used_range = tuple(v or d for v, d in zip(written_range, KSPLAT_SH_RANGE))
    parts = np.array_split(np.arange(len(cloud)), sections)
    section_headers, bodies, orders = b"", b"", []
    for part in parts:
        body, fields, order = _ksplat_section(cloud, part, level, degree, rest, block_size, bucket_size, used_range)
        fields |= (section_header or {})
        section_headers += struct.pack("<4IfH2x4IH", *(fields[k] for k in (
            "splatCount", "maxSplatCount", "bucketSize", "bucketCount", "bucketBlockSize", "bucketStorageSizeBytes",
            "compressionScaleRange", "storageSizeBytes", "fullBucketCount", "partiallyFilledBucketCount",
            "shDegree"))).ljust(1024, b"\0")
        bodies += body
        orders.append(order)
    fields = {"versionMajor": version[0], "versionMinor": version[1], "maxSectionCount": sections,
              "sectionCount": sections, "maxSplatCount": len(cloud), "splatCount": len(cloud),
              "compressionLevel": level, "minSH": written_range[0], "maxSH": written_range[1]} | (header or {})
    head = struct.pack("<2B2x4IH2x3f2f", fields["versionMajor"], fields["versionMinor"], fields["maxSectionCount"],
                       fields["sectionCount"], fields["maxSplatCount"], fields["splatCount"],
                       fields["compressionLevel"], 0.0, 0.0, 0.0, fields["minSH"], fields["maxSH"])
    return head.ljust(4096, b"\0") + section_headers + bodies, np.concatenate(orders)


def _ksplat_section(cloud, part, level, degree, rest, block_size, bucket_size, sh_range):
    means = cloud.means[part].astype(np.float64)
    order, centres, full, partial = np.arange(len(part)), np.zeros((0, 3)), 0, []
    if level >= 1 and len(part):
        # Buckets: the splats of each block of the grid, bucket_size at a time; full buckets first.
        low = means.min(0)
        block = np.floor((means - low) / block_size).astype(np.int64)
        keys = [tuple(b) for b in block]
        groups = {}
        for row, key in enumerate(keys):
            groups.setdefault(key, []).append(row)
        full_buckets, partial_buckets = [], []
        for key, rows in groups.items():
            for start in range(0, len(rows), bucket_size):
                chunk = (rows[start:start + bucket_size], low + (np.array(key) + 0.5) * block_size)
                (full_buckets if len(chunk[0]) == bucket_size else partial_buckets).append(chunk)
        buckets = full_buckets + partial_buckets
        order = np.array([row for rows, _ in buckets for row in rows])
        centres = np.array([centre for _, centre in buckets], np.float32)
        full, partial = len(full_buckets), [len(rows) for rows, _ in partial_buckets]
    n = len(part)
    index = part[order]
    real = "<f4" if level == 0 else "<f2"
    dtype = [("center", "<f4" if level == 0 else "<u2", 3), ("scale", real, 3), ("rotation", real, 4),
             ("color", "u1", 4)] + ([("sh", {0: "<f4", 1: "<f2", 2: "u1"}[level], rest)] if rest else [])
    splats = np.zeros(n, dtype)
    if level == 0:
        splats["center"] = means[order]
    elif n:
        sizes = [bucket_size] * full + partial
        scale_range = 32767
        offsets = (means[order] - np.repeat(centres.astype(np.float64), sizes, axis=0)) * scale_range / (block_size / 2)
        splats["center"] = np.clip(np.round(offsets) + scale_range, 0, 2 * scale_range + 1)
    q = cloud.rotations[index].astype(np.float64)
    splats["scale"] = cloud.scales[index]
    splats["rotation"] = q / np.linalg.norm(q, axis=1, keepdims=True)
    colour = np.floor((0.5 + SH_C0 * cloud.sh[index, 0, :].astype(np.float64)) * 255)
    splats["color"][:, :3] = np.clip(colour, 0, 255)
    splats["color"][:, 3] = np.clip(np.floor(cloud.opacities[index].astype(np.float64) * 255), 0, 255)
    if rest:
        # Band by band, each channel's coefficients together: r r r g g g b b b, then 5 r, 5 g, 5 b.
        sh = cloud.sh[index, 1:, :].astype(np.float64)
        values = np.concatenate([sh[:, :3].transpose(0, 2, 1).reshape(n, 9)]
                                + ([sh[:, 3:8].transpose(0, 2, 1).reshape(n, 15)] if degree == 2 else []), axis=1)
        if level == 2:
            low, high = sh_range
            values = np.clip(np.floor((np.clip(values, low, high) - low) / (high - low) * 255), 0, 255)
        splats["sh"] = values
    lengths = np.array(partial, "<u4").tobytes()
    body = lengths + centres.astype("<f4").tobytes() + splats.tobytes()
    compressed = level >= 1
    fields = {"splatCount": n, "maxSplatCount": n, "bucketSize": bucket_size if compressed else 0,
              "bucketCount": len(centres), "bucketBlockSize": block_size if compressed else 0.0,
              "bucketStorageSizeBytes": 12 if compressed else 0, "compressionScaleRange": 32767 if compressed else 0,
              "storageSizeBytes": len(body), "fullBucketCount": full, "partiallyFilledBucketCount": len(partial),
              "shDegree": degree}
    return body, fields, index


# ---------------------------------------------------------------------------------------------- glTF writer

GLTF_TYPES = {"f4": 5126, "i1": 5120, "u1": 5121, "i2": 5122, "u2": 5123, "u4": 5125}


def gltf_quantise(values, component: str, normalized: bool):
    """Values as glTF stores them in `component` ("f4", "i1", "u2", ...), normalised integers rounded the way
    glTF's decoding (c / max, clamped at -1) inverts; and the values that decoding gives back."""
    values = np.asarray(values, np.float64)
    if component == "f4":
        stored = values.astype("<f4")
        return stored, stored.astype(np.float64)
    top = np.iinfo(np.dtype(component)).max
    stored = np.round(values * top if normalized else values).astype(component)
    decoded = stored.astype(np.float64)
    return stored, np.maximum(decoded / top, -1.0) if normalized else decoded


def build_glb(attributes: dict, *, node=None, colour_space=None, stride_padding=0, sparse=None, extra_nodes=(),
              spz_bytes=None, spz_extension="KHR_gaussian_splatting_compression_spz", as_gltf_uri=False):
    """A glTF document with one POINTS primitive whose attributes are {name: (stored array (N,C), normalized)};
    `node`: the node's TRS/matrix fields; `stride_padding`: bytes between rows (byteStride); `sparse`:
    {name: (indices, stored values)} replacing rows; `spz_bytes`: the primitive is SPZ-compressed instead, under
    the extension `spz_extension`.
    Returns GLB bytes, or (document, binary) for a .gltf with a data URI when `as_gltf_uri`."""
    import base64
    import json

    binary, views, accessors, mapping = bytearray(), [], [], {}

    def add_view(data: bytes, stride=None) -> int:
        binary.extend(b"\0" * (-len(binary) % 4))
        view = {"buffer": 0, "byteOffset": len(binary), "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        views.append(view)
        binary.extend(data)
        return len(views) - 1

    for name, (stored, normalized) in attributes.items():
        stored = np.asarray(stored)
        stored = stored.reshape(len(stored), -1)
        width, itemsize = stored.shape[1], stored.dtype.itemsize
        row = width * itemsize
        stride = row + stride_padding if stride_padding else None
        if stride and stride % 4:
            stride += 4 - stride % 4
        rows = np.zeros((len(stored), stride or row), np.uint8)
        rows[:, :row] = stored.astype(stored.dtype.newbyteorder("<")).view(np.uint8).reshape(len(stored), row)
        accessor = {"bufferView": add_view(rows.tobytes(), stride), "componentType": GLTF_TYPES[stored.dtype.str[1:]],
                    "count": len(stored), "type": "SCALAR" if width == 1 else f"VEC{width}"}
        if normalized:
            accessor["normalized"] = True
        if sparse and name in sparse:
            indices, values = sparse[name]
            accessor["sparse"] = {"count": len(indices),
                                  "indices": {"bufferView": add_view(np.asarray(indices, "<u2").tobytes()),
                                              "componentType": 5123},
                                  "values": {"bufferView": add_view(np.asarray(values).astype(
                                      stored.dtype.newbyteorder("<")).tobytes())}}
        mapping[name] = len(accessors)
        accessors.append(accessor)
    extension = {"kernel": "ellipse"}
    if colour_space:
        extension["colorSpace"] = colour_space
    primitive = {"mode": 0, "attributes": mapping, "extensions": {"KHR_gaussian_splatting": extension}}
    if spz_bytes is not None:
        extension["extensions"] = {spz_extension: {"bufferView": add_view(spz_bytes)}}
    nodes = [dict(node or {}, mesh=0)] + list(extra_nodes)
    binary.extend(b"\0" * (-len(binary) % 4))
    document = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_gaussian_splatting"], "scene": 0,
                "scenes": [{"nodes": [0]}], "nodes": nodes, "meshes": [{"primitives": [primitive]}],
                "buffers": [{"byteLength": len(binary)}], "bufferViews": views, "accessors": accessors}
    if as_gltf_uri:
        document["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
        return json.dumps(document).encode()
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(binary), b"BIN\0") + bytes(binary)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body
