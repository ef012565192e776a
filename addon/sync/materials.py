"""Blender materials -> splatray.Material: the shader tree read into one Closure.

The Principled BSDF is read with its input values, an Image Texture on Base Color, and emission colour times
strength; the Emission shader exactly; other BSDFs, Mix and Add Shader as the approximations of docs/blender.md
(Materials), with one warning per material that lists them. What cannot be approximated (a node group, a volume,
a material without nodes linked) falls back to the material's viewport colour, metallic and roughness.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
from dataclasses import dataclass

import numpy as np

import bpy

_BLACK = (0.0, 0.0, 0.0)
# The surface's parameters that a Mix or Add Shader averages (base colour and texture are blended apart).
_SURFACE_FIELDS = ("metallic", "roughness", "ior", "specular", "transmission")
_UNIT_FIELDS = ("metallic", "roughness", "specular", "transmission", "alpha")


@dataclass(frozen=True)
class Closure:
    """One shader as the engine's fields: the opaque surface's parameters, its alpha (coverage) and emission.
    Values are as read, unclamped (a Mix Shader blends them first); material() clamps them."""
    base_color: tuple = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular: float = 0.5
    transmission: float = 0.0
    emission: tuple = _BLACK
    alpha: float = 1.0
    base_color_texture: str | None = None

    def material(self):
        import splatray as sr
        values = dataclasses.asdict(self)
        for name in _UNIT_FIELDS:
            values[name] = min(max(float(values[name]), 0.0), 1.0)
        values["ior"] = max(float(values["ior"]), 1.0)
        values["base_color"] = tuple(max(float(c), 0.0) for c in values["base_color"])
        values["emission"] = tuple(max(float(c), 0.0) for c in values["emission"])
        return sr.Material(**values)


# What a shader socket with nothing linked renders in Blender: nothing (black and transparent).
NOTHING = Closure(base_color=_BLACK, specular=0.0, alpha=0.0)


class Unsupported(Exception):
    """A shader the reader cannot approximate: the material's viewport colour stands in."""


_PRINCIPLED_INPUTS = {  # engine field -> Principled BSDF input (Blender 4.0+ names)
    "base_color": "Base Color", "metallic": "Metallic", "roughness": "Roughness", "ior": "IOR",
    "specular": "Specular IOR Level", "transmission": "Transmission Weight", "alpha": "Alpha",
}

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


class ShaderReader:
    """Reads a material's shader tree into one Closure, collecting what it had to approximate."""

    def __init__(self) -> None:
        self.notes: list[str] = []

    def note(self, message: str) -> None:
        if message not in self.notes:
            self.notes.append(message)

    def read(self, socket, depth: int = 0) -> Closure:
        """The closure linked into a shader socket (NOTHING when nothing is); raises Unsupported."""
        node = linked_node(socket)
        if node is None:
            return NOTHING
        if depth > 32:
            self.note("shader tree too deep")
            return NOTHING
        kind = node.type
        if kind == "BSDF_PRINCIPLED":
            return self.principled(node)
        if kind in _SHADER_RULES:
            return self.simple(node, *_SHADER_RULES[kind])
        if kind == "BSDF_TRANSPARENT":
            color = np.asarray(node.inputs["Color"].default_value[:3], np.float64)
            if np.ptp(color) > 1e-6:
                self.note("Transparent BSDF with a tint as a grey transparency")
            return Closure(alpha=float(1 - np.clip(color.mean(), 0, 1)))
        if kind == "HOLDOUT":
            self.note("Holdout as a fully transparent surface")
            return Closure(alpha=0.0)
        if kind in ("MIX_SHADER", "ADD_SHADER"):
            shaders = [s for s in node.inputs if s.type == "SHADER"]
            first, second = (self.read(s, depth + 1) for s in shaders[:2])
            if kind == "ADD_SHADER":
                self.note("Add Shader as its shaders' emission summed and their surfaces averaged")
                return blend(first, second, 0.5, add=True)
            factor_socket = node.inputs[0]
            factor = float(np.clip(factor_socket.default_value, 0, 1))
            if factor_socket.is_linked:
                self.note(f"Mix Shader factor linked to {linked_node(factor_socket).bl_label} (0.5 used)")
                factor = 0.5
            if 0 < factor < 1 and first is not NOTHING and second is not NOTHING:
                self.note("Mix Shader as its shaders' parameters blended by the factor")
            return blend(first, second, factor)
        self.note(f"{node.bl_label} is not supported (the viewport colour used)")
        raise Unsupported(node.bl_label)

    def principled(self, node) -> Closure:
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
                self.note(f"emission linked to {linked_node(emission if emission.is_linked else strength).bl_label}"
                          " (its value used)")
        return Closure(**values)

    def simple(self, node, inputs: dict, fixed: dict, approximation: str | None) -> Closure:
        values = dict(fixed)
        for field_name, input_name in inputs.items():
            self.value(values, field_name, node.inputs[input_name])
        if node.type == "EMISSION":
            strength = float(node.inputs["Strength"].default_value)
            values["emission"] = tuple(float(c) * strength for c in node.inputs["Color"].default_value[:3])
            for socket in (node.inputs["Color"], node.inputs["Strength"]):
                if socket.is_linked:
                    self.note(f"Emission {socket.name} linked to {linked_node(socket).bl_label} (its value used)")
        if approximation:
            self.note(approximation)
        return Closure(**values)

    def value(self, values: dict, field_name: str, socket) -> None:
        """An input's value; an Image Texture on a colour becomes the base colour texture."""
        value = socket.default_value
        values[field_name] = tuple(float(c) for c in value[:3]) if field_name == "base_color" else float(value)
        if not socket.is_linked:
            return
        source = linked_node(socket)
        if field_name == "base_color" and source is not None and source.type == "TEX_IMAGE" \
                and source.image is not None:
            path = image_file(source.image)
            if path is None:
                self.note(f"image '{source.image.name}' (generated, or missing) not supported")
            else:
                values["base_color_texture"] = path
        else:
            self.note(f"{socket.name} linked to {source.bl_label if source else 'a node'} (its value used)")


def linked_node(socket):
    """The node linked into `socket`, through reroutes (None if nothing is)."""
    seen = 0
    while socket.is_linked and seen < 64:
        node = socket.links[0].from_node
        if node.type != "REROUTE":
            return node
        socket, seen = node.inputs[0], seen + 1
    return None


def blend(a: Closure, b: Closure, factor: float, add: bool = False) -> Closure:
    """Mix (or Add) of two closures: emission mixed (summed), alpha mixed (summed, at most 1), and the surface's
    parameters averaged with the weight of each side's coverage. A missing side (NOTHING) is black and
    transparent, as in Blender (a shader socket left empty renders nothing)."""
    wa, wb = (1.0, 1.0) if add else (1 - factor, factor)
    emission = tuple(wa * x + wb * y for x, y in zip(a.emission, b.emission))
    alpha = min(1.0, wa * a.alpha + wb * b.alpha)
    sa, sb = wa * a.alpha, wb * b.alpha
    if sa + sb <= 0:
        return Closure(alpha=alpha, emission=emission)
    ta, tb = sa / (sa + sb), sb / (sa + sb)
    surface = {name: ta * getattr(a, name) + tb * getattr(b, name) for name in _SURFACE_FIELDS}
    textured = [(t, c) for t, c in ((ta, a), (tb, b)) if c.base_color_texture is not None]
    texture = max(textured, key=lambda item: item[0])[1].base_color_texture if textured else None
    return Closure(base_color=tuple(ta * x + tb * y for x, y in zip(a.base_color, b.base_color)),
                   emission=emission, alpha=alpha, base_color_texture=texture, **surface)


def principled_material(material):
    """(splatray.Material, warning or None) of a Blender material (see the module's docstring). Never raises for
    a valid material."""
    import splatray as sr

    if material is None:
        return sr.Material(), None
    fallback = sr.Material(base_color=tuple(material.diffuse_color[:3]), metallic=material.metallic,
                           roughness=material.roughness)
    tree = material.node_tree if uses_nodes(material) else None
    output = None if tree is None else next((n for n in tree.nodes if n.type == "OUTPUT_MATERIAL"
                                             and n.is_active_output), None)
    if output is None or not output.inputs["Surface"].is_linked:
        return fallback, None
    reader = ShaderReader()
    try:
        converted = reader.read(output.inputs["Surface"]).material()
    except Unsupported:
        converted = fallback
    except (AttributeError, KeyError, TypeError, ValueError) as error:  # an unexpected node layout
        reader.note(f"could not read the shader tree ({error}); the viewport colour used")
        converted = fallback
    warning = f"material '{material.name}': " + "; ".join(reader.notes) if reader.notes else None
    return converted, warning


def uses_nodes(datablock) -> bool:
    """Blender 5 always uses a material's or world's nodes (use_nodes is deprecated); 4.x has the switch."""
    return bpy.app.version >= (5, 0, 0) or bool(getattr(datablock, "use_nodes", True))


# The suffix a packed image's bytes are written under (the engine's reader goes by it), by Blender's file_format.
_PACKED_SUFFIXES = {"PNG": ".png", "JPEG": ".jpg", "OPEN_EXR": ".exr", "OPEN_EXR_MULTILAYER": ".exr",
                    "TARGA": ".tga", "TARGA_RAW": ".tga", "BMP": ".bmp", "TIFF": ".tif", "HDR": ".hdr",
                    "WEBP": ".webp"}


def image_file(image):
    """The path of an image datablock's file, or None when it is generated or missing. A packed image (a .glb's,
    the Splats to Mesh operator's) has its file's bytes written once to a cache folder, named by their hash."""
    if image.source != "FILE":
        return None
    if image.packed_file is not None:
        suffix = _PACKED_SUFFIXES.get(image.file_format)
        return None if suffix is None else _packed_file(bytes(image.packed_file.data), suffix)
    path = bpy.path.abspath(image.filepath, library=image.library)
    return path if os.path.isfile(path) else None


def _packed_file(data: bytes, suffix: str) -> str:
    from splatray.io.files import write_atomically
    folder = os.path.join(tempfile.gettempdir(), "splatray-packed-images")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, hashlib.sha256(data).hexdigest() + suffix)
    if not os.path.isfile(path):
        write_atomically(path, lambda stream: stream.write(data))
    return path
