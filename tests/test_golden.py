"""The golden-image helper: a missing or different reference fails; regenerating is explicit."""

import numpy as np
import pytest
from PIL import Image

from tests.golden import check_golden


def test_missing_reference_fails(tmp_path, monkeypatch):
    monkeypatch.delenv("ASSEMBLAGE_REGENERATE_GOLDEN", raising=False)
    with pytest.raises(AssertionError, match="missing"):
        check_golden("absent", np.zeros((4, 4, 3), np.uint8), folder=tmp_path)
    assert not (tmp_path / "absent.png").exists()


def test_regenerating_writes_and_then_matches(tmp_path, monkeypatch):
    image = np.random.default_rng(1).integers(0, 255, (8, 8, 3), dtype=np.uint8)
    monkeypatch.setenv("ASSEMBLAGE_REGENERATE_GOLDEN", "1")
    check_golden("noise", image, folder=tmp_path)
    assert np.array_equal(np.asarray(Image.open(tmp_path / "noise.png")), image)
    monkeypatch.delenv("ASSEMBLAGE_REGENERATE_GOLDEN")
    check_golden("noise", image, folder=tmp_path)


def test_a_different_image_fails_and_writes_the_difference(tmp_path, monkeypatch):
    monkeypatch.setattr("tests.golden.FAILED", tmp_path / "failed")
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "black.png")
    with pytest.raises(AssertionError, match="differs"):
        check_golden("black", np.full((8, 8, 3), 200, np.uint8), folder=tmp_path)
    assert (tmp_path / "failed" / "black.diff.png").exists()
