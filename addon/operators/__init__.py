"""Operators: import and export splat files (io_splats), edit Gaussian clouds (edit), optimize (train) a scene
from a dataset in the background (optimize), colour management for splats (colour), splats to a textured mesh
(mesh)."""

from . import colour, edit, io_splats, mesh, optimize

MODULES = (io_splats, edit, optimize, colour, mesh)


def register() -> None:
    for module in MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(MODULES):
        module.unregister()
