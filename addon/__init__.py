"""The Splatray Blender add-on: everything that imports bpy (the engine in splatray knows nothing of Blender).

  properties.py        settings per data type (Scene.splatray, ViewLayer.splatray, Mesh.splatray)
  gaussian_object.py   a Gaussian cloud as a mesh with named point attributes, both ways
  sync/                depsgraph -> splatray.Scene: caches, scene, materials, world, camera
  engine.py            the RenderEngine "SPLATRAY": final render and passes; viewport.py: the viewport render
  operators/           import / export splat files, crop, prune, apply transform
  ui.py                panels
  batch.py             headless rendering of .blend files (python -m splatray.blender render ...)
"""

from . import batch, engine, operators, properties, sync, ui, viewport  # noqa: F401 - batch, viewport: used lazily

_MODULES = (properties, sync, operators, engine, ui)


def register() -> None:
    for module in _MODULES:
        module.register()


def unregister() -> None:
    for module in reversed(_MODULES):
        module.unregister()
