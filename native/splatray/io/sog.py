"""PlayCanvas SOG ("spatially ordered Gaussians"): lossless WebP images plus `meta.json`, either loose (a folder)
or bundled (a zip of the same files at its root, `.sog`). Versions 1 and 2 are read; version 2 is written.

Every image holds one Gaussian per pixel, row-major from the top left; `count` <= width * height.
  means_l, means_u  RGB: the low and high bytes of 16-bit positions in the per-axis [mins, maxs] range, of the
                    symmetric log sign(p) * log(1 + |p|)
  quats             RGB: the three smaller components of (w, x, y, z) in that order, each (b/255 - 0.5) * sqrt 2;
                    A - 252: the index of the largest, rebuilt as positive
  scales            RGB: log scales; version 1: bytes in the per-axis [mins, maxs]; version 2: codebook indices
  sh0               RGB: f_dc, A: opacity; version 1: bytes in the per-channel [mins, maxs] range (A a logit);
                    version 2: codebook indices for RGB, A / 255 the opacity
  shN_centroids     a palette of 64 entries per row, each `coefficients` pixels wide, RGB per coefficient: the
                    three colour channels (version 1: bytes in [mins, maxs]; version 2: codebook indices)
  shN_labels        RG: the palette index of each Gaussian (16 bits)
Axes are those of the 3DGS PLY (RDF); colours are sRGB (glTF's srgb_rec709_display).

WebP decoding and encoding use Pillow: OpenImageIO 3.0's WebP reader changes RGB wherever alpha < 255 (it
premultiplies), which SOG's sh0 and quats images cannot afford (tests/native/test_io_formats.py proves both).
"""

from __future__ import annotations

import io
import json
import lzma
import math
import os
import zipfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..cloud import SH_C0, GaussianCloud, sh_coefficient_count
from .encodings import exp_f32, quaternions_from_smallest_three, sigmoid_f32, smallest_three
from .errors import SplatFileError
from .files import atomic_path, write_atomically

META = "meta.json"
ZIP_MAGIC = b"PK\x03\x04"
VERSIONS = (1, 2)
WRITTEN_VERSION = 2
PALETTE_ROW = 64
MAX_PALETTE = 1 << 16  # labels are 16 bits
# The most Gaussians a SOG holds: one per pixel, and a WebP image is at most 16384^2 pixels.
MAX_PIXELS = 1 << 28
# What zipfile raises for a damaged archive: NotImplementedError for an unsupported version or compression,
# RuntimeError for an encrypted member, zlib's and lzma's errors for a member that does not decompress.
_ZIP_ERRORS = (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError, RuntimeError, zlib.error,
               lzma.LZMAError)
_SQRT2 = math.sqrt(2.0)
_QUAT_MODE = 252


# ------------------------------------------------------------------------------------------------- reading

def is_loose(path) -> bool:
    path = Path(path)
    return path.name.lower() == META or (path.is_dir() and (path / META).is_file())


def read_sog(path, source: str) -> GaussianCloud:
    """The Gaussians of a loose SOG (its folder or its meta.json) or a bundled .sog zip, not yet sanitized."""
    path = Path(path)
    if path.is_dir():
        path = path / META
    if path.name.lower() == META:
        folder = path.parent
        return _decode(_read_meta(path.read_bytes(), source), lambda name: _read_member(folder, name, source),
                       source)
    try:
        archive = zipfile.ZipFile(path)
    except _ZIP_ERRORS as error:
        raise SplatFileError(source, f"zip container: {error}") from None
    with archive:
        def member(name: str) -> bytes:
            try:
                return archive.read(name)
            except KeyError:
                raise SplatFileError(source, f"file '{name}' named in meta.json is not in the archive") from None
            except _ZIP_ERRORS as error:
                raise SplatFileError(source, f"file '{name}': {error}") from None
        return _decode(_read_meta(member(META), source), member, source)


def _read_member(folder: Path, name: str, source: str) -> bytes:
    if not isinstance(name, str) or Path(name).name != name:
        raise SplatFileError(source, f"meta.json: file name {name!r} is not a plain file name beside meta.json")
    try:
        return (folder / name).read_bytes()
    except OSError as error:
        raise SplatFileError(source, f"file '{name}' named in meta.json cannot be read ({error.strerror})") from None


def _read_meta(data: bytes, source: str) -> dict:
    try:
        meta = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise SplatFileError(source, f"meta.json: not JSON ({error})") from None
    if not isinstance(meta, dict):
        raise SplatFileError(source, "meta.json: expected an object at the top level")
    return meta


class _Meta:
    """Typed access to meta.json's fields, each error naming the field."""

    def __init__(self, meta: dict, source: str):
        self.meta, self.source = meta, source

    def get(self, *keys, optional=False):
        value = self.meta
        for key in keys:
            if not isinstance(value, dict) or key not in value:
                if optional:
                    return None
                raise SplatFileError(self.source, f"meta.json: field '{'.'.join(keys)}' is missing")
            value = value[key]
        return value

    def floats(self, *keys, length: int) -> np.ndarray:
        value = self.get(*keys)
        try:
            array = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            array = np.empty(0)
        if array.size != length or not np.isfinite(array).all():
            raise SplatFileError(self.source, f"meta.json: field '{'.'.join(keys)}': expected {length} finite "
                                              "numbers")
        return array

    def integer(self, *keys, low: int, high: int) -> int:
        value = self.get(*keys)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise SplatFileError(self.source, f"meta.json: field '{'.'.join(keys)}': {value!r} is not an integer "
                                              f"in {low}..{high}")
        return value

    def files(self, key: str, count: int) -> list[str]:
        files = self.get(key, "files")
        if not isinstance(files, list) or len(files) < count or not all(isinstance(f, str) for f in files[:count]):
            raise SplatFileError(self.source, f"meta.json: field '{key}.files': expected {count} file names")
        return files[:count]


def _decode(meta_json: dict, member, source: str) -> GaussianCloud:
    meta = _Meta(meta_json, source)
    version = meta.get("version", optional=True)
    version = 1 if version is None else meta.integer("version", low=0, high=2 ** 31)
    if version not in VERSIONS:
        raise SplatFileError(source, f"meta.json: field 'version': {version} is not supported (1, 2)")
    if version == 1:
        shape = meta.get("means", "shape")
        count = shape[0] if isinstance(shape, list) and shape else None
        if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_PIXELS:
            raise SplatFileError(source, f"meta.json: field 'means.shape': {shape!r} does not start with a count")
        if meta.get("quats", "encoding", optional=True) != "quaternion_packed":
            raise SplatFileError(source, "meta.json: field 'quats.encoding': expected 'quaternion_packed'")
    else:
        count = meta.integer("count", low=0, high=MAX_PIXELS)

    # The images decode in parallel (libwebp releases the GIL); their bytes are read first, in order.
    wanted = [(key, index) for key, count in (("means", 2), ("quats", 1), ("scales", 1), ("sh0", 1), ("shN", 2))
              if key != "shN" or meta.get("shN", optional=True) for index in range(count)]
    named = {(key, index): meta.files(key, index + 1)[index] for key, index in wanted}
    data = {key: member(name) for key, name in named.items()}
    with ThreadPoolExecutor(max_workers=len(data)) as pool:
        decoded = dict(zip(data, pool.map(lambda key: decode_webp(data[key], f"{key[0]} image '{named[key]}'",
                                                                  source), data)))

    def picture(key: str, index: int) -> tuple[np.ndarray, str]:
        return decoded[key, index], named[key, index]

    def image(key: str, index: int = 0) -> np.ndarray:
        """One RGBA row (N, 4) per Gaussian."""
        pixels, name = picture(key, index)
        if pixels.shape[0] * pixels.shape[1] < count:
            raise SplatFileError(source, f"{key} image '{name}': {pixels.shape[1]}x{pixels.shape[0]} pixels hold "
                                         f"fewer than the {count} Gaussians of meta.json")
        return pixels.reshape(-1, 4)[:count]

    means_low, means_high = image("means", 0), image("means", 1)
    quantised = (means_high[:, :3].astype(np.uint32) << 8 | means_low[:, :3]) / 65535.0
    logs = _lerp(meta.floats("means", "mins", length=3), meta.floats("means", "maxs", length=3), quantised)
    means = np.sign(logs) * np.expm1(np.abs(logs))

    quats = image("quats")
    modes = quats[:, 3].astype(np.intp) - _QUAT_MODE
    bad = (modes < 0) | (modes > 3)
    if bad.any():
        raise SplatFileError(source, f"quats image: alpha {quats[np.argmax(bad), 3]} at Gaussian {np.argmax(bad)} "
                                     "is no quaternion mode (252..255)")
    rotations = quaternions_from_smallest_three(modes, (quats[:, :3] / 255.0 - 0.5) * _SQRT2)

    scale_bytes, sh0 = image("scales")[:, :3], image("sh0")
    if version == 1:
        log_scales = _lerp(meta.floats("scales", "mins", length=3), meta.floats("scales", "maxs", length=3),
                           scale_bytes / 255.0)
        dc_opacity = _lerp(meta.floats("sh0", "mins", length=4), meta.floats("sh0", "maxs", length=4), sh0 / 255.0)
        dc, opacities = dc_opacity[:, :3], sigmoid_f32(dc_opacity[:, 3])
    else:
        log_scales = meta.floats("scales", "codebook", length=256)[scale_bytes]
        dc, opacities = meta.floats("sh0", "codebook", length=256)[sh0[:, :3]], sh0[:, 3] / 255.0

    rest = _decode_sh_rest(meta, version, picture, image, source) if meta.get("shN", optional=True) else None
    sh = dc.astype(np.float32)[:, None, :]
    sh = sh if rest is None else np.concatenate([sh, rest], axis=1)
    return GaussianCloud(means, exp_f32(log_scales), rotations, opacities, sh, source=source)


def _decode_sh_rest(meta: _Meta, version: int, picture, image, source: str) -> np.ndarray:
    """The band 1.. coefficients (N, K-1, 3) from the palette and the labels."""
    if version == 1:
        shape = meta.get("shN", "shape")
        per_gaussian = shape[1] if isinstance(shape, list) and len(shape) > 1 else None
        degrees = {3 * (sh_coefficient_count(d) - 1): d for d in (1, 2, 3)}
        if per_gaussian not in degrees:
            raise SplatFileError(source, f"meta.json: field 'shN.shape': {shape!r}; expected [count, 9, 24 or 45]")
        degree = degrees[per_gaussian]
        low, high = (float(meta.floats("shN", key, length=1)[0]) for key in ("mins", "maxs"))
        values = low + (high - low) * (np.arange(256) / 255.0)
        palette_size = None
    else:
        degree = meta.integer("shN", "bands", low=1, high=3)
        values = meta.floats("shN", "codebook", length=256)
        palette_size = meta.integer("shN", "count", low=1, high=MAX_PALETTE)
    coefficients = sh_coefficient_count(degree) - 1
    labels = image("shN", 1)
    labels = labels[:, 0].astype(np.intp) | labels[:, 1].astype(np.intp) << 8

    pixels, name = picture("shN", 0)
    entry_width = pixels.shape[1] // PALETTE_ROW
    if entry_width < coefficients:
        raise SplatFileError(source, f"shN image '{name}': {pixels.shape[1]} pixels wide hold fewer than "
                                     f"{PALETTE_ROW} entries of {coefficients} coefficients")
    available = pixels.shape[0] * PALETTE_ROW
    palette_size = available if palette_size is None else min(palette_size, available)
    if labels.size and labels.max() >= palette_size:
        raise SplatFileError(source, f"shN labels: label {labels.max()} is past the palette of {palette_size} "
                                     f"entries in '{name}'")
    entries = pixels[:, :PALETTE_ROW * entry_width, :3].reshape(-1, entry_width, 3)[:, :coefficients]
    # The palette is decoded first (float32: what the cloud keeps), then gathered: one small table per entry
    # rather than a float64 lookup per Gaussian.
    return values.astype(np.float32)[entries][labels]


def _lerp(low: np.ndarray, high: np.ndarray, t: np.ndarray) -> np.ndarray:
    return low + (high - low) * t


def decode_webp(data: bytes, what: str, source: str) -> np.ndarray:
    """The RGBA bytes (H, W, 4) of a lossless WebP image, exactly as stored (no premultiplying, no gamma)."""
    from PIL import Image, UnidentifiedImageError

    try:
        # Pillow refuses, before decoding, an image of more than twice Image.MAX_IMAGE_PIXELS (179M by default).
        with Image.open(io.BytesIO(data)) as picture:
            if picture.format != "WEBP":
                raise SplatFileError(source, f"{what}: a {picture.format} image, expected WebP")
            return np.asarray(picture.convert("RGBA"))
    except (UnidentifiedImageError, Image.DecompressionBombError, OSError, ValueError, SyntaxError,
            EOFError) as error:
        if isinstance(error, SplatFileError):
            raise
        raise SplatFileError(source, f"{what}: not a readable WebP image ({error})") from None


def encode_webp(pixels: np.ndarray) -> bytes:
    """Lossless WebP bytes of RGBA bytes (H, W, 4), RGB kept exactly under every alpha (libwebp's `exact`)."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels, np.uint8), "RGBA").save(out, "WEBP", lossless=True, exact=True,
                                                                         quality=50, method=1)
    return out.getvalue()


# ------------------------------------------------------------------------------------------------- writing

def write_sog(cloud: GaussianCloud, path) -> None:
    """A bundled SOG (.sog zip, version 2), written atomically."""
    files = _encode(cloud)
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_STORED) as bundle:  # WebP is compressed already
        for name, data in files.items():
            bundle.writestr(name, data)
    write_atomically(path, lambda stream: stream.write(archive.getvalue()))


def write_sog_loose(cloud: GaussianCloud, path) -> None:
    """A loose SOG (version 2): `path` is its meta.json (or the folder, which must exist); the images are
    written beside it, each atomically, meta.json last so that a reader never finds it before its images."""
    path = Path(path)
    if path.name.lower() != META:
        path = path / META
    files = _encode(cloud)
    for name, data in sorted(files.items(), key=lambda item: item[0] == META):
        write_atomically(path.with_name(name), lambda stream, data=data: stream.write(data))


def _encode(cloud: GaussianCloud) -> dict[str, bytes]:
    """meta.json and the images of a version-2 SOG, by file name."""
    n = len(cloud)
    width = max(1, math.isqrt(max(n - 1, 0)) + 1)
    height = max(1, -(-n // width))

    def picture(rgba: np.ndarray) -> bytes:
        pixels = np.zeros((width * height, 4), np.uint8)
        pixels[:n] = rgba
        return encode_webp(pixels.reshape(height, width, 4))

    means = cloud.means.astype(np.float64)
    logs = np.sign(means) * np.log1p(np.abs(means))
    low, high = (logs.min(0), logs.max(0)) if n else (np.zeros(3), np.zeros(3))
    span = np.where(high > low, high - low, 1.0)
    quantised = np.round((logs - low) / span * 65535).astype(np.uint16)
    opaque = np.full((n, 1), 255, np.uint8)
    files = {"means_l.webp": picture(np.hstack([(quantised & 0xFF).astype(np.uint8), opaque])),
             "means_u.webp": picture(np.hstack([(quantised >> 8).astype(np.uint8), opaque]))}

    files["quats.webp"] = picture(_smallest_three_bytes(cloud.rotations))
    log_scales = np.log(cloud.scales.astype(np.float64))
    scale_codebook = codebook(log_scales)
    files["scales.webp"] = picture(np.hstack([nearest(scale_codebook, log_scales), opaque]))
    dc = cloud.sh[:, 0, :].astype(np.float64)
    dc_codebook = codebook(dc)
    alpha = np.clip(np.round(cloud.opacities * 255.0), 0, 255).astype(np.uint8)[:, None]
    files["sh0.webp"] = picture(np.hstack([nearest(dc_codebook, dc), alpha]))
    meta = {"version": WRITTEN_VERSION, "asset": {"generator": "splatray"}, "count": n,
            "means": {"mins": low.tolist(), "maxs": high.tolist(), "files": ["means_l.webp", "means_u.webp"]},
            "scales": {"codebook": scale_codebook.tolist(), "files": ["scales.webp"]},
            "quats": {"files": ["quats.webp"]},
            "sh0": {"codebook": dc_codebook.tolist(), "files": ["sh0.webp"]}}

    if cloud.sh_degree and n:
        rest = cloud.sh[:, 1:, :].astype(np.float64)
        palette, labels = sh_palette(rest)
        sh_codebook = codebook(palette)
        coefficients = rest.shape[1]
        rows = -(-len(palette) // PALETTE_ROW)
        entries = np.zeros((rows * PALETTE_ROW, coefficients, 4), np.uint8)
        entries[:len(palette), :, :3] = nearest(sh_codebook, palette)
        entries[:, :, 3] = 255
        files["shN_centroids.webp"] = encode_webp(entries.reshape(rows, PALETTE_ROW * coefficients, 4))
        label_bytes = np.stack([labels & 0xFF, labels >> 8, np.zeros_like(labels)], axis=1).astype(np.uint8)
        files["shN_labels.webp"] = picture(np.hstack([label_bytes, opaque]))
        meta["shN"] = {"count": len(palette), "bands": cloud.sh_degree, "codebook": sh_codebook.tolist(),
                       "files": ["shN_centroids.webp", "shN_labels.webp"]}
    files[META] = json.dumps(meta).encode()
    return files


def _smallest_three_bytes(rotations: np.ndarray) -> np.ndarray:
    """RGBA bytes (N, 4): the three smaller components of each quaternion (w, x, y, z), and 252 + the index of
    the largest."""
    largest, others = smallest_three(rotations)
    rgb = np.clip(np.round((others / _SQRT2 + 0.5) * 255), 0, 255).astype(np.uint8)
    return np.hstack([rgb, (_QUAT_MODE + largest).astype(np.uint8)[:, None]])


def codebook(values: np.ndarray, size: int = 256, iterations: int = 8) -> np.ndarray:
    """`size` sorted levels for the values (any shape), by Lloyd's 1-D k-means from evenly spaced levels.

    The even start keeps levels over the whole range: started from the quantiles, the few largest scales of the
    seal fell 1.6 in log scale from their level, and its SOG rendered at 25 dB instead of 55.
    """
    flat = np.sort(np.asarray(values, np.float64).ravel())
    if not flat.size:
        return np.zeros(size)
    levels = np.linspace(flat[0], flat[-1], size)
    for _ in range(iterations):
        owner = np.searchsorted((levels[1:] + levels[:-1]) / 2, flat)
        sums, counts = np.bincount(owner, flat, size), np.bincount(owner, minlength=size)
        levels = np.where(counts > 0, sums / np.maximum(counts, 1), levels)
        levels.sort()
    return levels


def nearest(levels: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The index (uint8) of the nearest of the sorted `levels` for each value."""
    return np.searchsorted((levels[1:] + levels[:-1]) / 2, values).astype(np.uint8)


def sh_palette(rest: np.ndarray, size: int = MAX_PALETTE) -> tuple[np.ndarray, np.ndarray]:
    """A palette (M, K-1, 3) of the per-Gaussian SH coefficients (N, K-1, 3) and each Gaussian's entry.

    With N <= `size` every Gaussian keeps its own entry. Otherwise the entries are the means of the cells of a
    balanced k-d tree over the coefficients' principal components (splitting on the components in turn, each
    cell at its median): a partition in O(N log N) that follows where the coefficients vary most.
    """
    n = len(rest)
    flat = rest.reshape(n, -1)
    if n <= size:
        return rest, np.arange(n)
    centred = flat - flat.mean(0)
    _, _, axes = np.linalg.svd(centred[:: max(1, n // 65536)], full_matrices=False)
    coordinates = centred @ axes.T
    cell = np.zeros(n, np.int64)
    levels = int(math.log2(size))
    for level in range(levels):
        value = coordinates[:, level % coordinates.shape[1]]
        order = np.lexsort((value, cell))  # by cell, then along this component
        counts = np.bincount(cell, minlength=1 << level)
        rank = np.arange(n) - np.repeat(np.cumsum(counts) - counts, counts)
        upper = np.empty(n, bool)
        upper[order] = rank >= np.repeat(counts, counts) // 2
        cell = cell * 2 + upper
    counts = np.bincount(cell, minlength=size)
    palette = np.stack([np.bincount(cell, flat[:, j], size) for j in range(flat.shape[1])], axis=1)
    palette /= np.maximum(counts, 1)[:, None]
    return palette.reshape(size, *rest.shape[1:]), cell
