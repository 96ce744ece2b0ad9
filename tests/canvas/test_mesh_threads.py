"""A mesh canvas' compiled passes split over threads (`jit.split`) give bit for bit what one
thread gives, and what the NumPy paths give: the lookups of every placement (the layout
locator, the surface table, the ray tables), `place` (position, layout point, normal,
tangent, colour; the surface placement's runs of blocks with a scratch per thread), the
curvature maps, `landed`, the coverage (a mask per part, OR'ed) and whole assemblies — on
thread counts 1, 2 and 3, with parts cut small (so that small inputs are cut, at odd places)
and at the real sizes of 1M objects."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble, jit
from tests.paths import MESHES
from tests.test_kernels import GENOMES

pytestmark = pytest.mark.skipif(not jit.available(), reason="numba is not installed")

MODES = ("uv", "surface", "cylindrical", "spherical")
THREADS = (1, 2, 3)
#: The scale benchmark's dense genome (every grid point places an object) and one object on
#: every grid centre.
DENSE = GENOMES["dense"]
EVERY_CELL = {"type": "x", "rotation": "y", "size": "1", "x": "x", "y": "y"}
#: Smallest part `jit.parts` gives a thread in the tests that cut small inputs (odd: parts
#: and blocks end at odd places).
SMALL_PART = 997


def _digest(*arrays) -> str:
    """One hash of the arrays' dtypes, shapes and bytes (NaN, the sign of zeros too)."""
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"None")
            continue
        a = np.asarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.fixture
def small_parts(monkeypatch):
    """`jit.parts` with parts of at least `SMALL_PART` elements: inputs of a few thousand
    points are cut into several parts a thread."""
    real = jit.parts
    monkeypatch.setattr(jit, "parts", lambda size, minimum=SMALL_PART: real(size, SMALL_PART))


@pytest.fixture(scope="module")
def textured_mesh(tmp_path_factory):
    """A bumpy square with its own UVs and a random texture (place samples its colours)."""
    from PIL import Image

    folder = tmp_path_factory.mktemp("textured")
    rng = np.random.default_rng(8)
    Image.fromarray(rng.integers(0, 256, (48, 40, 3), dtype=np.uint8)).save(folder / "tex.png")
    (folder / "sq.mtl").write_text("newmtl m\nmap_Kd tex.png\n")
    lines = ["mtllib sq.mtl", "usemtl m"]
    k = 12
    for y in range(k + 1):
        for x in range(k + 1):
            lines.append(f"v {x / k} {y / k} {0.05 * np.sin(7 * x / k) * np.cos(5 * y / k)}")
            lines.append(f"vt {x / k} {y / k}")
    for y in range(k):
        for x in range(k):
            i = y * (k + 1) + x + 1
            a, b, c, d = i, i + 1, i + k + 2, i + k + 1
            lines.append(f"f {a}/{a} {b}/{b} {c}/{c}")
            lines.append(f"f {a}/{a} {c}/{c} {d}/{d}")
    (folder / "sq.obj").write_text("\n".join(lines) + "\n")
    return folder / "sq.obj"


def _path(name, coloured_mesh, textured_mesh):
    return {"coloured": coloured_mesh, "textured": textured_mesh}.get(name, MESHES / name)


def _points(rng, k, dtype=np.float32):
    """Random canvas points, a few beyond the square, on its borders and −0.0."""
    u = rng.uniform(-0.05, 1.05, k).astype(dtype)
    v = rng.uniform(-0.05, 1.05, k).astype(dtype)
    edge = np.array([0.0, -0.0, 1.0, 0.5, np.nextafter(1.0, 0.0)], dtype=dtype)
    u[: len(edge)], v[: len(edge)] = edge, edge[::-1]
    return u, v


def _placed(c, u, v):
    """Digest of what `place` answers for (u, v), of what it keeps for coverage, and of
    `landed` for them (kept, or looked up again)."""
    out = []
    for only in (False, True):
        c._placed = None
        rows = c.place(u, v, valid_only=only)
        kept = c._placed
        out.append(_digest(*(rows[name] for name in sorted(rows))))
        if kept is not None:  # (its barycentrics: a compiled "surface" placement keeps none)
            out.append(_digest(*kept[:3], kept[4]))
            out.append(_digest(*c.landed(np.stack([kept[0], kept[1]], axis=1))))
    return out


def _threaded(call):
    """call() with the kernels on every thread count, and without them: the answers (an
    exception's type stands for its answer)."""
    answers = []
    for count in THREADS:
        with jit.forced(True), jit.threads_forced(count), np.errstate(all="ignore"):
            answers.append(call())
    with jit.forced(False), np.errstate(all="ignore"):
        answers.append(call())
    return answers


def _all_same(answers):
    first = answers[0]
    for other in answers[1:]:
        assert other == first


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    "name",
    [
        "spot_triangulated.obj",
        "plane_holes.obj",
        "hand_closed.obj",
        "demosthenes-low-res.obj",
        "cube_no_bottom.obj",
        "coloured",
        "textured",
    ],
)
def test_split_lookups_and_placements_are_one_pass(
    name, mode, small_parts, coloured_mesh, textured_mesh
):
    c = MeshCanvas.open(_path(name, coloured_mesh, textured_mesh), placement=mode)
    rng = np.random.default_rng(len(name))
    u, v = _points(rng, 7001)
    u64, v64 = _points(rng, 5003, np.float64)

    def answers():
        return [
            _digest(*c.lookup(u64, v64)),
            _digest(*c.lookup(u[1::2], v[1::2])),  # non-contiguous views
            _digest(*c.locate(u64, v64)),  # the layout's locator, in every mode
            *_placed(c, u, v),
            *_placed(c, u64[::3], v64[::3]),
        ]

    _all_same(_threaded(answers))


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("name", ["spot_triangulated.obj", "coloured"])
def test_split_surface_blocks_are_one_pass(name, smooth, small_parts, monkeypatch, coloured_mesh):
    """Each thread's run of `LOOKUP_CHUNK` blocks (the last one of a run short, its own
    scratch) places what one thread places."""
    from assemblage.canvas import mesh as mesh_module

    monkeypatch.setattr(mesh_module, "LOOKUP_CHUNK", 777)
    c = MeshCanvas.open(
        _path(name, coloured_mesh, None), placement="surface", smooth_normals=smooth
    )
    u, v = _points(np.random.default_rng(3), 9001)
    _all_same(_threaded(lambda: _placed(c, u, v) + _placed(c, u[:777], v[:777])))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    "name", ["spot_triangulated.obj", "plane_holes.obj", "demosthenes-low-res.obj", "coloured"]
)
def test_split_assemblies_are_one_pass(name, mode, small_parts, coloured_mesh):
    """Whole assemblies (their arrays and coverage), the curvature maps, where the grid lands
    and the coverage weights at a side not prepared, at n from 64 to 130."""
    c = MeshCanvas.open(_path(name, coloured_mesh, None), placement=mode)
    library = ObjectLibrary.default()
    genomes = [Genome.from_texts(DENSE), Genome.from_texts(EVERY_CELL), Genome.random(11)]

    def answers():
        out = []
        for n in (64, 101, 130):
            c._maps.clear()  # the maps at n made anew
            c._weights.clear()
            maps = c.feature_maps(n)
            out.append(_digest(*(maps[m] for m in ("getElliptical", "getHyperbolic", "image"))))
            out.append(_digest(c.layout_mask(n), c.coverage_weights(2 * n + 1)))
            for genome in genomes:
                a = assemble(genome, c, library, n)
                arrays = ("kind", "position", "normal", "tangent", "angle", "scale", "colour")
                out.append(_digest(*(getattr(a, m) for m in (*arrays, "uv"))))
                out.append(repr(a.coverage))
        return out

    _all_same(_threaded(answers))


@pytest.mark.parametrize(
    ("mode", "name"),
    [
        ("surface", "spot_triangulated.obj"),
        ("uv", "spot_triangulated.obj"),
        ("cylindrical", "hand_closed.obj"),
    ],
)
def test_a_million_objects_on_any_number_of_threads(mode, name):
    """At n = 1024 the passes are cut into real parts (`jit.SPLIT_MIN` points or more each):
    the first assembly at n (its maps made) and a warm one are those of one thread."""
    c = MeshCanvas.open(MESHES / name, placement=mode)
    genome = Genome.from_texts(DENSE)

    def answers():
        c._maps.clear()
        out = []
        for _ in range(2):  # first at n, then warm
            a = assemble(genome, c, None, 1024)
            arrays = ("kind", "position", "normal", "tangent", "angle", "scale", "colour", "uv")
            out.append(_digest(*(getattr(a, m) for m in arrays)))
            out.append(repr(a.coverage))
        out.append(_digest(*c.landed(a.uv)))
        return out

    answers_by_count = []
    for count in THREADS:
        with jit.threads_forced(count):
            assert len(jit.parts(1 << 20)) == (1 if count == 1 else count * jit.PARTS_PER_THREAD)
            answers_by_count.append(answers())
    _all_same(answers_by_count)


def test_split_coverage_masks_are_or_ed_and_a_bad_kind_in_any_part_is_left_to_numpy(
    small_parts,
):
    from assemblage.canvas.mesh import UNIT_SQUARE, _coverage_mask
    from assemblage.footprint import footprints, rasterise
    from tests.canvas.test_mesh_kernels import _Objects

    library = ObjectLibrary.default()
    rng = np.random.default_rng(12)
    count = 5000
    where = rng.uniform(-0.1, 1.1, (count, 2))
    face = rng.integers(-1, 40, count)
    stretch = rng.uniform(0.2, 3.0, 40)
    kind = rng.integers(0, len(library), count).astype(np.int32)
    scale = rng.uniform(0, 0.02, count).astype(np.float32)
    angle = rng.uniform(-7, 7, count).astype(np.float32)
    a = _Objects(library=library, kind=kind, scale=scale, angle=angle)
    half, round_ = footprints(a)
    st = np.where(face >= 0, stretch[np.maximum(face, 0)], 0.0)
    want, _ = rasterise(where, half * st[:, None], round_, angle, UNIT_SQUARE, 96)
    for threads in THREADS:
        with jit.forced(True), jit.threads_forced(threads):
            got = _coverage_mask(where, face, stretch, a, 96)
            assert got.tobytes() == want.tobytes()
            for at in (10, count - 10):  # in the first part, in the last
                bad_kind = kind.copy()
                bad_kind[at] = len(library)
                bad = _Objects(library=library, kind=bad_kind, scale=scale, angle=angle)
                assert _coverage_mask(where, face, stretch, bad, 96) is None
            empty = _Objects(library=library, kind=kind[:0], scale=scale[:0], angle=angle[:0])
            none = _coverage_mask(where[:0], face[:0], stretch, empty, 96)
            assert none.shape == (96, 96) and not none.any()
