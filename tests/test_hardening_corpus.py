"""The bad-input corpus (`tests/corpus/`, made by `make_corpus.py`) and property tests of the
parser, the loaders and the importer (issue 14).

Every case ends within a generous timeout in one of two ways: a one-line error of the project's
own kinds that names the problem, or (for side-file tricks) a mesh that loads without following
the file it names. Never a traceback, a hang, or a change to existing data. `CASES` is the
README's "Reliability" table.
"""

from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from assemblage.errors import AssemblageError

CORPUS = Path(__file__).resolve().parent / "corpus"
#: Seconds any one case may take (generous: a slow shared machine); more is a hang.
TIMEOUT = 60.0

#: corpus file -> what it must end in: a regex of the one-line error, or "loads" (side files
#: not followed). The README's reliability table lists these.
CASES = {
    "images/empty.png": r"empty\.png: not a readable image",
    "images/truncated.png": r"truncated\.png: cannot read image \(image file is truncated\)",
    "images/garbage.jpg": r"garbage\.jpg: not a readable image",
    "images/huge-header.png": r"10,000,000,000 pixels is larger than the limit of 120,000,000",
    "images/zero-width.png": r"zero-width\.png: not a readable image",
    "images/text-as.png": r"text-as\.png: not a readable image",
    "images/bad-crc.png": r"bad-crc\.png: (not a readable image|cannot read image)",
    "meshes/nan.obj": r"vertex 1 has a non-finite coordinate \(nan",
    "meshes/inf.obj": r"vertex 1 has a non-finite coordinate \(inf",
    "meshes/no-faces.obj": r"no-faces\.obj: the file has no triangles",
    "meshes/bad-index.obj": r"bad-index\.obj: (cannot read mesh|faces refer to vertices)",
    "meshes/one-triangle.obj": r"1 usable triangle; a mesh canvas needs at least 4",
    "meshes/flat.obj": r"0 usable triangles",
    "meshes/empty.stl": r"empty\.stl: the file is empty",
    "meshes/garbage.ply": r"garbage\.ply: cannot read mesh",
    "meshes/truncated.glb": r"truncated\.glb: cannot read mesh",
    "meshes/binary.obj": r"binary\.obj: (the file has no triangles|cannot read mesh)",
    "meshes/folder.obj": r"folder\.obj: is a folder",
    "meshes/mtllib-device.obj": "loads",
    "meshes/mtllib-escape.obj": "loads",
    "meshes/texture-escape.obj": "loads",
    "meshes/uri-escape.gltf": r"side file '\.\./\.\./\.\./\.\./etc/passwd' is missing or outside",
    "genomes/deep.txt": r"nests deeper than 200 levels",
    "genomes/long.txt": r"longer than 200000 characters",
    "genomes/shared-bomb.txt": "parses",
    "genomes/unicode.txt": r"unexpected 'ｘ'",
    "genomes/wrong-arity.txt": r"'max' takes 2 arguments, got 1",
    "genomes/too-many.txt": r"'sin' takes 1 argument, got more",
    "genomes/unbalanced.txt": r"expected '\)' to close 'min'",
    "genomes/unknown.txt": r"unknown name 'exec'",
    "genomes/not-finite.txt": r"constant '1e999' is not finite",
    "genomes/empty.txt": r"expected an expression but the text ended",
    "genomes/nul.txt": r"unexpected '\\x00' after the expression",
    "genomes/trailing.txt": r"unexpected 'y' after the expression",
    "genomes/not-json.json": r"not valid JSON",
    "genomes/wrong-format.json": r"unknown format 'other/1'",
    "genomes/missing-chromosome.json": r"missing chromosome 'rotation'",
    "genomes/chromosome-number.json": r"chromosome 'type' must be expression text",
    "genomes/array.json": r"expected a JSON object with 'format' and 'chromosomes'",
    "sessions/valid.json": "imports",
    "sessions/html-input.json": r"the embedded input has type '\.html', not an image or mesh",
    "sessions/traversal-name.json": r"session name",
    "sessions/traversal-mesh.json": r"library mesh '\.\./\.\./etc/passwd\.obj' is not embedded",
    "sessions/library-empty-entry.json": r"exactly one of 'primitive' or 'mesh'",
    "sessions/seed-huge.json": r"seed 1180591620717411303424 is not a whole number",
    "sessions/seed-negative.json": r"seed -1 is not a whole number",
    "sessions/settings-wrong-type.json": r"setting n has a value of the wrong type",
    "sessions/settings-seed-huge.json": r"seed must be a whole number in \[0, 2\*\*63\)",
    "sessions/generations-not-list.json": r"no list of generations",
    "sessions/individuals-huge.json": r"108 individuals, more than the limit of 64",
    "sessions/generations-huge.json": r"10,001 generations, more than the limit of 10,000",
    "sessions/selection-out-of-range.json": r"parents must be indices 0–8, got 99",
    "sessions/checksum-wrong.json": r"does not match its checksum",
    "sessions/base64-bad.json": r"not valid base64",
    "sessions/genome-bad.json": r"'max' takes 2 arguments, got 1",
    "sessions/format-missing.json": r"not an exported session",
    "sessions/not-json.json": r"not an exported session \(not JSON",
    "sessions/array.json": r"not an exported session",
}


def in_time(fn, timeout: float = TIMEOUT):
    """fn()'s result or exception, from a daemon thread; a failure when it runs past `timeout`."""
    out: list = []

    def run():
        try:
            out.append(fn())
        except BaseException as e:  # noqa: BLE001 — judged by the caller
            out.append(e)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert out, f"no answer within {timeout:g} s (a hang)"
    return out[0]


def one_line_error(result, pattern: str | None = None) -> str:
    """The message of a project error of one line (matching `pattern`), else a failure."""
    assert isinstance(result, AssemblageError), f"not a project error: {result!r}"
    message = str(result)
    assert message and "\n" not in message and "Traceback" not in message, message
    if pattern is not None:
        import re

        assert re.search(pattern, message), f"{message!r} does not match {pattern!r}"
    return message


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_every_corpus_file_has_a_case():
    files = {
        str(p.relative_to(CORPUS))
        for p in CORPUS.glob("*/*")
        if p.suffix != ".mtl" and p.name != "make_corpus.py"
    }
    assert files == set(CASES)


@pytest.fixture(scope="module", autouse=True)
def corpus_unchanged():
    """Opening the corpus changes none of its files."""
    before = digest(CORPUS)
    yield
    assert digest(CORPUS) == before


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("case", [c for c in CASES if c.startswith(("images/", "meshes/"))])
def test_corpus_inputs(case, cache):
    from assemblage.canvas import open_canvas

    result = in_time(lambda: open_canvas(CORPUS / case))
    if CASES[case] == "loads":
        assert not isinstance(result, BaseException), result
        assert len(result.faces) == 4  # the side file was not followed, nothing was read
    else:
        one_line_error(result, CASES[case])


@pytest.mark.parametrize("case", [c for c in CASES if c.startswith("genomes/")])
def test_corpus_genomes(case):
    from assemblage.genome import Genome
    from assemblage.gp import parse

    path = CORPUS / case
    if path.suffix == ".txt":
        result = in_time(lambda: parse(path.read_text(encoding="utf-8")))
    else:
        result = in_time(lambda: Genome.load(path))
    if CASES[case] == "parses":
        assert not isinstance(result, BaseException), result
    else:
        one_line_error(result, CASES[case])


@pytest.fixture
def store_with_a_session(tmp_path):
    """A store holding one session already, and a function that says whether it is unchanged."""
    from assemblage.store import Store
    from assemblage.studio.session import StudioSession, StudioSettings

    store = Store(tmp_path / "store")
    StudioSession.open(store, "mine", settings=StudioSettings(n=16, seed=2))
    before = (json.dumps(store.export_session("mine"), sort_keys=True), digest(store.files))
    yield store, lambda: (json.dumps(store.export_session("mine"), sort_keys=True), before[1])
    store.close()


@pytest.mark.parametrize("case", [c for c in CASES if c.startswith("sessions/")])
def test_corpus_sessions_through_the_command_line(case, store_with_a_session):
    from typer.testing import CliRunner

    from assemblage.cli import app

    store, unchanged = store_with_a_session
    mine, files = unchanged()
    before = digest(store.files)
    args = ["sessions", "import", str(CORPUS / case), "--data", str(store.folder)]
    r = in_time(lambda: CliRunner().invoke(app, args))
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    names = [s["name"] for s in store.sessions()]
    if CASES[case] == "imports":
        assert r.exit_code == 0, r.output
        assert sorted(names) == ["corpus", "mine"]
    else:
        assert r.exit_code == 1, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in r.output, r.output
        import re

        assert re.search(CASES[case], lines[0]), (lines[0], CASES[case])
        assert names == ["mine"]
        assert digest(store.files) == before  # nothing written, nothing replaced
    assert unchanged()[0] == mine  # the session that was there is as it was


# -- property tests ------------------------------------------------------------------------------
TOKENS = [
    "(",
    ")",
    ",",
    " ",
    "x",
    "y",
    "image",
    "sin",
    "max",
    "+",
    "-",
    "%",
    "avg",
    "pow",
    "1.5",
    "-2",
    "1e999",
    "nan",
    "getElliptical",
    "ｘ",
    "√",
    "\x00",
    "((",
    "))",
]


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(st.text(max_size=300), st.lists(st.sampled_from(TOKENS), max_size=120).map("".join))
)
def test_the_parser_answers_any_text_with_a_tree_or_one_line(text):
    from assemblage.gp import format_tree, parse

    result = in_time(lambda: parse(text), 10)
    if isinstance(result, BaseException):
        one_line_error(result)
    else:
        assert parse(format_tree(result)) == result


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=st.binary(max_size=2048), suffix=st.sampled_from([".png", ".jpg", ".gif", ".tif", ".bmp"])
)
def test_the_image_loader_answers_any_bytes(tmp_path, data, suffix):
    from assemblage import ImageCanvas

    path = tmp_path / f"input{suffix}"
    path.write_bytes(data)
    result = in_time(lambda: ImageCanvas.open(path), 20)
    if isinstance(result, BaseException):
        one_line_error(result)


OBJ_LINES = st.one_of(
    st.tuples(
        st.floats(allow_nan=True, allow_infinity=True), st.floats(-2, 2), st.floats(-2, 2)
    ).map(lambda v: "v {} {} {}".format(*v)),
    st.tuples(st.integers(-5, 12), st.integers(-5, 12), st.integers(-5, 12)).map(
        lambda f: "f {} {} {}".format(*f)
    ),
    st.sampled_from(
        [
            "vt 0 0",
            "vn 0 0 1",
            "mtllib /dev/zero",
            "mtllib ../x.mtl",
            "usemtl a",
            "o x",
            "f 1/1 2/2 3/3",
            "f 1//1 2//2",
            "#",
            "",
            "v 1",
            "f",
        ]
    ),
    st.text(max_size=20),
)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(lines=st.lists(OBJ_LINES, max_size=40))
def test_the_mesh_loader_answers_any_obj(tmp_path, lines):
    from assemblage.canvas.meshio import read_mesh

    path = tmp_path / "input.obj"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogatepass")
    result = in_time(lambda: read_mesh(path), 20)
    if isinstance(result, BaseException):
        one_line_error(result)


JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**80), 2**80)
    | st.floats(allow_nan=False)
    | st.text(max_size=12),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=10,
)


def _paths(doc, prefix=()):
    """Every (path of keys/indices) inside an exported session document."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k != "data":
                yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:3]):
            yield from _paths(v, (*prefix, i))


def _valid_doc() -> dict:
    return json.loads((CORPUS / "sessions" / "valid.json").read_text())


PATHS = [p for p in _paths(_valid_doc()) if p]


@settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(where=st.sampled_from(PATHS), value=JSON_VALUES)
def test_the_importer_answers_any_damaged_session(store_with_a_session, where, value):
    from assemblage.studio.session import import_session

    store, unchanged = store_with_a_session
    mine, _ = unchanged()
    doc = _valid_doc()
    target = doc
    for key in where[:-1]:
        target = target[key]
    target[where[-1]] = value
    names_before = {s["name"] for s in store.sessions()}
    result = in_time(lambda: import_session(store, doc, name="damaged"), 30)
    if isinstance(result, BaseException):
        one_line_error(result)
        assert {s["name"] for s in store.sessions()} == names_before
    else:
        store.delete_session("damaged")
    assert unchanged()[0] == mine
