"""glTF 2.0 (.glb, .gltf): one mesh per library object, instanced with EXT_mesh_gpu_instancing.

Layout of the file (with a palette, the default):

- under a root node "assemblage", one node per library object that has instances (named after
  it), and under that one node per palette colour its instances use, named "<object> #rrggbb":
  its `EXT_mesh_gpu_instancing` attributes are TRANSLATION (VEC3 float), ROTATION (VEC4 float
  unit quaternion x, y, z, w), SCALE (VEC3 float, uniform) and `_COLOR_0` (VEC3 float);
- one material per palette colour (`palette.palette`, at most 256 colours chosen from the
  objects' colours), rough and non-metallic, its base colour the palette colour (linear);
- one mesh per (library object, palette colour), split along sharp edges with vertex normals
  (`render.shading.object_mesh`, as the preview shades it); the meshes of one object share
  their vertex and index data.

An instance's colour is the material's base colour times its `_COLOR_0`, exactly its own colour
(linear, glTF's colour space, converted from the assemblage's sRGB values): `_COLOR_0` is the
object's colour divided by its palette colour, close to white. three.js' GLTFLoader (and so
NiceGUI's `ui.scene`) reads `_COLOR_0` as `InstancedMesh.instanceColor`, which multiplies the
material's colour: it shows every object in its exact colour. Viewers that ignore the custom
attribute (Blender's importer among them) show the palette colour, within the palette's error.
With `palette=None` the file has one white material and `_COLOR_0` is the colour itself: three.js
shows the same, other viewers white objects.

Coordinates are the assemblage's world coordinates as they are (metres in glTF's terms): an image
assemblage lies in the plane z = 0 facing +z, which a Y-up viewer shows upright, facing its
default camera. The file is written directly (no glTF library). From `jit.JIT_MIN` instances on,
a compiled pass (`_fill_kernel`) writes every instance's attributes straight into its node's runs
of one preallocated buffer (a counting sort by node, in instance order as the stable sort of the
NumPy path), a chunk of instances at a time (their half-turns computed per chunk), into one
huge-page-aligned block (`blocks.carve`), and the buffer is written in one piece; the colours'
linear values are `common.linear_colours` (compiled, bit for bit `srgb_to_linear`). The count and
the fill run over parts of the instances at once, in threads (`jit.split`): each part counts its
instances per node, and writes them from where the parts before it end in each node's runs, so
the bytes are those of one pass whatever the number of threads. Below that,
or without numba, NumPy sorts records of the attributes and the buffer is written array by
array. Both give the same bytes.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np

from assemblage import jit
from assemblage.blocks import carve
from assemblage.export.common import (
    ExportError,
    atomic_path,
    check_assemblage,
    half_turns,
    instance_order,
    instance_quaternions,
    lies_flat,
    linear_colours,
)
from assemblage.export.palette import DEFAULT_SIZE
from assemblage.export.palette import palette as choose_palette
from assemblage.render.shading import object_mesh

EXTENSION = "EXT_mesh_gpu_instancing"
FLOAT, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4


def write_gltf(
    assemblage,
    path: str | os.PathLike,
    *,
    binary: bool | None = None,
    palette: int | None = DEFAULT_SIZE,
) -> Path:
    """Write `assemblage` as glTF 2.0 with GPU instancing.

    Parameters
    ----------
    path : `.glb` (one binary file) or `.gltf` (JSON with its buffer in `<stem>.bin` beside it).
    binary : force GLB (True) or JSON + .bin (False); by default the suffix decides.
    palette : the most materials (palette colours) instances are grouped by; None or 0: one
        white material (only viewers that read `_COLOR_0` show colours).

    Returns
    -------
    The path written.
    """
    path = Path(path)
    if binary is None:
        suffix = path.suffix.lower()
        if suffix not in (".glb", ".gltf"):
            raise ExportError(f"{path}: a glTF file name ends in .glb or .gltf")
        binary = suffix == ".glb"
    doc, chunks = gltf_document(assemblage, palette=palette)
    length = sum(len(c) for c in chunks)
    if length:
        doc["buffers"] = [{"byteLength": length}]
    if binary:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            _write_glb(f, doc, chunks, length)
        return path
    if length:
        bin_path = path.with_suffix(".bin")
        doc["buffers"][0]["uri"] = bin_path.name
        with atomic_path(bin_path) as tmp, open(tmp, "wb") as f:
            for chunk in chunks:  # as they are, not joined into a copy first
                f.write(chunk)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return path


def gltf_document(
    assemblage, *, palette: int | None = DEFAULT_SIZE
) -> tuple[dict, list[bytes | memoryview]]:
    """The glTF JSON (without `buffers`) and the binary buffer's pieces (bytes-like), each 4-byte
    aligned."""
    from assemblage import __version__

    a = assemblage
    library = a.library
    k = len(library)
    check_assemblage(a)
    if palette is not None and (int(palette) != palette or palette < 0):
        raise ExportError(f"palette must be a number of colours >= 0, not {palette!r}")
    builder = _Buffer()
    exact = linear_colours(a.colour)
    if palette:
        colours, group = choose_palette(exact, int(palette))
    else:
        colours, group = np.ones((1, 3), np.float32), np.zeros(len(a), np.int32)
    p = len(colours)
    names = _hexes(colours) if palette else []
    compiled = jit.wanted(len(a))
    if compiled:  # the nodes' runs counted here, their attributes written by `_fill_kernel`
        parts = jit.parts(len(a), FILL_SPLIT_MIN)
        counts = _counts(a.kind, group, p, k * p, parts)
        starts = np.zeros(k * p + 1, np.int64)
        np.cumsum(counts.sum(axis=0), out=starts[1:])
    else:
        translation, rotation, scale, instance_colour, starts = _sorted_attributes(
            a, exact, colours if palette else None, group, p
        )

    doc: dict = {
        "asset": {"version": "2.0", "generator": f"assemblage {__version__}"},
        "scene": 0,
        "scenes": [{"name": "assemblage", "nodes": [0]}],
        "nodes": [{"name": "assemblage", "children": []}],
    }
    meshes, nodes, materials = [], doc["nodes"], {}
    for j, obj in enumerate(library):
        used = [c for c in range(p) if starts[j * p + c + 1] > starts[j * p + c]]
        if not used:
            continue
        vertices, normals, faces = object_mesh(obj)
        index_type = UNSIGNED_SHORT if len(vertices) < 65536 else UNSIGNED_INT
        indices = faces.astype(np.uint16 if index_type == UNSIGNED_SHORT else np.uint32)
        geometry = {
            "attributes": {
                "POSITION": builder.accessor(vertices, "VEC3", ARRAY_BUFFER, bounds=True),
                "NORMAL": builder.accessor(normals, "VEC3", ARRAY_BUFFER),
            },
            "indices": builder.accessor(
                indices.reshape(-1), "SCALAR", ELEMENT_ARRAY_BUFFER, component=index_type
            ),
            "mode": TRIANGLES,
        }
        parent = nodes[0]
        if palette:
            nodes[0]["children"].append(len(nodes))
            parent = {"name": obj.name, "children": []}
            nodes.append(parent)
        for c in used:
            # This node's instances: a run of the sorted instances.
            these = slice(int(starts[j * p + c]), int(starts[j * p + c + 1]))
            material = materials.setdefault(c, len(materials))
            meshes.append({"name": obj.name, "primitives": [{**geometry, "material": material}]})
            if compiled:  # room in the buffer, filled below
                count = these.stop - these.start
                attributes = {
                    name: builder.reserve(j * p + c, count, type_)
                    for name, type_ in _INSTANCE_ATTRIBUTES
                }
            else:
                attributes = {
                    "TRANSLATION": builder.accessor(translation[these], "VEC3"),
                    "ROTATION": builder.accessor(rotation[these], "VEC4"),
                    "SCALE": builder.accessor(scale[these], "VEC3"),
                    "_COLOR_0": builder.accessor(instance_colour[these], "VEC3"),
                }
            parent["children"].append(len(nodes))
            nodes.append(
                {
                    "name": f"{obj.name} {names[c]}" if palette else obj.name,
                    "mesh": len(meshes) - 1,
                    "extensions": {EXTENSION: {"attributes": attributes}},
                }
            )
    if not nodes[0]["children"]:
        del nodes[0]["children"]
    if meshes:
        doc["extensionsUsed"] = [EXTENSION]
        doc["extensionsRequired"] = [EXTENSION]
        doc["meshes"] = meshes
        doc["materials"] = [
            {
                "name": f"palette {names[c]}" if palette else "instance colour",
                "pbrMetallicRoughness": {
                    "baseColorFactor": [*colours[c].astype(float).tolist(), 1.0],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 0.7,
                },
            }
            for c in sorted(materials, key=materials.get)
        ]
        doc["bufferViews"] = builder.views
        doc["accessors"] = builder.accessors
        if compiled:
            _fill(a, exact, colours if palette else None, group, p, builder, parts, counts)
    doc["asset"]["extras"] = {"objects": len(a), "library": library.names, "meta": _plain(a.meta)}
    if getattr(a, "canvas", None) is not None:  # what the meta held before CanvasInfo
        doc["asset"]["extras"]["canvas"] = _plain(a.canvas.to_dict())
    if getattr(a, "coverage", None) is not None:
        doc["asset"]["extras"]["coverage"] = float(a.coverage)
    return doc, builder.chunks


def _sorted_attributes(a, exact: np.ndarray, colours: np.ndarray | None, group, p: int):
    """Every instance's translation, rotation, scale (VEC3) and `_COLOR_0` in the nodes' order
    (kind, then its colour's `group` of `p`), and where each node's run starts: (k·p + 1,), in
    NumPy passes. `colours` None: no palette (`_COLOR_0` is the colour)."""
    order, starts = instance_order(a.kind.astype(np.int64) * p + group, len(a.library) * p)
    # Every instance's attributes side by side in one record (translation, rotation, scale,
    # colour), sorted into the nodes' order by one gather of records: each instance costs one
    # cache line rather than one per attribute (a million instances lie scattered over ~600
    # nodes). Then each attribute of every node at once, contiguous, so that a node's accessors
    # are views of a run of them. The records' fields are opaque bytes: NumPy copies a field of
    # (k,) 12-byte items ~2x faster than a (k, 3) float column.
    records = np.empty(len(a), _RECORD)
    records["translation"] = _items(a.position)
    records["rotation"] = _items(instance_quaternions(a))
    records["scale"] = a.scale
    records["colour"] = _items(exact)
    records = np.take(records, order)
    translation = _floats(records["translation"], 3)
    rotation = _floats(records["rotation"], 4)
    scale = np.repeat(records["scale"][:, None], 3, axis=1)
    instance_colour = _floats(records["colour"], 3)
    del records
    if colours is not None:  # the instance's colour over its material's: close to white
        sorted_group = np.take(group, order)
        divisor = np.where(colours > 0, np.maximum(colours, np.float32(1e-30)), 1)
        flat = instance_colour.reshape(-1)
        flat /= np.take(divisor.astype(np.float32), sorted_group, axis=0).reshape(-1)
        black = colours <= 0
        if black.any():
            instance_colour[np.take(black, sorted_group, axis=0)] = 1.0
    return translation, rotation, scale, instance_colour, starts


# -- compiled path (numba, `assemblage.jit`) ------------------------------------------------------
#: The per-instance accessors of a node, in the order the NumPy path adds them.
_INSTANCE_ATTRIBUTES = (
    ("TRANSLATION", "VEC3"),
    ("ROTATION", "VEC4"),
    ("SCALE", "VEC3"),
    ("_COLOR_0", "VEC3"),
)
_ZERO, _WHITE, _TINY = np.float32(0), np.float32(1), np.float32(1e-30)


@jit.kernel
def _count_kernel(kind, group, p, counts):  # pragma: no cover - compiled
    """How many instances each node (kind · p + palette colour) has."""
    for i in range(kind.shape[0]):
        counts[kind[i] * p + group[i]] += 1


@jit.kernel
def _fill_kernel(
    kind, group, p, position, cos, sin, quat, scale, exact, divisor, black, slots, out
):  # pragma: no cover - compiled
    """Every instance's attributes written into its node's runs of the buffer `out` (float32),
    in instance order within a node (a counting sort, as `instance_order`'s stable one):
    `slots[node]` holds the float offsets of its four runs (translation, rotation, scale,
    colour) and is advanced past each instance written. The rotation is (0, 0, copysign(sin,
    cos), |cos|) of the half angles where `quat` is empty (flat objects), else `quat[i]`; the
    colour is exact / divisor of its palette colour (1 where that is black), or exact where
    `divisor` is empty (no palette)."""
    flat = quat.shape[0] == 0
    grouped = divisor.shape[0] > 0
    for i in range(kind.shape[0]):
        colour = group[i]
        node = kind[i] * p + colour
        o = slots[node, 0]
        slots[node, 0] = o + 3
        out[o] = position[i, 0]
        out[o + 1] = position[i, 1]
        out[o + 2] = position[i, 2]
        o = slots[node, 1]
        slots[node, 1] = o + 4
        if flat:
            out[o] = _ZERO
            out[o + 1] = _ZERO
            out[o + 2] = np.copysign(sin[i], cos[i])
            out[o + 3] = np.abs(cos[i])
        else:
            out[o] = quat[i, 0]
            out[o + 1] = quat[i, 1]
            out[o + 2] = quat[i, 2]
            out[o + 3] = quat[i, 3]
        o = slots[node, 2]
        slots[node, 2] = o + 3
        s = scale[i]
        out[o] = s
        out[o + 1] = s
        out[o + 2] = s
        o = slots[node, 3]
        slots[node, 3] = o + 3
        for c in range(3):
            v = exact[i, c]
            if grouped:
                v = _WHITE if black[colour, c] else v / divisor[colour, c]
            out[o + c] = v


#: Instances per call of `_fill_kernel`: their half-turn cosines and sines fit in the cache.
FILL_CHUNK = 1 << 14
#: Fewest instances a thread of the compiled count and fill is given (`jit.parts`).
FILL_SPLIT_MIN = jit.SPLIT_MIN


def _counts(kind, group, p: int, nodes: int, parts) -> np.ndarray:
    """(len(parts), nodes) how many instances of each part of the instances each node has (one
    row per part, counted at once in threads)."""
    counts = np.zeros((max(len(parts), 1), nodes), np.int64)

    row = {start: i for i, (start, _) in enumerate(parts)}

    def count(start: int, stop: int) -> None:
        _count_kernel(kind[start:stop], group[start:stop], p, counts[row[start]])

    jit.split(count, parts)
    return counts


def _fill(
    a, exact: np.ndarray, colours: np.ndarray | None, group, p: int, builder, parts, counts
) -> None:
    """The instances' attributes written into the runs `builder.reserve` kept for them, in one
    pass over the instances, a chunk at a time (the buffer becomes one chunk). The passes over
    `parts` of the instances run at once in threads, each from its own slots: a node's run for
    a part starts after its instances of the parts before (`counts`, one row per part), so each
    instance lands where one pass would put it."""
    base = np.zeros((len(a.library) * p, 4), np.int64)
    for node, chunks in builder.reserved.items():
        base[node] = [builder.offsets[i] // 4 for i in chunks]
    out = builder.pack().view(np.float32)
    flat = lies_flat(a)
    quat = np.zeros((0, 4), np.float32) if flat else np.ascontiguousarray(instance_quaternions(a))
    if colours is None:
        divisor, black = np.zeros((0, 3), np.float32), np.zeros((0, 3), bool)
    else:
        divisor = np.where(colours > 0, np.maximum(colours, _TINY), 1).astype(np.float32)
        black = colours <= 0
    # Floats per instance in each of a node's four runs (translation, rotation, scale, colour).
    widths = np.array([3, 4, 3, 3], np.int64)
    before = np.cumsum(counts, axis=0) - counts  # each node's instances in the parts before
    row = {start: i for i, (start, _) in enumerate(parts)}

    def fill(start: int, stop: int) -> None:
        slots = base + before[row[start]][:, None] * widths
        if flat:  # each chunk's (cos, sin) of the half angles, computed before its kernel call
            turns = np.empty(FILL_CHUNK, np.float32), np.empty(FILL_CHUNK, np.float32)
        else:
            cos = sin = np.zeros(0, np.float32)
        for at in range(start, stop, FILL_CHUNK):
            run = slice(at, min(at + FILL_CHUNK, stop))
            if flat:
                size = run.stop - run.start
                cos, sin = half_turns(a.angle[run], (turns[0][:size], turns[1][:size]))
            _fill_kernel(
                a.kind[run],
                group[run],
                p,
                a.position[run],
                cos,
                sin,
                quat[run] if not flat else quat,
                a.scale[run],
                exact[run],
                divisor,
                black,
                slots,
                out,
            )

    jit.split(fill, parts)


#: One instance's attributes: translation (3 floats), rotation (4), scale (1), colour (3).
_RECORD = np.dtype(
    {
        "names": ["translation", "rotation", "scale", "colour"],
        "formats": [
            np.dtype((np.void, 12)),
            np.dtype((np.void, 16)),
            "<f4",
            np.dtype((np.void, 12)),
        ],
        "offsets": [0, 12, 28, 32],
        "itemsize": 44,
    }
)


def _items(values: np.ndarray) -> np.ndarray:
    """(k, c) float32 rows as (k,) opaque items of 4·c bytes (a view)."""
    values = np.ascontiguousarray(values, np.float32)
    return values.view(np.dtype((np.void, 4 * values.shape[1]))).reshape(-1)


def _floats(items: np.ndarray, c: int) -> np.ndarray:
    """(k,) opaque items of 4·c bytes (a field of the records) as a contiguous (k, c) float32."""
    return np.ascontiguousarray(items).view(np.float32).reshape(-1, c)


def _hexes(linear: np.ndarray) -> list[str]:
    """(p, 3) linear colours as sRGB `#rrggbb` (names people read), in one pass."""
    c = np.clip(np.asarray(linear, np.float64), 0, 1)
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    # Python's round (half to even) on each value, as the names have always been written.
    return ["#" + "".join(f"{round(v * 255):02x}" for v in row) for row in srgb.tolist()]


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    """A GLB container: 12-byte header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    parts = [struct.pack("<II", len(text), 0x4E4F534A), text]
    if blob:
        blob += b"\0" * (-len(blob) % 4)
        parts += [struct.pack("<II", len(blob), 0x004E4942), blob]
    body = b"".join(parts)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _write_glb(f, doc: dict, chunks: list[bytes], length: int) -> None:
    """Write what `glb_bytes(doc, b"".join(chunks))` returns: the headers and the JSON in one
    piece, then the chunks as they are (no copies)."""
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    pad = -length % 4
    total = 12 + 8 + len(text) + (8 + length + pad if length else 0)
    head = [struct.pack("<4sII", b"glTF", 2, total), struct.pack("<II", len(text), 0x4E4F534A)]
    head.append(text)
    if length:
        head.append(struct.pack("<II", length + pad, 0x004E4942))
    f.write(b"".join(head))
    if length:
        for chunk in chunks:
            f.write(chunk)
        f.write(b"\0" * pad)


class _Buffer:
    """Collects arrays into one binary buffer: one bufferView and one accessor per array (or per
    run of floats kept for later, `reserve`)."""

    def __init__(self):
        self.chunks: list[bytes | memoryview | None] = []
        self.views: list[dict] = []
        self.accessors: list[dict] = []
        self.offset = 0
        #: Byte offset of each chunk in the buffer.
        self.offsets: list[int] = []
        #: node → the chunks `reserve` kept for it, in order.
        self.reserved: dict[int, list[int]] = {}

    def reserve(self, node: int, count: int, type_: str) -> int:
        """An accessor of `count` float `type_` items whose bytes are written later (`pack`)."""
        width = {"VEC3": 3, "VEC4": 4}[type_]
        self.views.append({"buffer": 0, "byteOffset": self.offset, "byteLength": 4 * width * count})
        self.reserved.setdefault(node, []).append(len(self.chunks))
        self.offsets.append(self.offset)
        self.chunks.append(None)
        self.offset += 4 * width * count
        self.accessors.append(
            {
                "bufferView": len(self.views) - 1,
                "componentType": FLOAT,
                "count": count,
                "type": type_,
            }
        )
        return len(self.accessors) - 1

    def pack(self) -> np.ndarray:
        """The whole buffer as one array (the chunks copied in, the reserved runs not yet
        written), which becomes the only chunk: fresh memory from a huge-page-aligned block
        (`blocks.carve`), faulted in 2 MB at a time rather than partly 4 KB at a time."""
        (blob,) = carve(((self.offset,), np.uint8))
        for start, chunk in zip(self.offsets, self.chunks, strict=True):
            if chunk is not None:
                blob[start : start + len(chunk)] = np.frombuffer(chunk, np.uint8)
        self.chunks, self.offsets = [memoryview(blob)], [0]
        return blob

    def accessor(
        self,
        array: np.ndarray,
        type_: str,
        target: int | None = None,
        *,
        component: int = FLOAT,
        bounds: bool = False,
    ) -> int:
        dtype = {FLOAT: "<f4", UNSIGNED_SHORT: "<u2", UNSIGNED_INT: "<u4"}[component]
        data = np.ascontiguousarray(array, dtype=dtype)
        raw = memoryview(data).cast("B")  # the array's own bytes (no copy)
        view = {"buffer": 0, "byteOffset": self.offset, "byteLength": len(raw)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = -len(raw) % 4
        self.offsets.append(self.offset)
        self.chunks.append(raw.tobytes() + b"\0" * pad if pad else raw)
        self.offset += len(raw) + pad
        acc = {
            "bufferView": len(self.views) - 1,
            "componentType": component,
            "count": len(data),
            "type": type_,
        }
        if bounds:
            acc["min"] = data.min(axis=0).astype(float).tolist()
            acc["max"] = data.max(axis=0).astype(float).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _plain(value):
    """`meta` as JSON-safe values (NumPy scalars and arrays to Python; anything else to text)."""
    return json.loads(
        json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
    )
