"""The caches that make re-syncs cheap: what was read from Blender survives between syncs, so that moving,
rotating or duplicating objects re-reads and rebuilds nothing.

- CLOUDS: the engine's Gaussian set (splatray.gaussian_set: sanitized, in Morton order) per Gaussian datablock,
  keyed by the original datablock (its session_uid): a mesh cloud's mesh, or native splats that an object shows
  as they are. Native splats that geometry nodes made or changed are keyed by their object and name, and
  checked against a checksum of their positions. Every sync places the same set again with the objects'
  matrices; the set is immutable, so the engine shares it between scenes and a cached cloud costs nothing to
  re-send.
- MESHES: the arrays read from each evaluated mesh (triangle corners, normals, UVs, material slots). A mesh that
  an object shows unchanged (no modifiers, no shape keys) is keyed by its datablock, shared by linked duplicates;
  an evaluated result (modifiers, shape keys, geometry nodes) by its object, name and counts, and checked
  against a checksum of its positions, so an animated deformation is read again on the frames where it moves
  (an animation that changes only UVs or normals, not positions, is not seen: a known limit).
Both drop an entry when the depsgraph reports a geometry change of that mesh or object (handler below), on undo
and on file load, and as a safety net whenever the counts or the attribute layout differ.
"""

from __future__ import annotations

import atexit
import warnings
import zlib
from dataclasses import dataclass

import numpy as np

import bpy
from bpy.app.handlers import persistent

from .. import gaussian_object as go


# ------------------------------------------------------------------------------------------------ cloud cache

class _Cache:
    """Entries keyed by what they were read from; each names the datablocks (owners) whose updates drop it."""

    def __init__(self) -> None:
        self._entries: dict[tuple, object] = {}
        self.reads = 0  # how many entries were read from Blender (tests and benchmarks watch it)

    def invalidate(self, owner_uid: int) -> None:
        for key in [k for k, e in self._entries.items() if owner_uid in e.owners]:
            del self._entries[key]

    def clear(self) -> None:
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


@dataclass
class CloudEntry:
    signature: tuple
    gaussians: object          # splatray.gaussian_set(...), or None for an empty cloud
    count: int
    warnings: list
    owners: frozenset          # session_uids of the datablocks whose updates invalidate it


class CloudCache(_Cache):
    """The engine's Gaussian set per Gaussian datablock, valid until its geometry changes."""

    @staticmethod
    def _layout(data) -> tuple:
        return (data.name_full, go.point_count(data),
                tuple(sorted((a.name, a.data_type) for a in data.attributes if a.domain == "POINT")))

    def get(self, data) -> CloudEntry:
        """The entry of an original Gaussian datablock: its Gaussians sanitized, in its object space."""
        return self._entry(("data", data.session_uid), data, self._layout(data), frozenset((data.session_uid,)))

    def get_shown(self, obj) -> CloudEntry:
        """The entry of the Gaussians that evaluated object `obj` shows: a mesh cloud's original mesh (its
        display modifier only draws it), native splats as they are, or as geometry nodes made them."""
        original = obj.original
        if go.is_gaussian_object(original) and (go.is_gaussian_mesh(original.data) or len(original.modifiers) == 0):
            return self.get(original.data)
        data = obj.data
        positions = np.empty(go.point_count(data) * 3, np.float32)
        data.attributes["position"].data.foreach_get("vector", positions)
        owners = {original.session_uid} | ({original.data.session_uid} if original.data is not None else set())
        return self._entry(("evaluated", original.session_uid, data.name), data,
                           self._layout(data) + (zlib.crc32(memoryview(positions).cast("B")),), frozenset(owners))

    def _entry(self, key: tuple, data, signature: tuple, owners: frozenset) -> CloudEntry:
        import splatray as sr

        entry = self._entries.get(key)
        if entry is not None and entry.signature == signature:
            return entry
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cloud = go.read_cloud(data).sanitized()
        self.reads += 1
        entry = CloudEntry(signature, sr.gaussian_set(cloud) if len(cloud) else None, len(cloud),
                           [str(w.message) for w in caught], owners)
        self._entries[key] = entry
        return entry

CLOUDS = CloudCache()


# ------------------------------------------------------------------------------------------------- mesh cache

@dataclass
class MeshArrays:
    """One evaluated mesh as the engine takes it: triangle corners are not shared, so split normals and UV seams
    come out right. All rows are corners (3 per triangle) except slots (one per triangle)."""
    positions: np.ndarray            # (3T,3) float32
    normals: np.ndarray              # (3T,3) float32
    uvs: np.ndarray | None           # (3T,2) float32
    slots: np.ndarray                # (T,) int32 material slot index
    triangles: np.ndarray            # (T,3) int64: arange, kept to avoid rebuilding it


def read_mesh_arrays(mesh) -> MeshArrays | None:
    """The arrays of an evaluated mesh, or None when it has no triangles."""
    mesh.calc_loop_triangles()
    count = len(mesh.loop_triangles)
    if count == 0:
        return None
    positions = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.attributes["position"].data.foreach_get("vector", positions)
    corner_vertices = np.empty(count * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", corner_vertices)
    corners = np.empty(count * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", corners)
    normals = np.empty(len(mesh.loops) * 3, np.float32)
    mesh.corner_normals.foreach_get("vector", normals)
    uvs = None
    if mesh.uv_layers.active is not None:
        uvs = np.empty(len(mesh.loops) * 2, np.float32)
        mesh.uv_layers.active.uv.foreach_get("vector", uvs)
        uvs = uvs.reshape(-1, 2)[corners]
    slots = np.empty(count, np.int32)
    mesh.loop_triangles.foreach_get("material_index", slots)
    return MeshArrays(positions.reshape(-1, 3)[corner_vertices], normals.reshape(-1, 3)[corners], uvs, slots,
                      np.arange(count * 3, dtype=np.int64).reshape(-1, 3))


@dataclass
class MeshEntry:
    signature: tuple
    arrays: MeshArrays | None
    owners: frozenset              # session_uids of the original object and mesh whose updates invalidate it
    used: int = 0                  # the sync generation that last used it


class MeshCache(_Cache):
    """MeshArrays per evaluated mesh, valid until its geometry changes (see the module's docstring).

    Evaluated meshes are new datablocks in every depsgraph (a final render builds its own), so the keys are the
    original datablocks: the mesh itself when the object shows it unchanged (no modifiers, no shape keys: then
    linked duplicates and collection instances share the entry), else the object with the result's name and
    counts, checked against a checksum of the result's positions.
    """

    KEEP_GENERATIONS = 2  # entries unused by the last syncs are dropped (animated results leave old ones behind)

    def __init__(self) -> None:
        super().__init__()
        self.generation = 0

    @staticmethod
    def _counts(mesh) -> tuple:
        uv = mesh.uv_layers.active
        return (len(mesh.vertices), len(mesh.loops), len(mesh.polygons), uv.name if uv is not None else None)

    @staticmethod
    def shows_its_own_mesh(original) -> bool:
        """Whether an (original) object's evaluated mesh is its mesh datablock as it is."""
        data = original.data
        return isinstance(data, bpy.types.Mesh) and len(original.modifiers) == 0 and data.shape_keys is None

    def key(self, obj) -> tuple[tuple, tuple, frozenset]:
        """(key, signature, owners) of the mesh that evaluated object `obj` shows."""
        mesh, original = obj.data, obj.original
        counts = self._counts(mesh)
        data = original.data
        if self.shows_its_own_mesh(original) and mesh.name == data.name:
            return ("mesh", data.session_uid), counts, frozenset((data.session_uid,))
        # An evaluated result (modifiers, shape keys, geometry-node instances): checked against its positions,
        # so that a deformation (an animated one too) is read again and an unchanged result is not.
        positions = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.attributes["position"].data.foreach_get("vector", positions)
        checksum = zlib.crc32(memoryview(positions).cast("B"))
        owners = {original.session_uid}
        if data is not None:
            owners.add(data.session_uid)
        return ("evaluated", original.session_uid, mesh.name) + counts, counts + (checksum,), frozenset(owners)

    def get(self, obj) -> MeshArrays | None:
        key, signature, owners = self.key(obj)
        entry = self._entries.get(key)
        if entry is None or entry.signature != signature:
            entry = MeshEntry(signature, read_mesh_arrays(obj.data), owners)
            self.reads += 1
            self._entries[key] = entry
        entry.used = self.generation
        return entry.arrays

    def begin_sync(self) -> None:
        self.generation += 1

    def end_sync(self) -> None:
        oldest = self.generation - self.KEEP_GENERATIONS
        for key in [k for k, e in self._entries.items() if e.used <= oldest]:
            del self._entries[key]

MESHES = MeshCache()


# ------------------------------------------------------------------------------------------------ invalidation

def invalidate_updates(depsgraph) -> None:
    """Drops the cached clouds and mesh arrays whose geometry the depsgraph reports changed."""
    for update in depsgraph.updates:
        if not update.is_updated_geometry:
            continue
        invalidate_id(update.id)


def invalidate_id(datablock) -> None:
    original = getattr(datablock, "original", datablock)
    uids = [original.session_uid]
    if isinstance(original, bpy.types.Object) and original.data is not None:
        uids.append(original.data.session_uid)
    for uid in uids:
        CLOUDS.invalidate(uid)
        MESHES.invalidate(uid)


@persistent
def _on_depsgraph_update(scene, depsgraph) -> None:
    invalidate_updates(depsgraph)


@persistent
def _on_reset(*_args) -> None:
    CLOUDS.clear()
    MESHES.clear()


_HANDLERS = (("depsgraph_update_post", _on_depsgraph_update), ("load_post", _on_reset),
             ("undo_post", _on_reset), ("redo_post", _on_reset))


def register() -> None:
    for name, handler in _HANDLERS:
        getattr(bpy.app.handlers, name).append(handler)
    # bpy.app.handlers outlive Python's teardown (the bpy module never releases them), and through these handlers'
    # globals the caches would too, with the engine's Gaussian sets in them: nanobind would report those as
    # leaked at exit. So the handlers are removed at exit, as on unregister.
    atexit.register(unregister)


def unregister() -> None:
    atexit.unregister(unregister)
    for name, handler in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if handler in handlers:
            handlers.remove(handler)
    CLOUDS.clear()
    MESHES.clear()
