"""Splatray: ray tracing of 3D Gaussian particles and meshes, usable without Blender."""

import importlib.util
import os
import sys


def _launcher_process() -> str | None:
    """'client' while `python -m splatray.blender` imports this package (runpy imports it first; sys.argv[0] is
    '-m' until then), 'worker' in a worker process that one spawned (multiprocessing imports the parent's main
    module again there, with the parent's sys.argv, whose [0] is then the launcher), else None."""
    if sys.argv[:1] == ["-m"] and len(sys.orig_argv) >= len(sys.argv):
        name = sys.orig_argv[-len(sys.argv)]  # `-m NAME` or `-mNAME`, followed by sys.argv[1:]
        return "client" if (name[2:] if name.startswith("-m") else name) == "splatray.blender" else None
    launcher = os.path.join(os.path.dirname(os.path.abspath(__file__)), "blender.py")
    return "worker" if sys.argv and sys.argv[0] and os.path.abspath(sys.argv[0]) == launcher else None


# bpy first for the bpy-module launcher: the engine, imported below, loads the system's TBB, older than the one bpy
# 5.3's libraries need (they then fail to load). Without bpy, splatray.blender says how to install it.
_ROLE = _launcher_process()
if _ROLE and importlib.util.find_spec("bpy") is not None:
    from splatray_dask import import_bpy
    import_bpy(on_bpy_thread=_ROLE == "worker")

from . import metrics, transform
from .camera import Camera
from .cloud import DegenerateGaussiansWarning, GaussianCloud
from .io import load, save
from .render import METHODS, Image, RenderCancelled, RenderSettings, render
from .scene import Light, Material, Scene, World, gaussian_set

__all__ = ["Camera", "DegenerateGaussiansWarning", "GaussianCloud", "Image", "Light", "METHODS", "Material",
           "RenderCancelled", "RenderSettings", "Scene", "World", "gaussian_set", "load", "render", "save"]
