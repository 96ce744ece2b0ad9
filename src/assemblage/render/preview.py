"""Fast previews of assemblages: an instanced rasteriser on a headless OpenGL context (EGL).

One draw call per library object: its (proxy) triangles are uploaded once and cached, and every
placed object is an instance with its own 3×4 transform and colour, sent as one NumPy buffer.
Depth test, Lambert + ambient shading (per vertex, in linear light, written as sRGB) with the
normals, colour conversion and key light of `render.shading`, which the POV-Ray scenes and the
exports use too, so a preview, a POV-Ray draft and a glTF of one assemblage look alike (POV-Ray
adds shadows); optional MSAA; readback to (H, W, 3) uint8.

The OpenGL context is made once per process on Mesa llvmpipe (CPU) or the GPU's EGL driver and
is used only from one worker thread owned by the renderer: EGL binds a context to one thread at a
time, so calls from any thread (the studio renders from a background thread) are queued to it.
Where no context can be made, `render_preview` renders a POV-Ray draft instead and says so once.

`model=` draws the source 3D model under the objects of a mesh assemblage, in its own colours
(texture or vertex colours at the face corners) or light grey (`MODEL_GREY`), smooth-shaded and
lit from both sides (scans are often open): a mesh canvas (`model()`, `model_colours()`) or a
`(vertices, faces)` / `(vertices, faces, corner colours)` tuple.
"""

from __future__ import annotations

import os
import tempfile
import threading
import warnings
import weakref
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from assemblage import jit
from assemblage.errors import PreviewFallbackWarning, PreviewUnavailable
from assemblage.render.camera import Camera, object_bounds
from assemblage.render.povray import RenderError
from assemblage.render.shading import (
    LINEAR_TO_SRGB_GLSL,
    Lighting,
    key_light,
    linear_to_srgb,
    object_mesh,
    srgb_to_linear,
)

#: Largest number of triangles one library object's instances may add to a preview: objects
#: with many instances get coarser proxies (budgets are powers of two, 16 … PROXY_FACES).
SCENE_TRIANGLES = 4_000_000
#: Objects of a kind whose median size on screen is below these many pixels get coarser proxies
#: (16, then 64 triangles at most; a sphere smaller than the first is an octahedron).
TINY_PIXELS, SMALL_PIXELS = 4.0, 12.0
#: Objects smaller than this many pixels on screen (their unit box's edge) are drawn as points:
#: one vertex each instead of a proxy's triangles, so a preview of a million objects costs about
#: what its pixels cost (level of detail; `lod=False` draws every object's proxy).
POINT_PIXELS = 1.0
#: Objects splatted at a time (`splat_points`).
SPLAT_BATCH = 1 << 18
#: Seconds a POV-Ray draft standing in for a preview may take (where no OpenGL context exists).
FALLBACK_TIMEOUT = 120.0
#: Environment variable that disables the OpenGL path (forces the POV-Ray fallback).
NO_GL_ENV = "ASSEMBLAGE_NO_GL"
#: sRGB colour of a source model without colours of its own.
MODEL_GREY = (0.8, 0.8, 0.8)
#: Largest number of corners (3 per triangle drawn) of a library object whose instances are drawn
#: in one plain draw call, each vertex fetching its instance's transform and colour from a
#: texture (`_VERTEX`'s FETCHED): llvmpipe runs its vertex pipeline once per instance of an
#: instanced draw (an allocation and a pass for a few vertices each), which cost a preview of
#: 30k small objects about as much as the triangles' own setup and rasterisation. The vertex
#: shader does the same arithmetic on the same numbers: the same picture, bit for bit. Objects
#: with more corners (full meshes) stay instanced; 0 instances every object.
FETCH_CORNERS = 96
#: Instances per row of the instance texture (four RGBA float texels each).
FETCH_ROW = 1024
_FLOATS_PER_INSTANCE = 15  # three rows of the 3×4 transform, then linear RGB
_STRIDE = 16  # floats per instance as uploaded: a 16th pads it to four texels
_FRAMEBUFFERS = 4  # sizes whose framebuffers are kept

_VERTEX = """
uniform mat4 u_view_proj;
#ifdef FETCHED
uniform sampler2D u_instances;
uniform int u_corners;
uniform int u_first;
uniform vec3 u_corner_pos[FETCH_CORNERS];
uniform vec3 u_corner_normal[FETCH_CORNERS];
#else
in vec3 in_pos;
in vec3 in_normal;
in vec4 i_r0;
in vec4 i_r1;
in vec4 i_r2;
in vec3 i_colour;
#endif
uniform vec3 u_light;
uniform float u_key;
uniform float u_ambient;
out vec3 v_front;
#ifdef TWO_SIDED
out vec3 v_back;
#endif
void main() {
#ifdef FETCHED
    // Vertex `gl_VertexID` is corner `corner` of instance `u_first + k`: its transform rows
    // and colour are four texels of a row of `u_instances`, its corner a uniform.
    int k = gl_VertexID / u_corners;
    int corner = gl_VertexID - k * u_corners;
    int at = u_first + k;
    ivec2 texel = ivec2((at % FETCH_ROW) * 4, at / FETCH_ROW);
    vec4 i_r0 = texelFetch(u_instances, texel, 0);
    vec4 i_r1 = texelFetch(u_instances, texel + ivec2(1, 0), 0);
    vec4 i_r2 = texelFetch(u_instances, texel + ivec2(2, 0), 0);
    vec3 i_colour = texelFetch(u_instances, texel + ivec2(3, 0), 0).rgb;
    vec3 in_pos = u_corner_pos[corner];
    vec3 in_normal = u_corner_normal[corner];
#endif
    vec4 p = vec4(in_pos, 1.0);
    vec3 world = vec3(dot(i_r0, p), dot(i_r1, p), dot(i_r2, p));
    vec3 n = normalize(vec3(
        dot(i_r0.xyz, in_normal), dot(i_r1.xyz, in_normal), dot(i_r2.xyz, in_normal)));
    float lambert = dot(n, normalize(u_light - world));
    // Lit linear colour of the outside and (for open user meshes) of the inside of the surface.
    v_front = i_colour * (u_ambient + u_key * max(lambert, 0.0));
#ifdef TWO_SIDED
    v_back = i_colour * (u_ambient + u_key * max(-lambert, 0.0));
#endif
    gl_Position = u_view_proj * vec4(world, 1.0);
}
"""

_MODEL_VERTEX = """
uniform mat4 u_view_proj;
uniform vec3 u_light;
uniform float u_key;
uniform float u_ambient;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_colour;
out vec3 v_front;
out vec3 v_back;
void main() {
    float lambert = dot(normalize(in_normal), normalize(u_light - in_pos));
    v_front = in_colour * (u_ambient + u_key * max(lambert, 0.0));
    v_back = in_colour * (u_ambient + u_key * max(-lambert, 0.0));
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
}
"""

# An object below a pixel as one point at the top of its box, lit as its top face would be;
# the instance arrays are the assemblage's own (sRGB colours decoded here, as `srgb_to_linear`).
_POINT_VERTEX = """
uniform mat4 u_view_proj;
in vec3 p_centre;
in float p_scale;
in vec3 p_normal;
in vec3 p_colour;
uniform vec3 u_light;
uniform float u_key;
uniform float u_ambient;
uniform float u_point_scale;
out vec3 v_front;
void main() {
    vec3 top = p_centre + 0.5 * p_scale * p_normal;
    vec3 c = clamp(p_colour, 0.0, 1.0);
    vec3 linear = mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(0.04045, c));
    float lambert = dot(p_normal, normalize(u_light - top));
    v_front = linear * (u_ambient + u_key * max(lambert, 0.0));
    gl_Position = u_view_proj * vec4(top, 1.0);
    gl_PointSize = max(1.0, u_point_scale * p_scale / gl_Position.w);
}
"""

_FRAGMENT = """
in vec3 v_front;
#ifdef TWO_SIDED
in vec3 v_back;
#endif
out vec4 f_colour;
void main() {
#ifdef TWO_SIDED
    vec3 c = clamp(gl_FrontFacing ? v_front : v_back, 0.0, 1.0);
#else
    vec3 c = clamp(v_front, 0.0, 1.0);
#endif
    f_colour = vec4(LINEAR_TO_SRGB, 1.0);
}
""".replace("LINEAR_TO_SRGB", LINEAR_TO_SRGB_GLSL)


_gl_pid: int | None = None  # the process that set up OpenGL
_native: object = None  # the process' libGL through ctypes (False: none), see `_native_gl`


def _native_gl():
    """libGL's entry points through ctypes, which releases the GIL for each call, or None.

    moderngl holds the GIL through a draw call and through the wait for the rasteriser
    (reading pixels back, resolving MSAA): on llvmpipe that is the whole render, and the
    studio's page (NiceGUI's event loop, in another thread) froze for as long. The same calls
    made through ctypes let the other threads run meanwhile; the GL state is the one moderngl
    set up (the context is current on the renderer's worker thread)."""
    global _native
    if _native is None:
        import ctypes
        import ctypes.util

        try:
            lib = ctypes.CDLL(ctypes.util.find_library("GL") or "libGL.so.1")
            for name in ("glFinish", "glUseProgram", "glBindVertexArray"):
                getattr(lib, name).restype = None
            lib.glDrawElementsInstanced.restype = None
            lib.glDrawArrays.restype = None
            lib.glDrawArrays.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.c_int]
            lib.glDrawElementsInstanced.argtypes = [
                ctypes.c_uint,
                ctypes.c_int,
                ctypes.c_uint,
                ctypes.c_void_p,
                ctypes.c_int,
            ]
            _native = lib
        except (OSError, AttributeError):
            _native = False
    return _native or None


_GL_TRIANGLES, _GL_UNSIGNED_INT = 0x0004, 0x1405


def create_context():
    """A standalone OpenGL 3.3 context on EGL (headless; Mesa llvmpipe where there is no GPU)."""
    global _gl_pid
    if os.environ.get(NO_GL_ENV, "").strip() not in ("", "0"):
        raise PreviewUnavailable(f"OpenGL previews are disabled ({NO_GL_ENV} is set)")
    if _gl_pid is not None and _gl_pid != os.getpid():
        # Mesa's state (its rasteriser threads) does not survive fork(): a context would hang.
        raise PreviewUnavailable(
            "OpenGL was set up before this process was forked (start workers with 'spawn')"
        )
    import moderngl

    try:
        ctx = moderngl.create_standalone_context(require=330, backend="egl")
        _gl_pid = os.getpid()
        return ctx
    except Exception as e:  # glcontext raises plain Exceptions for a missing libEGL or driver
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise PreviewUnavailable(
            f"no EGL OpenGL context ({reason}); install libegl1 libegl-mesa0 libgl1-mesa-dri"
        ) from None


# -- geometry ---------------------------------------------------------------------------------
def vertex_arrays(obj, vertices=None, faces=None) -> tuple[np.ndarray, np.ndarray]:
    """Indexed vertex data for drawing a library object, or its proxy (`vertices` (v, 3), `faces`
    (f, 3)): ((W, 6) float32 position and normal, (F, 3) int32).

    The mesh is shaded by `shading.object_mesh`, as the exports and POV-Ray meshes are, so a
    preview shades an object as a glTF or USD viewer does (a cube has 24 vertices; a sphere
    takes its exact normals).
    """
    v, n, f = object_mesh(obj, vertices, faces)
    return np.ascontiguousarray(np.concatenate([v, n], axis=1)), f.astype(np.int32)


def model_arrays(model) -> np.ndarray:
    """The source model as unindexed triangles: (3F, 9) float32 rows of position, vertex normal
    and linear RGB per corner. `model`: a mesh canvas or a (vertices, faces[, colours]) tuple."""
    from assemblage import geometry

    if isinstance(model, tuple | list):
        vertices, faces = model[0], model[1]
        colours = model[2] if len(model) > 2 else None
    else:
        vertices, faces = model.model()
        colours = model.model_colours() if hasattr(model, "model_colours") else None
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    normals = geometry.vertex_normals(v, f)
    out = np.zeros((len(f) * 3, 9), np.float32)
    out[:, :3] = v[f].reshape(-1, 3)
    out[:, 3:6] = normals[f].reshape(-1, 3)
    if colours is None:
        out[:, 6:] = srgb_to_linear(np.asarray(MODEL_GREY, np.float32))
    else:
        out[:, 6:] = srgb_to_linear(np.asarray(colours, np.float32).reshape(-1, 3))
    return out


def proxy_budget(count: int, pixels: float) -> int:
    """Triangle budget of a proxy for `count` instances of median size `pixels` on screen: a
    power of two (so the proxy cache stays small), smaller for many or tiny objects."""
    from assemblage.library import PROXY_FACES

    by_size = 16 if pixels < TINY_PIXELS else 64 if pixels < SMALL_PIXELS else PROXY_FACES
    budget = max(16, min(by_size, SCENE_TRIANGLES // max(count, 1)))
    return 1 << (budget.bit_length() - 1)


def instance_data(
    assemblage, keep: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Instances sorted by kind: ((k, 15) float32 [3×4 transform rows, linear RGB], (K,) counts,
    (K,) median scale of each kind (0 where it has none)).

    keep : (m,) int, only these objects (in this order before sorting by kind); default all.
    """
    rows, counts, medians = _instance_rows(assemblage, keep)
    return rows[:, :_FLOATS_PER_INSTANCE], counts, medians


def _instance_rows(assemblage, keep: np.ndarray | None = None):
    """`instance_data` with rows of `_STRIDE` floats (the 16th zero), as they are uploaded."""
    a = assemblage
    kinds = len(a.library)
    kind = a.kind if keep is None else a.kind[keep]
    small = np.uint8 if kinds <= 256 else np.uint16 if kinds <= 65536 else None
    order = np.argsort(kind.astype(small) if small else kind, kind="stable")  # radix: linear
    if keep is not None:
        order = keep[order]
    data = np.zeros((len(order), _STRIDE), np.float32)
    data[:, :12] = _matrices(a, order)
    # Colours are sRGB (as POV-Ray's `srgb` and the exports'); light them in linear space.
    data[:, 12:15] = srgb_to_linear(a.colour[order])
    counts = np.bincount(kind, minlength=kinds)
    scale = a.scale[order]
    ends = np.cumsum(counts)
    medians = np.array(
        [
            np.median(scale[e - k : e]) if k else 0.0
            for k, e in zip(counts.tolist(), ends.tolist(), strict=True)
        ]
    )
    return data, counts, medians


def lies_flat(a) -> bool:
    """Whether every object of `a` lies flat on the image (normal +z, zero angle along +x): its
    transform is then a turn about +z, scaled, and moved (`_matrices` builds it so)."""
    return bool(
        len(a)
        and _all_near(a.normal, np.float32([0, 0, 1]))
        and _all_near(a.tangent, np.float32([1, 0, 0]))
    )


def _all_near(rows: np.ndarray, row: np.ndarray) -> bool:
    """Whether every row of `rows` (k, 3) is within 1e-6 of `row`: its first row alone where all
    are that one broadcast (stride 0: an image canvas' shared normal and tangent)."""
    rows = np.asarray(rows)
    if rows.ndim == 2 and rows.strides[0] == 0:
        rows = rows[:1]
    return bool(np.abs(rows - row).max() < 1e-6)


def seen_from_above(a, camera: Camera) -> bool:
    """Whether `camera` looks straight down (-z, orthographic: the studio's view of an image) on
    objects that all lie flat. Then no face of a closed object whose own normal points down or
    sideways (z ≤ 0) can face the camera, whatever the object's turn about +z: its back is turned
    (culled) or it is seen edge-on (no pixel), so such faces are left out of the triangles drawn
    (`top_faces`): the same picture from fewer vertices and triangles (a cube's 2 of 12)."""
    if camera.projection != "orthographic":
        return False
    forward = camera.basis()[2]
    if not np.abs(forward - (0.0, 0.0, -1.0)).max() < 1e-12 or not lies_flat(a):
        return False
    return not (a.scale < 0).any()  # a negative scale mirrors an object: its bottom shows


def top_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The faces (F, 3) of a mesh whose normal by their winding (what OpenGL culls by) points up,
    z > 0, in their order: what can face a camera looking down (`seen_from_above`)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    up = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return f[up > 0]


def _matrices(a, order: np.ndarray) -> np.ndarray:
    """(k, 12) float32 rows of the objects' 3×4 transforms in `order` (`Assemblage.matrices`),
    built straight from angle, scale and position where every object lies flat on the image."""
    if not lies_flat(a):
        return a.matrices()[order].reshape(-1, 12)
    angle, scale = a.angle[order], a.scale[order].astype(np.float32)
    cos, sin = np.cos(angle) * scale, np.sin(angle) * scale
    m = np.zeros((len(order), 12), np.float32)
    m[:, 0], m[:, 1], m[:, 3] = cos, -sin, a.position[order, 0]
    m[:, 4], m[:, 5], m[:, 7] = sin, cos, a.position[order, 1]
    m[:, 10], m[:, 11] = scale, a.position[order, 2]
    return m


def point_instances(assemblage, camera: Camera, size: tuple[int, int]) -> np.ndarray:
    """(k,) bool: the objects smaller than `POINT_PIXELS` on screen, drawn as points."""
    a = assemblage
    width, height = size
    if camera.projection == "orthographic":
        pixels = a.scale * np.float32(pixels_per_unit(camera, height))
    else:
        _, _, forward = camera.basis()
        depth = (a.position - np.asarray(camera.position, np.float32)) @ forward.astype(np.float32)
        focal = height / (2 * np.tan(np.radians(camera.fov) / 2))
        pixels = a.scale * np.float32(focal) / np.maximum(depth, 1e-9)
    return pixels < POINT_PIXELS


def _points(assemblage, camera: Camera, size: tuple[int, int]) -> np.ndarray:
    """`point_instances`, from the smallest and largest object alone where they decide it (in
    an orthographic view an object's size on screen is its scale times one factor, rounded
    alike: the largest below `POINT_PIXELS` puts every object below, the smallest at or above
    it none): two reductions instead of a pass that makes two arrays the size of the objects."""
    a = assemblage
    if camera.projection == "orthographic" and len(a):
        factor = np.float32(pixels_per_unit(camera, size[1]))
        if a.scale.max() * factor < POINT_PIXELS:  # NaN: not decided here
            return np.ones(len(a), bool)
        if a.scale.min() * factor >= POINT_PIXELS:
            return np.zeros(len(a), bool)
    return point_instances(a, camera, size)


def point_data(assemblage, where: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """The arrays a point is drawn from: centre (m, 3), scale (m,), normal (m, 3), sRGB colour
    (m, 3), float32; the assemblage's own arrays where no copy is needed."""
    a = assemblage
    arrays = (a.position, a.scale, a.normal, a.colour)
    if where is not None:
        arrays = tuple(x[where] for x in arrays)
    return tuple(np.ascontiguousarray(x, np.float32) for x in arrays)


def splat_points(
    assemblage,
    camera: Camera,
    size: tuple[int, int],
    background=(0.0, 0.0, 0.0),
    lighting: Lighting = Lighting(),
) -> np.ndarray:
    """The preview of an assemblage whose objects are all below a pixel, without OpenGL: each
    object lights its share of the pixel its top falls in, lit as its top face (an impostor).

    Returns (H, W, 3) uint8, in a few NumPy passes over the objects (no triangles, no per-object
    Python); the background shows in the pixels no object falls in. The objects are taken
    `SPLAT_BATCH` at a time, so the arrays of a batch stay small and an object costs the same at
    4M objects as at 65k (whole-size temporaries of 4M objects cost 8× those of 1M).
    """
    a = assemblage
    width, height = size
    cells = width * height
    cover, total = np.zeros(cells), np.zeros((3, cells))
    kinds = impostors(a.library)  # (K, 2): footprint, mean cosine
    light, key = key_light(camera, width / height, lighting)
    arrays = (a.position, a.normal, a.scale, a.kind, a.colour)
    if not (
        jit.wanted(len(a))
        and _splat_compiled(arrays, kinds, camera, size, light, key, lighting.ambient, cover, total)
    ):
        for start in range(0, len(a), SPLAT_BATCH):
            batch = slice(start, start + SPLAT_BATCH)
            pixel, share, shown = _splat_batch(
                *(x[batch] for x in arrays), kinds, camera, size, (light, key, lighting.ambient)
            )
            cover += np.bincount(pixel, share, cells)
            for c in range(3):
                total[c] += np.bincount(pixel, shown[c], cells)
    empty = cover == 0
    total = total.T / np.where(empty, 1, cover)[:, None]
    total[empty] = np.clip(np.asarray(background, float).reshape(-1)[:3], 0, 1)
    image = np.round(np.clip(total, 0, 1) * 255).astype(np.uint8)
    return image.reshape(height, width, 3)


def _splat_batch(position, normal, scale, kind, colour, kinds, camera, size, light):
    """One batch of `splat_points`: (pixel (m,) intp, share (m,), shown (3, m)) of the objects
    in the picture. The arithmetic runs on the arrays' columns and skips the terms that are zero
    for every object (an axis-aligned view's vectors, the normals of objects lying flat on an
    image), which leaves every sum as it was."""
    width, height = size
    light, key, ambient = light
    position, normal = _columns(position), _columns(normal)
    tilted = [bool(n.any()) for n in normal]  # normal components that are not 0 everywhere
    half = np.float32(0.5) * scale
    top = tuple(p + half * n if t else p for p, n, t in zip(position, normal, tilted, strict=True))
    r, u, f = camera.basis()
    perspective = camera.projection != "orthographic"
    needed = [bool(r[i] or u[i] or (perspective and f[i])) for i in range(3)]
    rel = tuple(
        t - np.float32(c) if n else None
        for t, c, n in zip(top, camera.position, needed, strict=True)
    )
    if not perspective:
        w, h = camera.view_size(width / height)
        x = (0.5 + _dot(rel, r) / np.float32(w)) * width
        y = (0.5 - _dot(rel, u) / np.float32(h)) * height
        ok, px = None, np.float32(pixels_per_unit(camera, height))
    else:
        t = np.float32(2 * np.tan(np.radians(camera.fov) / 2))
        depth = _dot(rel, f)
        ok = depth > 0
        safe = np.where(ok, depth, np.float32(1))
        x = (0.5 + _dot(rel, r) / (safe * t * np.float32(width / height))) * width
        y = (0.5 - _dot(rel, u) / (safe * t)) * height
        px = np.float32(height / (2 * np.tan(np.radians(camera.fov) / 2))) / np.maximum(
            depth, np.float32(1e-9)
        )
    inside = not len(x) or (x.min() >= 0 and x.max() < width and y.min() >= 0 and y.max() < height)
    if not inside:
        ok = (x >= 0) & (x < width) & (y >= 0) & (y < height) & (True if ok is None else ok)
    if ok is not None and not ok.all():  # only the objects in the picture
        keep = np.flatnonzero(ok)
        x, y, half, kind, colour = x[keep], y[keep], half[keep], kind[keep], colour[keep]
        top, normal = tuple(c[keep] for c in top), tuple(c[keep] for c in normal)
        px = px if not perspective else px[keep]
    pixel = y.astype(np.intp)
    pixel *= width
    pixel += x.astype(np.intp)
    # Each object covers its share of its pixel (its footprint in pixels², `impostors`); a pixel
    # shows the objects in it blended by their shares (opaque: objects that tile the canvas
    # leave no gaps), the background where none falls.
    footprint, cosine = _per_kind(kinds, kind)
    share = half * (np.float32(2) * px)
    share *= share
    share *= footprint
    to_light = tuple(np.float32(c) - t for c, t in zip(light, top, strict=True))
    facing = _sum(n * d for n, d, t in zip(normal, to_light, tilted, strict=True) if t)
    if facing is None:
        facing = np.zeros(len(kind), np.float32)
    np.maximum(facing, 0, out=facing)
    facing /= np.sqrt(_sum(d * d for d in to_light))  # the cosine to the light
    facing *= cosine
    facing *= np.float32(key)
    facing += np.float32(ambient)
    # Colours by channel (rows of a transposed copy): the passes below run on contiguous rows.
    lit = _lut(_TO_LINEAR, np.ascontiguousarray(colour.T))
    lit *= facing
    shown = _lut(_TO_SRGB, lit)  # blended as encoded, as a pixel's samples are
    shown *= share
    return pixel, share, shown


def _splat_compiled(arrays, kinds, camera, size, light, key, ambient, cover, total) -> bool:
    """`splat_points`' batches by `_splat_kernel` into `cover` (cells,) and `total` (3, cells):
    the same sums, to the bit; False (nothing added) where the kernel meets input whose NumPy
    result it cannot promise (a NaN colour or light, kinds outside the library), so that the
    NumPy path gives its result or its error."""
    position, normal, scale, kind, colour = (
        np.asarray(x, np.int32 if k == 3 else np.float32) for k, x in enumerate(arrays)
    )
    if not len(kinds):
        return False
    width, height = size
    r, u, f = camera.basis()
    perspective = camera.projection != "orthographic"
    if perspective:
        t = np.float32(2 * np.tan(np.radians(camera.fov) / 2))
        view = (t, np.float32(width / height))
        px = np.float32(height / (2 * np.tan(np.radians(camera.fov) / 2)))
    else:
        w, h = camera.view_size(width / height)
        view = (np.float32(w), np.float32(h))
        px = np.float32(pixels_per_unit(camera, height))
    done = _splat_kernel(
        position,
        normal,
        scale,
        kind,
        colour,
        kinds,
        np.float32([r, u, f]),
        np.float32(camera.position),
        perspective,
        *view,
        px,
        np.float32(light),
        np.float32(key),
        np.float32(ambient),
        width,
        height,
        _TO_LINEAR,
        _TO_SRGB,
        SPLAT_BATCH,
        np.zeros((width * height, 4)),
        cover,
        total,
    )
    if not done:
        cover[:] = 0
        total[:] = 0
    return done


def warm_splat() -> bool:
    """Load the compiled splat now, where kernels are on (a long-lived process about to preview
    a million objects: the studio at n ≥ 512), so that its first preview does not wait for it;
    whether it was loaded."""
    if not jit.wanted(jit.JIT_LOAD_MIN):
        return False
    one = np.zeros((1, 3), np.float32)
    arrays = (one, one, np.ones(1, np.float32), np.zeros(1, np.int32), one)
    camera = Camera((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    cover, total = np.zeros(1), np.zeros((3, 1))
    return _splat_compiled(
        arrays, np.ones((1, 2), np.float32), camera, (1, 1), (0, 0, 2), 1.0, 0.2, cover, total
    )


_F0, _F_HALF, _F1, _F2, _F_STEPS = (np.float32(x) for x in (0, 0.5, 1, 2, 4096))
_F_TINY = np.float32(1e-9)


@jit.helper
def _lut_index(value) -> int:
    """`_lut`'s index of one float32 value (-1 for NaN, which NumPy's cast leaves undefined)."""
    if value != value:
        return -1
    if value < _F0:
        value = _F0
    elif value > _F1:
        value = _F1
    return int(value * _F_STEPS + _F_HALF)


@jit.helper
def _along(basis, row, rel0, rel1, rel2):
    """`_dot` of one object's (x, y, z) with the camera vector `basis[row]` (float32): its
    terms in their order, the zero components skipped."""
    first = True
    acc = _F0
    for c in range(3):
        v = basis[row, c]
        if v == _F0:
            continue
        rel = rel0 if c == 0 else rel1 if c == 1 else rel2
        term = rel if v == _F1 else -rel if v == -_F1 else rel * v
        if first:
            acc = term
            first = False
        else:
            acc = acc + term
    return acc


@jit.kernel
def _splat_kernel(
    position,
    normal,
    scale,
    kind,
    colour,
    kinds,
    basis,
    eye,
    perspective,
    view0,
    view1,
    px_unit,
    light,
    key,
    ambient,
    width,
    height,
    to_linear,
    to_srgb,
    batch,
    bins,
    cover,
    total,
):
    """`splat_points`' loop over its batches of `batch` objects: each batch's sums made in
    `bins` (cells, 4: a pixel's four sums side by side) as `np.bincount` makes them, then added
    to `cover` and `total` as there.
    False where an object's kind is outside `kinds` or a colour index is NaN (NumPy's path
    decides there)."""
    fw = np.float32(width)
    fh = np.float32(height)
    tilted = np.zeros(3, np.bool_)
    for start in range(0, kind.shape[0], batch):
        end = min(start + batch, kind.shape[0])
        for c in range(3):
            tilted[c] = False
        for i in range(start, end):
            if kind[i] < 0 or kind[i] >= kinds.shape[0]:
                return False
            for c in range(3):
                if normal[i, c] != _F0:
                    tilted[c] = True
        bins[:] = 0
        # the batch in one loop: `_splat_batch`'s float32 operations in its order (a zero
        # component of the camera's vectors, and a normal component that is zero for every
        # object of the batch, skipped as there), each object's share and lit colour added
        # to `bins` in the objects' order, as `np.bincount` adds them
        for i in range(start, end):
            half = _F_HALF * scale[i]
            t0 = position[i, 0] + half * normal[i, 0] if tilted[0] else position[i, 0]
            t1 = position[i, 1] + half * normal[i, 1] if tilted[1] else position[i, 1]
            t2 = position[i, 2] + half * normal[i, 2] if tilted[2] else position[i, 2]
            rel0 = t0 - eye[0]
            rel1 = t1 - eye[1]
            rel2 = t2 - eye[2]
            d_right = _along(basis, 0, rel0, rel1, rel2)
            d_up = _along(basis, 1, rel0, rel1, rel2)
            if perspective:
                depth = _along(basis, 2, rel0, rel1, rel2)
                if not depth > _F0:
                    continue
                x = (_F_HALF + d_right / (depth * view0 * view1)) * fw
                y = (_F_HALF - d_up / (depth * view0)) * fh
                px = px_unit / (depth if depth > _F_TINY else _F_TINY)
            else:
                x = (_F_HALF + d_right / view0) * fw
                y = (_F_HALF - d_up / view1) * fh
                px = px_unit
            if not (x >= _F0 and x < fw and y >= _F0 and y < fh):
                continue
            pixel = int(y) * width + int(x)
            k = kind[i]
            share = half * (_F2 * px)
            share = share * share
            share = share * kinds[k, 0]
            d0 = light[0] - t0
            d1 = light[1] - t1
            d2 = light[2] - t2
            first = True
            facing = _F0
            for c in range(3):
                if not tilted[c]:
                    continue
                d = d0 if c == 0 else d1 if c == 1 else d2
                term = normal[i, c] * d
                if first:
                    facing = term
                    first = False
                else:
                    facing = facing + term
            if facing < _F0:
                facing = _F0
            facing = facing / np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            facing = facing * kinds[k, 1]
            facing = facing * key
            facing = facing + ambient
            bins[pixel, 0] += np.float64(share)
            for c in range(3):
                at = _lut_index(colour[i, c])
                if at < 0:
                    return False
                lit = to_linear[at] * facing
                at = _lut_index(lit)
                if at < 0:
                    return False
                bins[pixel, 1 + c] += np.float64(to_srgb[at] * share)
        for j in range(bins.shape[0]):
            cover[j] += bins[j, 0]
            for c in range(3):
                total[c, j] += bins[j, 1 + c]
    return True


def _columns(array: np.ndarray) -> tuple[np.ndarray, ...]:
    """The columns of a (k, 3) array as float32 (views where it is float32 already)."""
    array = np.asarray(array, np.float32)
    return tuple(array[:, i] for i in range(array.shape[1]))


def _sum(terms) -> np.ndarray | None:
    """The sum of float32 arrays, in their order (a new array; None for no terms)."""
    out = None
    for term in terms:
        out = term.copy() if out is None else out.__iadd__(term)
    return out


def _dot(columns: tuple[np.ndarray | None, ...], v) -> np.ndarray:
    """Σ columns[i] · v[i] (float32) over the components of `v` that are not 0 (an axis-aligned
    camera's right, up or forward vector has two); `columns[i]` may be None where v[i] is 0."""
    terms = (
        c if x == 1 else -c if x == -1 else c * np.float32(x)
        for c, x in zip(columns, v, strict=True)
        if x != 0
    )
    out = _sum(terms)
    return out if out is not None else np.zeros(len(next(c for c in columns if c is not None)))


def _per_kind(table: np.ndarray, kind: np.ndarray) -> tuple:
    """The columns of `table` (K, c) looked up at each object's kind: a (m,) array per column,
    or a float32 scalar where every kind has the same value."""
    index = None
    out = []
    for column in table.T:
        if not len(column) or (column == column[0]).all():
            out.append(np.float32(column[0] if len(column) else 0))
            continue
        if index is None:
            index = kind.astype(np.intp)
        out.append(column[index])
    return tuple(out)


_STEPS = np.linspace(0, 1, 4097, dtype=np.float32)
_TO_LINEAR, _TO_SRGB = srgb_to_linear(_STEPS), linear_to_srgb(_STEPS)


def _lut(table: np.ndarray, values: np.ndarray) -> np.ndarray:
    """`table` (4097,) of [0, 1] looked up at `values` clipped to [0, 1] (nearest of 4096 steps:
    within 1/8 of an 8-bit level of the exact transfer functions, for impostors)."""
    return table[(np.clip(values, 0, 1) * np.float32(4096) + np.float32(0.5)).astype(np.intp)]


def impostors(library) -> np.ndarray:
    """(K, 2) float32 per library object, seen along its +z: the fraction of its unit square it
    covers, and the mean cosine of its visible surface to +z (1 for a cube's top, about 2/3
    for a sphere): how much of a pixel an object lights, and how brightly (`splat_points`)."""
    from assemblage import geometry

    rows = []
    for obj in library:
        tri = geometry.triangles(obj.vertices, obj.faces)
        an = geometry.area_normals(tri)  # (f, 3) normals times areas
        seen = np.maximum(an[:, 2], 0)  # projected areas of the faces facing +z
        area = np.linalg.norm(an, axis=1)
        cosine = seen / np.maximum(area, 1e-30)
        cover = float(seen.sum())
        rows.append((min(cover, 1.0), float((seen * cosine).sum() / max(cover, 1e-30))))
    return np.asarray(rows, np.float32)


def pixels_per_unit(camera: Camera, height: int) -> float:
    """Image pixels per world unit at the camera's target."""
    if camera.projection == "orthographic":
        return height / camera.extent
    return height / camera.view_size(1.0)[1]


# -- the renderer -----------------------------------------------------------------------------
class PreviewRenderer:
    """Holds one OpenGL context, its shader, framebuffers and the library objects' triangles.

    All OpenGL work runs on one worker thread, so `render` may be called from any thread; calls
    are served one at a time. `context_factory` makes the context (default `create_context`).
    """

    def __init__(self, context_factory: Callable[[], object] | None = None):
        self._factory = context_factory or create_context
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="assemblage-preview")
        self.ctx = None
        self._programs: dict[bool | str, object] = {}  # two_sided (or "points") -> program
        self._framebuffers: dict[tuple[int, int, int], tuple] = {}
        # (id, proxy, budget, top) -> (object, vertex buffer, index buffer, index count, its
        # corners' positions and normals as `_VERTEX`'s FETCHED uniforms, or None)
        self._meshes: dict[tuple, tuple[weakref.ref, object, object, int, tuple | None]] = {}
        self._fetch: tuple[int, int] = (0, 0)  # corners and texture rows the context fetches
        self._empty_vaos: dict = {}  # fetched program -> a vertex array without attributes
        self._model: tuple | None = None  # (the model object, its vertex buffer, vertex count)
        self.renders = 0
        self.contexts_created = 0
        self._native_ok = False  # whether `_native_gl` may draw in the context (`_ensure`)

    # The public methods hand their work to the worker thread and wait for it.
    def render(
        self,
        assemblage,
        size: tuple[int, int] = (320, 240),
        *,
        camera: Camera | None = None,
        background=(0.0, 0.0, 0.0),
        msaa: int = 0,
        proxy: bool = True,
        lighting: Lighting = Lighting(),
        model=None,
        lod: bool = True,
    ) -> np.ndarray:
        """(H, W, 3) uint8 image of `assemblage`; see `render_preview`."""
        width, height = (int(s) for s in size)
        if not (1 <= width <= 8192 and 1 <= height <= 8192):
            raise RenderError(f"preview size {width}×{height} is outside 1…8192 pixels")
        camera = camera or Camera.for_assemblage(assemblage, width / height)
        instances = None
        if len(assemblage):  # in the caller's thread
            points = _points(assemblage, camera, (width, height)) if lod else None
            if points is None or not points.any():
                instances = (*_instance_rows(assemblage), None)
            elif points.all() and model is None:  # all below a pixel and no model: no triangles
                return splat_points(assemblage, camera, (width, height), background, lighting)
            else:
                instances = (
                    *_instance_rows(assemblage, np.flatnonzero(~points)),
                    point_data(assemblage, points),
                )
        source = None
        if model is not None:
            key = model if not isinstance(model, tuple | list) else tuple(map(id, model))
            cached = self._model
            same = cached is not None and (cached[0] is key or cached[0] == key)
            source = (key, None if same else model_arrays(model))
        return self._executor.submit(
            self._render,
            assemblage,
            instances,
            (width, height),
            camera,
            background,
            int(msaa),
            bool(proxy),
            lighting,
            source,
        ).result()

    def ensure_context(self) -> None:
        """Make the OpenGL context now (raises PreviewUnavailable where it cannot be made)."""
        self._executor.submit(self._ensure).result()

    def close(self) -> None:
        """Release every OpenGL object and the context; the renderer can not be used afterwards."""
        try:
            self._executor.submit(self._release).result()
        finally:
            self._executor.shutdown(wait=True)

    @property
    def info(self) -> dict:
        """The OpenGL driver's vendor, renderer and version strings."""
        return self._executor.submit(self._info).result()

    # -- on the worker thread ------------------------------------------------------------------
    def _ensure(self) -> None:
        if self.ctx is not None:
            return
        ctx = self._factory()
        self.contexts_created += 1
        import moderngl

        # a moderngl context is current on this thread: libGL's calls reach it
        self._native_ok = isinstance(ctx, moderngl.Context)
        for two_sided in (False, True):
            head = "#version 330\n" + ("#define TWO_SIDED\n" if two_sided else "")
            self._programs[two_sided] = ctx.program(
                vertex_shader=head + _VERTEX, fragment_shader=head + _FRAGMENT
            )
            if FETCH_CORNERS > 0:
                fetched = (
                    f"{head}#define FETCHED\n#define FETCH_CORNERS {FETCH_CORNERS}\n"
                    f"#define FETCH_ROW {FETCH_ROW}\n"
                )
                prog = ctx.program(
                    vertex_shader=fetched + _VERTEX, fragment_shader=head + _FRAGMENT
                )
                prog["u_instances"].value = 0  # texture unit 0
                self._programs["fetched", two_sided] = prog
        if FETCH_CORNERS > 0:
            self._fetch = (FETCH_CORNERS, int(ctx.info["GL_MAX_TEXTURE_SIZE"]))
        head = "#version 330\n#define TWO_SIDED\n"
        self._programs["model"] = ctx.program(
            vertex_shader=head + _MODEL_VERTEX, fragment_shader=head + _FRAGMENT
        )
        head = "#version 330\n"
        self._programs["points"] = ctx.program(
            vertex_shader=head + _POINT_VERTEX, fragment_shader=head + _FRAGMENT
        )
        self.ctx = ctx

    def _info(self) -> dict:
        self._ensure()
        return {k: self.ctx.info[k] for k in ("GL_VENDOR", "GL_RENDERER", "GL_VERSION")}

    def _release(self) -> None:
        for fbos in self._framebuffers.values():
            for obj in fbos[2:]:
                obj.release()
        for _, vbo, ibo, *_ in self._meshes.values():
            vbo.release()
            ibo.release()
        for vao in self._empty_vaos.values():
            vao.release()
        self._empty_vaos.clear()
        if self._model is not None:
            self._model[1].release()
            self._model = None
        for program in self._programs.values():
            program.release()
        self._framebuffers.clear()
        self._meshes.clear()
        self._programs.clear()
        if self.ctx is not None:
            self.ctx.release()
            self.ctx = None

    def _draw_points(self, arrays: tuple[np.ndarray, ...]) -> None:
        """Draw objects below a pixel as points (`point_data`'s arrays), depth-tested."""
        import moderngl

        ctx = self.ctx
        prog = self._programs["points"]
        buffers = [ctx.buffer(x) for x in arrays]
        names = ("p_centre", "p_scale", "p_normal", "p_colour")
        vao = ctx.vertex_array(
            prog,
            [(b, f, n) for b, f, n in zip(buffers, ("3f", "f", "3f", "3f"), names, strict=True)],
        )
        ctx.enable(moderngl.PROGRAM_POINT_SIZE)
        try:
            vao.render(moderngl.POINTS, vertices=len(arrays[0]))
        finally:
            ctx.disable(moderngl.PROGRAM_POINT_SIZE)
            vao.release()
            for b in buffers:
                b.release()

    def _framebuffer(self, size: tuple[int, int], samples: int):
        """(draw framebuffer, framebuffer to read, objects to release) for size and MSAA samples."""
        key = (*size, samples)
        if key in self._framebuffers:
            self._framebuffers[key] = self._framebuffers.pop(key)  # most recently used last
        else:
            while len(self._framebuffers) >= _FRAMEBUFFERS:
                for obj in self._framebuffers.pop(next(iter(self._framebuffers)))[2:]:
                    obj.release()
            ctx = self.ctx
            colour = ctx.renderbuffer(size, 4)
            read = ctx.framebuffer([colour])
            objects = [read, colour]
            if samples:
                ms_colour = ctx.renderbuffer(size, 4, samples=samples)
                ms_depth = ctx.depth_renderbuffer(size, samples=samples)
                draw = ctx.framebuffer([ms_colour], ms_depth)
                objects += [draw, ms_colour, ms_depth]
            else:
                depth = ctx.depth_renderbuffer(size)
                draw = ctx.framebuffer([colour], depth)
                objects += [draw, depth]
            self._framebuffers[key] = (draw, read, *objects)
        draw, read, *_ = self._framebuffers[key]
        return draw, read

    def _mesh(self, obj, proxy: bool, budget: int, top: bool = False):
        """(vertex buffer, index buffer, index count, corners) of a library object, cached while
        it lives (corners: the uniforms of its instances drawn fetched, None where it has more
        than the context's `FETCH_CORNERS`); `top`: only its faces that point up (`top_faces`)."""
        for key in [k for k, (ref, *_) in self._meshes.items() if ref() is None]:
            _, vbo, ibo, *_ = self._meshes.pop(key)
            vbo.release()
            ibo.release()
        key = (id(obj), proxy, budget if proxy else 0, top)
        hit = self._meshes.get(key)
        if hit is not None and hit[0]() is obj:
            return hit[1:]
        if proxy:
            from assemblage.library import proxy_mesh

            vertices, faces = proxy_mesh(obj, budget)
        else:
            vertices, faces = obj.vertices, obj.faces
        data, index = vertex_arrays(obj, vertices, faces)
        if top:  # the shading normals are the whole mesh's; only the triangles drawn are fewer
            index = np.ascontiguousarray(top_faces(data[:, :3], index))
            if not len(index):
                index = np.zeros((1, 3), np.int32)  # one degenerate triangle: nothing drawn
        vbo, ibo = self.ctx.buffer(data.tobytes()), self.ctx.buffer(index.tobytes())
        corners = None
        if index.size <= self._fetch[0]:  # padded to the uniform arrays' length
            table = np.zeros((2, self._fetch[0], 3), np.float32)
            table[:, : index.size] = data[index.reshape(-1)].reshape(-1, 2, 3).transpose(1, 0, 2)
            corners = (table[0].tobytes(), table[1].tobytes())
        self._meshes[key] = (weakref.ref(obj), vbo, ibo, index.size, corners)
        return vbo, ibo, index.size, corners

    def _render(
        self,
        a,
        instance_arrays,
        size,
        camera: Camera,
        background,
        msaa: int,
        proxy: bool,
        lighting: Lighting,
        source=None,
    ) -> np.ndarray:
        import moderngl

        self._ensure()
        ctx = self.ctx
        width, height = size
        samples = 0
        if msaa > 1 and ctx.max_samples > 1:
            samples = min(1 << (msaa.bit_length() - 1), ctx.max_samples)
        draw, read = self._framebuffer(size, samples)
        draw.use()
        ctx.viewport = (0, 0, width, height)
        bg = [float(c) for c in np.clip(np.asarray(background, float).reshape(-1)[:3], 0, 1)]
        draw.clear(*bg, 1.0, depth=1.0)
        if len(a) or source is not None:
            lo, hi = object_bounds(a)
            if a.canvas is not None and a.canvas.bounds is not None:
                clo, chi = a.canvas.box
                lo, hi = np.minimum(lo, clo), np.maximum(hi, chi)
            near, far = camera.depth_range(lo, hi)
            view_proj = camera.projection_matrix(width / height, near, far) @ camera.view_matrix()
            light, key = key_light(camera, width / height, lighting)
            for prog in self._programs.values():
                prog["u_view_proj"].write(view_proj.T.astype(np.float32).tobytes())  # column-major
                prog["u_light"].value = tuple(float(c) for c in light)
                prog["u_key"].value = float(key)
                prog["u_ambient"].value = float(lighting.ambient)
            ctx.enable(moderngl.DEPTH_TEST)
            if source is not None:
                self._draw_model(source)
            if instance_arrays is None:  # no objects: the model alone
                instance_arrays = (None, np.zeros(0, int), np.zeros(0), None)
            data, counts, medians, points = instance_arrays
            self._programs["points"]["u_point_scale"].value = float(
                height * camera.projection_matrix(width / height, near, far)[1, 1] / 2
            )
            scale_px = pixels_per_unit(camera, height)
            above = seen_from_above(a, camera)
            if data is None or not len(data):  # nothing drawn as triangles
                data, counts = np.zeros((0, _STRIDE), np.float32), np.zeros(0, int)
            # every kind's mesh first: whether its instances are drawn fetched or instanced
            draws, start = [], 0
            for kind, count in enumerate(counts.tolist()):
                if count:
                    obj = a.library[kind]
                    budget = proxy_budget(count, float(medians[kind]) * scale_px)
                    # Primitives are closed and wound outward: skip their back faces (seen from
                    # above, leave them out). User meshes may be open: draw both sides, each lit
                    # from its own side.
                    closed = obj.primitive is not None
                    mesh = self._mesh(obj, proxy, budget, closed and above)
                    draws.append((start, count, closed, mesh))
                start += count
            fits = self._fetch_fits(len(data))
            fetched = [fits and m[3] is not None and m[2] <= FETCH_CORNERS for *_, m in draws]
            texture = self._instance_texture(data) if any(fetched) else None
            instances = ctx.buffer(data) if not all(fetched) else None
            try:
                for (start, count, closed, mesh), fetch in zip(draws, fetched, strict=True):
                    vbo, ibo, n_indices, corners = mesh
                    if closed:
                        ctx.enable(moderngl.CULL_FACE)
                    else:
                        ctx.disable(moderngl.CULL_FACE)
                    if fetch:
                        texture.use(0)
                        self._draw_fetched(not closed, corners, n_indices, start, count)
                    else:
                        self._draw_instanced(
                            not closed, instances, vbo, ibo, n_indices, start, count
                        )
                if points is not None:
                    self._draw_points(points)
            finally:
                for obj in (instances, texture):
                    if obj is not None:
                        obj.release()
                ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        self._finish()  # the rasteriser's work, without the GIL
        if samples:
            ctx.copy_framebuffer(read, draw)
            self._finish()
        pixels = read.read(components=3, alignment=1)
        self.renders += 1
        return np.frombuffer(pixels, np.uint8).reshape(height, width, 3)[::-1].copy()

    def _fetch_fits(self, instances: int) -> bool:
        """Whether `instances` fit in an instance texture of this context (`_instance_texture`)."""
        return 0 < -(-instances // FETCH_ROW) <= self._fetch[1]

    def _instance_texture(self, data: np.ndarray):
        """The instance rows (k, 16) as a float texture, FETCH_ROW instances of four texels a row
        (the last row as long as it is needed), for `_VERTEX`'s FETCHED."""
        count = len(data)
        full, rest = divmod(count, FETCH_ROW)
        width = 4 * min(count, FETCH_ROW)
        texture = self.ctx.texture((width, full + (rest > 0)), 4, dtype="f4")
        if full:
            texture.write(data[: full * FETCH_ROW], viewport=(0, 0, width, full))
        if rest:
            texture.write(data[full * FETCH_ROW :], viewport=(0, full, 4 * rest, 1))
        return texture

    def _draw_fetched(self, two_sided: bool, corners, n_corners: int, start: int, count: int):
        """Draw instances `start` … `start + count` of the bound instance texture, `n_corners`
        corners each (`corners`: their positions and normals), in one plain draw call."""
        import moderngl

        prog = self._programs["fetched", two_sided]
        prog["u_corners"].value = n_corners
        prog["u_first"].value = start
        prog["u_corner_pos"].write(corners[0])
        prog["u_corner_normal"].write(corners[1])
        vao = self._empty_vaos.get(two_sided)
        if vao is None:
            vao = self._empty_vaos[two_sided] = self.ctx.vertex_array(prog, [])
        gl = _native_gl() if self._native_ok else None
        if gl is None:
            vao.render(moderngl.TRIANGLES, vertices=n_corners * count)
            return
        gl.glUseProgram(prog.glo)
        gl.glBindVertexArray(vao.glo)
        gl.glDrawArrays(_GL_TRIANGLES, 0, n_corners * count)

    def _draw_instanced(self, two_sided, instances, vbo, ibo, n_indices, start, count) -> None:
        """Draw instances `start` … `start + count` of the instance buffer, each the indexed
        mesh (`vbo`, `ibo`), in one instanced draw call."""
        prog = self._programs[two_sided]
        vao = self.ctx.vertex_array(
            prog, [(vbo, "3f 3f", "in_pos", "in_normal")], index_buffer=ibo, index_element_size=4
        )
        stride = 4 * _STRIDE
        for row, name in enumerate(("i_r0", "i_r1", "i_r2", "i_colour")):
            vao.bind(
                prog[name].location,
                "f",
                instances,
                "3f" if name == "i_colour" else "4f",
                offset=start * stride + 16 * row,
                stride=stride,
                divisor=1,
            )
        try:
            self._draw_instances(vao, prog, n_indices, count)
        finally:
            vao.release()

    def _draw_instances(self, vao, prog, n_indices: int, count: int) -> None:
        """`vao.render(TRIANGLES, n_indices, instances=count)` (indexed, 32-bit), through
        `_native_gl` where it can be: the vertex work runs in this thread, without the GIL."""
        import moderngl

        gl = _native_gl() if self._native_ok else None
        if gl is None:
            vao.render(moderngl.TRIANGLES, vertices=n_indices, instances=count)
            return
        gl.glUseProgram(prog.glo)
        gl.glBindVertexArray(vao.glo)
        gl.glDrawElementsInstanced(_GL_TRIANGLES, n_indices, _GL_UNSIGNED_INT, None, count)

    def _finish(self) -> None:
        """Wait for the queued GL work (without the GIL where `_native_gl` can)."""
        gl = _native_gl() if self._native_ok else None
        if gl is None:
            self.ctx.finish()
        else:
            gl.glFinish()

    def _draw_model(self, source) -> None:
        """Draw the source model (key, arrays or None when the cached buffer is it) two-sided."""
        import moderngl

        key, arrays = source
        if arrays is not None:
            if self._model is not None:
                self._model[1].release()
            self._model = (key, self.ctx.buffer(arrays.tobytes()), len(arrays))
        _, vbo, count = self._model
        prog = self._programs["model"]
        vao = self.ctx.vertex_array(prog, [(vbo, "3f 3f 3f", "in_pos", "in_normal", "in_colour")])
        self.ctx.disable(moderngl.CULL_FACE)
        vao.render(moderngl.TRIANGLES, vertices=count)
        vao.release()


# -- the module-level renderer ----------------------------------------------------------------
_default: PreviewRenderer | None = None
_default_error: PreviewUnavailable | None = None
_default_lock = threading.Lock()
_default_pid = os.getpid()


def default_renderer() -> PreviewRenderer:
    """The process' shared renderer (one OpenGL context); PreviewUnavailable where none can be made.

    A failure is remembered, so later previews fall back at once instead of retrying. A forked
    child process (whose copy of the worker thread does not run) makes its own.
    """
    global _default, _default_error, _default_pid
    with _default_lock:
        if _default_pid != os.getpid():
            _default, _default_error, _default_pid = None, None, os.getpid()
        if _default_error is not None:
            raise _default_error
        if _default is None:
            renderer = PreviewRenderer(lambda: _context_factory())
            try:
                renderer.ensure_context()
            except PreviewUnavailable as e:
                renderer.close()
                _default_error = e
                raise
            _default = renderer
        return _default


def _context_factory():
    return create_context()


def reset_default_renderer() -> None:
    """Close the shared renderer and forget a remembered failure (tests; after installing EGL)."""
    global _default, _default_error
    with _default_lock:
        if _default is not None:
            _default.close()
        _default, _default_error = None, None


def render_preview(
    assemblage,
    size: tuple[int, int] = (320, 240),
    camera: Camera | None = None,
    *,
    background=(0.0, 0.0, 0.0),
    msaa: int = 0,
    proxy: bool = True,
    lighting: Lighting = Lighting(),
    fallback: str = "povray",
    model=None,
    lod: bool = True,
) -> np.ndarray:
    """A fast preview of an assemblage: (H, W, 3) uint8.

    Parameters
    ----------
    size : (width, height) in pixels.
    camera : the view; by default `Camera.for_assemblage`, the same as `render_povray` uses.
    background : RGB in [0, 1] (sRGB, as POV-Ray's `background`).
    msaa : multisample antialiasing samples (0 or 1: none; capped by the driver).
    proxy : draw low-polygon proxies (`library.proxy_mesh`) instead of the full meshes.
    model : the source 3D model to draw under the objects (a mesh canvas, or a (vertices, faces)
        or (vertices, faces, (f, 3, 3) sRGB corner colours) tuple); None draws none. The POV-Ray
        fallback draws it grey.
    lod : draw objects smaller than `POINT_PIXELS` on screen as points (level of detail).
    fallback : where no OpenGL context can be made: "povray" renders a POV-Ray draft (with a
        one-line PreviewFallbackWarning), "footprint" the top view of the footprints, "raise"
        raises PreviewUnavailable.
    """
    if fallback not in ("povray", "footprint", "raise"):
        raise ValueError(f"fallback must be 'povray', 'footprint' or 'raise', not {fallback!r}")
    try:
        renderer = default_renderer()
    except PreviewUnavailable as e:
        if fallback == "raise":
            raise
        if fallback == "footprint":
            from assemblage.footprint import top_view

            return top_view(
                assemblage,
                max(size),
                background=tuple(int(round(255 * float(c))) for c in background),
            )
        warnings.warn(
            f"preview: {e}; rendering a POV-Ray draft instead", PreviewFallbackWarning, stacklevel=2
        )
        return _povray_draft(assemblage, size, camera, background, lighting, model)
    return renderer.render(
        assemblage,
        size,
        camera=camera,
        background=background,
        msaa=msaa,
        proxy=proxy,
        lighting=lighting,
        model=model,
        lod=lod,
    )


def _povray_draft(assemblage, size, camera, background, lighting, model=None) -> np.ndarray:
    from PIL import Image

    from assemblage.render.final import render_povray

    with tempfile.TemporaryDirectory(prefix="assemblage-preview-") as tmp:
        out = render_povray(
            assemblage,
            Path(tmp) / "preview.png",
            size=tuple(size),
            quality="draft",
            camera=camera,
            background=background,
            lighting=lighting,
            timeout=FALLBACK_TIMEOUT,
            **(
                {"model": tuple(model[:2]) if isinstance(model, tuple | list) else model}
                if model is not None
                else {}
            ),
        )
        with Image.open(out) as image:
            return np.asarray(image.convert("RGB")).copy()
