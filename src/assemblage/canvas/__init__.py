"""Inputs that assemblages are built on: images and meshes, behind one `Canvas` protocol.

Every canvas implements `Canvas` (canvas/base.py), which `assemble` and the renderers rely on:

    feature_maps(n) -> {"image", "getElliptical", "getHyperbolic": (n, n) float32 in [0, 1]}
                       (a mapping; an image's `FeatureMaps` makes each map on first use)
    place(u, v)     -> {"position" (k, 3), "normal" (k, 3) unit, "tangent" (k, 3) unit ⟂ normal
                        (the zero-angle direction), "colour" (k, 3) in [0, 1] or NaN,
                        "valid" (k,) bool}
                       for canvas points (u, v), each (k,) float32 in [0, 1]
    bounds()        -> ((3,), (3,)) world box of the canvas
    unit            -> world length that sizes are relative to (scale = S · size_max · unit / n)
    info            -> CanvasInfo: the canvas as frozen data, kept in every assemblage built on it
    coverage(a)     -> fraction of the canvas covered by an assemblage's footprints

Colour: a row of NaN means the canvas has no colour at that point (a mesh without texture or
vertex colours); `assemble` then gives the object its library colour, or else the per-kind
palette colour `assemblage.assemble.kind_palette(K)[kind]`.

    ImageCanvas     canvas/image.py   the image plane z = 0 (planar assemblages)
    MeshCanvas      canvas/mesh.py    the surface of a 3D model, through its parametrisation;
                                      `model()` gives the source model to draw under the objects

`open_canvas(path, uv="auto", placement="auto", **options)` opens either, by the file's
extension; the command line, the library and the studio all open their inputs with it.
"""

from __future__ import annotations

import os
from pathlib import Path

from assemblage.canvas.base import Canvas, CanvasInfo
from assemblage.canvas.image import ImageCanvas
from assemblage.canvas.mesh import MeshCanvas
from assemblage.canvas.meshio import SUFFIXES as MESH_SUFFIXES


def open_canvas(
    path: str | os.PathLike, uv: str = "auto", *, placement: str = "auto", **options
) -> Canvas:
    """The canvas of an input file, by its extension: a `MeshCanvas` for 3D models
    (.obj .ply .stl .off .glb .gltf), else an `ImageCanvas`.

    Parameters
    ----------
    uv : a mesh's parametrisation ("auto", "mesh", "lscm", "atlas"); an image has none.
    placement : where a mesh's grid points land ("auto", "uv", "surface", "cylindrical",
        "spherical"; see `assemblage.canvas.placement`); an image ignores it.
    options : further `MeshCanvas.open` options (`up`, `smooth_normals`, `cache`,
        `atlas_timeout`, `progress`, `cancel`); an image takes none and ignores them.

    Raises
    ------
    InputError
        One line naming the file and what is wrong with it.
    """
    from assemblage.canvas.placement import check

    check(placement, options.get("up", "auto"))
    path = Path(path)
    if path.suffix.lower() in MESH_SUFFIXES:
        return MeshCanvas.open(path, uv=uv, placement=placement, **options)
    return ImageCanvas.open(path)


__all__ = ["Canvas", "CanvasInfo", "ImageCanvas", "MeshCanvas", "open_canvas"]
