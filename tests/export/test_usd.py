"""USD export: reopened with pxr, the PointInstancer's instance transforms equal `matrices()`."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage.export import ExportError, export
from assemblage.render.shading import srgb_to_linear

pxr = pytest.importorskip("pxr")
from pxr import Usd, UsdGeom  # noqa: E402


def reopen(path):
    stage = Usd.Stage.Open(str(path))
    assert stage, f"{path} did not open"
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.PointInstancer)]
    assert len(prims) == 1
    return stage, UsdGeom.PointInstancer(prims[0])


def instance_matrices(instancer) -> np.ndarray:
    """(k, 3, 4) local → world from USD's own computation (Gf matrices are row-vector:
    transpose)."""
    t = Usd.TimeCode.Default()
    m = np.array(instancer.ComputeInstanceTransformsAtTime(t, t), dtype=np.float64)
    return np.concatenate([m[:, :3, :3].transpose(0, 2, 1), m[:, 3, :3, None]], axis=2)


def instance_kinds(stage, instancer) -> np.ndarray:
    """(k,) the library object of each instance, from its prototype's customData."""
    kinds = [
        stage.GetPrimAtPath(t).GetCustomDataByKey("assemblage:kind")
        for t in instancer.GetPrototypesRel().GetTargets()
    ]
    return np.array(kinds)[np.array(instancer.GetProtoIndicesAttr().Get())]


@pytest.mark.parametrize("suffix", [".usdc", ".usda"])
@pytest.mark.parametrize("which", ["planar", "general"])
def test_instance_transforms_match(which, suffix, request, tmp_path):
    a = request.getfixturevalue(which)
    stage, instancer = reopen(export(a, tmp_path / f"a{suffix}"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/Assemblage"
    np.testing.assert_allclose(instance_matrices(instancer), a.matrices(), atol=2e-6)
    np.testing.assert_array_equal(instance_kinds(stage, instancer), a.kind)
    # The half-precision `orientations` (for readers that predate orientationsf) agree too.
    half = np.array(
        [
            (q.GetImaginary()[0], q.GetImaginary()[1], q.GetImaginary()[2], q.GetReal())
            for q in instancer.GetOrientationsAttr().Get()
        ]
    )
    full = (
        np.array(instancer.GetOrientationsfAttr().Get())
        if hasattr(instancer, "GetOrientationsfAttr")
        else half
    )
    np.testing.assert_allclose(half, full, atol=2e-3)
    colour = UsdGeom.PrimvarsAPI(instancer).GetPrimvar("displayColor")
    assert colour.GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_allclose(np.array(colour.Get()), srgb_to_linear(a.colour), atol=1e-6)


@pytest.mark.parametrize("palette", [256, None])
def test_prototypes_are_the_library_meshes(general, palette, tmp_path):
    """One prototype per (library object, palette colour) used, the library mesh with the palette
    colour's material; without a palette one per library object, no materials."""
    from pxr import UsdShade

    from assemblage.export.palette import delta_e

    stage, instancer = reopen(export(general, tmp_path / "a.usdc", palette=palette))
    targets = instancer.GetPrototypesRel().GetTargets()
    if palette is None:
        assert len(targets) == len(general.library)
        np.testing.assert_array_equal(np.array(instancer.GetProtoIndicesAttr().Get()), general.kind)
    else:
        assert len(general.library) < len(targets) <= palette * len(general.library)
    index = np.array(instancer.GetProtoIndicesAttr().Get())
    exact = srgb_to_linear(general.colour)
    for t, path in enumerate(targets):
        prim = stage.GetPrimAtPath(path)
        obj = general.library[prim.GetCustomDataByKey("assemblage:kind")]
        mesh = UsdGeom.Mesh(prim)
        assert mesh, path
        points = np.array(mesh.GetPointsAttr().Get())
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        assert (counts == 3).all() and len(counts) == len(obj.faces)
        assert {tuple(p) for p in points} == {tuple(p) for p in obj.vertices}
        assert prim.GetCustomDataByKey("assemblage:name") == obj.name
        assert len(mesh.GetNormalsAttr().Get()) == len(points)
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        if palette is None:
            assert not material
            continue
        shader = UsdShade.Shader(material.GetPrim().GetChild("surface"))
        colour = np.array(shader.GetInput("diffuseColor").Get())
        members = exact[index == t]
        # 200 random colours, fewer than the palette's 256: each is its own, up to 1 ΔE cells.
        assert len(members) and delta_e(members, colour).max() < 2


def test_options_and_bad_values(planar, tmp_path):
    stage, _ = reopen(export(planar, tmp_path / "z.usda", up_axis="z", meters_per_unit=0.01))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    with pytest.raises(ExportError, match="up_axis"):
        export(planar, tmp_path / "x.usdc", up_axis="W")
    with pytest.raises(ExportError, match="meters_per_unit"):
        export(planar, tmp_path / "x.usdc", meters_per_unit=0)
