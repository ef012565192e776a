"""Helpers shared by the add-on tests (a module of its own: two conftest.py files cannot be imported by name)."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np

PROJECT = Path(__file__).resolve().parents[2]
DATA = Path(os.environ.get("SPLATRAY_DATA", PROJECT / "tests" / "data"))
SPLATS = DATA / "splats"
PACKAGE = "splatray_addon"


def load_addon(root: Path = PROJECT, name: str = PACKAGE):
    """Imports the add-on at `root` (its __init__.py re-exports addon.register) as package `name`."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, root / "__init__.py", submodule_search_locations=[str(root)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def read_exr_layers(path) -> dict:
    """{pass name: (H,W,C) float32, rows top-down} of a multilayer EXR written by Blender."""
    import OpenImageIO as oiio
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    layers, index = {}, 0
    try:
        while image.seek_subimage(index, 0):
            spec = image.spec()
            name = spec.channelnames[0].split(".")[-2]
            layers[name] = image.read_image(oiio.FLOAT).reshape(spec.height, spec.width, -1)
            index += 1
    finally:
        image.close()
    return layers


def psnr(a, b, peak: float = 1.0) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(peak ** 2 / mse)


class LayoutRecorder:
    """Stands in for a panel's layout: records every property drawn."""

    def __init__(self, drawn=None):
        self.drawn = drawn if drawn is not None else []
        self.use_property_split = self.use_property_decorate = self.active = self.enabled = True

    def prop(self, data, name, **_kwargs):
        self.drawn.append((data, name))

    def _child(self, *_args, **_kwargs):
        return LayoutRecorder(self.drawn)

    column = row = box = split = _child

    def label(self, **_kwargs):
        pass

    def operator(self, *_args, **_kwargs):
        pass
