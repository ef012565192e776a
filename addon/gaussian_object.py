"""How a Gaussian cloud lives in a .blend: a mesh whose vertices are the Gaussian centres, with named attributes.

Point-domain attributes (all saved in the .blend, all kept by Edit Mode, so deleting vertices deletes Gaussians):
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
    "BYTE_COLOR": ("color", 4, np.float32), "QUATERNION": ("value", 4, np.float32),
    "FLOAT4X4": ("value", 16, np.float32), "FLOAT2": ("vector", 2, np.float32), "INT8": ("value", 1, np.int32),
    "INT32_2D": ("value", 2, np.int32), "INT16_2D": ("value", 2, np.int32),
}

AXES_ITEMS = (
    ("RDF", "3DGS / COLMAP (Y down, Z forward)", "The file's axes are x right, y down, z forward (3DGS, COLMAP, "
     "OpenCV): they are converted to Blender's Z up on import and back on export"),
    ("BLENDER", "Blender (Z up)", "The file is already in Blender's axes: nothing is converted"),
)


def is_gaussian_mesh(mesh) -> bool:
    return isinstance(mesh, bpy.types.Mesh) and bool(getattr(mesh, "splatray", None)) and mesh.splatray.is_gaussians


def is_gaussian_object(obj) -> bool:
    return obj is not None and obj.type == "MESH" and is_gaussian_mesh(obj.data)


def file_to_blender_matrix(file_axes: str) -> np.ndarray:
    """The axis conversion applied on import for a file in `file_axes` (4x4, float64)."""
    from splatray.transform import RDF_TO_BLENDER
    return np.array(RDF_TO_BLENDER) if file_axes == "RDF" else np.eye(4)


# ---------------------------------------------------------------------------------------------------- writing

def new_gaussian_mesh(cloud, name: str, file_axes: str, source: str = "") -> "bpy.types.Mesh":
    """A new mesh datablock holding `cloud` (already in the axes it should have in Blender)."""
    mesh = bpy.data.meshes.new(name)
    try:
        write_cloud(mesh, cloud)
        mesh.splatray.is_gaussians = True
        mesh.splatray.file_axes = file_axes
        mesh.splatray.source = source
    except BaseException:
        bpy.data.meshes.remove(mesh)
        raise
    return mesh


def write_cloud(mesh, cloud) -> None:
    """Replaces the mesh's geometry with the Gaussians of `cloud` (other attributes are dropped)."""
    n = len(cloud)
    mesh.clear_geometry()
    for attribute in [a for a in mesh.attributes if a.domain == "POINT" and a.name != "position"
                      and not a.name.startswith(".")]:
        mesh.attributes.remove(attribute)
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

def read_cloud(mesh, source: str | None = None):
    """The GaussianCloud stored in `mesh`, in its object space, not sanitized.

    Raises ValueError naming the mesh and the attribute when one is missing or has the wrong type.
    """
    from splatray import GaussianCloud

    label = source or f"mesh '{mesh.name}'"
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


def sh_coefficient_count(mesh) -> int:
    """How many sh_k attributes the mesh has, counting from sh_0 without gaps (a valid count is a square)."""
    count = 0
    attributes = mesh.attributes  # .get(): `name in attributes` is much slower on a large mesh
    while count < MAX_SH_COEFFICIENTS and attributes.get(f"{SH_PREFIX}{count}") is not None:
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

def import_file(filepath: str, file_axes: str = "RDF", name: str | None = None):
    """Loads a splat file into a new mesh (converted to Blender's axes when file_axes is 'RDF').

    Raises ValueError / OSError before anything is created when the file cannot be read.
    """
    import splatray as sr

    cloud = sr.load(filepath)
    if file_axes == "RDF":
        cloud = transform(cloud, file_to_blender_matrix(file_axes))
    return new_gaussian_mesh(cloud, name or _object_name(filepath), file_axes, source=os.fspath(filepath))


def _object_name(filepath) -> str:
    name = os.path.basename(os.fspath(filepath))
    for suffix in (".compressed.ply", ".ply", ".splat", ".spz"):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)] or name
    return name


def transform(cloud, matrix):
    """splatray.transform.transform_cloud, with a fast path for rotations times a uniform scale.

    The fast path (axis conversions, rigid object transforms) composes quaternions and rotates each SH band with
    one matrix product over all Gaussians, in float32 where transform_cloud works per Gaussian in float64: about
    ten times faster for 1 M Gaussians and equal to it to float32 rounding. Anything else (non-uniform scale,
    reflections) goes to transform_cloud.
    """
    from splatray import GaussianCloud
    from splatray.sh import band_slice, sh_rotation_matrices
    from splatray.transform import transform_cloud

    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all() or not np.array_equal(m[3], [0, 0, 0, 1]):
        return transform_cloud(cloud, m)  # which raises the engine's ValueError
    linear = m[:3, :3]
    u, sigma, vt = np.linalg.svd(linear)
    rotation = u @ vt
    scale = float(sigma.mean())
    if not (scale > 0 and np.abs(sigma - scale).max() <= 1e-6 * scale and np.linalg.det(rotation) > 0):
        return transform_cloud(cloud, m)
    means = cloud.means.astype(np.float64) @ linear.T + m[:3, 3]
    rq = _matrix_to_quaternion(rotation)
    # Left multiplication by rq as a 4x4 matrix acting on (w, x, y, z) rows.
    w, x, y, z = rq
    left = np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])
    q = cloud.rotations.astype(np.float64) @ left.T
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    # All bands in one product: sh (N, K*3) @ kron(B^T, I3), B = blockdiag(1, T_1, .., T_degree).
    k = cloud.sh.shape[1]
    blocks = np.eye(k)
    for band, t in enumerate(sh_rotation_matrices(rotation, cloud.sh_degree), start=1):
        cols = band_slice(band)
        blocks[cols, cols] = t
    mixing = np.kron(blocks.T, np.eye(3)).astype(np.float32)
    sh = (cloud.sh.reshape(len(cloud), 3 * k) @ mixing).reshape(cloud.sh.shape)
    return GaussianCloud(means, cloud.scales * np.float32(scale), q, cloud.opacities, sh, source=cloud.source)


def _matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    from splatray.transform import matrices_to_quaternions
    return matrices_to_quaternions(r[None])[0]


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
            node.inputs["Pattern Mode"].default_value = "Wildcard" if "*" in name else "Exact"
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
    links.new(chosen.outputs[-1], place.inputs["Selection"])  # the boolean: 4th of 4 outputs to 5.2, 5.3 has 1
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
    n = len(obj.data.vertices)
    if ratio is None:
        ratio = min(1.0, DISPLAY_MAX_POINTS / max(n, 1))
    set_display_input(modifier, "Ratio", float(ratio))
    return modifier


def set_display_input(modifier, name: str, value) -> None:
    for item in modifier.node_group.interface.items_tree:
        if getattr(item, "in_out", None) == "INPUT" and item.name == name:
            modifier[item.identifier] = value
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

    if not objects:
        raise ValueError("export: no Gaussian object to export")
    axes = file_axes or objects[0].data.splatray.file_axes
    to_file = np.linalg.inv(file_to_blender_matrix(axes))
    parts = []
    for obj in objects:
        cloud = read_cloud(obj.data, f"object '{obj.name}'").sanitized()
        matrix = to_file @ world_matrix(obj)
        if not np.allclose(matrix, np.eye(4), rtol=0, atol=1e-12):
            cloud = transform(cloud, matrix)
        parts.append(cloud)
    if len(parts) == 1:
        return parts[0]
    degree = max(p.sh_degree for p in parts)
    parts = [p.with_sh_degree(degree) for p in parts]
    return GaussianCloud(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                           ("means", "scales", "rotations", "opacities", "sh")), source=objects[0].name)


def bake_transform(obj) -> None:
    """Bakes the object's transform into its Gaussians (SH rotated) and resets it to the identity."""
    cloud = read_cloud(obj.data, f"object '{obj.name}'").sanitized()
    cloud = transform(cloud, np.array(obj.matrix_basis, dtype=np.float64))
    write_cloud(obj.data, cloud)
    obj.matrix_basis.identity()


def keep_points(mesh, keep: np.ndarray) -> int:
    """Keeps the vertices where `keep` is True, with every point attribute; returns how many were removed."""
    keep = np.asarray(keep, dtype=bool)
    removed = int((~keep).sum())
    if removed == 0:
        return 0
    saved = []
    for attribute in mesh.attributes:
        if attribute.domain != "POINT" or attribute.name.startswith(".") or attribute.data_type not in _TYPE_FIELDS:
            continue
        field, width, dtype = _TYPE_FIELDS[attribute.data_type]
        values = np.empty(len(mesh.vertices) * width, dtype)
        attribute.data.foreach_get(field, values)
        saved.append((attribute.name, attribute.data_type, field, values.reshape(-1, width)[keep].reshape(-1)))
    active_color = mesh.color_attributes.active_color_name
    mesh.clear_geometry()
    for attribute in [a for a in mesh.attributes if a.domain == "POINT" and a.name != "position"
                      and not a.name.startswith(".")]:
        mesh.attributes.remove(attribute)
    mesh.vertices.add(int(keep.sum()))
    for name, data_type, field, values in saved:
        attribute = mesh.attributes.get(name) if name == "position" else mesh.attributes.new(name, data_type, "POINT")
        attribute.data.foreach_set(field, values)
    if active_color and active_color in mesh.color_attributes:
        mesh.color_attributes.active_color_name = active_color
    mesh.update()
    return removed
