"""Inputs that assemblages are built on: images and meshes.

Every canvas offers the same small interface, which `assemble` and the renderers rely on:

    feature_maps(n) -> {"image", "getElliptical", "getHyperbolic": (n, n) float32 in [0, 1]}
    place(u, v)     -> {"position" (k, 3), "normal" (k, 3) unit, "tangent" (k, 3) unit ⟂ normal
                        (the zero-angle direction), "colour" (k, 3) in [0, 1], "valid" (k,) bool}
                       for canvas points (u, v), each (k,) float32 in [0, 1]
    bounds()        -> ((3,), (3,)) world box of the canvas
    unit            -> world length that sizes are relative to (scale = S · size_max · unit / n)
"""

from assemblage.canvas.image import ImageCanvas

__all__ = ["ImageCanvas"]
