"""Splatray: ray tracing of 3D Gaussian particles and meshes, usable without Blender."""

import importlib.util
import sys


def _launched_module() -> str | None:
    """MODULE of `python -m MODULE`, while runpy imports MODULE's parent packages (sys.argv[0] is '-m' until then)."""
    if sys.argv[:1] != ["-m"] or len(sys.orig_argv) < len(sys.argv):
        return None
    name = sys.orig_argv[-len(sys.argv)]  # `-m NAME` or `-mNAME`, followed by sys.argv[1:]
    return name[2:] if name.startswith("-m") else name


# The bpy-module launcher: bpy first, because the engine below loads the system's TBB, older than the one bpy 5.3's
# libraries need (they then fail to load). Without bpy, splatray.blender says how to install it.
if _launched_module() == "splatray.blender" and importlib.util.find_spec("bpy") is not None:
    import bpy  # noqa: F401

from . import metrics, transform
from .camera import Camera
from .cloud import DegenerateGaussiansWarning, GaussianCloud
from .io import load, save
from .render import METHODS, Image, RenderCancelled, RenderSettings, render
from .scene import Light, Material, Scene, World, gaussian_set

__all__ = ["Camera", "DegenerateGaussiansWarning", "GaussianCloud", "Image", "Light", "METHODS", "Material",
           "RenderCancelled", "RenderSettings", "Scene", "World", "gaussian_set", "load", "render", "save"]
