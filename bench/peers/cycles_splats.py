"""Cycles as a peer, two ways: Blender 5.3's native Gaussian splats, and instanced icospheres as the older splat
add-ons did.

Native (`add_native_splats`, Blender 5.3 and later): File > Import PLY (`bpy.ops.wm.ply_import`) makes a
`PointCloud` of type 'GAUSSIAN_SPLAT' in the file's own axes with an identity matrix; Cycles ray-traces it
stochastically. Its colours are read as sRGB-encoded (display-referred, as 3DGS trains them), decoded to linear,
rendered linear, and the Standard view transform encodes the result back to sRGB for display.

Icospheres (`add_splats`, what follows):

The add-ons (3DGS importers for Blender) turn each Gaussian into a small mesh: a point cloud carries the means and
per-Gaussian attributes, a geometry-nodes modifier puts an icosphere on every point (Instance on Points), rotated by
the Gaussian's quaternion and scaled by its standard deviations, and the material is an emission shader mixed with a
transparent one, its alpha computed in the shader from the Gaussian's response. Cycles then path-traces the
icospheres as ordinary transparent surfaces: every proxy surface a ray crosses is one transparent bounce.

What is built here (`add_splats`), so that the alpha is the rendering model's (docs/rendering_model.md):
- one icosphere, `subdivisions` 1 (an icosahedron, 20 triangles, radius 1), instanced on every Gaussian by
  geometry nodes and scaled per axis by `scale * E`, with E the icosahedron's circumradius in standard deviations
  chosen so that its *inscribed* sphere holds the ellipsoid where the Gaussian's alpha can still reach alpha_min
  (sqrt(2 ln(255 o)) sigma, 3.33 sigma at o = 1, splatray's own bound); `extent_sigma` fixes it instead (the
  add-ons' fixed "3 sigma");
- in the material, with p the shading point in the instance's object space (Texture Coordinate > Object, the unit
  icosphere) and v the incoming direction taken into the same space (Vector Transform, world to object), the
  squared Mahalanobis distance of the ray's closest approach is D^2 = E^2 (|p|^2 - (p.v)^2 / |v|^2) and
  alpha = min(0.99, o exp(-D^2 / 2)), zero below 1/255: the peak response along the ray, exact per Gaussian;
- front faces only: a back face is fully transparent (Geometry > Backfacing), so each Gaussian is composited once,
  where the ray enters its proxy (a camera inside a proxy misses that Gaussian);
- colour: the band-0 SH colour (`GaussianCloud.colors`, linear), as the emission colour, read per instance with an
  Attribute node of type Instancer.

Where it differs from the model, and so where its PSNR goes: hits are composited in the order the ray enters the
proxies, not by peak; the ray never stops at a low transmittance (it crosses every proxy, front and back faces,
until `transparent_max_bounces`, at most 1024 in Cycles); and Cycles' pixel samples are its own (random, box filter).

Scenes are built through `tests/native/cycles_reference.render_cycles` (camera, world, lights, meshes, sampling
settings, EXR read-back), which starts each render with `read_factory_settings`: `injected_objects` registers a
handler that runs right after that reset and adds the splats (and fixes Cycles' thread count) to the fresh scene.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from pathlib import Path

import numpy as np

TESTS_NATIVE = Path(__file__).resolve().parents[2] / "tests" / "native"
if str(TESTS_NATIVE) not in sys.path:
    sys.path.insert(0, str(TESTS_NATIVE))

ALPHA_MIN = 1 / 255
ALPHA_MAX = 0.99
SUBDIVISIONS = 1
# Inscribed over circumscribed radius of an icosahedron: sqrt(3)(3 + sqrt 5)/12 over sqrt(10 + 2 sqrt 5)/4.
ICOSAHEDRON_INRADIUS = math.sqrt(3) * (3 + math.sqrt(5)) / 12 / (math.sqrt(10 + 2 * math.sqrt(5)) / 4)
MAX_TRANSPARENT_BOUNCES = 1024  # Cycles' hard maximum

OPACITY, COLOR, EXTENT, ROTATION, SCALE = "sr_opacity", "sr_color", "sr_extent", "sr_rotation", "sr_scale"


def _bpy():
    import bpy  # noqa: PLC0415  (only this peer needs Blender)
    return bpy


def extents(opacities: np.ndarray, extent_sigma: float | None = None) -> np.ndarray:
    """Per Gaussian: the icosphere's circumradius in standard deviations (see the module's docstring)."""
    if extent_sigma is not None:
        reach = np.full(len(opacities), float(extent_sigma))
    else:
        reach = np.sqrt(2 * np.log(np.maximum(np.asarray(opacities, np.float64) / ALPHA_MIN, 1.0)))
    return (reach / ICOSAHEDRON_INRADIUS).astype(np.float32)


def _point_cloud_mesh(bpy, cloud, extent_sigma):
    """The Gaussians as a vertex-only mesh with their attributes on the point domain."""
    n = len(cloud)
    me = bpy.data.meshes.new("splats")
    me.vertices.add(n)
    me.vertices.foreach_set("co", np.ascontiguousarray(cloud.means, np.float32).reshape(-1))
    e = extents(cloud.opacities, extent_sigma)
    q = np.asarray(cloud.rotations, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    values = {
        OPACITY: ("FLOAT", "value", np.asarray(cloud.opacities, np.float32)),
        EXTENT: ("FLOAT", "value", e),
        COLOR: ("FLOAT_COLOR", "color", np.column_stack([cloud.colors, np.ones(n)]).astype(np.float32)),
        ROTATION: ("QUATERNION", "value", q.astype(np.float32)),  # w, x, y, z: Blender's order too
        SCALE: ("FLOAT_VECTOR", "vector", (np.asarray(cloud.scales, np.float64) * e[:, None]).astype(np.float32)),
    }
    for name, (kind, field, data) in values.items():
        me.attributes.new(name, kind, "POINT").data.foreach_set(field, np.ascontiguousarray(data).reshape(-1))
    me.update()
    return me


def _instancing_nodes(bpy, material):
    """Geometry nodes: an icosphere on every point, rotated and scaled by the point's attributes."""
    tree = bpy.data.node_groups.new("splat instances", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = tree.nodes, tree.links
    group_in, group_out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    ico = nodes.new("GeometryNodeMeshIcoSphere")
    ico.inputs["Radius"].default_value = 1.0
    ico.inputs["Subdivisions"].default_value = SUBDIVISIONS
    set_material = nodes.new("GeometryNodeSetMaterial")
    set_material.inputs["Material"].default_value = material
    rotation = nodes.new("GeometryNodeInputNamedAttribute")
    rotation.data_type = "QUATERNION"
    rotation.inputs["Name"].default_value = ROTATION
    scale = nodes.new("GeometryNodeInputNamedAttribute")
    scale.data_type = "FLOAT_VECTOR"
    scale.inputs["Name"].default_value = SCALE
    instance = nodes.new("GeometryNodeInstanceOnPoints")
    links.new(ico.outputs["Mesh"], set_material.inputs["Geometry"])
    links.new(group_in.outputs[0], instance.inputs["Points"])
    links.new(set_material.outputs["Geometry"], instance.inputs["Instance"])
    links.new(rotation.outputs["Attribute"], instance.inputs["Rotation"])
    links.new(scale.outputs["Attribute"], instance.inputs["Scale"])
    # The points' attributes (opacity, colour, extent) travel to the instances, where the shader reads them.
    links.new(instance.outputs["Instances"], group_out.inputs[0])
    return tree


def _splat_material(bpy):
    """Emission mixed with transparency, alpha = the Gaussian's peak response along the incoming ray."""
    m = bpy.data.materials.new("splat")
    if m.node_tree is None:  # Blender < 5 creates materials without nodes
        m.use_nodes = True
    nodes, links = m.node_tree.nodes, m.node_tree.links
    nodes.clear()

    def math_node(op, a=None, b=None):
        n = nodes.new("ShaderNodeMath")
        n.operation = op
        for i, value in enumerate((a, b)):
            if value is None:
                continue
            if isinstance(value, (int, float)):
                n.inputs[i].default_value = value
            else:
                links.new(value, n.inputs[i])
        return n.outputs[0]

    def vector_node(op, a, b=None):
        n = nodes.new("ShaderNodeVectorMath")
        n.operation = op
        links.new(a, n.inputs[0])
        if b is not None:
            links.new(b, n.inputs[1])
        return n.outputs["Value" if op in ("DOT_PRODUCT", "LENGTH") else "Vector"]

    def attribute(name, output):
        n = nodes.new("ShaderNodeAttribute")
        n.attribute_type = "INSTANCER"
        n.attribute_name = name
        return n.outputs[output]

    p = nodes.new("ShaderNodeTexCoord").outputs["Object"]
    geometry = nodes.new("ShaderNodeNewGeometry")
    to_object = nodes.new("ShaderNodeVectorTransform")
    to_object.vector_type, to_object.convert_from, to_object.convert_to = "VECTOR", "WORLD", "OBJECT"
    links.new(geometry.outputs["Incoming"], to_object.inputs["Vector"])
    v = vector_node("NORMALIZE", to_object.outputs["Vector"])
    along = vector_node("DOT_PRODUCT", p, v)
    # D^2 = E^2 (|p|^2 - (p.v)^2), clamped at 0 against rounding.
    across = math_node("MAXIMUM", math_node("SUBTRACT", vector_node("DOT_PRODUCT", p, p),
                                            math_node("MULTIPLY", along, along)), 0.0)
    extent = attribute(EXTENT, "Fac")
    d2 = math_node("MULTIPLY", across, math_node("MULTIPLY", extent, extent))
    alpha = math_node("MULTIPLY", attribute(OPACITY, "Fac"), math_node("EXPONENT", math_node("MULTIPLY", d2, -0.5)))
    alpha = math_node("MINIMUM", alpha, ALPHA_MAX)
    alpha = math_node("MULTIPLY", alpha, math_node("GREATER_THAN", alpha, ALPHA_MIN - 1e-7))
    alpha = math_node("MULTIPLY", alpha, math_node("SUBTRACT", 1.0, geometry.outputs["Backfacing"]))

    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    links.new(attribute(COLOR, "Color"), emission.inputs["Color"])
    transparent = nodes.new("ShaderNodeBsdfTransparent")
    mix = nodes.new("ShaderNodeMixShader")
    links.new(alpha, mix.inputs["Fac"])
    links.new(transparent.outputs["BSDF"], mix.inputs[1])
    links.new(emission.outputs["Emission"], mix.inputs[2])
    output = nodes.new("ShaderNodeOutputMaterial")
    output.target = "ALL"
    links.new(mix.outputs["Shader"], output.inputs["Surface"])
    return m


def add_native_splats(bpy, ply_path, matrix=None):
    """Imports `ply_path` with Blender's own PLY importer (a native GAUSSIAN_SPLAT point cloud, Blender 5.3 and
    later) into the current scene, placed by `matrix` (object-to-world 4x4). Returns the object."""
    import mathutils  # noqa: PLC0415

    if bpy.ops.wm.ply_import(filepath=str(ply_path)) != {"FINISHED"}:
        raise RuntimeError(f"Blender's PLY importer failed on {ply_path}")
    (ob,) = bpy.context.selected_objects
    if ob.type != "POINTCLOUD" or ob.data.type != "GAUSSIAN_SPLAT":
        raise RuntimeError(f"{ply_path}: Blender {bpy.app.version_string} imported a {ob.type}, not Gaussian "
                           "splats (native splats need Blender 5.3 or later)")
    if matrix is not None:
        ob.matrix_world = mathutils.Matrix(np.asarray(matrix, np.float64).tolist())
    return ob


def add_splats(bpy, cloud, matrix=None, name: str = "splats", extent_sigma: float | None = None):
    """Adds `cloud` to the current scene as icosphere instances placed by `matrix` (object-to-world 4x4)."""
    import mathutils  # noqa: PLC0415

    mesh = _point_cloud_mesh(bpy, cloud, extent_sigma)
    ob = bpy.data.objects.new(name, mesh)
    if matrix is not None:
        ob.matrix_world = mathutils.Matrix(np.asarray(matrix, np.float64).tolist())
    modifier = ob.modifiers.new("instances", "NODES")
    modifier.node_group = _instancing_nodes(bpy, _splat_material(bpy))
    bpy.context.scene.collection.objects.link(ob)
    return ob


@contextlib.contextmanager
def injected_objects(build=None, threads: int = 2, timeline: list | None = None):
    """While active, every factory reset (the first step of cycles_reference.render_cycles) is followed by
    `build(bpy)` (adding objects to the fresh scene) and a fixed Cycles thread count.

    timeline: if a list, receives (seconds since the render started, Cycles' status line) for every status line
    of every render, so that its scene synchronisation and its sampling can be told apart (see `phases`).
    """
    bpy = _bpy()
    start = [time.perf_counter()]

    @bpy.app.handlers.persistent
    def after_reset(*_):
        scene = bpy.context.scene
        scene.render.threads_mode = "FIXED"
        scene.render.threads = threads
        if build is not None:
            build(bpy)

    @bpy.app.handlers.persistent
    def on_render_init(*_):
        start[0] = time.perf_counter()
        if timeline is not None:
            timeline.clear()
            render = bpy.context.scene.render
            timeline.append((0.0, f"threads {render.threads_mode} {render.threads}"))

    @bpy.app.handlers.persistent
    def on_stats(status, *_):
        if timeline is not None:
            timeline.append((time.perf_counter() - start[0], str(status)))

    handlers = bpy.app.handlers
    pairs = [(handlers.load_factory_startup_post, after_reset), (handlers.render_init, on_render_init),
             (handlers.render_stats, on_stats)]
    for registry, handler in pairs:
        registry.append(handler)
    try:
        yield
    finally:
        for registry, handler in pairs:
            if handler in registry:
                registry.remove(handler)


def phases(timeline: list, total_seconds: float) -> dict:
    """Cycles' render call split at its first "Sample" status line: scene sync (depsgraph, geometry nodes,
    objects, BVH) before it, path tracing and output after it. None where no such line was seen."""
    first = next((t for t, status in timeline if "Sample " in status), None)
    if first is None:
        return {"sync_seconds": None, "sampling_seconds": None}
    return {"sync_seconds": first, "sampling_seconds": total_seconds - first}


def render_cycles(spec, *, cloud=None, native_ply=None, matrix=None, extent_sigma: float | None = None,
                  threads: int = 2, stats: dict | None = None, **settings) -> np.ndarray:
    """cycles_reference.render_cycles(spec, **settings) with `cloud` added as icosphere instances and/or the PLY
    file `native_ply` as native splats (each if given, placed by `matrix`) and Cycles on `threads` threads. stats
    gets build_seconds / seconds (render_cycles' own) plus sync_seconds and sampling_seconds (see `phases`).
    Returns linear RGBA (H,W,4)."""
    from cycles_reference import render_cycles as reference_render  # noqa: PLC0415

    def build(bpy):
        if cloud is not None:
            add_splats(bpy, cloud, matrix, extent_sigma=extent_sigma)
        if native_ply is not None:
            add_native_splats(bpy, native_ply, matrix)

    timeline: list = []
    own: dict = {}
    with injected_objects(build, threads=threads, timeline=timeline):
        rgba = reference_render(spec, stats=own, **settings)
    if stats is not None:
        used = next((status for _, status in timeline if status.startswith("threads ")), "threads unknown")
        stats.update(own, **phases(timeline, own["seconds"]), threads=threads, threads_seen_at_render=used[8:],
                     instances=0 if cloud is None else len(cloud))
    return rgba
