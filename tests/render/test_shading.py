"""Shading shared by preview, POV-Ray and exports: crease normals, sRGB, the key light — and a
preview and a glTF of one user mesh shading it with identical normals and colours."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage.assemble import Assemblage
from assemblage.export.gltf import gltf_document
from assemblage.library import ObjectLibrary, load_mesh, primitive
from assemblage.render import Camera
from assemblage.render import preview as preview_module
from assemblage.render.povray import object_sdl
from assemblage.render.shading import (
    CREASE_DEGREES,
    Lighting,
    crease_normals,
    key_light,
    linear_to_srgb,
    shading_mesh,
    srgb_to_linear,
)
from tests.paths import MESHES

USER_MESHES = ["hand_lowres.obj", "spot_triangulated.obj"]


def hinge(degrees: float):
    """Two triangles sharing the edge (0, 0, 0)–(1, 0, 0), their normals `degrees` apart."""
    a = np.radians(degrees)
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -np.cos(a), -np.sin(a)]])
    return v, np.array([[0, 1, 2], [1, 0, 3]])


def test_cube_stays_flat_and_sphere_is_round():
    cube, sphere = primitive("cube"), primitive("sphere")
    n = crease_normals(cube.vertices, cube.faces)
    assert n.shape == (12, 3, 3) and n.dtype == np.float32
    np.testing.assert_allclose(np.abs(n).max(axis=2), 1, atol=1e-6)  # axis-aligned: not smoothed
    v, _, f = shading_mesh(cube.vertices, cube.faces)
    assert len(v) == 24 and f.dtype == np.uint32
    n = crease_normals(sphere.vertices, sphere.faces)
    p = sphere.vertices[sphere.faces]
    radial = p / np.linalg.norm(p, axis=2, keepdims=True)
    assert np.einsum("fci,fci->fc", n, radial).min() > 0.98
    assert len(shading_mesh(sphere.vertices, sphere.faces)[0]) == len(sphere.vertices)


@pytest.mark.parametrize("name", ["pyramid", "tetrahedron", "octahedron", "cube"])
def test_sharp_primitives_are_flat_shaded(name):
    obj = primitive(name)
    v, n, f = shading_mesh(obj.vertices, obj.faces)
    t = v[f].astype(np.float64)
    face = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    np.testing.assert_allclose(n[f], np.repeat(face[:, None], 3, axis=1), atol=1e-6)


@pytest.mark.parametrize("degrees", [CREASE_DEGREES - 1, CREASE_DEGREES + 1])
def test_the_crease_angle_decides_between_smooth_and_sharp(degrees):
    v, f = hinge(degrees)
    n = crease_normals(v, f)
    shared = n[0, :2], n[1, [1, 0]]  # the edge's two corners in each face
    smooth = degrees < CREASE_DEGREES
    assert np.allclose(shared[0], shared[1], atol=1e-6) == smooth
    assert len(shading_mesh(v, f)[0]) == (4 if smooth else 6)


def test_exact_normals_are_used_as_given():
    sphere = primitive("sphere")
    exact = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    v, n, f = shading_mesh(sphere.vertices, sphere.faces, normals=exact)
    np.testing.assert_allclose(n, exact, atol=1e-6)
    np.testing.assert_array_equal(f, sphere.faces)


def test_srgb_round_trip_and_anchors():
    c = np.linspace(0, 1, 1001, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(c)), c, atol=2e-6)
    assert srgb_to_linear([0.5, 0.5, 0.5])[0] == pytest.approx(0.2140, abs=1e-4)
    np.testing.assert_array_equal(srgb_to_linear([[0, 1, 2]]), [[0, 1, 1]])  # clipped


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
def test_key_light_sits_left_above_behind_the_camera_and_balances_ambient(projection):
    def camera(scale: float) -> Camera:
        return Camera(
            position=(scale, 0, 3 * scale),
            target=(scale, 0, 0),
            projection=projection,
            extent=scale,
        )

    lighting = Lighting()
    key, intensity = key_light(camera(1.0), 4 / 3, lighting)
    r, u, fwd = camera(1.0).basis()
    d = (key - camera(1.0).target) / np.linalg.norm(key - camera(1.0).target)
    assert d @ r < 0 < d @ u and d @ fwd < 0  # left, above, behind (towards the viewer)
    # A surface facing the camera gets ambient + key · cos θ = brightness.
    assert lighting.ambient + intensity * float(-fwd @ d) == pytest.approx(lighting.brightness)
    # The same view of a scene 40 times larger: the light stands where it stood, 40 times as far.
    far, far_intensity = key_light(camera(40.0), 4 / 3, lighting)
    np.testing.assert_allclose(far, 40 * key, rtol=1e-9)
    assert far_intensity == pytest.approx(intensity)


def _one_of_each(obj) -> Assemblage:
    k = 3
    return Assemblage(
        kind=np.zeros(k, int),
        position=np.c_[np.arange(k), np.zeros(k), np.zeros(k)].astype(float),
        normal=np.tile([0.0, 0.0, 1.0], (k, 1)),
        tangent=np.tile([1.0, 0.0, 0.0], (k, 1)),
        angle=np.zeros(k),
        scale=np.ones(k),
        colour=np.array([[0.2, 0.5, 0.9], [1.0, 0.0, 0.3], [0.55, 0.55, 0.55]]),
        uv=np.zeros((k, 2)),
        library=ObjectLibrary((obj,)),
        meta={},
    )


@pytest.mark.parametrize("mesh", USER_MESHES)
def test_preview_and_gltf_of_a_user_mesh_get_identical_normals(mesh, monkeypatch):
    from tests.export.test_gltf import accessor

    obj = load_mesh(MESHES / mesh)
    a = _one_of_each(obj)
    uploaded = []
    original = preview_module.vertex_arrays

    def recording(*args, **kwargs):
        out = original(*args, **kwargs)
        uploaded.append(out)
        return out

    monkeypatch.setattr(preview_module, "vertex_arrays", recording)
    renderer = preview_module.PreviewRenderer()
    try:
        renderer.render(a, (64, 48), proxy=False)
    except preview_module.PreviewUnavailable as e:
        pytest.skip(f"no OpenGL: {e}")
    finally:
        renderer.close()
    ((data, index),) = uploaded
    doc, chunks = gltf_document(a, palette=None)  # one node per object, _COLOR_0 exact
    blob = b"".join(chunks)
    prim = doc["meshes"][0]["primitives"][0]
    position = accessor(doc, blob, prim["attributes"]["POSITION"])
    normal = accessor(doc, blob, prim["attributes"]["NORMAL"])
    faces = accessor(doc, blob, prim["indices"]).reshape(-1, 3)
    np.testing.assert_array_equal(data[:, :3], position)
    np.testing.assert_array_equal(data[:, 3:], normal)
    np.testing.assert_array_equal(index, faces)
    # Smooth where the scan is smooth: far fewer vertices than corners.
    assert len(normal) < 1.5 * len(obj.vertices) < 3 * len(obj.faces)
    # And the colours the preview lights are the glTF's instance colours.
    instances, _, _ = preview_module.instance_data(a)
    attributes = doc["nodes"][1]["extensions"]["EXT_mesh_gpu_instancing"]["attributes"]
    np.testing.assert_array_equal(instances[:, 12:], accessor(doc, blob, attributes["_COLOR_0"]))


def test_povray_mesh2_carries_the_same_normals():
    obj = load_mesh(MESHES / "hand_lowres.obj")
    sdl = object_sdl(obj)
    v, n, f = shading_mesh(obj.vertices, obj.faces)
    assert f"vertex_vectors {{ {len(v)}," in sdl and f"normal_vectors {{ {len(n)}," in sdl
    block = sdl.split("normal_vectors {")[1].split("}")[0].split(",\n")[1:-1]
    written = np.array([[float(x) for x in row.strip("<>").split(",")] for row in block])
    np.testing.assert_allclose(written, n, atol=1e-5)
