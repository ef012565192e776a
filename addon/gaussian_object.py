"""How a Gaussian cloud lives in a .blend, in one of two representations, both read and written here:

- Native splats (Blender 5.3 and later): a PointCloud whose type is 'GAUSSIAN_SPLAT', as Blender's own PLY and
  SPZ importers make it, which Blender's viewport, EEVEE and Cycles draw themselves. Point attributes:
    position              FLOAT_VECTOR  the centres
    scale                 FLOAT_VECTOR  linear standard deviations along the Gaussian's axes
    rotation              QUATERNION    (w, x, y, z) of the Gaussian's axes
    radiance:base         FLOAT4        SH band 0 (RGB), then the activated opacity
    radiance:sh_0 .. _14  FLOAT_VECTOR  the higher SH coefficients 1 .. 15, RGB, in 3DGS order
  Blender's importers keep the file's axes (identity matrix); pointcloud.splatray.file_axes says so ('BLENDER'
  unless Splatray's importer converted them).
- Mesh clouds (what Splatray's importer makes on Blender 4.2 to 5.2, and what older .blend files hold): a mesh
  whose vertices are the Gaussian centres, with named attributes.

Mesh point-domain attributes (all saved in the .blend, all kept by Edit Mode, so deleting vertices deletes Gaussians):
  position          FLOAT_VECTOR  the centres (the mesh's own vertex positions)
  scale             FLOAT_VECTOR  linear standard deviations along the Gaussian's axes
  rotation          QUATERNION    unit quaternion (w, x, y, z) of the Gaussian's axes
  opacity           FLOAT         activated opacity, 0..1
  sh_0 .. sh_{K-1}  FLOAT_VECTOR  spherical-harmonic coefficient k, RGB; sh_0 is the DC term; K = (degree+1)^2
  color             FLOAT_COLOR   display only: the view-independent colour and the opacity (not read back)

Values are in the mesh's object space, in Blender's axes unless the importer was told to keep the file's axes;
`mesh.splatray.file_axes` records the convention of the file, so that export writes the file's axes back.
Reading and writing go through foreach_get / foreach_set with flat float32 arrays (1 M Gaussians: about a second).

Display: Blender draws no loose vertices outside Edit Mode, so a Gaussian object gets a geometry-nodes modifier
(DISPLAY_MODIFIER, viewport only: off for renders and in Edit Mode) that puts a small tetrahedron on each Gaussian,
sized and turned by its scale and rotation, carrying its `color`. Solid mode with Color set to Attribute then shows
the cloud in its colours (the importer sets that), and the object can be clicked and placed. The renderers never
see it: Splatray reads the mesh's own Gaussians, and the modifier is off for rendering.
"""

from __future__ import annotations

import math
import os

import numpy as np

import bpy

ATTR_SCALE = "scale"
ATTR_ROTATION = "rotation"
ATTR_OPACITY = "opacity"
ATTR_COLOR = "color"
SH_PREFIX = "sh_"
MAX_SH_COEFFICIENTS = 16

# What each Gaussian attribute must be: name -> (data type, foreach field, floats per element).
_LAYOUT = {
    ATTR_SCALE: ("FLOAT_VECTOR", "vector", 3),
    ATTR_ROTATION: ("QUATERNION", "value", 4),
    ATTR_OPACITY: ("FLOAT", "value", 1),
}
_SH_LAYOUT = ("FLOAT_VECTOR", "vector", 3)

# Foreach field and width of every point-attribute type (used to keep other attributes when subsetting).
_TYPE_FIELDS = {
    "FLOAT": ("value", 1, np.float32), "INT": ("value", 1, np.int32), "BOOLEAN": ("value", 1, bool),
    "FLOAT_VECTOR": ("vector", 3, np.float32), "FLOAT_COLOR": ("color", 4, np.float32),
    "FLOAT4": ("vector", 4, np.float32),
    "BYTE_COLOR": ("color", 4, np.float32), "QUATERNION": ("value", 4, np.float32),
    "FLOAT4X4": ("value", 16, np.float32), "FLOAT2": ("vector", 2, np.float32), "INT8": ("value", 1, np.int32),
    "INT32_2D": ("value", 2, np.int32), "INT16_2D": ("value", 2, np.int32),
}

AXES_ITEMS = (
    ("RDF", "3DGS / COLMAP (Y down, Z forward)", "The file's axes are x right, y down, z forward (3DGS, COLMAP, "
     "OpenCV): they are converted to Blender's Z up on import and back on export"),
    ("BLENDER", "Blender (Z up)", "The file is already in Blender's axes: nothing is converted"),
)


NATIVE_TYPE = "GAUSSIAN_SPLAT"
ATTR_RADIANCE_BASE = "radiance:base"
NATIVE_SH_PREFIX = "radiance:sh_"  # radiance:sh_k holds SH coefficient k + 1
_NATIVE_LAYOUT = {
    ATTR_SCALE: ("FLOAT_VECTOR", "vector", 3),
    ATTR_ROTATION: ("QUATERNION", "value", 4),
    ATTR_RADIANCE_BASE: ("FLOAT4", "vector", 4),
}
REPRESENTATION_ITEMS = (
    ("NATIVE", "Native Splats", "A point cloud of type Gaussian Splat: Blender 5.3's viewport, EEVEE and Cycles "
     "show it too"),
    ("MESH", "Mesh Cloud", "A mesh whose vertices are the Gaussians, shown by a display modifier (Blender 4.2 to "
     "5.2)"),
)


def native_splats_supported() -> bool:
    """Whether this Blender has native Gaussian splats (5.3 and later): one zip serves 4.2 to 5.3."""
    kinds = bpy.types.PointCloud.bl_rna.properties.get("type")
    return kinds is not None and NATIVE_TYPE in kinds.enum_items.keys()


def is_gaussian_mesh(mesh) -> bool:
    return isinstance(mesh, bpy.types.Mesh) and bool(getattr(mesh, "splatray", None)) and mesh.splatray.is_gaussians


def is_native_splats(data) -> bool:
    return isinstance(data, bpy.types.PointCloud) and getattr(data, "type", None) == NATIVE_TYPE


def is_gaussian_data(data) -> bool:
    return is_native_splats(data) or is_gaussian_mesh(data)


def is_gaussian_object(obj) -> bool:
    return obj is not None and obj.type in ("MESH", "POINTCLOUD") and is_gaussian_data(obj.data)


def point_count(data) -> int:
    return len(data.points) if isinstance(data, bpy.types.PointCloud) else len(data.vertices)


def file_to_blender_matrix(file_axes: str) -> np.ndarray:
    """The axis conversion applied on import for a file in `file_axes` (4x4, float64)."""
    from splatray.transform import RDF_TO_BLENDER
    return np.array(RDF_TO_BLENDER) if file_axes == "RDF" else np.eye(4)


# ---------------------------------------------------------------------------------------------------- writing

def new_gaussian_data(cloud, name: str, file_axes: str, source: str = "", native: bool | None = None):
    """A new datablock holding `cloud` (already in the axes it should have in Blender): native splats (a
    PointCloud) when `native` (None: where Blender has them), else a mesh cloud."""
    native = native_splats_supported() if native is None else native
    if native:
        if not native_splats_supported():
            raise ValueError(f"native Gaussian splats need Blender 5.3 or later (this is {bpy.app.version_string})")
        data = bpy.data.pointclouds.new(name)
        data.type = NATIVE_TYPE
    else:
        data = bpy.data.meshes.new(name)
    try:
        write_cloud(data, cloud)
        if not native:
            data.splatray.is_gaussians = True
        data.splatray.file_axes = file_axes
        data.splatray.source = source
    except BaseException:
        remove_data(data)
        raise
    return data


def remove_data(data) -> None:
    (bpy.data.pointclouds if isinstance(data, bpy.types.PointCloud) else bpy.data.meshes).remove(data)


def write_cloud(data, cloud) -> None:
    """Replaces the geometry of `data` (native splats or a mesh cloud) with the Gaussians of `cloud` (other
    attributes are dropped)."""
    if isinstance(data, bpy.types.PointCloud):
        _write_native(data, cloud)
    else:
        _write_mesh(data, cloud)


def _remove_point_attributes(data) -> None:
    for attribute in [a for a in data.attributes if a.domain == "POINT" and a.name != "position"
                      and not a.name.startswith(".")]:
        data.attributes.remove(attribute)


def _write_native(pointcloud, cloud) -> None:
    _remove_point_attributes(pointcloud)
    pointcloud.resize(len(cloud))
    pointcloud.attributes["position"].data.foreach_set("vector", _flat(cloud.means))
    _new_attribute(pointcloud, ATTR_SCALE, *_NATIVE_LAYOUT[ATTR_SCALE][:2], cloud.scales)
    _new_attribute(pointcloud, ATTR_ROTATION, *_NATIVE_LAYOUT[ATTR_ROTATION][:2], cloud.rotations)
    base = np.empty((len(cloud), 4), np.float32)
    base[:, :3] = cloud.sh[:, 0]
    base[:, 3] = cloud.opacities
    _new_attribute(pointcloud, ATTR_RADIANCE_BASE, *_NATIVE_LAYOUT[ATTR_RADIANCE_BASE][:2], base)
    for k in range(1, cloud.sh.shape[1]):
        _new_attribute(pointcloud, f"{NATIVE_SH_PREFIX}{k - 1}", *_SH_LAYOUT[:2], cloud.sh[:, k, :])
    pointcloud.update_tag()


def _write_mesh(mesh, cloud) -> None:
    n = len(cloud)
    mesh.clear_geometry()
    _remove_point_attributes(mesh)
    mesh.vertices.add(n)
    mesh.attributes["position"].data.foreach_set("vector", _flat(cloud.means))
    _new_attribute(mesh, ATTR_SCALE, *_LAYOUT[ATTR_SCALE][:2], cloud.scales)
    _new_attribute(mesh, ATTR_ROTATION, *_LAYOUT[ATTR_ROTATION][:2], cloud.rotations)
    _new_attribute(mesh, ATTR_OPACITY, *_LAYOUT[ATTR_OPACITY][:2], cloud.opacities)
    for k in range(cloud.sh.shape[1]):
        _new_attribute(mesh, f"{SH_PREFIX}{k}", *_SH_LAYOUT[:2], cloud.sh[:, k, :])
    colors = np.empty((n, 4), np.float32)
    colors[:, :3] = cloud.colors
    colors[:, 3] = cloud.opacities
    _new_attribute(mesh, ATTR_COLOR, "FLOAT_COLOR", "color", colors)
    mesh.color_attributes.active_color_name = ATTR_COLOR
    mesh.update()


def _new_attribute(mesh, name, data_type, field, values) -> None:
    attribute = mesh.attributes.new(name, data_type, "POINT")
    attribute.data.foreach_set(field, _flat(values))


def _flat(values) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float32).reshape(-1)


# ---------------------------------------------------------------------------------------------------- reading

def read_cloud(data, source: str | None = None):
    """The GaussianCloud stored in `data` (native splats or a mesh cloud), in its object space, not sanitized.

    Raises ValueError naming the datablock and the attribute when one is missing or has the wrong type.
    """
    if isinstance(data, bpy.types.PointCloud):
        return _read_native(data, source or f"point cloud '{data.name}'")
    return _read_mesh(data, source or f"mesh '{data.name}'")


def _read_native(pointcloud, label: str):
    from splatray import GaussianCloud

    n = len(pointcloud.points)
    attributes = pointcloud.attributes
    means = np.empty(n * 3, np.float32)
    attributes["position"].data.foreach_get("vector", means)
    arrays = {name: _read(attributes, label, name, *layout, n) for name, layout in _NATIVE_LAYOUT.items()}
    count = sh_coefficient_count(pointcloud)
    sh = np.empty((count, n, 3), np.float32)
    sh[0] = arrays[ATTR_RADIANCE_BASE][:, :3]
    for k in range(1, count):
        _read(attributes, label, f"{NATIVE_SH_PREFIX}{k - 1}", *_SH_LAYOUT, n, out=sh[k].reshape(-1))
    return GaussianCloud(means.reshape(n, 3), arrays[ATTR_SCALE], arrays[ATTR_ROTATION],
                         arrays[ATTR_RADIANCE_BASE][:, 3], np.ascontiguousarray(sh.transpose(1, 0, 2)), source=label)


def _read_mesh(mesh, label: str):
    from splatray import GaussianCloud

    n = len(mesh.vertices)
    attributes = mesh.attributes
    means = np.empty(n * 3, np.float32)
    attributes["position"].data.foreach_get("vector", means)
    arrays = {}
    for name, (data_type, field, width) in _LAYOUT.items():
        arrays[name] = _read(attributes, label, name, data_type, field, width, n)
    count = sh_coefficient_count(mesh)
    if count == 0:
        raise ValueError(f"{label}: attribute '{SH_PREFIX}0' (the SH colour) is missing: not a Gaussian cloud "
                         "(import splats with File > Import > Gaussian Splats)")
    sh = np.empty((count, n, 3), np.float32)
    for k in range(count):  # straight into the band's rows: no temporary per coefficient
        _read(attributes, label, f"{SH_PREFIX}{k}", *_SH_LAYOUT, n, out=sh[k].reshape(-1))
    return GaussianCloud(means.reshape(n, 3), arrays[ATTR_SCALE], arrays[ATTR_ROTATION], arrays[ATTR_OPACITY],
                         np.ascontiguousarray(sh.transpose(1, 0, 2)), source=label)


def sh_coefficient_count(data) -> int:
    """How many SH coefficients `data` holds, counting without gaps (a valid count is a square)."""
    native = isinstance(data, bpy.types.PointCloud)
    prefix, count = (NATIVE_SH_PREFIX, 1) if native else (SH_PREFIX, 0)
    attributes = data.attributes  # .get(): `name in attributes` is much slower on a large mesh
    while count < MAX_SH_COEFFICIENTS and attributes.get(f"{prefix}{count - native}") is not None:
        count += 1
    # A partial band (an attribute deleted by hand) falls back to the last complete band.
    return math.isqrt(count) ** 2


def _read(attributes, label, name, data_type, field, width, n, out=None) -> np.ndarray:
    """An attribute's values, (n, width) or (n,); `out`: a flat contiguous float32 buffer to read into."""
    attribute = attributes.get(name)
    if attribute is None:
        raise ValueError(f"{label}: Gaussian attribute '{name}' is missing")
    if attribute.data_type != data_type or attribute.domain != "POINT":
        raise ValueError(f"{label}: Gaussian attribute '{name}' is {attribute.data_type} on {attribute.domain}, "
                         f"expected {data_type} on POINT")
    values = np.empty(n * width, np.float32) if out is None else out
    attribute.data.foreach_get(field, values)
    return values.reshape((n, width) if width > 1 else (n,))


# ------------------------------------------------------------------------------------------ objects and files

def import_file(filepath: str, file_axes: str = "RDF", name: str | None = None, native: bool | None = None):
    """Loads a splat file into a new datablock (new_gaussian_data: native splats where Blender has them), in
    Blender's axes when file_axes is 'RDF'.

    Raises ValueError / OSError before anything is created when the file cannot be read.
    """
    import splatray as sr
    from splatray.transform import transform_cloud

    cloud = sr.load(filepath)
    if file_axes == "RDF":
        cloud = transform_cloud(cloud, file_to_blender_matrix(file_axes))
    return new_gaussian_data(cloud, name or _object_name(filepath), file_axes, source=os.fspath(filepath),
                             native=native)


def new_gaussian_object(data, collection):
    """A new object showing Gaussian `data`, linked into `collection` (a mesh cloud gets its display modifier)."""
    obj = bpy.data.objects.new(data.name, data)
    collection.objects.link(obj)
    if isinstance(data, bpy.types.Mesh):
        add_display_modifier(obj)
    return obj


def convert_representation(old, native: bool) -> list:
    """The Gaussian datablock `old` in the other representation (native splats <-> mesh cloud), Gaussians, file
    axes and source kept. An object cannot change its type, so each object that showed `old` is replaced by one of
    the same name, transform, parent and collections showing the new data; `old` is removed. Returns the new
    objects."""
    if is_native_splats(old) == native:
        return [o for o in bpy.data.objects if o.data == old]
    data = new_gaussian_data(read_cloud(old), old.name, old.splatray.file_axes, old.splatray.source, native=native)
    replaced = []
    for obj in [o for o in bpy.data.objects if o.data == old]:
        new = bpy.data.objects.new(obj.name, data)
        new.parent, new.matrix_parent_inverse = obj.parent, obj.matrix_parent_inverse.copy()
        new.matrix_basis = obj.matrix_basis.copy()
        for collection in obj.users_collection:
            collection.objects.link(new)
        for child in obj.children:
            child.parent = new
        if not native:
            add_display_modifier(new)
        name = obj.name
        bpy.data.objects.remove(obj)
        new.name = name
        replaced.append(new)
    remove_data(old)
    return replaced


def _object_name(filepath) -> str:
    from splatray.io.formats import stem
    return stem(filepath)


# ---------------------------------------------------------------------------------------------------- display

DISPLAY_MODIFIER = "Splatray Display"
DISPLAY_GROUP = "Splatray Display"
DISPLAY_VERSION = 1
DISPLAY_MAX_POINTS = 300_000  # the importer shows at most about this many Gaussians (the Ratio input)


def display_node_group():
    """The node group of the display modifier (one per file, made on first use)."""
    group = bpy.data.node_groups.get(DISPLAY_GROUP)
    if group is not None and group.get("splatray_display_version") == DISPLAY_VERSION:
        return group
    group = bpy.data.node_groups.new(DISPLAY_GROUP, "GeometryNodeTree")
    group["splatray_display_version"] = DISPLAY_VERSION
    interface = group.interface
    interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    size = interface.new_socket("Size", in_out="INPUT", socket_type="NodeSocketFloat")
    size.default_value, size.min_value, size.max_value = 1.0, 0.0, 100.0
    size.description = "The size of each point, in standard deviations of its Gaussian"
    ratio = interface.new_socket("Ratio", in_out="INPUT", socket_type="NodeSocketFloat")
    ratio.default_value, ratio.min_value, ratio.max_value = 1.0, 0.0, 1.0
    ratio.subtype = "FACTOR"
    ratio.description = "The fraction of the Gaussians shown (a random subset)"
    interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    source, output = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")

    def named(name, data_type):
        node = nodes.new("GeometryNodeInputNamedAttribute")
        node.data_type = data_type
        node.inputs["Name"].default_value = name
        return node.outputs["Attribute"]

    def strip(geometry):
        """Keeps only `color` (and the positions): the other attributes would be copied to every corner."""
        for name in (f"{SH_PREFIX}*", ATTR_SCALE, ATTR_ROTATION, ATTR_OPACITY):
            node = nodes.new("GeometryNodeRemoveAttribute")
            if "Pattern Mode" in node.inputs:  # Blender 5.0+: an input socket; 4.2 to 4.5: a node property
                node.inputs["Pattern Mode"].default_value = "Wildcard" if "*" in name else "Exact"
            else:
                node.pattern_mode = "WILDCARD" if "*" in name else "EXACT"
            node.inputs["Name"].default_value = name
            links.new(geometry, node.inputs["Geometry"])
            geometry = node.outputs["Geometry"]
        return geometry

    tetrahedron = nodes.new("GeometryNodeMeshCone")  # 3 sides and a point: 4 vertices, 4 faces
    tetrahedron.inputs["Vertices"].default_value = 3
    tetrahedron.inputs["Radius Top"].default_value = 0.0
    tetrahedron.inputs["Radius Bottom"].default_value = 1.0
    tetrahedron.inputs["Depth"].default_value = 1.5
    scale = nodes.new("ShaderNodeVectorMath")
    scale.operation = "SCALE"
    links.new(named(ATTR_SCALE, "FLOAT_VECTOR"), scale.inputs[0])
    links.new(source.outputs["Size"], scale.inputs["Scale"])
    chosen = nodes.new("FunctionNodeRandomValue")
    chosen.data_type = "BOOLEAN"
    links.new(source.outputs["Ratio"], chosen.inputs["Probability"])
    place = nodes.new("GeometryNodeInstanceOnPoints")
    links.new(source.outputs["Geometry"], place.inputs["Points"])
    # The boolean output: one of four typed outputs before Blender 5.3, the only one since.
    links.new(next(o for o in chosen.outputs if o.type == "BOOLEAN"), place.inputs["Selection"])
    links.new(tetrahedron.outputs["Mesh"], place.inputs["Instance"])
    links.new(named(ATTR_ROTATION, "QUATERNION"), place.inputs["Rotation"])
    links.new(scale.outputs["Vector"], place.inputs["Scale"])
    realize = nodes.new("GeometryNodeRealizeInstances")
    links.new(strip(place.outputs["Instances"]), realize.inputs["Geometry"])
    # One vertex of the cloud itself, joined first: the result keeps the mesh's active colour attribute (the
    # realized instances alone would not have one, and Solid mode would draw them white).
    index = nodes.new("GeometryNodeInputIndex")
    others = nodes.new("FunctionNodeCompare")
    others.data_type, others.operation = "INT", "NOT_EQUAL"
    links.new(index.outputs["Index"], others.inputs["A"])
    first = nodes.new("GeometryNodeDeleteGeometry")
    links.new(strip(source.outputs["Geometry"]), first.inputs["Geometry"])
    links.new(others.outputs["Result"], first.inputs["Selection"])
    join = nodes.new("GeometryNodeJoinGeometry")
    links.new(realize.outputs["Geometry"], join.inputs["Geometry"])
    links.new(first.outputs["Geometry"], join.inputs["Geometry"])  # the later link comes first
    links.new(join.outputs["Geometry"], output.inputs["Geometry"])
    return group


def add_display_modifier(obj, ratio: float | None = None):
    """Adds (or refreshes) the display modifier of a Gaussian object; ratio None: at most DISPLAY_MAX_POINTS."""
    modifier = obj.modifiers.get(DISPLAY_MODIFIER)
    if modifier is None or modifier.type != "NODES":
        modifier = obj.modifiers.new(DISPLAY_MODIFIER, "NODES")
    modifier.node_group = display_node_group()
    modifier.show_render = False
    modifier.show_in_editmode = False
    n = point_count(obj.data)
    if ratio is None:
        ratio = min(1.0, DISPLAY_MAX_POINTS / max(n, 1))
    set_display_input(modifier, "Ratio", float(ratio))
    return modifier


def display_inputs(modifier) -> list[tuple[str, object, str]]:
    """(name, owner, property) of the display modifier's float inputs, for UILayout.prop(owner, property): the
    value of a struct per input under modifier.properties.inputs since Blender 5.3, ID properties before."""
    typed = getattr(getattr(modifier, "properties", None), "inputs", None)
    return [(item.name, getattr(typed, item.identifier), "value") if typed is not None
            else (item.name, modifier, f'["{item.identifier}"]')
            for item in modifier.node_group.interface.items_tree
            if getattr(item, "in_out", None) == "INPUT" and item.socket_type == "NodeSocketFloat"]


def set_display_input(modifier, name: str, value) -> None:
    for input_name, owner, prop in display_inputs(modifier):
        if input_name == name:
            if owner is modifier:
                modifier[prop[2:-2]] = value  # the ID property '["Socket_N"]'
            else:
                setattr(owner, prop, value)
            return
    raise KeyError(f"display modifier: no input '{name}'")


def world_matrix(obj) -> np.ndarray:
    return np.array(obj.matrix_world, dtype=np.float64)


def export_cloud(objects, file_axes: str | None = None):
    """One GaussianCloud of `objects` with their object transforms baked in, in the file axes.

    file_axes: None takes the convention the first object was imported with. An object whose total transform
    (file axes <- world <- object) is the identity is copied bit for bit.
    """
    from splatray import GaussianCloud
    from splatray.transform import transform_cloud

    if not objects:
        raise ValueError("export: no Gaussian object to export")
    axes = file_axes or objects[0].data.splatray.file_axes
    to_file = np.linalg.inv(file_to_blender_matrix(axes))
    parts = []
    for obj in objects:
        cloud = read_cloud(obj.data, f"object '{obj.name}'").sanitized()
        matrix = to_file @ world_matrix(obj)
        if not np.allclose(matrix, np.eye(4), rtol=0, atol=1e-12):
            cloud = transform_cloud(cloud, matrix)
        parts.append(cloud)
    if len(parts) == 1:
        return parts[0]
    degree = max(p.sh_degree for p in parts)
    parts = [p.with_sh_degree(degree) for p in parts]
    return GaussianCloud(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                           ("means", "scales", "rotations", "opacities", "sh")), source=objects[0].name)


def bake_transform(obj) -> None:
    """Bakes the object's transform into its Gaussians (SH rotated) and resets it to the identity."""
    from splatray.transform import transform_cloud
    cloud = read_cloud(obj.data, f"object '{obj.name}'").sanitized()
    cloud = transform_cloud(cloud, np.array(obj.matrix_basis, dtype=np.float64))
    write_cloud(obj.data, cloud)
    obj.matrix_basis.identity()


def keep_points(data, keep: np.ndarray) -> int:
    """Keeps the points of `data` (native splats or a mesh cloud) where `keep` is True, with every point
    attribute; returns how many were removed."""
    keep = np.asarray(keep, dtype=bool)
    removed = int((~keep).sum())
    if removed == 0:
        return 0
    saved = []
    for attribute in data.attributes:
        if attribute.domain != "POINT" or attribute.name.startswith(".") or attribute.data_type not in _TYPE_FIELDS:
            continue
        field, width, dtype = _TYPE_FIELDS[attribute.data_type]
        values = np.empty(point_count(data) * width, dtype)
        attribute.data.foreach_get(field, values)
        saved.append((attribute.name, attribute.data_type, field, values.reshape(-1, width)[keep].reshape(-1)))
    if isinstance(data, bpy.types.PointCloud):
        data.resize(int(keep.sum()))  # keeps the attributes, truncated: the kept values are written over them
        for name, _data_type, field, values in saved:
            data.attributes[name].data.foreach_set(field, values)
        data.update_tag()
        return removed
    active_color = data.color_attributes.active_color_name
    data.clear_geometry()
    _remove_point_attributes(data)
    data.vertices.add(int(keep.sum()))
    for name, data_type, field, values in saved:
        attribute = data.attributes.get(name) if name == "position" else data.attributes.new(name, data_type, "POINT")
        attribute.data.foreach_set(field, values)
    if active_color and active_color in data.color_attributes:
        data.color_attributes.active_color_name = active_color
    data.update()
    return removed
