"""The table of file formats: what each is called, how it is recognised, read and written.

Everything that lists formats derives from FORMATS: `load` and `save`, the CLI's help and its `convert`
options, the add-on's file filters and menus. A new format is a module with its reader and writer, and a row
here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

from ..cloud import GaussianCloud
from . import gltf, sog, spz
from .ksplat import read_ksplat
from .compressed_ply import write_compressed_ply
from .ply import read_ply, write_ply
from .splat import read_splat

SRGB, LINEAR = gltf.SRGB, gltf.LINEAR
ENGINE_COLOR_SPACES = {SRGB: "srgb", LINEAR: "linear"}  # a file's colour space -> Scene.add_cloud's


class Decoded(NamedTuple):
    """What a reader returns: the Gaussians (RDF axes, not yet sanitized) and the colour space of their colours,
    named as glTF's KHR_gaussian_splatting names them."""
    cloud: GaussianCloud
    colour_space: str

    @property
    def color_space(self) -> str:
        """The engine's name of that colour space (splatray.scene.COLOR_SPACES)."""
        return ENGINE_COLOR_SPACES[self.colour_space]


@dataclass(frozen=True)
class Option:
    """A writer's keyword argument (a quantisation choice), offered by the CLI as --<format>-<name>."""
    name: str
    type: type
    default: object
    help: str
    choices: tuple = ()
    alias: str = ""  # a shorter CLI spelling ("--compress"), for an option no other format has


@dataclass(frozen=True)
class Format:
    name: str
    label: str
    suffixes: tuple[str, ...]  # matched at the end of the lower-case file name; the first is the one written
    read: Callable[[str, str], Decoded]  # (path, source name)
    sniff: Callable[[bytes], bool] | None = None  # recognises the file by its first bytes
    write: Callable[..., None] | None = None  # (cloud, path, **options), atomic
    options: tuple[Option, ...] = ()
    quantisation: str = ""  # what the writer loses, in words (docs and `info`)


def _srgb(read: Callable[[str, str], GaussianCloud]) -> Callable[[str, str], Decoded]:
    """A reader of a format whose colours are sRGB, as 3DGS training makes them."""
    return lambda path, source: Decoded(read(path, source), SRGB)


_PLY = lambda head: head[:4] in (b"ply\n", b"ply\r")  # noqa: E731

FORMATS: tuple[Format, ...] = (
    Format("compressed_ply", "Compressed PLY", (".compressed.ply",), _srgb(read_ply), None, write_compressed_ply,
           quantisation="per chunk of 256: positions 11/10/11 bits, log scales 11/10/11 bits, colour and "
                        "opacity 8 bits, rotations 2+3x10 bits, SH 8 bits in -4..4; stored in Morton order"),
    Format("ply", "3DGS PLY", (".ply",), _srgb(read_ply), _PLY, write_ply, quantisation="lossless (float32)"),
    Format("splat", "antimatter15 .splat", (".splat",), _srgb(read_splat), quantisation="not written"),
    Format("spz", "Niantic SPZ", (".spz",), _srgb(spz.read_spz),
           lambda head: head[:2] == spz.GZIP_MAGIC or head[:4] == spz.NGSP_MAGIC, spz.write_spz,
           (Option("version", int, 4, "SPZ version written", spz.WRITTEN_VERSIONS),
            Option("fractional_bits", int, spz.DEFAULT_FRACTIONAL_BITS, "fraction bits of the 24-bit positions"),
            Option("sh1_bits", int, spz.DEFAULT_SH1_BITS, "bits kept of SH band 1 (1..8)"),
            Option("sh_rest_bits", int, spz.DEFAULT_SH_REST_BITS, "bits kept of SH bands 2-3 (1..8)")),
           quantisation="positions 24-bit fixed point, opacity, colour, log scale 8 bits, rotations 2+3x10 bits, "
                        "SH 8 bits truncated to --spz-sh1-bits / --spz-sh-rest-bits"),
    # A zip signature is too common to mean SOG: bundled SOG is recognised by its suffix.
    Format("sog", "PlayCanvas SOG (bundled)", (".sog",), _srgb(sog.read_sog), None, sog.write_sog,
           quantisation="positions 16 bits of a log transform, 256-entry codebooks for log scales, colour and "
                        "SH, opacity and rotations 8 bits, SH by a palette of up to 65,536 entries"),
    Format("sog_loose", "PlayCanvas SOG (folder)", (sog.META,), _srgb(sog.read_sog), None, sog.write_sog_loose,
           quantisation="as SOG (bundled)"),
    Format("glb", "glTF binary (KHR_gaussian_splatting)", (".glb",), gltf.read_gltf,
           lambda head: head[:4] == gltf.GLB_MAGIC, gltf.write_glb,
           (Option("colour_space", str, SRGB, "colorSpace declared", gltf.COLOUR_SPACES),
            Option("compress", str, "none", f"'spz': the Gaussians as one SPZ stream ({gltf.SPZ_EXTENSION})",
                   gltf.COMPRESSIONS, alias="--compress")),
           quantisation="lossless (float32); with --compress spz, SPZ version 3's (as --spz-version 3)"),
    Format("gltf", "glTF (KHR_gaussian_splatting)", (".gltf",), gltf.read_gltf, quantisation="not written"),
    Format("ksplat", "GaussianSplats3D .ksplat", (".ksplat",), _srgb(read_ksplat), quantisation="not written"),
)

BY_NAME = {f.name: f for f in FORMATS}


def suffixes(formats=FORMATS) -> list[str]:
    """Every suffix, longest first (so that .compressed.ply is tried before .ply)."""
    return sorted({s for f in formats for s in f.suffixes}, key=len, reverse=True)


def writable() -> tuple[Format, ...]:
    return tuple(f for f in FORMATS if f.write is not None)


def by_suffix(name: str, formats=FORMATS) -> Format | None:
    """The format whose suffix ends `name` (a file name or path), the longest suffix winning."""
    lower = str(name).lower()
    matches = [(len(s), f) for f in formats for s in f.suffixes if lower.endswith(s)]
    return max(matches, key=lambda match: match[0])[1] if matches else None


def stem(path) -> str:
    """The scene's name: the file name without its format suffix ("guitar.compressed.ply" -> "guitar"), or a
    loose SOG's folder name."""
    path = Path(os.path.normpath(os.fspath(path)))
    name = path.name
    format_ = by_suffix(name)
    if format_ is None:
        return name
    suffix = max((s for s in format_.suffixes if name.lower().endswith(s)), key=len)
    if not suffix.startswith("."):  # the file is the format's fixed name (a loose SOG's meta.json)
        return path.parent.name or name
    return name[: -len(suffix)] or name


def file_glob(formats=FORMATS) -> str:
    """Blender's filter_glob for the formats ("*.ply;*.spz;...")."""
    return ";".join(f"*{s}" if s.startswith(".") else s for s in suffixes(formats))


def file_extensions(formats=FORMATS) -> str:
    """Blender's FileHandler.bl_file_extensions for the formats (dotted suffixes only)."""
    return ";".join(s for s in suffixes(formats) if s.startswith("."))


def menu_label(formats=FORMATS) -> str:
    """A menu entry's suffix list, "(.ply, .spz, ...)"."""
    return "(" + ", ".join(s for s in suffixes(formats)[::-1]) + ")"
