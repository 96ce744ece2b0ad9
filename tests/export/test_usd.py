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


@pytest.mark.parametrize("suffix", [".usdc", ".usda"])
@pytest.mark.parametrize("which", ["planar", "general"])
def test_instance_transforms_match(which, suffix, request, tmp_path):
    a = request.getfixturevalue(which)
    stage, instancer = reopen(export(a, tmp_path / f"a{suffix}"))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/Assemblage"
    np.testing.assert_allclose(instance_matrices(instancer), a.matrices(), atol=2e-6)
    np.testing.assert_array_equal(np.array(instancer.GetProtoIndicesAttr().Get()), a.kind)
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


def test_prototypes_are_the_library_meshes(general, tmp_path):
    stage, instancer = reopen(export(general, tmp_path / "a.usdc"))
    targets = instancer.GetPrototypesRel().GetTargets()
    assert len(targets) == len(general.library)
    for path, obj in zip(targets, general.library, strict=True):
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
        assert mesh, path
        points = np.array(mesh.GetPointsAttr().Get())
        counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
        assert (counts == 3).all() and len(counts) == len(obj.faces)
        assert {tuple(p) for p in points} == {tuple(p) for p in obj.vertices}
        assert mesh.GetPrim().GetCustomDataByKey("assemblage:name") == obj.name
        assert len(mesh.GetNormalsAttr().Get()) == len(points)


def test_options_and_bad_values(planar, tmp_path):
    stage, _ = reopen(export(planar, tmp_path / "z.usda", up_axis="z", meters_per_unit=0.01))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    with pytest.raises(ExportError, match="up_axis"):
        export(planar, tmp_path / "x.usdc", up_axis="W")
    with pytest.raises(ExportError, match="meters_per_unit"):
        export(planar, tmp_path / "x.usdc", meters_per_unit=0)
