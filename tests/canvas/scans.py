"""Scan-like test meshes built from the committed ones: a closed mesh subdivided to ~100k faces
with ~70 holes punched and its vertices jittered, and an open bumpy sheet with holes.

Used by the tests (`tests/canvas`) and by `benchmarks/bench_mesh.py`; each is written as PLY into
a folder the caller gives and is the same for the same arguments.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.paths import MESHES


def punched_scan(
    folder: Path,
    *,
    source: str = "hand_faceted.obj",
    subdivisions: int = 2,
    holes: int = 70,
    jitter: float = 0.05,
    seed: int = 0,
) -> Path:
    """A range-scan stand-in: `source` merged, midpoint-subdivided `subdivisions` times (the
    faceted hand: 6,400 → 102,400 faces at 2), `holes` round holes punched at random faces (each
    about 0.06 % of the area), vertices jittered by `jitter` of the mean edge length along their
    normals. One component, `holes` boundary loops (fewer where two holes meet)."""
    import trimesh

    from assemblage.canvas.meshio import read_mesh

    m = read_mesh(MESHES / source)
    v, f = m.vertices, m.faces
    for _ in range(subdivisions):
        v, f = trimesh.remesh.subdivide(v, f)
    rng = np.random.default_rng(seed)
    mesh = trimesh.Trimesh(v, f, process=False)
    centre = mesh.triangles_center
    area = mesh.area_faces
    radius = np.sqrt(0.0006 * area.sum() / np.pi)
    drop = np.zeros(len(f), dtype=bool)
    seeds = rng.choice(len(f), size=holes, replace=False, p=area / area.sum())
    for s in seeds.tolist():
        drop |= np.linalg.norm(centre - centre[s], axis=1) < radius
    f = f[~drop]
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.remove_unreferenced_vertices()
    edge = float(mesh.edges_unique_length.mean())
    normals = mesh.vertex_normals
    v = mesh.vertices + normals * (rng.normal(size=(len(mesh.vertices), 1)) * jitter * edge)
    path = Path(folder) / f"scan-{source.split('.')[0]}-{len(mesh.faces)}-{holes}holes.ply"
    trimesh.Trimesh(v, mesh.faces, process=False).export(path)
    return path


def open_sheet(
    folder: Path, *, rows: int = 160, columns: int = 320, holes: int = 12, seed: int = 1
) -> Path:
    """An open scan-like surface: a bumpy height field of rows × columns quads (2 triangles each;
    102,400 faces by default) with `holes` holes and noise, like a single range image."""
    import trimesh

    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 2, columns + 1), np.linspace(0, 1, rows + 1))
    z = 0.15 * np.sin(3 * x) * np.cos(4 * y) + 0.1 * np.exp(-((x - 1) ** 2 + (y - 0.5) ** 2) * 8)
    z += rng.normal(scale=0.002, size=z.shape)
    v = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    idx = np.arange((rows + 1) * (columns + 1)).reshape(rows + 1, columns + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    centre = v[f].mean(1)
    drop = np.zeros(len(f), dtype=bool)
    for p in rng.random((holes, 2)) * [1.6, 0.7] + [0.2, 0.15]:
        drop |= np.linalg.norm(centre[:, :2] - p, axis=1) < 0.04
    mesh = trimesh.Trimesh(v, f[~drop], process=False)
    mesh.remove_unreferenced_vertices()
    path = Path(folder) / f"sheet-{len(mesh.faces)}-{holes}holes.ply"
    mesh.export(path)
    return path
