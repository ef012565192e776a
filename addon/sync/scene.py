"""Depsgraph -> splatray.Scene: one class, SceneSync, with one method per kind of Blender data.

Translated: Gaussian objects (any number of instances: linked duplicates, collection instances and geometry-node
instances of one mesh share one cloud, which the engine stores once), meshes (evaluated, with corner normals, UVs
and materials: see materials.py), point / spot / sun / area lights, and the world (world.py).

A sync first collects what the depsgraph shows (a SceneContents: placements, materials, lights, world), reading
geometry through the caches (caches.py), then builds the engine scene from it. Given the previous result, a sync
whose contents differ only in placements' matrices (objects moved, rotated or scaled) moves the instances of the
previous scene instead (splatray.Scene.set_matrix), so that the render rebuilds only the top level of the BVH:
what the viewport does on every update.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import gaussian_object as go
from .caches import CLOUDS, MESHES, CloudCache, MeshCache
from .materials import principled_material
from .world import world_settings


@dataclass
class Placement:
    """One instance of the engine scene: a cloud's Gaussian set or a mesh's arrays, placed by a matrix."""
    kind: str                  # "cloud" or "mesh"
    data: object               # the cached splatray.gaussian_set(...) or caches.MeshArrays
    matrix: np.ndarray         # (4,4) float32 object-to-world
    name: str
    material_keys: tuple = ()  # mesh: the key of each material slot's material (SceneContents.materials)


@dataclass
class SceneContents:
    """What a depsgraph shows, as the engine takes it. Its layout (everything but the matrices) says whether a
    scene built from other contents can be moved into these."""
    placements: list[Placement] = field(default_factory=list)
    materials: dict = field(default_factory=dict)  # key -> splatray.Material, in the order of first use
    lights: list = field(default_factory=list)     # splatray.Light
    world: tuple = ()                              # world_settings(...)

    def layout(self) -> tuple:
        # The cached data are shared between syncs and kept alive by the contents, so their ids identify them.
        return (tuple((p.kind, id(p.data), p.material_keys) for p in self.placements),
                tuple(self.materials.items()), tuple(self.lights), self.world)


@dataclass
class SyncResult:
    scene: object                       # splatray.Scene
    warnings: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    contents: SceneContents = field(default_factory=SceneContents)
    instances: list[int] = field(default_factory=list)  # the scene's instance id of each placement
    moved: bool = False                 # whether the previous result's scene was moved instead of built


class SyncCancelled(Exception):
    """test_break() asked to stop while syncing."""


class SceneSync:
    """Builds (or moves) a splatray.Scene from an evaluated depsgraph.

    test_break: optional callable, polled between objects (a long sync can be cancelled).
    """

    def __init__(self, cache: CloudCache = CLOUDS, test_break=None, meshes: MeshCache = MESHES) -> None:
        self.cache = cache
        self.meshes = meshes
        self.test_break = test_break or (lambda: False)
        self.warnings: list[str] = []
        self._warned: set[str] = set()

    def warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            self.warnings.append(message)

    def sync(self, depsgraph, previous: SyncResult | None = None) -> SyncResult:
        """The scene of `depsgraph`: previous's scene with its instances moved when only matrices changed (the
        previous scene is then modified: no render may be using it), else a new one."""
        start = time.perf_counter()
        contents, counts = self.collect(depsgraph)
        if previous is not None and previous.contents.layout() == contents.layout():
            scene, instances = previous.scene, previous.instances
            for instance, old, new in zip(instances, previous.contents.placements, contents.placements):
                if not np.array_equal(old.matrix, new.matrix):
                    scene.set_matrix(instance, new.matrix)
            moved = True
        else:
            scene, instances = self.build(contents)
            moved = False
        stats = dict(counts, gaussians=scene.gaussian_count, seconds=time.perf_counter() - start)
        return SyncResult(scene, self.warnings, stats, contents, instances, moved)

    def collect(self, depsgraph) -> tuple[SceneContents, dict]:
        contents = SceneContents()
        counts = {"gaussian_objects": 0, "meshes": 0, "lights": 0}
        self.meshes.begin_sync()
        for index, instance in enumerate(depsgraph.object_instances):
            if index % 64 == 0 and self.test_break():
                raise SyncCancelled("cancelled while syncing the scene")
            obj = instance.object
            if go.is_native_splats(obj.data) or go.is_gaussian_object(obj.original):
                counts["gaussian_objects"] += self.sync_gaussians(contents, instance)
            elif obj.type == "MESH":
                counts["meshes"] += self.sync_mesh(contents, instance)
            elif obj.type == "LIGHT":
                counts["lights"] += self.sync_light(contents, instance)
        self.meshes.end_sync()
        contents.world = world_settings(depsgraph.scene.world)
        return contents, counts

    @staticmethod
    def build(contents: SceneContents):
        """(a new splatray.Scene of `contents`, its instance id per placement)."""
        import splatray as sr

        scene = sr.Scene()
        material_ids = {key: scene.add_material(material) for key, material in contents.materials.items()}
        instances = []
        for placement in contents.placements:
            if placement.kind == "cloud":
                # The cached set itself: the scene stores it once however many placements share it.
                instances.append(scene.add_cloud(placement.data, placement.matrix, placement.name))
                continue
            arrays = placement.data
            slots = np.asarray([material_ids[key] for key in placement.material_keys], np.int64)
            instances.append(scene.add_mesh(arrays.positions, arrays.triangles, normals=arrays.normals,
                                            uvs=arrays.uvs, material_ids=slots[np.clip(arrays.slots, 0, len(slots) - 1)],
                                            matrix=placement.matrix, name=placement.name))
        for light in contents.lights:
            scene.add_light(light)
        # The world lights the scene and, unless the film is transparent, camera rays that escape see it (the
        # engine's transparent_background, set by the render settings).
        color, hdri, strength = contents.world
        scene.world = sr.World(color=color, hdri=hdri, strength=strength)
        return scene, instances

    # One method per kind of Blender data ----------------------------------------------------------------

    def sync_gaussians(self, contents: SceneContents, instance) -> int:
        """Places the cloud of a Gaussian object: native splats (as evaluated: geometry nodes may make them) or
        a mesh cloud (its original mesh)."""
        if not _visible_to_camera(instance):
            return 0
        entry = self.cache.get_shown(instance.object)
        name = instance.object.original.name
        for message in entry.warnings:
            self.warn_once(f"{name}: {message}")
        if entry.gaussians is None:
            return 0
        contents.placements.append(Placement("cloud", entry.gaussians, _matrix(instance.matrix_world), name))
        return 1

    def sync_mesh(self, contents: SceneContents, instance) -> int:
        """A visible mesh, evaluated (modifiers applied), as triangles with corner normals, UVs and materials;
        its arrays come from the mesh cache (read again only when its geometry changed)."""
        if not _visible_to_camera(instance):
            return 0
        obj = instance.object
        arrays = self.meshes.get(obj)
        if arrays is None:
            return 0
        keys = tuple(self.material(contents, slot.material) for slot in obj.material_slots) or \
            (self.material(contents, None),)
        contents.placements.append(Placement("mesh", arrays, _matrix(instance.matrix_world), obj.name, keys))
        return 1

    def material(self, contents: SceneContents, material):
        """The key of a Blender material in contents.materials, converted once per sync."""
        key = material.name_full if material is not None else None
        if key not in contents.materials:
            converted, warning = principled_material(material)
            if warning:
                self.warn_once(warning)
            contents.materials[key] = converted
        return key

    def sync_light(self, contents: SceneContents, instance) -> int:
        """Point, spot, sun and area lights in Blender's units (watts; the sun in W/m^2)."""
        import splatray as sr

        light = instance.object.data
        m = np.array(instance.matrix_world, dtype=np.float64)
        position, direction = m[:3, 3], -m[:3, 2]
        color = tuple(light.color)
        if light.type == "POINT":
            converted = sr.Light.point(position, light.energy, color, radius=light.shadow_soft_size)
        elif light.type == "SPOT":
            converted = sr.Light.spot(position, direction, light.energy, color, radius=light.shadow_soft_size,
                                      spot_size=light.spot_size, spot_blend=light.spot_blend)
        elif light.type == "SUN":
            converted = sr.Light.sun(direction, light.energy, color, angle=light.angle)
        elif light.type == "AREA":
            converted = sr.Light.area(m, light.energy, color, shape=light.shape.lower(), size=light.size,
                                      size_y=light.size_y)
        else:
            self.warn_once(f"light '{instance.object.name}': {light.type} lights are not supported")
            return 0
        contents.lights.append(converted)
        return 1


def _visible_to_camera(instance) -> bool:
    return bool(getattr(instance.object, "visible_camera", True))


def _matrix(matrix) -> np.ndarray:
    return np.array(matrix, dtype=np.float32)
