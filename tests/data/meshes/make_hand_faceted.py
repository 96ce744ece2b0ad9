"""Write `hand_faceted.obj`: the closed hand, decimated to 6,400 faces, one normal per face.

It stands in for the loader trap of scanned meshes (closed, no UVs, every face with its own
normal: `f a//k b//k c//k`), so trimesh splits every vertex. Run from the repository root:
`.venv/bin/python tests/data/meshes/make_hand_faceted.py`.
"""

from pathlib import Path

import fast_simplification
import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent


def main() -> None:
    m = trimesh.load(HERE / "hand_closed.obj", process=False)
    m.merge_vertices()
    v, f = fast_simplification.simplify(
        m.vertices, m.faces, target_reduction=1 - 6400 / len(m.faces)
    )
    m = trimesh.Trimesh(v, f, process=True)
    assert m.is_watertight and m.euler_number == 2, "the decimated hand must stay closed, genus 0"
    normals = m.face_normals
    lines = [
        "# hand_closed.obj (CC BY 4.0, see SOURCES.md) decimated to 6,400 faces, per-face normals"
    ]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in m.vertices]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += [
        f"f {a}//{k} {b}//{k} {c}//{k}" for k, (a, b, c) in enumerate(np.asarray(m.faces) + 1, 1)
    ]
    (HERE / "hand_faceted.obj").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
