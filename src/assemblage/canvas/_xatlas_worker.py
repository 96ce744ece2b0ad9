"""Child process that runs xatlas on one mesh: `python _xatlas_worker.py IN.npz OUT.npz RESOLUTION`.

xatlas can crash (a segfault on some icospheres) or run for minutes on large meshes, so the canvas
runs it here, in a process of its own with a timeout, and falls back to its own atlas when this
process fails. Reads `vertices` (v, 3) float32 and `faces` (f, 3) uint32; writes `vmapping`
(w,) uint32, `indices` (f, 3) uint32 (face i of the output is face i of the input) and `uvs`
(w, 2) float32 in [0, 1]. Exits 3 when xatlas made more than one atlas page (the pages overlap).
"""

import sys

import numpy as np


def main(argv: list[str]) -> int:
    source, target, resolution = argv[0], argv[1], int(argv[2])
    import xatlas

    with np.load(source) as data:
        vertices = np.ascontiguousarray(data["vertices"], dtype=np.float32)
        faces = np.ascontiguousarray(data["faces"], dtype=np.uint32)
    atlas = xatlas.Atlas()
    atlas.add_mesh(vertices, faces)
    charts = xatlas.ChartOptions()
    charts.max_iterations = 1  # one pass of chart growing: the layout only places points
    pack = xatlas.PackOptions()
    pack.resolution = resolution
    pack.padding = 1
    pack.bruteForce = False
    pack.blockAlign = True  # faster packing, on 4×4 texel blocks
    atlas.generate(charts, pack)
    if atlas.atlas_count != 1:
        return 3
    vmapping, indices, uvs = atlas.get_mesh(0)
    with open(target, "wb") as out:
        np.savez(
            out, vmapping=vmapping, indices=indices, uvs=uvs, charts=np.int64(atlas.chart_count)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
