"""Depsgraph -> splatray.Scene: one function per kind of Blender data, and the caches that make re-syncs cheap.

Translated: Gaussian objects (any number of instances: linked duplicates, collection instances and geometry-node
instances of one mesh share one cloud, which the engine stores once), meshes (evaluated, with corner normals, UVs
and materials: the Principled BSDF, other shaders approximated), point / spot / sun / area lights, the camera and
the world (its colour or environment image lights the scene and, unless the film is transparent, is what camera
rays that escape see). Each kind of Blender data has its own function.

Two caches survive between syncs, so that moving, rotating or duplicating objects re-reads and rebuilds nothing:
- CLOUDS: the engine's Gaussian set (GaussianSet, built once: sanitized, in Morton order) per Gaussian mesh,
  keyed by the original mesh datablock (its session_uid). Every sync places the same set again with the objects'
  matrices; the engine shares it between scenes (it is immutable), so a cached cloud costs nothing to re-send.
- MESHES: the arrays read from each evaluated mesh (triangle corners, normals, UVs, material slots). A mesh that
  an object shows unchanged (no modifiers, no shape keys) is keyed by its datablock, shared by linked duplicates;
  an evaluated result (modifiers, shape keys, geometry nodes) by its object, name and counts, and checked
  against a checksum of its positions, so an animated deformation is read again on the frames where it moves
  (an animation that changes only UVs or normals, not positions, is not seen: a known limit).
Both drop an entry when the depsgraph reports a geometry change of that mesh or object (handler below), on undo
and on file load, and as a safety net whenever the counts or the attribute layout differ.
"""

from __future__ import annotations

import math
import time
import warnings
import zlib
from dataclasses import dataclass, field

import numpy as np

import bpy
from bpy.app.handlers import persistent

from . import gaussian_object as go


# ------------------------------------------------------------------------------------------------ cloud cache

@dataclass
class CloudEntry:
    signature: tuple
    gaussians: object          # splatray._core.GaussianSet (immutable, shared by every scene that places it)
    count: int
    warnings: list


class CloudCache:
    """The engine's Gaussian set per mesh datablock, valid until that mesh's geometry changes."""

    def __init__(self) -> None:
        self._entries: dict[int, CloudEntry] = {}
        self.reads = 0  # how many clouds were read from Blender (tests and benchmarks watch it)

    @staticmethod
    def _signature(mesh) -> tuple:
        return (mesh.name_full, len(mesh.vertices),
                tuple(sorted((a.name, a.data_type) for a in mesh.attributes if a.domain == "POINT")))

    def get(self, mesh) -> CloudEntry:
        """The entry of the original mesh `mesh`: its Gaussians sanitized, in its object space."""
        from splatray import _core

        key = mesh.session_uid
        signature = self._signature(mesh)
        entry = self._entries.get(key)
        if entry is not None and entry.signature == signature:
            return entry
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cloud = go.read_cloud(mesh).sanitized()
        gaussians = None
        if len(cloud):
            # What splatray.Scene.add_cloud builds; built here once so that every sync can place it again.
            gaussians = _core.GaussianSet(cloud.means, cloud.scales, cloud.rotations, cloud.opacities, cloud.sh)
        self.reads += 1
        entry = CloudEntry(signature, gaussians, len(cloud), [str(w.message) for w in caught])
        self._entries[key] = entry
        return entry

    def invalidate(self, mesh) -> None:
        self._entries.pop(mesh.session_uid, None)

    def clear(self) -> None:
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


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


class MeshCache:
    """MeshArrays per evaluated mesh, valid until its geometry changes (see the module's docstring).

    Evaluated meshes are new datablocks in every depsgraph (a final render builds its own), so the keys are the
    original datablocks: the mesh itself when the object shows it unchanged (no modifiers, no shape keys: then
    linked duplicates and collection instances share the entry), else the object with the result's name and
    counts, checked against a checksum of the result's positions.
    """

    KEEP_GENERATIONS = 2  # entries unused by the last syncs are dropped (animated results leave old ones behind)

    def __init__(self) -> None:
        self._entries: dict[tuple, MeshEntry] = {}
        self.generation = 0
        self.reads = 0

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

    def invalidate(self, owner_uid: int) -> None:
        for key in [k for k, e in self._entries.items() if owner_uid in e.owners]:
            del self._entries[key]

    def clear(self) -> None:
        self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


MESHES = MeshCache()


def invalidate_updates(depsgraph) -> None:
    """Drops the cached clouds and mesh arrays whose geometry the depsgraph reports changed."""
    for update in depsgraph.updates:
        if not update.is_updated_geometry:
            continue
        invalidate_id(update.id)


def invalidate_id(datablock) -> None:
    original = getattr(datablock, "original", datablock)
    if isinstance(original, bpy.types.Object):
        MESHES.invalidate(original.session_uid)
        data = original.data
        if isinstance(data, bpy.types.Mesh):
            CLOUDS.invalidate(data)
            MESHES.invalidate(data.session_uid)
    elif isinstance(original, bpy.types.Mesh):
        CLOUDS.invalidate(original)
        MESHES.invalidate(original.session_uid)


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


def unregister() -> None:
    for name, handler in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if handler in handlers:
            handlers.remove(handler)
    CLOUDS.clear()
    MESHES.clear()


# ------------------------------------------------------------------------------------------------------ sync

@dataclass
class SyncResult:
    scene: object                       # splatray.Scene
    warnings: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)


class SyncCancelled(Exception):
    """test_break() asked to stop while syncing."""


class SceneSync:
    """Builds a splatray.Scene from an evaluated depsgraph.

    test_break: optional callable, polled between objects (a long sync can be cancelled).
    """

    def __init__(self, cache: CloudCache = CLOUDS, test_break=None, meshes: MeshCache = MESHES) -> None:
        self.cache = cache
        self.meshes = meshes
        self.test_break = test_break or (lambda: False)
        self.warnings: list[str] = []
        self._warned: set[str] = set()
        self._materials: dict = {}
        self._cloud_prototypes: dict[int, int] = {}  # id(GaussianSet) -> the scene's prototype
        self._keep_alive: list = []  # the sets whose ids key _cloud_prototypes

    def warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            self.warnings.append(message)

    def sync(self, depsgraph) -> SyncResult:
        import splatray as sr

        start = time.perf_counter()
        scene = sr.Scene()
        # Ids into this scene: a SceneSync that syncs again starts them afresh.
        self._materials, self._cloud_prototypes, self._keep_alive = {}, {}, []
        counts = {"gaussian_objects": 0, "meshes": 0, "lights": 0}
        self.meshes.begin_sync()
        for index, instance in enumerate(depsgraph.object_instances):
            if index % 64 == 0 and self.test_break():
                raise SyncCancelled("cancelled while syncing the scene")
            obj = instance.object
            original = obj.original
            if go.is_gaussian_object(original):
                counts["gaussian_objects"] += self.sync_gaussians(scene, instance, original)
            elif obj.type == "MESH":
                counts["meshes"] += self.sync_mesh(scene, instance)
            elif obj.type == "LIGHT":
                counts["lights"] += self.sync_light(scene, instance)
        self.meshes.end_sync()
        self.sync_world(scene, depsgraph.scene)
        stats = dict(counts, gaussians=scene.gaussian_count, seconds=time.perf_counter() - start)
        return SyncResult(scene, self.warnings, stats)

    # One function per kind of Blender data -------------------------------------------------------------

    def sync_gaussians(self, scene, instance, original) -> int:
        """Places the cloud of a Gaussian object (the original mesh: Gaussian data is not evaluated)."""
        if not _visible_to_camera(instance):
            return 0
        entry = self.cache.get(original.data)
        for message in entry.warnings:
            self.warn_once(f"{original.name}: {message}")
        if entry.gaussians is None:
            return 0
        entry.gaussians.display_referred = original.data.splatray.color_space == "srgb"
        prototype = self._cloud_prototypes.get(id(entry.gaussians))
        if prototype is None:
            # The cached engine set is added as it is (splatray.Scene.add_cloud would rebuild it from arrays).
            prototype = scene._native.add_cloud(entry.gaussians)
            self._cloud_prototypes[id(entry.gaussians)] = prototype
            self._keep_alive.append(entry.gaussians)
        scene._place("cloud", prototype, _matrix(instance.matrix_world), original.name)
        return 1

    def sync_mesh(self, scene, instance) -> int:
        """A visible mesh, evaluated (modifiers applied), as triangles with corner normals, UVs and materials;
        its arrays come from the mesh cache (read again only when its geometry changed)."""
        if not hasattr(scene, "add_mesh"):
            self.warn_once("meshes are not rendered by this version of the engine: only Gaussian objects")
            return 0
        if not _visible_to_camera(instance):
            return 0
        obj = instance.object
        arrays = self.meshes.get(obj)
        if arrays is None:
            return 0
        materials = [self.material_id(scene, slot.material) for slot in obj.material_slots] or \
            [self.material_id(scene, None)]
        material_ids = np.asarray(materials, np.int64)[np.clip(arrays.slots, 0, len(materials) - 1)]
        scene.add_mesh(arrays.positions, arrays.triangles, normals=arrays.normals, uvs=arrays.uvs,
                       material_ids=material_ids, matrix=_matrix(instance.matrix_world), name=obj.name)
        return 1

    def material_id(self, scene, material) -> int:
        """The engine's id of a Blender material, added once per render."""
        key = material.name_full if material is not None else None
        if key not in self._materials:
            converted, warning = principled_material(material)
            if warning:
                self.warn_once(warning)
            self._materials[key] = scene.add_material(converted)
        return self._materials[key]

    def sync_light(self, scene, instance) -> int:
        """Point, spot, sun and area lights in Blender's units (watts; the sun in W/m^2)."""
        if not hasattr(scene, "add_light"):
            self.warn_once("lights are not used by this version of the engine")
            return 0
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
        scene.add_light(converted)
        return 1

    def sync_world(self, scene, blender_scene) -> None:
        """The world (its Background node: a colour times strength, or an environment image): it lights the
        scene and, unless the film is transparent, camera rays that escape see it (the engine's
        transparent_background, set by the render settings)."""
        color, hdri, strength = world_settings(blender_scene.world)
        if hasattr(scene, "world"):
            import splatray as sr
            scene.world = sr.World(color=color, hdri=hdri, strength=strength)


_PRINCIPLED_INPUTS = {  # engine field -> Principled BSDF input (Blender 4.0+ names)
    "base_color": "Base Color", "metallic": "Metallic", "roughness": "Roughness", "ior": "IOR",
    "specular": "Specular IOR Level", "transmission": "Transmission Weight", "alpha": "Alpha",
}
_SURFACE_FIELDS = ("metallic", "roughness", "ior", "specular", "transmission")
_BLACK = (0.0, 0.0, 0.0)

# How shaders other than the Principled BSDF become one (docs/blender.md, Materials): node type ->
# (engine fields from the node's inputs, fixed values, what the warning says; None when it is exact).
_SHADER_RULES = {
    "EMISSION": ({}, dict(base_color=_BLACK, specular=0.0), None),
    "BSDF_DIFFUSE": ({"base_color": "Color"}, dict(roughness=1.0, specular=0.0),
                     "Diffuse BSDF as a Principled BSDF without specular"),
    "BSDF_GLOSSY": ({"base_color": "Color", "roughness": "Roughness"}, dict(metallic=1.0),
                    "Glossy BSDF as a metallic Principled BSDF"),
    "BSDF_METALLIC": ({"base_color": "Base Color", "roughness": "Roughness"}, dict(metallic=1.0),
                      "Metallic BSDF as a metallic Principled BSDF (edge tint ignored)"),
    "BSDF_GLASS": ({"base_color": "Color", "roughness": "Roughness", "ior": "IOR"}, dict(transmission=1.0),
                   "Glass BSDF as a Principled BSDF with full transmission"),
    "BSDF_REFRACTION": ({"base_color": "Color", "roughness": "Roughness", "ior": "IOR"},
                        dict(transmission=1.0, specular=0.0),
                        "Refraction BSDF as a Principled BSDF with full transmission and no specular"),
    "BSDF_TRANSLUCENT": ({"base_color": "Color"}, dict(roughness=1.0, specular=0.0),
                         "Translucent BSDF as a diffuse surface"),
    "SUBSURFACE_SCATTERING": ({"base_color": "Color"}, dict(roughness=1.0),
                              "Subsurface Scattering as a diffuse surface"),
    "BSDF_SHEEN": ({"base_color": "Color"}, dict(roughness=1.0, specular=0.0), "Sheen BSDF as a diffuse surface"),
    "BSDF_TOON": ({"base_color": "Color"}, dict(roughness=1.0, specular=0.0), "Toon BSDF as a diffuse surface"),
}


def _closure(**values) -> dict:
    """One shader as the engine's fields: the opaque surface's parameters, its alpha (coverage) and emission."""
    closure = dict(base_color=(0.8, 0.8, 0.8), metallic=0.0, roughness=0.5, ior=1.5, specular=0.5,
                   transmission=0.0, emission=_BLACK, alpha=1.0, base_color_texture=None)
    closure.update(values)
    return closure


class _ShaderReader:
    """Reads a material's shader tree into one closure, collecting what it had to approximate."""

    def __init__(self) -> None:
        self.notes: list[str] = []

    def note(self, message: str) -> None:
        if message not in self.notes:
            self.notes.append(message)

    def read(self, socket, depth: int = 0):
        """The closure linked into a shader socket (None when nothing is)."""
        node = _linked_node(socket)
        if node is None:
            return None
        if depth > 32:
            self.note("shader tree too deep")
            return None
        kind = node.type
        if kind == "BSDF_PRINCIPLED":
            return self.principled(node)
        if kind in _SHADER_RULES:
            return self.simple(node, *_SHADER_RULES[kind])
        if kind == "BSDF_TRANSPARENT":
            color = np.asarray(node.inputs["Color"].default_value[:3], np.float64)
            if np.ptp(color) > 1e-6:
                self.note("Transparent BSDF with a tint as a grey transparency")
            return _closure(alpha=float(1 - np.clip(color.mean(), 0, 1)))
        if kind == "HOLDOUT":
            self.note("Holdout as a fully transparent surface")
            return _closure(alpha=0.0)
        if kind in ("MIX_SHADER", "ADD_SHADER"):
            shaders = [s for s in node.inputs if s.type == "SHADER"]
            first, second = (self.read(s, depth + 1) for s in shaders[:2])
            if kind == "ADD_SHADER":
                self.note("Add Shader as its shaders' emission summed and their surfaces averaged")
                return _blend(first, second, 0.5, add=True)
            factor_socket = node.inputs[0]
            factor = float(np.clip(factor_socket.default_value, 0, 1))
            if factor_socket.is_linked:
                self.note(f"Mix Shader factor linked to {_linked_node(factor_socket).bl_label} (0.5 used)")
                factor = 0.5
            if 0 < factor < 1 and first is not None and second is not None:
                self.note("Mix Shader as its shaders' parameters blended by the factor")
            return _blend(first, second, factor)
        self.note(f"{node.bl_label} is not supported (the viewport colour used)")
        return "fallback"

    def principled(self, node) -> dict:
        values = {}
        for field_name, input_name in _PRINCIPLED_INPUTS.items():
            socket = node.inputs.get(input_name)
            if socket is None:
                continue
            self.value(values, field_name, socket)
        strength = node.inputs.get("Emission Strength")
        emission = node.inputs.get("Emission Color")
        if emission is not None and strength is not None:
            values["emission"] = tuple(float(c) * float(strength.default_value) for c in emission.default_value[:3])
            if emission.is_linked or strength.is_linked:
                self.note(f"emission linked to {_linked_node(emission if emission.is_linked else strength).bl_label}"
                          " (its value used)")
        return _closure(**values)

    def simple(self, node, inputs: dict, fixed: dict, approximation: str | None) -> dict:
        values = dict(fixed)
        for field_name, input_name in inputs.items():
            self.value(values, field_name, node.inputs[input_name])
        if node.type == "EMISSION":
            strength = float(node.inputs["Strength"].default_value)
            values["emission"] = tuple(float(c) * strength for c in node.inputs["Color"].default_value[:3])
            for socket in (node.inputs["Color"], node.inputs["Strength"]):
                if socket.is_linked:
                    self.note(f"Emission {socket.name} linked to {_linked_node(socket).bl_label} (its value used)")
        if approximation:
            self.note(approximation)
        return _closure(**values)

    def value(self, values: dict, field_name: str, socket) -> None:
        """An input's value; an Image Texture on a colour becomes the base colour texture."""
        value = socket.default_value
        values[field_name] = tuple(float(c) for c in value[:3]) if field_name == "base_color" else float(value)
        if not socket.is_linked:
            return
        source = _linked_node(socket)
        if field_name == "base_color" and source is not None and source.type == "TEX_IMAGE" \
                and source.image is not None:
            path = _image_file(source.image)
            if path is None:
                self.note(f"image '{source.image.name}' (packed or generated) not supported")
            else:
                values["base_color_texture"] = path
        else:
            self.note(f"{socket.name} linked to {source.bl_label if source else 'a node'} (its value used)")


def _linked_node(socket):
    """The node linked into `socket`, through reroutes (None if nothing is)."""
    seen = 0
    while socket.is_linked and seen < 64:
        node = socket.links[0].from_node
        if node.type != "REROUTE":
            return node
        socket, seen = node.inputs[0], seen + 1
    return None


def _blend(first, second, factor: float, add: bool = False):
    """Mix (or Add) of two closures: emission mixed (summed), alpha mixed (summed, at most 1), and the surface's
    parameters averaged with the weight of each side's coverage. A missing side is black and transparent in
    Blender (a shader socket left empty renders nothing): here it is no surface."""
    if "fallback" in (first, second):
        return "fallback"
    empty = _closure(alpha=0.0)
    a, b = first or empty, second or empty
    wa, wb = (1.0, 1.0) if add else (1 - factor, factor)
    emission = tuple(wa * x + wb * y for x, y in zip(a["emission"], b["emission"]))
    alpha = min(1.0, wa * a["alpha"] + wb * b["alpha"])
    sa, sb = wa * a["alpha"], wb * b["alpha"]
    if sa + sb <= 0:
        return _closure(alpha=alpha, emission=emission)
    ta, tb = sa / (sa + sb), sb / (sa + sb)
    out = _closure(alpha=alpha, emission=emission)
    out["base_color"] = tuple(ta * x + tb * y for x, y in zip(a["base_color"], b["base_color"]))
    for name in _SURFACE_FIELDS:
        out[name] = ta * a[name] + tb * b[name]
    textured = [(t, c) for t, c in ((ta, a), (tb, b)) if c["base_color_texture"] is not None]
    if textured:
        out["base_color_texture"] = max(textured, key=lambda item: item[0])[1]["base_color_texture"]
    return out


def principled_material(material):
    """(splatray.Material, warning or None) of a Blender material.

    Read: the shader linked to the active Material Output. The Principled BSDF is read with its input values, an
    Image Texture on Base Color, and emission colour times strength; the Emission shader exactly; other BSDFs,
    Mix and Add Shader as the approximations of docs/blender.md (Materials), with one warning per material that
    lists them. What cannot be approximated (a node group, a volume, a material without nodes linked) falls back
    to the material's viewport colour, metallic and roughness. Never raises for a valid material.
    """
    import splatray as sr

    if material is None:
        return sr.Material(), None
    fallback = sr.Material(base_color=tuple(material.diffuse_color[:3]), metallic=material.metallic,
                           roughness=material.roughness)
    tree = material.node_tree if _uses_nodes(material) else None
    output = None if tree is None else next((n for n in tree.nodes if n.type == "OUTPUT_MATERIAL"
                                             and n.is_active_output), None)
    if output is None or not output.inputs["Surface"].is_linked:
        return fallback, None
    reader = _ShaderReader()
    try:
        closure = reader.read(output.inputs["Surface"])
    except (AttributeError, KeyError, TypeError, ValueError) as error:  # an unexpected node layout
        reader.note(f"could not read the shader tree ({error}); the viewport colour used")
        closure = "fallback"
    warning = f"material '{material.name}': " + "; ".join(reader.notes) if reader.notes else None
    if closure == "fallback":
        return fallback, warning
    if closure is None:
        return sr.Material(base_color=_BLACK, specular=0.0, alpha=0.0), warning
    values = dict(closure)
    for name in ("metallic", "roughness", "specular", "transmission", "alpha"):
        values[name] = min(max(float(values[name]), 0.0), 1.0)
    values["ior"] = max(float(values["ior"]), 1.0)
    values["base_color"] = tuple(max(float(c), 0.0) for c in values["base_color"])
    values["emission"] = tuple(max(float(c), 0.0) for c in values["emission"])
    return sr.Material(**values), warning


def _uses_nodes(datablock) -> bool:
    """Blender 5 always uses a material's or world's nodes (use_nodes is deprecated); 4.x has the switch."""
    return bpy.app.version >= (5, 0, 0) or bool(getattr(datablock, "use_nodes", True))


def _image_file(image):
    import os
    if image.packed_file is not None or image.source != "FILE":
        return None
    path = bpy.path.abspath(image.filepath, library=image.library)
    return path if os.path.isfile(path) else None


def _visible_to_camera(instance) -> bool:
    obj = instance.object
    return bool(getattr(obj, "visible_camera", True))


def _matrix(matrix) -> np.ndarray:
    return np.array(matrix, dtype=np.float32)


def world_settings(world) -> tuple[tuple[float, float, float], str | None, float]:
    """(colour, environment image path or None, strength) of a world.

    Read from the Background node linked to the active World Output: its colour times strength, or an
    Environment Texture file on its colour (then the colour is the image's mean, as a flat stand-in). Without
    nodes (or with other nodes), world.color.
    """
    if world is None:
        return (0.0, 0.0, 0.0), None, 1.0
    tree = world.node_tree if _uses_nodes(world) else None
    if tree is not None:
        for node in tree.nodes:
            if node.type == "OUTPUT_WORLD" and node.is_active_output and node.inputs["Surface"].is_linked:
                source = node.inputs["Surface"].links[0].from_node
                if source.type != "BACKGROUND" or source.inputs["Strength"].is_linked:
                    break
                strength = float(source.inputs["Strength"].default_value)
                color = source.inputs["Color"]
                if not color.is_linked:
                    return tuple(float(c) * strength for c in color.default_value[:3]), None, 1.0
                texture = color.links[0].from_node
                if texture.type == "TEX_ENVIRONMENT" and texture.image is not None:
                    path = _image_file(texture.image)
                    if path is not None:
                        mean = _image_mean(texture.image)
                        return tuple(c * strength for c in mean), path, strength
                break
    return tuple(float(c) for c in world.color[:3]), None, 1.0


def world_color(world) -> tuple[float, float, float]:
    return world_settings(world)[0]


def _image_mean(image) -> tuple[float, float, float]:
    pixels = np.empty(len(image.pixels), np.float32)
    image.pixels.foreach_get(pixels)
    channels = max(image.channels, 1)
    mean = pixels.reshape(-1, channels).mean(0)
    return tuple(float(mean[min(i, channels - 1)]) for i in range(3))


@dataclass(frozen=True)
class FrameWindow:
    """The pixels of the full frame that are rendered: all of it, or the render border (Blender's rounding)."""
    full_width: int
    full_height: int
    x0: int
    y0: int  # from the bottom, as in Blender
    width: int
    height: int


def frame_window(render) -> FrameWindow:
    full_w = max(1, int(render.resolution_x * render.resolution_percentage / 100))
    full_h = max(1, int(render.resolution_y * render.resolution_percentage / 100))
    if not render.use_border:
        return FrameWindow(full_w, full_h, 0, 0, full_w, full_h)
    x0, x1 = int(render.border_min_x * full_w), int(render.border_max_x * full_w)
    y0, y1 = int(render.border_min_y * full_h), int(render.border_max_y * full_h)
    if x1 - x0 < 1 or y1 - y0 < 1:
        return FrameWindow(full_w, full_h, 0, 0, full_w, full_h)
    return FrameWindow(full_w, full_h, x0, y0, x1 - x0, y1 - y0)


def sync_camera(camera_object, render, window: FrameWindow, warn=None):
    """The splatray.Camera that renders `window` of the frame seen by Blender's camera object.

    Follows Blender's view plane (BKE_camera_params_compute_viewplane): sensor fit, lens shift in units of the
    fitted dimension, orthographic scale, clip range, and depth of field (aperture radius = lens / (2 f-stop)).
    """
    import splatray as sr

    if camera_object is None:
        raise ValueError("the scene has no camera")
    data = camera_object.data
    if data.type == "PANO":
        raise ValueError(f"camera '{camera_object.name}': panoramic cameras are not supported")
    if warn and render.pixel_aspect_x != render.pixel_aspect_y:
        warn("non-square pixel aspect is ignored")
    w, h = window.full_width, window.full_height
    fit = data.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if w >= h else "VERTICAL"
        sensor = data.sensor_width
    else:
        sensor = data.sensor_width if fit == "HORIZONTAL" else data.sensor_height
    # Half extents of the full frame at distance 1 (perspective) or in metres (orthographic).
    size = data.ortho_scale if data.type == "ORTHO" else sensor / data.lens
    if fit == "HORIZONTAL":
        half_x = size / 2
        half_y = half_x * h / w
        fitted = 2 * half_x
    else:
        half_y = size / 2
        half_x = half_y * w / h
        fitted = 2 * half_y
    centre_x, centre_y = data.shift_x * fitted, data.shift_y * fitted
    # The window's extent and centre inside the full frame (y from the bottom).
    sub_half_x, sub_half_y = half_x * window.width / w, half_y * window.height / h
    centre_x += -half_x + 2 * half_x * (window.x0 + window.width / 2) / w
    centre_y += -half_y + 2 * half_y * (window.y0 + window.height / 2) / h
    larger = 2 * max(sub_half_x, sub_half_y)
    options = dict(shift_x=centre_x / larger, shift_y=centre_y / larger,
                   clip_start=float(data.clip_start), clip_end=float(data.clip_end))
    if data.dof.use_dof and data.dof.aperture_fstop > 0:
        options["aperture_radius"] = (data.lens / 1000) / (2 * data.dof.aperture_fstop)
        options["focus_distance"] = max(_focus_distance(camera_object), 1e-6)
    matrix = _camera_matrix(camera_object)
    if data.type == "ORTHO":
        return sr.Camera(matrix, window.width, window.height, projection="orthographic",
                         ortho_width=2 * sub_half_x, **options)
    return sr.Camera(matrix, window.width, window.height, fov_x_deg=math.degrees(2 * math.atan(sub_half_x)),
                     **options)


def _camera_matrix(camera_object) -> np.ndarray:
    """Camera-to-world without scale (Blender's cameras ignore the object's scale)."""
    m = np.array(camera_object.matrix_world, dtype=np.float64)
    m[:3, :3] /= np.linalg.norm(m[:3, :3], axis=0, keepdims=True)
    return m


def _focus_distance(camera_object) -> float:
    dof = camera_object.data.dof
    if dof.focus_object is None:
        return float(dof.focus_distance)
    m = np.array(camera_object.matrix_world, dtype=np.float64)
    target = np.array(dof.focus_object.matrix_world.translation, dtype=np.float64)
    axis = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    return float(abs(np.dot(target - m[:3, 3], axis)))
