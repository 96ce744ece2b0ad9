"""USD (.usdc binary, .usda text): one `UsdGeom.PointInstancer` whose prototypes are the library.

Stage layout (with a palette, the default):

    /Assemblage                      Xform, the default prim
    /Assemblage/Library              class (abstract, not drawn): one UsdGeom.Mesh per library
                                     object, in type order, named k<j>_<name>
    /Assemblage/Materials            one UsdPreviewSurface material per palette colour
    /Assemblage/Objects              PointInstancer: positions, orientations, scales, protoIndices
    /Assemblage/Objects/Prototypes   Scope holding one Mesh per (library object, palette colour)
                                     used, k<j>_<name>_c<c>: an internal reference to the
                                     library mesh with the palette colour's material bound

Each prototype's customData names its library object (`assemblage:name`, `assemblage:kind`).
With `palette=None` the prototypes are the library meshes themselves, without materials, and
protoIndices is the assemblage's `kind`.

Orientations are written twice: `orientationsf` (quatf[], full precision; newer USD readers prefer
it) and `orientations` (quath[], the original attribute every reader knows). Gf quaternions are
laid out imaginary first, so the NumPy arrays are (x, y, z, w) — the same order as glTF.

Colours. Every object's exact colour is the primvar `primvars:displayColor` (color3f[], linear)
on the instancer with interpolation "vertex", i.e. one value per instance. Blender's USD importer
(4.5) drops an instancer's primvars, so its colours come from the prototypes' materials: it
imports the instancer as one point cloud with a geometry-nodes instancer, the prototypes with
their UsdPreviewSurface as Principled BSDF materials, and shows each object in its palette
colour (checked with bpy in tests/export/test_blender.py). A material whose diffuseColor read the
displayColor primvar would turn black there: Blender reads it from the point cloud, which lacks
it. Renderers that honour bound materials (usdview's Storm) show the palette colours too.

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
from assemblage.export.palette import DEFAULT_SIZE
from assemblage.export.palette import palette as choose_palette
from assemblage.render.shading import object_mesh, srgb_to_linear

SUFFIXES = (".usdc", ".usda", ".usd")


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise ExportError("USD export needs the usd-core package (pip install usd-core)") from None
    return Sdf, Usd, UsdGeom, Vt


def _check_palette(palette) -> int:
    if palette is None:
        return 0
    if int(palette) != palette or palette < 0:
        raise ExportError(f"palette must be a number of colours >= 0, not {palette!r}")
    return int(palette)


def write_usd(
    assemblage,
    path: str | os.PathLike,
    *,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    palette: int | None = DEFAULT_SIZE,
) -> Path:
    """Write `assemblage` as a USD stage with a PointInstancer (format from the suffix).

    Parameters
    ----------
    path : `.usdc` (crate, binary), `.usda` (text) or `.usd` (crate).
    up_axis : "Y" or "Z", the stage's up axis metadata (the coordinates are not changed).
    meters_per_unit : the stage's unit in metres.
    palette : the most materials (palette colours) prototypes are made for; None or 0: one
        prototype per library object, no materials (colour only in displayColor).
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ExportError(f"{path}: a USD file name ends in {', '.join(SUFFIXES)}")
    if str(up_axis).upper() not in ("Y", "Z"):
        raise ExportError(f"up_axis must be 'Y' or 'Z', not {up_axis!r}")
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise ExportError(f"meters_per_unit must be a positive number, not {meters_per_unit!r}")
    stage = build_stage(
        assemblage,
        up_axis=str(up_axis).upper(),
        meters_per_unit=float(meters_per_unit),
        palette=_check_palette(palette),
    )
    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise ExportError(f"{path}: USD could not write the file")
    return path


def build_stage(
    assemblage,
    *,
    up_axis: str = "Y",
    meters_per_unit: float = 1.0,
    palette: int | None = DEFAULT_SIZE,
):
    """The in-memory `Usd.Stage` of `assemblage` (see the module docstring for its layout)."""
    Sdf, Usd, UsdGeom, Vt = _pxr()
    from pxr import Gf, UsdShade

    from assemblage import __version__

    a = assemblage
    check_assemblage(a)
    palette = _check_palette(palette)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.GetRootLayer().documentation = f"assemblage {__version__}: {len(a)} objects"
    root = UsdGeom.Xform.Define(stage, "/Assemblage")
    stage.SetDefaultPrim(root.GetPrim())

    instancer = UsdGeom.PointInstancer.Define(stage, "/Assemblage/Objects")
    prototypes = UsdGeom.Scope.Define(stage, "/Assemblage/Objects/Prototypes")
    exact = srgb_to_linear(a.colour)
    if palette:
        library = stage.CreateClassPrim("/Assemblage/Library").GetPath()
        colours, group = choose_palette(exact, palette)
    else:
        library = prototypes.GetPath()
        colours, group = np.zeros((1, 3), np.float32), np.zeros(len(a), np.int32)
    p = max(len(colours), 1)
    key = a.kind.astype(np.int64) * p + group  # (kind, palette colour) of each object
    used = np.unique(key)
    names = [f"k{j}_{_identifier(obj.name)}" for j, obj in enumerate(a.library)]
    meshes = []
    for j, obj in enumerate(a.library):
        mesh = UsdGeom.Mesh.Define(stage, library.AppendChild(names[j]))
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
        mesh.GetPrim().SetCustomDataByKey("assemblage:kind", j)
        meshes.append(mesh)
    if palette:
        materials = {}
        for c in np.unique(used % p).tolist():
            material = UsdShade.Material.Define(stage, f"/Assemblage/Materials/palette_{c:03d}")
            surface = UsdShade.Shader.Define(stage, material.GetPath().AppendChild("surface"))
            surface.CreateIdAttr("UsdPreviewSurface")
            colour = Gf.Vec3f(*colours[c].astype(float).tolist())
            surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(colour)
            surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.7)
            surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
            material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
            materials[c] = material
        targets = []
        for value in used.tolist():
            j, c = divmod(value, p)
            prim = UsdGeom.Mesh.Define(
                stage, prototypes.GetPath().AppendChild(f"{names[j]}_c{c:03d}")
            ).GetPrim()
            prim.GetReferences().AddInternalReference(meshes[j].GetPath())
            prim.SetCustomDataByKey("assemblage:name", a.library[j].name)
            prim.SetCustomDataByKey("assemblage:kind", j)
            UsdShade.MaterialBindingAPI.Apply(prim).Bind(materials[c])
            targets.append(prim.GetPath())
        proto_index = np.searchsorted(used, key).astype(np.int32)
    else:
        targets = [mesh.GetPath() for mesh in meshes]
        proto_index = a.kind.astype(np.int32)
    instancer.CreatePrototypesRel().SetTargets(targets)

    quat = instance_quaternions(a)  # (k, 4) x, y, z, w
    instancer.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(proto_index))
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
    colour.Set(Vt.Vec3fArray.FromNumpy(exact))
    lo, hi = a.bounds()
    instancer.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    return stage


def _identifier(name: str) -> str:
    """A USD prim name made of a library object's name (letters, digits, underscores)."""
    from pxr import Tf

    return Tf.MakeValidIdentifier(str(name))[:48] or "object"
