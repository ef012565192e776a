"""Reading and writing Gaussian scenes, in the formats of `FORMATS` (splatray.io.formats).

`load` recognises the format by content (the table's `sniff`), then by the file name's suffix (.splat has no
header; a loose SOG is its folder or its meta.json). Every reader returns the 3DGS PLY axis convention, RDF:
x right, y down, z forward (see splatray.transform for the conversion to Blender's axes). The result is
sanitized (see GaussianCloud.sanitized). Whatever is wrong with a file, reading it raises a SplatFileError (a
ValueError) naming the file, the element or field, and the problem. Source files are never modified.

`save` picks the writer by the target's suffix and writes atomically; PLY -> load -> save -> load is bit-exact.
Writing an empty cloud gives an empty but valid file in every format.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..cloud import GaussianCloud
from .errors import SplatFileError
from .files import read_head
from .formats import BY_NAME, ENGINE_COLOR_SPACES, FORMATS, Decoded, Format, by_suffix, suffixes, writable
from .sog import is_loose

__all__ = ["FORMATS", "Decoded", "Format", "SplatFileError", "format_of", "load", "read", "recorded_color_space", "save"]

_SNIFF_BYTES = 16


def load(path) -> GaussianCloud:
    """The Gaussians stored in `path`, sanitized, in RDF axes."""
    return read(path).cloud


def read(path) -> Decoded:
    """The Gaussians stored in `path` (sanitized, RDF axes) and the colour space of their colours."""
    source = os.fspath(path)
    reader = format_of(source).read
    try:
        cloud, colour_space = reader(source, source)
    except SplatFileError:
        raise
    except (ValueError, TypeError, IndexError, KeyError, OverflowError, MemoryError, EOFError,
            UnicodeError, RecursionError) as error:
        # A reader's check missed this: still the one error, naming the file.
        raise SplatFileError(source, f"unreadable data ({type(error).__name__}: {error})") from error
    return Decoded(cloud.sanitized(), colour_space)


def recorded_color_space(path, default: str = "srgb") -> str:
    """The colour space (splatray.scene.COLOR_SPACES) that `python -m splatray train` recorded in the eval.json
    beside its output `path`, else `default` (the file's own, where its format declares one)."""
    record = Path(path).with_name("eval.json")
    try:
        color_space = json.loads(record.read_text()).get("color_space", default)
    except (OSError, ValueError, AttributeError):
        return default
    if color_space not in ENGINE_COLOR_SPACES.values():
        raise ValueError(f"{record}: color_space '{color_space}' is not one of "
                         f"{tuple(ENGINE_COLOR_SPACES.values())}")
    return color_space


def format_of(path) -> Format:
    """The format of an existing file, by content where the format has a signature, else by suffix."""
    source = os.fspath(path)
    if is_loose(source):
        return BY_NAME["sog_loose"]
    head = read_head(source, _SNIFF_BYTES)
    by_name = by_suffix(source)
    for format_ in FORMATS:
        if format_.sniff is not None and format_.sniff(head):
            # A signature shared by two rows (PLY and compressed PLY) keeps the one the name says.
            return by_name if by_name is not None and by_name.read is format_.read else format_
    if by_name is not None:
        return by_name
    raise SplatFileError(source, f"unrecognised format: no known signature, and the name ends in none of "
                                 f"{', '.join(suffixes())}")


def save(cloud: GaussianCloud, path, **options) -> None:
    """Write `cloud` to `path` in the format its suffix names, atomically; `options` are that writer's
    (FORMATS[...].options)."""
    target = os.fspath(path)
    format_ = by_suffix(target, writable())
    if format_ is None:
        raise SplatFileError(target, f"cannot save as '{Path(target).name}': the name must end in one of "
                                     f"{', '.join(suffixes(writable()))}")
    known = {option.name for option in format_.options}
    unknown = sorted(set(options) - known)
    if unknown:
        raise SplatFileError(target, f"{format_.label} takes no option {', '.join(unknown)} (options: "
                                     f"{', '.join(sorted(known)) or 'none'})")
    _check_encodable(cloud, target)
    format_.write(cloud, target, **options)


def _check_encodable(cloud: GaussianCloud, target: str) -> None:
    """Reject what no format can encode (log scales need positive scales, logits opacities in 0..1)."""
    problems = []
    for field in ("means", "scales", "rotations", "opacities", "sh"):
        bad = int((~np.isfinite(getattr(cloud, field))).sum())
        if bad:
            problems.append(f"field '{field}' has {bad} non-finite values")
    if (cloud.scales <= 0).any():
        problems.append(f"field 'scales' has {int((cloud.scales <= 0).sum())} values <= 0")
    if ((cloud.opacities < 0) | (cloud.opacities > 1)).any():
        problems.append("field 'opacities' has values outside 0..1")
    if (np.linalg.norm(cloud.rotations, axis=1) == 0).any():
        problems.append("field 'rotations' has zero quaternions")
    if problems:
        raise SplatFileError(target, f"cannot save {cloud.source}: {'; '.join(problems)} "
                                     "(cloud.sanitized() drops or clamps them)")
