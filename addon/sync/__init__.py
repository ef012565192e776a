"""Blender -> Splatray, one module per topic (as Cycles' blender/ sync layer and BlendLuxCore's export/):

  caches.py     the Gaussian sets and mesh arrays read from Blender, kept between syncs, and their invalidation
  scene.py      SceneSync: depsgraph -> splatray.Scene (built, or moved when only matrices changed)
  materials.py  shader trees -> splatray.Material
  world.py      the world's Background -> splatray.World settings
  camera.py     Blender's camera and frame window -> splatray.Camera
"""

from .caches import CLOUDS, MESHES, CloudCache, MeshCache, invalidate_id, invalidate_updates, register, unregister
from .camera import FrameWindow, frame_window, sync_camera
from .materials import principled_material
from .scene import SceneSync, SyncCancelled, SyncResult
from .world import world_settings

__all__ = ["CLOUDS", "MESHES", "CloudCache", "FrameWindow", "MeshCache", "SceneSync", "SyncCancelled",
           "SyncResult", "frame_window", "invalidate_id", "invalidate_updates", "principled_material", "register",
           "sync_camera", "unregister", "world_settings"]
