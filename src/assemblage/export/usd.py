"""USD (.usdc binary, .usda text): one `UsdGeom.PointInstancer` whose prototypes are the library.

Stage layout:

    /Assemblage                      Xform, the default prim
    /Assemblage/Objects              PointInstancer: positions, orientations, scales, protoIndices
    /Assemblage/Objects/Prototypes   Scope holding one UsdGeom.Mesh per library object, in type
                                     order (protoIndices = the assemblage's `kind`)

Orientations are written twice: `orientationsf` (quatf[], full precision; newer USD readers prefer
it) and `orientations` (quath[], the original attribute every reader knows). Gf quaternions are
laid out imaginary first, so the NumPy arrays are (x, y, z, w) — the same order as glTF.

Per-instance colour is the primvar `primvars:displayColor` (color3f[], linear) on the instancer
with interpolation "vertex", i.e. one value per instance — the form in which Hydra (usdview) applies
an instancer's primvars per instance; importers that keep instancer primvars (Blender's turns
them into point attributes) see it as `displayColor`. Not checked here in a viewer: the tests
read the file back with pxr. The prototypes author no displayColor of their own, so the
instancer's is the one that applies.

Stage metadata: upAxis Y (an image assemblage, in the plane z = 0 facing +z, shows upright; mesh
assemblages keep the source model's coordinates, and OBJ/glTF sources are Y-up by convention) and
metersPerUnit 1 unless given. Arrays go from NumPy to Vt arrays with `FromNumpy` (no per-instance
Python loop).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from assemblage.export.common import (
    ExportError,
    atomic_path,
    check_assemblage,
    instance_quaternions,
)
from assemblage.render.shading import object_mesh, srgb_to_linear

SUFFIXES = (".usdc", ".usda", ".usd")


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise ExportError("USD export needs the usd-core package (pip install usd-core)") from None
    return Sdf, Usd, UsdGeom, Vt


def write_usd(
    assemblage,
    path: str | os.PathLike,
    *,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
) -> Path:
    """Write `assemblage` as a USD stage with a PointInstancer (format from the suffix).

    Parameters
    ----------
    path : `.usdc` (crate, binary), `.usda` (text) or `.usd` (crate).
    up_axis : "Y" or "Z", the stage's up axis metadata (the coordinates are not changed).
    meters_per_unit : the stage's unit in metres.
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ExportError(f"{path}: a USD file name ends in {', '.join(SUFFIXES)}")
    if str(up_axis).upper() not in ("Y", "Z"):
        raise ExportError(f"up_axis must be 'Y' or 'Z', not {up_axis!r}")
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise ExportError(f"meters_per_unit must be a positive number, not {meters_per_unit!r}")
    stage = build_stage(
        assemblage, up_axis=str(up_axis).upper(), meters_per_unit=float(meters_per_unit)
    )
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise ExportError(f"{path}: USD could not write the file")
    return path


def build_stage(assemblage, *, up_axis: str = "Y", meters_per_unit: float = 1.0):
    """The in-memory `Usd.Stage` of `assemblage` (see the module docstring for its layout)."""
    Sdf, Usd, UsdGeom, Vt = _pxr()
    from assemblage import __version__

    a = assemblage
    check_assemblage(a)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.GetRootLayer().documentation = f"assemblage {__version__}: {len(a)} objects"
    root = UsdGeom.Xform.Define(stage, "/Assemblage")
    stage.SetDefaultPrim(root.GetPrim())

    instancer = UsdGeom.PointInstancer.Define(stage, "/Assemblage/Objects")
    prototypes = UsdGeom.Scope.Define(stage, "/Assemblage/Objects/Prototypes")
    targets = []
    for j, obj in enumerate(a.library):
        name = f"k{j}_{_identifier(obj.name)}"
        mesh = UsdGeom.Mesh.Define(stage, prototypes.GetPath().AppendChild(name))
        vertices, normals, faces = object_mesh(obj)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(vertices))
        mesh.CreateFaceVertexCountsAttr(
            Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32))
        )
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([vertices.min(0), vertices.max(0)])))
        mesh.GetPrim().SetCustomDataByKey("assemblage:name", obj.name)
        targets.append(mesh.GetPath())
    instancer.CreatePrototypesRel().SetTargets(targets)

    quat = instance_quaternions(a)  # (k, 4) x, y, z, w
    instancer.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(a.kind.astype(np.int32)))
    instancer.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(a.position.astype(np.float32)))
    if hasattr(instancer, "CreateOrientationsfAttr"):  # USD releases before orientationsf lack it
        instancer.CreateOrientationsfAttr(Vt.QuatfArray.FromNumpy(quat))
    instancer.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(quat.astype(np.float16)))
    instancer.CreateScalesAttr(
        Vt.Vec3fArray.FromNumpy(np.repeat(a.scale[:, None], 3, axis=1).astype(np.float32))
    )
    colour = UsdGeom.PrimvarsAPI(instancer).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex
    )
    colour.Set(Vt.Vec3fArray.FromNumpy(srgb_to_linear(a.colour)))
    lo, hi = a.bounds()
    instancer.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    return stage


def _identifier(name: str) -> str:
    """A USD prim name made of a library object's name (letters, digits, underscores)."""
    from pxr import Tf

    return Tf.MakeValidIdentifier(str(name))[:48] or "object"
