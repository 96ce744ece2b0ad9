"""Genomes: the five chromosomes, the file format, evaluation on a canvas."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assemblage import CHROMOSOMES, Genome, GenomeError
from assemblage.gp import parse
from tests.conftest import FIGURE_2


def test_file_round_trip(tmp_path):
    g = Genome.from_texts(FIGURE_2, {"seed": 7, "parents": ["abc"]})
    path = g.save(tmp_path / "g.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "assemblage-genome/1"
    assert list(doc["chromosomes"]) == list(CHROMOSOMES)
    assert doc["chromosomes"]["type"] == "max(1.79, +(image, x))"
    back = Genome.load(path)
    assert back == g and back.meta == {"seed": 7, "parents": ["abc"]} and back.id == g.id


def test_minimal_document_is_enough(tmp_path):
    p = tmp_path / "g.json"
    p.write_text(json.dumps({"format": "assemblage-genome/1", "chromosomes": FIGURE_2}))
    assert Genome.load(p)["type"] == parse(FIGURE_2["type"])


def test_id_depends_on_the_expressions_only():
    g = Genome.from_texts(FIGURE_2)
    assert g.with_meta(seed=1).id == g.id
    assert g.with_tree("x", parse("y")).id != g.id


@pytest.mark.parametrize(
    "content, words",
    [
        ("{not json", "not valid JSON"),
        (b"\xff\xfe\x00garbage", "not a text file"),
        ("[]", "expected a JSON object"),
        (json.dumps({"format": "other/2", "chromosomes": {}}), "unknown format 'other/2'"),
        (json.dumps({"format": "assemblage-genome/1"}), "'chromosomes' must be an object"),
        (
            json.dumps(
                {"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "colour": "x"}}
            ),
            "unknown chromosome 'colour'",
        ),
        (
            json.dumps(
                {
                    "format": "assemblage-genome/1",
                    "chromosomes": {k: v for k, v in FIGURE_2.items() if k != "size"},
                }
            ),
            "missing chromosome 'size'",
        ),
        (
            json.dumps(
                {"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "x": "foo(x)"}}
            ),
            "chromosome 'x': unknown name 'foo' at position 0",
        ),
        (
            json.dumps({"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "y": 3}}),
            "chromosome 'y' must be expression text",
        ),
    ],
)
def test_bad_files_give_one_clear_line(tmp_path, content, words):
    p = tmp_path / "bad.json"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(GenomeError) as info:
        Genome.load(p)
    message = str(info.value)
    assert words in message and str(p) in message and "\n" not in message


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(GenomeError, match="no such genome file"):
        Genome.load(tmp_path / "nope.json")
    with pytest.raises(GenomeError, match="is a folder"):
        Genome.load(tmp_path)


def test_evaluate_gives_five_clipped_float32_maps(astronaut):
    g = Genome.from_texts(FIGURE_2)
    maps = g.evaluate(astronaut, n=64)
    assert list(maps) == list(CHROMOSOMES)
    for name, m in maps.items():
        assert m.shape == (64, 64) and m.dtype == np.float32, name
        assert m.min() >= 0.0 and m.max() <= 1.0, name
    assert np.all(maps["type"] == 1.0)  # max(1.79, ...) clipped
    c = (np.arange(64) + 0.5) / 64
    x, y = np.meshgrid(c, c)
    expected_size = np.clip(np.minimum(y, x - np.sin(1.9)), 0, 1)  # 0 except at the right edge
    np.testing.assert_allclose(maps["size"], expected_size, atol=1e-6)
    np.testing.assert_allclose(maps["x"][0], c, rtol=1e-6)


def test_random_genomes_are_reproducible():
    assert Genome.random(3) == Genome.random(3)
    assert Genome.random(3) != Genome.random(4)


def test_a_named_pipe_is_refused_without_blocking(tmp_path):
    """Reading a FIFO would wait for a writer for ever: it is refused as not a regular file."""
    import os

    from assemblage.errors import GenomeError

    fifo = tmp_path / "g.json"
    os.mkfifo(fifo)
    with pytest.raises(GenomeError, match="not a regular file"):
        Genome.load(fifo)


def test_the_id_is_computed_once_and_follows_the_trees():
    import hashlib
    import json

    g = Genome.random(3)
    expected = hashlib.sha256(json.dumps(g.texts(), sort_keys=True).encode()).hexdigest()[:12]
    assert g.id == expected and g.id is g.id
    changed = g.with_tree("size", Genome.from_texts(dict(g.texts(), size="0.5")).trees["size"])
    assert changed.id != g.id
    assert changed.with_meta(operator="keep").id == changed.id
    assert Genome.from_dict(changed.to_dict()).id == changed.id
