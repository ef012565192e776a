"""glTF 2.0 (.glb, or .gltf with its buffers) with `KHR_gaussian_splatting`, read and written (as .glb) directly:
the container is a JSON chunk and a binary chunk, smaller to read here than to adapt a general glTF library to.

Each POINTS primitive (mode 0) whose extensions hold `KHR_gaussian_splatting` is a set of Gaussians:
  POSITION                                     VEC3
  KHR_gaussian_splatting:ROTATION              VEC4, unit quaternion x y z w
  KHR_gaussian_splatting:SCALE                 VEC3, linear
  KHR_gaussian_splatting:OPACITY               SCALAR, 0..1
  KHR_gaussian_splatting:SH_DEGREE_l_COEF_n    VEC3, the real SH coefficients of the 3DGS convention (l = 0..3)
Accessors may be of any component type glTF allows, normalised integers included, and sparse. The extension's
`colorSpace` is srgb_rec709_display (the default) or lin_rec709_display. A primitive may instead carry its
Gaussians as SPZ bytes in a buffer view (`KHR_gaussian_splatting_compression_spz`, or its `_2` revision, which the
writer writes): the stream is unpacked in LUF axes (x left, y up, z front), as the extension prescribes, which is
SPZ's own RUB turned half about y; the primitive's accessors then hold no data, only the count.
Every primitive is placed by its node's world transform, and the primitives of the scene are concatenated.
glTF's axes (x right, y up, z toward the viewer) are turned into the 3DGS PLY convention (RDF), as SPZ's are.
"""

from __future__ import annotations

import base64
import json
import os
import struct
from pathlib import Path

import numpy as np

from ..cloud import GaussianCloud
from ..transform import transform_cloud
from .errors import SplatFileError
from .files import write_atomically
from .spz import decode_spz, encode_spz, turn_rdf_luf, turn_rub_rdf

GLB_MAGIC = b"glTF"
EXTENSION = "KHR_gaussian_splatting"
SPZ_EXTENSIONS = ("KHR_gaussian_splatting_compression_spz", "KHR_gaussian_splatting_compression_spz_2")
SPZ_EXTENSION = SPZ_EXTENSIONS[1]  # the one written
COMPRESSIONS = ("none", "spz")
# SPZ version of the streams written: gzip, the revision the extension names (SPZ library 2.0) and every reader takes.
_SPZ_VERSION = 3
PREFIX = EXTENSION + ":"
SRGB, LINEAR = "srgb_rec709_display", "lin_rec709_display"
COLOUR_SPACES = (SRGB, LINEAR)
POINTS = 0
_GLB_HEADER = struct.Struct("<4sII")
_CHUNK_HEADER = struct.Struct("<I4s")
_JSON_CHUNK, _BIN_CHUNK = b"JSON", b"BIN\x00"
_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_FLOAT = 5126


# ------------------------------------------------------------------------------------------------- reading

def read_gltf(path, source: str) -> tuple[GaussianCloud, str]:
    """The Gaussians of every splat primitive of the file's scene, in RDF axes, and their colour space."""
    data = Path(path).read_bytes()
    if data[:4] == GLB_MAGIC:
        document, binary = _split_glb(data, source)
    else:
        document, binary = _parse_json(data, source, "glTF JSON"), None
    return _Document(document, binary, Path(path).parent, source).gaussians()


def _split_glb(data: bytes, source: str) -> tuple[dict, memoryview | None]:
    if len(data) < _GLB_HEADER.size + _CHUNK_HEADER.size:
        raise SplatFileError(source, f"GLB header: {len(data)} bytes, too short for a header and a JSON chunk")
    _, version, length = _GLB_HEADER.unpack_from(data)
    if version != 2:
        raise SplatFileError(source, f"GLB header field 'version': {version}, expected 2")
    if length > len(data):
        raise SplatFileError(source, f"GLB header field 'length': {length} bytes, the file holds {len(data)} "
                                     "(truncated)")
    chunks, offset = {}, _GLB_HEADER.size
    while offset + _CHUNK_HEADER.size <= length:
        size, kind = _CHUNK_HEADER.unpack_from(data, offset)
        start = offset + _CHUNK_HEADER.size
        if start + size > length:
            raise SplatFileError(source, f"GLB chunk {kind!r} at byte {offset}: {size} bytes run past the end "
                                         f"({length} bytes; truncated)")
        chunks.setdefault(kind, memoryview(data)[start:start + size])  # a view: the binary chunk is most of the file
        offset = start + size + (-size % 4)
    if _JSON_CHUNK not in chunks:
        raise SplatFileError(source, "GLB: no JSON chunk")
    return _parse_json(bytes(chunks[_JSON_CHUNK]), source, "GLB JSON chunk"), chunks.get(_BIN_CHUNK)


def _parse_json(data: bytes, source: str, what: str) -> dict:
    try:
        document = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise SplatFileError(source, f"{what}: not JSON ({error})") from None
    if not isinstance(document, dict):
        raise SplatFileError(source, f"{what}: expected an object at the top level")
    return document


class _Document:
    """A parsed glTF document: typed access to its arrays, with errors naming the element."""

    def __init__(self, document: dict, binary: memoryview | None, folder: Path, source: str):
        self.document, self.binary, self.folder, self.source = document, binary, folder, source
        self.buffers: dict[int, bytes] = {}

    def fail(self, where: str, problem: str):
        raise SplatFileError(self.source, f"{where}: {problem}")

    def item(self, kind: str, index, where: str) -> dict:
        items = self.document.get(kind, [])
        if not isinstance(items, list) or isinstance(index, bool) or not isinstance(index, int) \
                or not 0 <= index < len(items) or not isinstance(items[index], dict):
            self.fail(where, f"{kind} index {index!r} does not name one of the {kind} ({len(items)})")
        return items[index]

    def integer(self, value, where: str, low: int = 0, high: int = 2 ** 53) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            self.fail(where, f"{value!r} is not an integer in {low}..{high}")
        return value

    # -------------------------------------------------------------------------------------- scene graph

    def gaussians(self) -> tuple[GaussianCloud, str]:
        parts, spaces = [], set()
        for node_index, world in self.mesh_nodes():
            node = self.item("nodes", node_index, f"node {node_index}")
            mesh = self.item("meshes", node["mesh"], f"node {node_index} field 'mesh'")
            for p, primitive in enumerate(mesh.get("primitives", [])):
                where = f"mesh {node['mesh']} primitive {p}"
                extension = (primitive.get("extensions") or {}).get(EXTENSION) if isinstance(primitive, dict) \
                    else None
                if not isinstance(extension, dict):
                    continue
                if primitive.get("mode", 4) != POINTS:
                    self.fail(where, f"field 'mode' is {primitive.get('mode', 4)}; Gaussians are POINTS (0)")
                space = extension.get("colorSpace", SRGB)
                if space not in COLOUR_SPACES:
                    self.fail(f"{where} extension '{EXTENSION}'", f"colorSpace {space!r} is not one of "
                                                                   f"{', '.join(COLOUR_SPACES)}")
                spaces.add(space)
                cloud = self.primitive(primitive, extension, where)
                placed = cloud if np.array_equal(world, np.eye(4)) else transform_cloud(cloud, world)
                parts.append(turn_rub_rdf(placed))
        if not parts:
            self.fail("glTF", f"no POINTS primitive with the '{EXTENSION}' extension in the scene")
        if len(spaces) > 1:
            self.fail("glTF", f"primitives in different colour spaces ({', '.join(sorted(spaces))})")
        if len(parts) == 1:
            return parts[0], spaces.pop()
        degree = max(c.sh_degree for c in parts)
        parts = [c.with_sh_degree(degree) for c in parts]
        cloud = GaussianCloud(*(np.concatenate([getattr(c, f) for c in parts])
                                for f in ("means", "scales", "rotations", "opacities", "sh")), source=self.source)
        return cloud, spaces.pop()

    def mesh_nodes(self):
        """(node index, 4x4 world matrix) of every node with a mesh in the default scene (or every root)."""
        nodes = self.document.get("nodes", [])
        scenes = self.document.get("scenes")
        if isinstance(scenes, list) and scenes:
            scene = self.item("scenes", self.document.get("scene", 0), "field 'scene'")
            roots = scene.get("nodes", [])
        else:
            children = {c for n in nodes if isinstance(n, dict) for c in n.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        stack = [(root, np.eye(4), 0) for root in roots]
        visited = set()
        while stack:
            index, parent, depth = stack.pop()
            node = self.item("nodes", index, f"node {index}")
            if index in visited:
                self.fail(f"node {index}", "appears twice in the scene graph (a cycle, or two parents)")
            visited.add(index)
            world = parent @ self.local_matrix(node, f"node {index}")
            if "mesh" in node:
                yield index, world
            for child in node.get("children", []):
                stack.append((child, world, depth + 1))

    def local_matrix(self, node: dict, where: str) -> np.ndarray:
        if "matrix" in node:
            matrix = self.numbers(node["matrix"], 16, f"{where} field 'matrix'")
            return matrix.reshape(4, 4).T  # column-major
        translation = self.numbers(node.get("translation", [0, 0, 0]), 3, f"{where} field 'translation'")
        x, y, z, w = self.numbers(node.get("rotation", [0, 0, 0, 1]), 4, f"{where} field 'rotation'")
        scale = self.numbers(node.get("scale", [1, 1, 1]), 3, f"{where} field 'scale'")
        rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                             [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                             [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        matrix = np.eye(4)
        matrix[:3, :3] = rotation * scale
        matrix[:3, 3] = translation
        return matrix

    def numbers(self, value, length: int, where: str) -> np.ndarray:
        try:
            array = np.asarray(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            array = np.empty(0)
        if array.size != length or not np.isfinite(array).all():
            self.fail(where, f"expected {length} finite numbers")
        return array

    # ----------------------------------------------------------------------------------------- primitive

    def primitive(self, primitive: dict, extension: dict, where: str) -> GaussianCloud:
        compressed = next(((name, e) for name in SPZ_EXTENSIONS
                           for e in [(extension.get("extensions") or {}).get(name)
                                     or (primitive.get("extensions") or {}).get(name)] if isinstance(e, dict)),
                          None)
        attributes = primitive.get("attributes")
        if compressed is not None:
            name, spz = compressed
            view = self.buffer_view(spz.get("bufferView"), f"{where} extension '{name}' field 'bufferView'")
            # The extension unpacks the stream in LUF axes, a half turn about y from SPZ's own RUB.
            cloud = turn_rdf_luf(decode_spz(bytes(view), self.source))
            if isinstance(attributes, dict) and "POSITION" in attributes:
                accessor = self.item("accessors", attributes["POSITION"], f"{where} attribute 'POSITION'")
                if accessor.get("count") != len(cloud):
                    self.fail(f"{where} attribute 'POSITION'", f"accessor count {accessor.get('count')!r}, the "
                                                               f"SPZ stream holds {len(cloud)} points")
            return cloud
        if not isinstance(attributes, dict):
            self.fail(where, "field 'attributes' is missing")
        required = ("POSITION", PREFIX + "ROTATION", PREFIX + "SCALE", PREFIX + "OPACITY",
                    PREFIX + "SH_DEGREE_0_COEF_0")
        for name in required:
            if name not in attributes:
                self.fail(where, f"attribute '{name}' is missing")
        means = self.accessor(attributes["POSITION"], 3, f"{where} attribute 'POSITION'")
        n = len(means)

        def attribute(name: str, width: int, copy: bool = True) -> np.ndarray:
            values = self.accessor(attributes[name], width, f"{where} attribute '{name}'", copy)
            if len(values) != n:
                self.fail(f"{where} attribute '{name}'", f"{len(values)} values, POSITION has {n}")
            return values

        xyzw = attribute(PREFIX + "ROTATION", 4)
        # The SH coefficients may stay views of the file's bytes: _interleaved copies them into the cloud's array.
        coefficients = [attribute(PREFIX + "SH_DEGREE_0_COEF_0", 3, copy=False)]
        for degree in (1, 2, 3):
            names = [f"{PREFIX}SH_DEGREE_{degree}_COEF_{k}" for k in range(2 * degree + 1)]
            present = [name in attributes for name in names]
            if not any(present):
                break
            if not all(present):
                self.fail(where, f"SH degree {degree} is incomplete: attribute "
                                 f"'{names[present.index(False)]}' is missing")
            coefficients += [attribute(name, 3, copy=False) for name in names]
        return GaussianCloud(means, attribute(PREFIX + "SCALE", 3), xyzw[:, [3, 0, 1, 2]],
                             attribute(PREFIX + "OPACITY", 1)[:, 0], _interleaved(coefficients),
                             source=self.source)

    def accessor(self, index, width: int, where: str, copy: bool = True) -> np.ndarray:
        """The accessor's values (count, width) as float32, normalised integers mapped to -1..1 or 0..1. With
        copy=False, float32 values may be a read-only view of the buffer."""
        accessor = self.item("accessors", index, where)
        where = f"{where} (accessor {index})"
        kind = accessor.get("type")
        if _WIDTHS.get(kind) != width:
            self.fail(where, f"type {kind!r}, expected {'SCALAR' if width == 1 else f'VEC{width}'}")
        component = _COMPONENTS.get(accessor.get("componentType"))
        if component is None:
            self.fail(where, f"componentType {accessor.get('componentType')!r} is none of glTF's")
        dtype = np.dtype(component).newbyteorder("<")
        count = self.integer(accessor.get("count"), f"{where} field 'count'", 0, 1 << 40)
        if "bufferView" in accessor:
            view = self.buffer_view(accessor["bufferView"], f"{where} field 'bufferView'")
            stride = self.item("bufferViews", accessor["bufferView"], where).get("byteStride") or \
                width * dtype.itemsize
            offset = self.integer(accessor.get("byteOffset", 0), f"{where} field 'byteOffset'")
            stride = self.integer(stride, f"{where} bufferView field 'byteStride'", 1, 252)
            end = offset + (count - 1) * stride + width * dtype.itemsize if count else offset
            if end > len(view):
                self.fail(where, f"{count} values of {width} x {dtype.name} from byte {offset} (stride {stride}) "
                                 f"need {end} bytes; the buffer view holds {len(view)}")
            raw = np.ndarray((count, width), dtype, view, offset, (stride, dtype.itemsize)) if count else \
                np.zeros((0, width), dtype)
            values = raw.astype(np.float32, copy=copy or "sparse" in accessor)  # sparse values are written
        else:
            values = np.zeros((count, width), np.float32)
        if "sparse" in accessor:
            self.apply_sparse(values, accessor["sparse"], dtype, width, where)
        if accessor.get("normalized"):
            if dtype.kind == "f" or dtype == np.uint32:
                self.fail(where, f"'normalized' is not allowed on {dtype.name} components")
            values = np.maximum(values / np.float32(np.iinfo(dtype).max), np.float32(-1.0))
        return values

    def apply_sparse(self, values: np.ndarray, sparse, dtype, width: int, where: str) -> None:
        where = f"{where} field 'sparse'"
        if not isinstance(sparse, dict):
            self.fail(where, "expected an object")
        count = self.integer(sparse.get("count"), f"{where}.count", 1, len(values))
        indices, replacements = sparse.get("indices") or {}, sparse.get("values") or {}
        index_type = _COMPONENTS.get(indices.get("componentType"))
        if index_type not in (np.uint8, np.uint16, np.uint32):
            self.fail(f"{where}.indices", f"componentType {indices.get('componentType')!r} is not unsigned")
        positions = self.packed(indices, np.dtype(index_type), 1, count, f"{where}.indices")[:, 0]
        if positions.size and positions.max() >= len(values):
            self.fail(f"{where}.indices", f"index {positions.max()} is past the accessor's {len(values)} values")
        values[positions.astype(np.intp)] = self.packed(replacements, dtype, width, count, f"{where}.values")

    def packed(self, block: dict, dtype, width: int, count: int, where: str) -> np.ndarray:
        view = self.buffer_view(block.get("bufferView"), f"{where} field 'bufferView'")
        offset = self.integer(block.get("byteOffset", 0), f"{where} field 'byteOffset'")
        dtype = np.dtype(dtype).newbyteorder("<")
        if offset + count * width * dtype.itemsize > len(view):
            self.fail(where, f"{count} values need {offset + count * width * dtype.itemsize} bytes; the buffer view "
                             f"holds {len(view)}")
        return np.frombuffer(view, dtype, count * width, offset).reshape(count, width).astype(np.float32)

    def buffer_view(self, index, where: str) -> memoryview:
        view = self.item("bufferViews", index, where)
        buffer = self.buffer(view.get("buffer"), f"{where} (bufferView {index})")
        offset = self.integer(view.get("byteOffset", 0), f"bufferView {index} field 'byteOffset'")
        length = self.integer(view.get("byteLength"), f"bufferView {index} field 'byteLength'")
        if offset + length > len(buffer):
            self.fail(f"bufferView {index}", f"bytes {offset}..{offset + length} run past buffer "
                                             f"{view.get('buffer')} ({len(buffer)} bytes; truncated)")
        return memoryview(buffer)[offset:offset + length]

    def buffer(self, index, where: str) -> bytes:
        if index in self.buffers:
            return self.buffers[index]
        buffer = self.item("buffers", index, where)
        uri = buffer.get("uri")
        if uri is None:
            if index != 0 or self.binary is None:
                self.fail(f"buffer {index}", "has no 'uri' and the file has no GLB binary chunk")
            data = self.binary
        elif not isinstance(uri, str):
            self.fail(f"buffer {index}", f"field 'uri' is {uri!r}, not a string")
        elif uri.startswith("data:"):
            try:
                data = base64.b64decode(uri.split(",", 1)[1], validate=True)
            except (IndexError, ValueError):
                self.fail(f"buffer {index}", "field 'uri' is a data URI that is not base64")
        else:
            if Path(uri).name != uri:
                self.fail(f"buffer {index}", f"uri {uri!r} is not a file beside the glTF")
            try:
                data = (self.folder / uri).read_bytes()
            except OSError as error:
                self.fail(f"buffer {index}", f"'{uri}' cannot be read ({error.strerror})")
        length = self.integer(buffer.get("byteLength"), f"buffer {index} field 'byteLength'")
        if length > len(data):
            self.fail(f"buffer {index}", f"field 'byteLength' is {length}, the data holds {len(data)} bytes "
                                         "(truncated)")
        self.buffers[index] = data
        return data


def _interleaved(coefficients: list[np.ndarray], block: int = 1 << 14) -> np.ndarray:
    """SH (N, K, 3) float32 from K arrays (N, 3). Filled a block of Gaussians at a time, so that the K strided
    writes into each block stay in cache (a whole-array np.stack writes all of memory K times)."""
    n = len(coefficients[0])
    sh = np.empty((n, len(coefficients), 3), np.float32)
    for start in range(0, n, block):
        for k, values in enumerate(coefficients):
            sh[start:start + block, k] = values[start:start + block]
    return sh


# ------------------------------------------------------------------------------------------------- writing

def write_glb(cloud: GaussianCloud, path, *, colour_space: str = SRGB, compress: str = "none") -> None:
    """Write the cloud as a .glb, atomically: one POINTS primitive with float accessors, or with compress="spz" its
    Gaussians as one SPZ stream (KHR_gaussian_splatting_compression_spz_2, SPZ's quantisation and defaults)."""
    if colour_space not in COLOUR_SPACES:
        raise SplatFileError(path, f"colour space {colour_space!r} is not one of {', '.join(COLOUR_SPACES)}")
    if compress not in COMPRESSIONS:
        raise SplatFileError(path, f"compression {compress!r} is not one of {', '.join(COMPRESSIONS)}")
    gltf = turn_rub_rdf(cloud)
    extension = {"kernel": "ellipse", "colorSpace": colour_space}
    used, required = [EXTENSION], []
    if compress == "spz":
        spz_stream = encode_spz(turn_rdf_luf(gltf), os.fspath(path), version=_SPZ_VERSION)
        gltf = turn_rdf_luf(decode_spz(spz_stream, os.fspath(path)))  # what a reader gets, for POSITION's bounds
        extension["extensions"] = {SPZ_EXTENSION: {"bufferView": 0}}
        used.append(SPZ_EXTENSION)
        required.append(SPZ_EXTENSION)  # the accessors hold no data of their own
    columns = {"POSITION": gltf.means, PREFIX + "ROTATION": gltf.rotations[:, [1, 2, 3, 0]],
               PREFIX + "SCALE": gltf.scales, PREFIX + "OPACITY": gltf.opacities[:, None]}
    for k in range(gltf.sh.shape[1]):
        degree = int(np.sqrt(k))
        columns[f"{PREFIX}SH_DEGREE_{degree}_COEF_{k - degree * degree}"] = gltf.sh[:, k]
    binary, views, accessors, attributes = bytearray(), [], [], {}
    if compress == "spz":
        views.append({"buffer": 0, "byteOffset": 0, "byteLength": len(spz_stream)})
        binary += spz_stream
    for name, values in columns.items():
        values = np.ascontiguousarray(values, "<f4")
        width = values.shape[1]
        accessor = {"componentType": _FLOAT, "count": len(values), "type": "SCALAR" if width == 1 else f"VEC{width}"}
        if name == "POSITION" and len(values):  # glTF requires POSITION's bounds
            accessor |= {"min": values.min(0).tolist(), "max": values.max(0).tolist()}
        if compress == "none":
            accessor["bufferView"] = len(views)
            views.append({"buffer": 0, "byteOffset": len(binary), "byteLength": values.nbytes})
            binary += values.tobytes()
        attributes[name] = len(accessors)
        accessors.append(accessor)
    document = {"asset": {"version": "2.0", "generator": "splatray"}, "extensionsUsed": used,
                "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
                "meshes": [{"primitives": [{"mode": POINTS, "attributes": attributes,
                                            "extensions": {EXTENSION: extension}}]}],
                "buffers": [{"byteLength": len(binary)}], "bufferViews": views, "accessors": accessors}
    if required:
        document["extensionsRequired"] = required
    write_atomically(path, lambda stream: stream.write(glb_bytes(document, bytes(binary))))


def glb_bytes(document: dict, binary: bytes) -> bytes:
    """A GLB container of the JSON document and its binary chunk, each padded to 4 bytes."""
    text = json.dumps(document, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = _CHUNK_HEADER.pack(len(text), _JSON_CHUNK) + text + _CHUNK_HEADER.pack(len(binary), _BIN_CHUNK) + binary
    return _GLB_HEADER.pack(GLB_MAGIC, 2, _GLB_HEADER.size + len(chunks)) + chunks
