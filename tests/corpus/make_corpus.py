"""Write the bad-input corpus (`python tests/corpus/make_corpus.py`): small hostile or broken
files of every kind a person can hand the program. The files are committed; this script says how
each was made. `tests/test_hardening_corpus.py` opens every one and `CASES` there says what each
must end in."""

from __future__ import annotations

import base64
import hashlib
import io
import json
import struct
import zlib
from pathlib import Path

HERE = Path(__file__).resolve().parent

TETRA_V = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
TETRA_F = "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def png(width: int, height: int, idat: bytes = b"") -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def real_png() -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (64, 64), (10, 200, 30)).save(buffer, format="PNG")
    return buffer.getvalue()


def images(folder: Path) -> None:
    good = real_png()
    (folder / "empty.png").write_bytes(b"")
    (folder / "truncated.png").write_bytes(good[: len(good) // 2])
    (folder / "garbage.jpg").write_bytes(bytes((i * 7919) % 256 for i in range(4096)))
    (folder / "huge-header.png").write_bytes(png(100_000, 100_000))
    (folder / "zero-width.png").write_bytes(png(0, 10))
    (folder / "text-as.png").write_bytes(b"<html><script>alert(1)</script></html>")
    (folder / "bad-crc.png").write_bytes(good[:30] + bytes([good[30] ^ 0xFF]) + good[31:])


def meshes(folder: Path) -> None:
    (folder / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n" + TETRA_F)
    (folder / "inf.obj").write_text("v 1e999 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n" + TETRA_F)
    (folder / "no-faces.obj").write_text(TETRA_V)
    (folder / "bad-index.obj").write_text(TETRA_V + "f 1 2 99\nf 1 2 3\n")
    (folder / "one-triangle.obj").write_text(TETRA_V + "f 1 2 3\n")
    (folder / "flat.obj").write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nv 0 0 0\n" + TETRA_F)
    (folder / "empty.stl").write_bytes(b"")
    (folder / "garbage.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n" + b"\x00" * 64
    )
    (folder / "truncated.glb").write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00")
    (folder / "binary.obj").write_bytes(bytes(range(256)) * 8)
    (folder / "mtllib-device.obj").write_text("mtllib /dev/zero\n" + TETRA_V + TETRA_F)
    (folder / "mtllib-escape.obj").write_text("mtllib ../../../../etc/passwd\n" + TETRA_V + TETRA_F)
    (folder / "texture-escape.obj").write_text("mtllib escape.mtl\nusemtl m\n" + TETRA_V + TETRA_F)
    (folder / "escape.mtl").write_text("newmtl m\nmap_Kd ../../../../etc/hostname\n")
    gltf = {
        "asset": {"version": "2.0"},
        "buffers": [{"uri": "../../../../etc/passwd", "byteLength": 36}],
        "bufferViews": [{"buffer": 0, "byteLength": 36}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
    }
    (folder / "uri-escape.gltf").write_text(json.dumps(gltf))
    (folder / "folder.obj").mkdir(exist_ok=True)
    (folder / "folder.obj" / ".keep").write_text("a folder named like a mesh\n")


GENOMES = {
    "deep.txt": "sin(" * 5000 + "x" + ")" * 5000,
    "long.txt": "+(x, " * 41_000 + "y" + ")" * 41_000,  # 205k characters, over the limit
    "unicode.txt": "sin(ｘ) ∘ √(y)",
    "wrong-arity.txt": "max(x)",
    "too-many.txt": "sin(x, y)",
    "unbalanced.txt": "min(x, +(y, 1)",
    "unknown.txt": "exec(x)",
    "not-finite.txt": "+(x, 1e999)",
    "empty.txt": "",
    "nul.txt": "sin(x)\x00",
    "trailing.txt": "sin(x) y",
}


def shared_subtree_bomb(k: int = 5000) -> str:
    """Issue 14 item 3's genome: k distinct `+(x, c)` leaves, each used twice (the second half in
    reverse order), summed by a balanced tree of `+` (valid text; its evaluation is the risk)."""
    leaves = [f"+(x, {0.001 * (i + 1):.3f})" for i in range(k)]
    items = leaves + leaves[::-1]
    while len(items) > 1:
        pairs = len(items) // 2
        odd = [items[-1]] if len(items) % 2 else []
        items = [f"+({items[2 * i]}, {items[2 * i + 1]})" for i in range(pairs)] + odd
    return items[0]


def genomes(folder: Path) -> None:
    (folder / "shared-bomb.txt").write_text(shared_subtree_bomb())
    for name, text in GENOMES.items():
        (folder / name).write_text(text, encoding="utf-8")
    bad_files = {
        "not-json.json": "{format: genome}",
        "wrong-format.json": json.dumps({"format": "other/1", "chromosomes": {}}),
        "missing-chromosome.json": json.dumps(
            {"format": "assemblage-genome/1", "chromosomes": {"type": "x"}}
        ),
        "chromosome-number.json": json.dumps(
            {
                "format": "assemblage-genome/1",
                "chromosomes": dict.fromkeys(["type", "rotation", "size", "x", "y"], 7),
            }
        ),
        "array.json": "[1, 2, 3]",
    }
    for name, text in bad_files.items():
        (folder / name).write_text(text)


def session_doc() -> dict:
    """A small valid exported session (one generation of nine, the 64×64 PNG as input)."""
    from assemblage.evolution import Population

    data = real_png()
    pop = Population.random(9, seed=5)
    return {
        "format": "assemblage-session/1",
        "name": "corpus",
        "settings": {"n": 16, "seed": 5},
        "library": {"objects": [{"name": "cube", "primitive": "cube"}]},
        "input": {
            "filename": "photo.png",
            "suffix": ".png",
            "sha256": hashlib.sha256(data).hexdigest(),
            "data": base64.b64encode(data).decode(),
        },
        "current_generation": 1,
        "generations": [
            {
                "id": 1,
                "number": 0,
                "parent_id": None,
                "seed": 5,
                "choices": {},
                "individuals": [g.to_dict() for g in pop],
                "selection": {"parents": [], "keep": [], "locked": [], "replicate": None},
            }
        ],
    }


def sessions(folder: Path) -> None:
    def write(name: str, change) -> None:
        doc = session_doc()
        change(doc)
        (folder / name).write_text(json.dumps(doc))

    def html_input(doc):
        data = b"<html><script>alert(document.cookie)</script></html>"
        doc["input"].update(
            suffix=".html",
            data=base64.b64encode(data).decode(),
            sha256=hashlib.sha256(data).hexdigest(),
        )

    write("valid.json", lambda d: None)
    write("html-input.json", html_input)
    write("traversal-name.json", lambda d: d.update(name="../../etc/cron.d/x"))
    write(
        "traversal-mesh.json",
        lambda d: d["library"]["objects"].append({"mesh": "../../etc/passwd.obj"}),
    )
    write("library-empty-entry.json", lambda d: d["library"]["objects"].append({}))
    write("seed-huge.json", lambda d: d["generations"][0].update(seed=2**70))
    write("seed-negative.json", lambda d: d["generations"][0].update(seed=-1))
    write("settings-wrong-type.json", lambda d: d["settings"].update(n="sixteen"))
    write("settings-seed-huge.json", lambda d: d["settings"].update(seed=2**70))
    write("generations-not-list.json", lambda d: d.update(generations={"0": 1}))
    write(
        "individuals-huge.json",
        lambda d: d["generations"][0].update(individuals=d["generations"][0]["individuals"] * 12),
    )
    write("generations-huge.json", lambda d: d.update(generations=[{}] * 10_001))
    write(
        "selection-out-of-range.json",
        lambda d: d["generations"][0]["selection"].update(parents=[99]),
    )
    write("checksum-wrong.json", lambda d: d["input"].update(sha256="0" * 64))
    write("base64-bad.json", lambda d: d["input"].update(data="%%%"))
    write(
        "genome-bad.json",
        lambda d: d["generations"][0]["individuals"][0]["chromosomes"].update(x="max(x)"),
    )
    write("format-missing.json", lambda d: d.pop("format"))
    (folder / "not-json.json").write_text("{'format': 'assemblage-session/1'")
    (folder / "array.json").write_text("[]")


def main() -> None:
    for kind, make in (
        ("images", images),
        ("meshes", meshes),
        ("genomes", genomes),
        ("sessions", sessions),
    ):
        folder = HERE / kind
        folder.mkdir(exist_ok=True)
        make(folder)


if __name__ == "__main__":
    main()
