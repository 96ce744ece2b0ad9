"""Inputs that assemblages are built on: images and meshes.

Every canvas offers the same small interface, which `assemble` and the renderers rely on:

    feature_maps(n) -> {"image", "getElliptical", "getHyperbolic": (n, n) float32 in [0, 1]}
    place(u, v)     -> {"position" (k, 3), "normal" (k, 3) unit, "tangent" (k, 3) unit ⟂ normal
                        (the zero-angle direction), "colour" (k, 3) in [0, 1] or NaN, "valid" (k,) bool}
                       for canvas points (u, v), each (k,) float32 in [0, 1]
    bounds()        -> ((3,), (3,)) world box of the canvas
    unit            -> world length that sizes are relative to (scale = S · size_max · unit / n)

Optional, used where present:

    describe()      -> dict merged into an assemblage's `meta` (a mesh canvas records its source
                       file and uv option there, so `coverage` can open it again)

Colour: a row of NaN means the canvas has no colour at that point (a mesh without texture or
vertex colours); `assemble` then gives the object its library colour, or else the per-kind
palette colour `assemblage.assemble.kind_palette(K)[kind]`.

    ImageCanvas     canvas/image.py   the image plane z = 0 (planar assemblages)
    MeshCanvas      canvas/mesh.py    the surface of a 3D model, through its parametrisation
"""

from assemblage.canvas.image import ImageCanvas
from assemblage.canvas.mesh import MeshCanvas

__all__ = ["ImageCanvas", "MeshCanvas"]
