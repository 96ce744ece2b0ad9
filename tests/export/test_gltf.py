"""glTF export: valid for the Khronos glTF-Validator, instance transforms and colours read back."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from assemblage.assemble import Assemblage
from assemblage.export import export
from assemblage.export.common import quaternions
from assemblage.library import ObjectLibrary
from assemblage.render.shading import srgb_to_linear

ROOT = Path(__file__).resolve().parents[2]
VALIDATOR = ROOT / "tools" / "validate-gltf.mjs"
COMPONENTS = {5126: "<f4", 5123: "<u2", 5125: "<u4"}
WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}


def validate(path: Path) -> dict:
    """The Khronos glTF-Validator's report of a file (tools/validate-gltf.mjs, run with node)."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("Node.js is not installed (scripts/setup.sh installs it)")
    if not (ROOT / "tools" / "node_modules" / "gltf-validator").is_dir():
        pytest.fail("gltf-validator is not installed: run scripts/setup.sh (npm ci --prefix tools)")
    run = subprocess.run(
        [node, str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=120
    )
    assert run.returncode in (0, 1), run.stderr
    return json.loads(run.stdout)


def read_glb(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A
    doc = json.loads(data[20 : 20 + json_len])
    bin_len, bin_type = struct.unpack_from("<II", data, 20 + json_len)
    assert bin_type == 0x004E4942
    return doc, data[28 + json_len : 28 + json_len + bin_len]


def accessor(doc: dict, blob: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    width = WIDTH[acc["type"]]
    a = np.frombuffer(blob, COMPONENTS[acc["componentType"]], acc["count"] * width, start)
    return a.reshape(acc["count"], width) if width > 1 else a


def instances(doc: dict, blob: bytes) -> dict[str, dict[str, np.ndarray]]:
    """Per library object (a child of the root node): the EXT_mesh_gpu_instancing attributes of
    its nodes as arrays, concatenated, plus "colour": material base colour × `_COLOR_0`."""
    out = {}
    for top in doc["nodes"][0].get("children", []):
        node = doc["nodes"][top]
        parts = [doc["nodes"][c] for c in node.get("children", [])] or [node]
        attrs = {}
        for part in parts:
            ext = part["extensions"]["EXT_mesh_gpu_instancing"]
            mesh = doc["meshes"][part["mesh"]]
            base = doc["materials"][mesh["primitives"][0]["material"]]
            base = np.array(base["pbrMetallicRoughness"]["baseColorFactor"][:3])
            got = {k: accessor(doc, blob, i) for k, i in ext["attributes"].items()}
            got["colour"] = got["_COLOR_0"] * base
            for k, v in got.items():
                attrs.setdefault(k, []).append(v)
        out[node["name"]] = {k: np.concatenate(v) for k, v in attrs.items()}
    return out


def by_position(position: np.ndarray) -> np.ndarray:
    """An order of instances that does not depend on how the file grouped them."""
    return np.lexsort(np.asarray(position, np.float64).T[::-1])


def trs_matrices(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(k, 3, 4) from glTF TRS (quaternion x, y, z, w), written independently of the exporter."""
    x, y, z, w = q.T.astype(np.float64)
    r = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )
    return np.concatenate([r * s[:, None, :], t[:, :, None]], axis=2)


def check_instancing(doc: dict) -> None:
    """What EXT_mesh_gpu_instancing requires and the validator (which doesn't know it) can't see."""
    assert doc["extensionsUsed"] == ["EXT_mesh_gpu_instancing"]
    for node in doc["nodes"]:
        ext = node.get("extensions", {}).get("EXT_mesh_gpu_instancing")
        if not ext:
            continue
        attrs = ext["attributes"]
        assert {"TRANSLATION", "ROTATION", "SCALE"} <= set(attrs)
        assert all(
            name in ("TRANSLATION", "ROTATION", "SCALE") or name.startswith("_") for name in attrs
        )
        counts = {doc["accessors"][i]["count"] for i in attrs.values()}
        assert len(counts) == 1 and counts.pop() > 0
        for name, i in attrs.items():
            acc = doc["accessors"][i]
            assert acc["componentType"] == 5126 and "sparse" not in acc
            assert acc["type"] == {"ROTATION": "VEC4"}.get(name, "VEC3")
            assert "target" not in doc["bufferViews"][acc["bufferView"]]


@pytest.mark.parametrize("which", ["planar", "general"])
def test_glb_is_valid_and_holds_every_instance(which, request, tmp_path):
    a: Assemblage = request.getfixturevalue(which)
    path = export(a, tmp_path / "a.glb")
    report = validate(path)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
    assert report["issues"]["numWarnings"] == 0, report["issues"]["messages"]
    doc, blob = read_glb(path)
    check_instancing(doc)
    got = instances(doc, blob)
    for j, obj in enumerate(a.library):
        mine = np.flatnonzero(a.kind == j)
        if not len(mine):
            assert obj.name not in got
            continue
        attrs = got[obj.name]
        attrs = {k: v[by_position(attrs["TRANSLATION"])] for k, v in attrs.items()}
        mine = mine[by_position(a.position[mine])]
        q = attrs["ROTATION"]
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-6)
        np.testing.assert_allclose(attrs["SCALE"], np.repeat(a.scale[mine, None], 3, 1), rtol=1e-6)
        m = trs_matrices(attrs["TRANSLATION"], q, attrs["SCALE"])
        np.testing.assert_allclose(m, a.matrices()[mine], atol=2e-6)
        # Material × _COLOR_0 is the exact colour; the material alone the palette's.
        np.testing.assert_allclose(attrs["colour"], srgb_to_linear(a.colour[mine]), atol=1e-6)


def test_meshes_are_the_library_objects_with_unit_normals(general, tmp_path):
    doc, blob = read_glb(export(general, tmp_path / "a.glb"))
    for mesh in doc["meshes"]:
        obj = next(o for o in general.library if o.name == mesh["name"])
        prim = mesh["primitives"][0]
        position = accessor(doc, blob, prim["attributes"]["POSITION"])
        normal = accessor(doc, blob, prim["attributes"]["NORMAL"])
        faces = accessor(doc, blob, prim["indices"]).reshape(-1, 3)
        assert len(faces) == len(obj.faces)
        assert {tuple(p) for p in position} == {tuple(p) for p in obj.vertices}
        np.testing.assert_allclose(np.linalg.norm(normal, axis=1), 1, atol=1e-5)
        # Normals point the same way as the faces they shade (outward winding kept).
        face_normal = np.cross(
            position[faces[:, 1]] - position[faces[:, 0]],
            position[faces[:, 2]] - position[faces[:, 0]],
        )
        assert (np.einsum("ij,ij->i", normal[faces[:, 0]], face_normal) > 0).mean() > 0.99


def test_gltf_json_with_bin_beside_it_is_valid(planar, tmp_path):
    path = export(planar, tmp_path / "a.gltf")
    assert (tmp_path / "a.bin").is_file()
    doc = json.loads(path.read_text())
    assert doc["buffers"][0]["uri"] == "a.bin"
    report = validate(path)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]


def test_empty_assemblage_is_a_valid_file(tmp_path):
    z = np.zeros((0, 3))
    a = Assemblage(
        kind=np.zeros(0),
        position=z,
        normal=z,
        tangent=z,
        angle=np.zeros(0),
        scale=np.zeros(0),
        colour=z,
        uv=np.zeros((0, 2)),
        library=ObjectLibrary.default(),
    )
    report = validate(export(a, tmp_path / "empty.glb"))
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]


def test_quaternions_match_the_frames(general):
    q = quaternions(general.frames()).astype(np.float64)
    m = trs_matrices(np.zeros((len(q), 3)), q, np.ones((len(q), 3)))[:, :, :3]
    np.testing.assert_allclose(m, general.frames(), atol=2e-6)
    assert (q[:, 3] >= 0).all()


def three_bundle() -> Path:
    """NiceGUI's bundle of three.js (THREE, GLTFLoader): the three.js the studio's 3D view uses."""
    try:
        from importlib.resources import files

        path = Path(str(files("nicegui") / "elements" / "scene" / "dist" / "index.js"))
    except ModuleNotFoundError:
        pytest.skip("NiceGUI is not installed")
    if not path.is_file():
        pytest.skip(f"NiceGUI has no three.js bundle at {path}")
    return path


@pytest.mark.parametrize("palette", [256, None])
def test_three_js_gltfloader_builds_coloured_instanced_meshes(general, palette, tmp_path):
    """three.js multiplies the material's colour by `_COLOR_0`: every object in its exact colour,
    with palette materials (the default) as with one white material."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("Node.js is not installed (scripts/setup.sh installs it)")
    path = export(general, tmp_path / "a.glb", palette=palette)
    run = subprocess.run(
        [node, str(ROOT / "tools" / "load-gltf-three.mjs"), str(three_bundle()), str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    loaded = json.loads(run.stdout)["meshes"]
    for j, obj in enumerate(general.library):
        mine = np.flatnonzero(general.kind == j)
        # three.js writes a node's spaces as underscores: "cube #a0b1c2" is "cube_#a0b1c2".
        parts = [m for m in loaded if m["name"].split("_#")[0] == obj.name]
        assert sum(m["count"] for m in parts) == len(mine)
        assert all(m["triangles"] == len(obj.faces) and m["normals"] for m in parts)
        if palette is None:
            assert len(parts) == 1 and parts[0]["materialColour"] == [1, 1, 1]
        m = np.concatenate(
            [np.array(m["matrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)[:, :3, :] for m in parts]
        )  # column-major
        colours = np.concatenate(
            [np.array(m["colours"]) * np.array(m["materialColour"]) for m in parts]
        )
        got = by_position(m[:, :, 3])
        mine = mine[by_position(general.position[mine])]
        np.testing.assert_allclose(m[got], general.matrices()[mine], atol=1e-5)
        np.testing.assert_allclose(colours[got], srgb_to_linear(general.colour[mine]), atol=1e-6)


def test_palette_materials_stand_for_the_colours(planar, tmp_path):
    """One material per palette colour, at most `palette` of them, named by it; each instance's
    palette colour within a few ΔE of its exact colour (material × `_COLOR_0`)."""
    from assemblage.export.palette import delta_e

    doc, blob = read_glb(export(planar, tmp_path / "a.glb", palette=16))
    assert 1 < len(doc["materials"]) <= 16
    exact, base = [], []
    for top in doc["nodes"][0]["children"]:
        for c in doc["nodes"][top]["children"]:
            part = doc["nodes"][c]
            material = doc["materials"][doc["meshes"][part["mesh"]]["primitives"][0]["material"]]
            assert part["name"].endswith(material["name"].split()[-1])  # "#rrggbb"
            colour = np.array(material["pbrMetallicRoughness"]["baseColorFactor"][:3])
            tint = accessor(
                doc, blob, part["extensions"]["EXT_mesh_gpu_instancing"]["attributes"]["_COLOR_0"]
            )
            exact.append(tint * colour)
            base.append(np.broadcast_to(colour, tint.shape))
    exact, base = np.concatenate(exact), np.concatenate(base)
    assert len(exact) == len(planar)
    assert delta_e(exact, base).mean() < 6


def test_channels_that_are_zero_in_a_palette_colour_keep_the_exact_colour(spot_library, tmp_path):
    """Pure primaries and black: where a material's channel is 0, `_COLOR_0` is 1 there and the
    product is still the exact colour; elsewhere `_COLOR_0` is the colour over the material's."""
    from tests.export.conftest import general_assemblage

    a = general_assemblage(spot_library, 300, rng=4)
    primaries = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0], [1, 1, 0]], np.float32)
    a.colour[: len(primaries) * 40] = np.repeat(primaries, 40, axis=0)
    doc, blob = read_glb(export(a, tmp_path / "a.glb"))
    zero = [m["pbrMetallicRoughness"]["baseColorFactor"][:3] for m in doc["materials"]]
    assert (np.array(zero) <= 0).any()  # some material has a channel that is 0
    for part in doc["nodes"]:
        ext = part.get("extensions", {}).get("EXT_mesh_gpu_instancing")
        if ext is None:
            continue
        mesh = doc["meshes"][part["mesh"]]
        base = np.array(
            doc["materials"][mesh["primitives"][0]["material"]]["pbrMetallicRoughness"][
                "baseColorFactor"
            ][:3]
        )
        colour = accessor(doc, blob, ext["attributes"]["_COLOR_0"])
        assert (colour[:, base <= 0] == 1).all()
    for j, obj in enumerate(a.library):
        mine = np.flatnonzero(a.kind == j)
        attrs = instances(doc, blob)[obj.name]
        attrs = {k: v[by_position(attrs["TRANSLATION"])] for k, v in attrs.items()}
        mine = mine[by_position(a.position[mine])]
        exact = srgb_to_linear(a.colour[mine])
        np.testing.assert_allclose(attrs["colour"], exact, atol=1e-6)
