"""Scenes: Gaussian clouds and triangle meshes placed by instances, materials, lights and the world."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields

import numpy as np

from . import _core
from .cloud import GaussianCloud
from .imageio import srgb_to_linear

# A cloud's colour space (docs/rendering_model.md, Colour): "srgb", display-referred as 3DGS trains on photos (a
# ray's composite of its Gaussians is sRGB-decoded into the light transport), or "linear", trained on linear data.
COLOR_SPACES = ("srgb", "linear")


def _matrix(matrix, what: str) -> np.ndarray:
    m = np.eye(4, dtype=np.float32) if matrix is None else np.ascontiguousarray(matrix, dtype=np.float32)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise ValueError(f"{what}: matrix must be a finite 4x4 matrix, got shape {m.shape}")
    if abs(np.linalg.det(m[:3, :3].astype(np.float64))) < 1e-30:
        raise ValueError(f"{what}: matrix is singular")
    return m


def _color(value, what: str) -> tuple[float, float, float]:
    c = np.asarray(value, dtype=np.float64).reshape(-1)
    if c.size == 1:
        c = np.repeat(c, 3)
    if c.size != 3 or not np.isfinite(c).all() or (c < 0).any():
        raise ValueError(f"{what} must be a non-negative RGB colour, got {value!r}")
    return tuple(float(x) for x in c)


def _unit(value, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not n > 0:
        raise ValueError(f"{what} must be a non-zero vector, got {value!r}")
    return v / n


def read_texture(path) -> np.ndarray:
    """An image file (any format OpenImageIO reads) as linear float32 (H,W,C).

    Integer images (8- and 16-bit) are sRGB-encoded, as Blender assumes for colour textures, unless the file says
    it is linear; float images (EXR, HDR, half or full) are linear. Decoding happens in float, before filtering.
    """
    import OpenImageIO as oiio

    source = os.fspath(path)
    image = oiio.ImageBuf(source)
    if image.has_error or not image.read(convert=oiio.FLOAT):
        raise ValueError(f"{source}: cannot read image: {image.geterror()}")
    stored = image.nativespec()
    integer = stored.format.basetype in (oiio.UINT8, oiio.UINT16, oiio.INT8, oiio.INT16)
    colorspace = stored.get_string_attribute("oiio:ColorSpace", "").lower()
    pixels = np.ascontiguousarray(image.get_pixels(oiio.FLOAT), dtype=np.float32).reshape(
        stored.height, stored.width, -1)
    if integer and "linear" not in colorspace:
        # OpenImageIO premultiplies on reading; the curve applies to the straight colour, alpha is not encoded.
        alpha = stored.alpha_channel
        colour = [c for c in range(pixels.shape[-1]) if c != alpha]
        weight = pixels[..., alpha:alpha + 1] if alpha >= 0 else np.ones_like(pixels[..., :1])
        straight = np.divide(pixels[..., colour], weight, out=np.zeros_like(pixels[..., colour]), where=weight > 0)
        pixels[..., colour] = srgb_to_linear(straight) * weight
    return pixels


@dataclass
class Material:
    """The subset of Blender's Principled BSDF the renderer knows (see docs/rendering_model.md)."""

    base_color: tuple = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular: float = 0.5  # Blender's "Specular IOR Level"
    transmission: float = 0.0
    emission: tuple = (0.0, 0.0, 0.0)
    alpha: float = 1.0
    base_color_texture: object = None  # None, an image path, or a float32 (H,W,C) linear array

    def __post_init__(self) -> None:
        self.base_color = _color(self.base_color, "Material.base_color")
        self.emission = _color(self.emission, "Material.emission")
        for name in ("metallic", "roughness", "specular", "transmission", "alpha"):
            value = float(getattr(self, name))
            if not 0 <= value <= 1:
                raise ValueError(f"Material.{name} must be in [0, 1], got {value}")
            setattr(self, name, value)
        if not self.ior >= 1:
            raise ValueError(f"Material.ior must be at least 1, got {self.ior}")


@dataclass
class Light:
    """A light in Blender's units: power in watts (point, spot, area), sun strength in W/m^2."""

    kind: str
    color: tuple = (1.0, 1.0, 1.0)
    power: float = 10.0
    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, -1.0)
    radius: float = 0.0
    spot_size: float = math.radians(45)
    spot_blend: float = 0.15
    angle: float = 0.0
    shape: str = "square"
    axis_u: tuple = (1.0, 0.0, 0.0)
    axis_v: tuple = (0.0, 1.0, 0.0)
    size_u: float = 1.0
    size_v: float = 1.0

    @classmethod
    def point(cls, position, power: float = 1000.0, color=(1, 1, 1), radius: float = 0.0) -> "Light":
        return cls("point", color=color, power=power, position=tuple(position), radius=radius)

    @classmethod
    def spot(cls, position, direction, power: float = 1000.0, color=(1, 1, 1), radius: float = 0.0,
             spot_size: float = math.radians(45), spot_blend: float = 0.15) -> "Light":
        return cls("spot", color=color, power=power, position=tuple(position), direction=tuple(direction),
                   radius=radius, spot_size=spot_size, spot_blend=spot_blend)

    @classmethod
    def sun(cls, direction, strength: float = 1.0, color=(1, 1, 1), angle: float = 0.0) -> "Light":
        """direction: where the light travels (Blender's sun points down its local -Z)."""
        return cls("sun", color=color, power=strength, direction=tuple(direction), angle=angle)

    @classmethod
    def area(cls, matrix, power: float = 100.0, color=(1, 1, 1), shape: str = "square", size: float = 1.0,
             size_y: float | None = None) -> "Light":
        """An emitter in the plane of `matrix`'s local XY, facing its local -Z (Blender's convention)."""
        m = np.asarray(matrix, dtype=np.float64)
        size_v = size if size_y is None or shape in ("square", "disk") else size_y
        return cls("area", color=color, power=power, position=tuple(m[:3, 3]), direction=tuple(-m[:3, 2]),
                   shape=shape, axis_u=tuple(m[:3, 0]), axis_v=tuple(m[:3, 1]),
                   size_u=size * np.linalg.norm(m[:3, 0]), size_v=size_v * np.linalg.norm(m[:3, 1]))

    def native(self) -> _core.Light:
        kinds, shapes = _core.LightKind.__members__, _core.AreaShape.__members__
        if self.kind not in kinds:
            raise ValueError(f"Light: kind '{self.kind}' is not one of {', '.join(kinds)}")
        if self.shape not in shapes:
            raise ValueError(f"Light: shape '{self.shape}' is not one of {', '.join(shapes)}")
        if not (math.isfinite(self.power) and self.power >= 0):
            raise ValueError(f"Light: power must be finite and non-negative, got {self.power}")
        light = _core.Light()
        light.kind = kinds[self.kind]
        light.shape = shapes[self.shape]
        light.color = _color(self.color, "Light.color")
        for name in ("power", "radius", "spot_size", "spot_blend", "angle", "size_u", "size_v"):
            setattr(light, name, float(getattr(self, name)))
        light.position = tuple(float(x) for x in self.position)
        light.direction = tuple(_unit(self.direction, "Light.direction"))
        light.axis_u = tuple(_unit(self.axis_u, "Light.axis_u"))
        light.axis_v = tuple(_unit(self.axis_v, "Light.axis_v"))
        return light


@dataclass
class World:
    """The background: a constant colour, or an equirectangular HDR image (importance-sampled)."""

    color: tuple = (0.0, 0.0, 0.0)
    hdri: object = None  # an image path or a float32 (H,W,C) array
    strength: float = 1.0

    def __post_init__(self) -> None:
        self.color = _color(self.color, "World.color")


def gaussian_set(cloud: GaussianCloud, spatial_order: bool = True) -> _core.GaussianSet:
    """The engine's store of `cloud`'s Gaussians, built once: immutable, so any number of scenes can place it
    (Scene.add_cloud takes it in place of the cloud) without copying or rebuilding it.

    spatial_order stores the Gaussians along a Morton curve of their means (splatray.cloud.morton_order), so
    that a ray's reads stay in cache: bench/bench_render_seal.py measures it against the cloud's own order
    (spatial_order=False), which the backward pass of training needs.
    """
    return _core.GaussianSet(cloud.means, cloud.scales, cloud.rotations, cloud.opacities, cloud.sh,
                             spatial_order=spatial_order)


class Scene:
    """Gaussian clouds and meshes, each placed by instances; a cloud added many times is stored once.

    quick_build: build the BVH fast (Embree's low build quality) rather than for the fastest tracing, for a scene
    rendered once and then replaced, as each training step's parameters are (lego's 60,000 Gaussians: 43 ms
    against 68 ms, and as fast to trace a 64x64 patch).
    """

    def __init__(self, quick_build: bool = False) -> None:
        self._native = _core.Scene()
        self._native.quick_build = quick_build
        # (id(cloud or set), colour space) -> (the object, kept alive so that its id cannot be reused; its
        # prototype).
        self._cloud_prototypes: dict[tuple[int, str | None], tuple[object, int]] = {}
        self._world = World()
        self.names: dict[int, str] = {}  # instance id -> name, for the user's bookkeeping

    def add_cloud(self, cloud: GaussianCloud | _core.GaussianSet, matrix=None, name: str | None = None,
                  spatial_order: bool = True, lit: bool = False, color_space: str = "srgb") -> int:
        """Places `cloud` (a GaussianCloud, or a set that gaussian_set built) with the object-to-world `matrix`
        (4x4); returns the instance id. The same cloud or set added again is stored once.

        color_space: what the cloud's colours are, one of COLOR_SPACES.

        lit: scale each Gaussian's (captured) radiance by the share of the scene's light that reaches its centre
        past the meshes, computed once per frame, so that a mesh placed on a captured floor shadows it.

        spatial_order: see gaussian_set (ignored for a set, which is built already).
        """
        is_set = isinstance(cloud, _core.GaussianSet)
        label = name or ("cloud" if is_set else cloud.source)
        if color_space not in COLOR_SPACES:
            raise ValueError(f"{label}: color_space '{color_space}' is not one of {COLOR_SPACES}")
        # A cloud may be placed in both colour spaces (two prototypes); a prebuilt set is one prototype whose
        # colours are read one way.
        key = (id(cloud), None if is_set else color_space)
        if key not in self._cloud_prototypes:
            built = cloud if is_set else gaussian_set(cloud, spatial_order)
            built.display_referred = color_space == "srgb"
            self._cloud_prototypes[key] = (cloud, self._native.add_cloud(built))
        elif is_set and cloud.display_referred != (color_space == "srgb"):
            raise ValueError(f"{label}: already placed as {'linear' if color_space == 'srgb' else 'srgb'}; a set "
                             "has one colour space (build another with gaussian_set)")
        return self._place("cloud", self._cloud_prototypes[key][1], matrix, label, lit=lit)

    def add_mesh(self, vertices, triangles, normals=None, uvs=None, material_ids=None, matrix=None,
                 name: str | None = None) -> int:
        """A triangle mesh: vertices (n,3), triangles (m,3), optional per-vertex normals (n,3) and uvs (n,2),
        and a material id (from add_material) per triangle. Returns the instance id."""
        what = f"mesh '{name or 'unnamed'}'"
        vertices = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1, 3)
        triangles = np.ascontiguousarray(triangles, dtype=np.int64).reshape(-1, 3)
        if not np.isfinite(vertices).all():
            raise ValueError(f"{what}: vertices must be finite")
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
            raise ValueError(f"{what}: triangles index vertices outside 0..{len(vertices) - 1}")
        if material_ids is not None:
            material_ids = np.ascontiguousarray(material_ids, dtype=np.int64).reshape(-1)
            if len(material_ids) and (material_ids.min() < 0 or material_ids.max() >= self.material_count):
                raise ValueError(f"{what}: material_ids must name materials added before (0..{self.material_count - 1})")
            material_ids = material_ids.astype(np.uint32)
        optional = {"normals": (normals, 3), "uvs": (uvs, 2)}
        arrays = {}
        for key, (value, width) in optional.items():
            if value is not None:
                value = np.ascontiguousarray(value, dtype=np.float32).reshape(-1, width)
                if not np.isfinite(value).all():
                    raise ValueError(f"{what}: {key} must be finite")
            arrays[key] = value
        prototype = self._native.add_mesh(vertices, triangles.astype(np.uint32), arrays["normals"], arrays["uvs"],
                                          material_ids)
        return self._place("mesh", prototype, matrix, name or "mesh")

    def add_material(self, material: Material) -> int:
        """Returns the material id that meshes' material_ids refer to."""
        native = _core.Material()
        for f in fields(Material):
            if f.name != "base_color_texture":
                setattr(native, f.name, getattr(material, f.name))
        if material.base_color_texture is not None:
            pixels = material.base_color_texture
            pixels = read_texture(pixels) if isinstance(pixels, (str, os.PathLike)) else np.asarray(pixels, np.float32)
            native.base_color_texture = self._native.add_texture(np.ascontiguousarray(pixels.reshape(pixels.shape[0], pixels.shape[1], -1)))
        return self._native.add_material(native)

    def add_light(self, light: Light) -> None:
        self._native.add_light(light.native())

    @property
    def world(self) -> World:
        return self._world

    @world.setter
    def world(self, world: World) -> None:
        if world.hdri is None:
            self._native.set_world_color(world.color)
        else:
            pixels = world.hdri
            pixels = read_texture(pixels) if isinstance(pixels, (str, os.PathLike)) else np.asarray(pixels, np.float32)
            self._native.set_world_image(np.ascontiguousarray(pixels.reshape(pixels.shape[0], pixels.shape[1], -1)),
                                         float(world.strength))
        self._world = world

    def set_matrix(self, instance: int, matrix) -> None:
        """Moves instance `instance` to the object-to-world `matrix` (4x4): the next render rebuilds only the
        top level of the BVH, not the clouds' and meshes' own."""
        if not 0 <= instance < self.instance_count:
            raise ValueError(f"Scene.set_matrix: no instance {instance} (the scene has {self.instance_count})")
        self._native.set_instance_matrix(instance, _matrix(matrix, f"instance '{self.names[instance]}'"))

    def prepare(self, settings) -> _core.Scene:
        """Builds (or, after set_matrix, updates) the BVH for `settings` (a RenderSettings: its alpha_min and
        bound_scale size the Gaussians' bounds) and returns the engine's scene, which render and the backward
        pass of training trace."""
        self._native.prepare(settings.alpha_min, settings.bound_scale)
        return self._native

    def _place(self, kind: str, prototype: int, matrix, name: str, lit: bool = False) -> int:
        instance = self._native.add_instance(kind, prototype, _matrix(matrix, f"{kind} '{name}'"), lit)
        self.names[instance] = name
        return instance

    @property
    def material_count(self) -> int:
        return self._native.material_count

    @property
    def instance_count(self) -> int:
        return self._native.instance_count

    @property
    def gaussian_count(self) -> int:
        return self._native.gaussian_count

    @property
    def memory_bytes(self) -> int:
        return self._native.memory_bytes
