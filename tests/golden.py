"""Golden-image comparison: tolerance, a difference image on failure, a switch to regenerate.

A missing reference image fails the test. Regenerating the references is an explicit command,
`make golden` (it sets ASSEMBLAGE_REGENERATE_GOLDEN=1 and runs the tests that compare images); look
at the new images before committing them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

GOLDEN = Path(__file__).parent / "golden"
FAILED = Path(
    os.environ.get(
        "ASSEMBLAGE_GOLDEN_FAILURES", Path(__file__).parent.parent / "out" / "golden-failures"
    )
)


def check_golden(
    name: str,
    image: np.ndarray,
    *,
    mean_tolerance: float = 2.0,
    pixel_tolerance: int = 48,
    max_fraction: float = 0.01,
    folder: Path = GOLDEN,
) -> None:
    """Compare an (H, W, 3) uint8 image with `golden/<name>.png`.

    Passes when the mean absolute difference is at most `mean_tolerance` (0–255 levels) and at
    most `max_fraction` of the pixels differ by more than `pixel_tolerance`. On failure the
    actual image and an amplified difference image are written to FAILED for inspection.
    """
    reference = folder / f"{name}.png"
    if os.environ.get("ASSEMBLAGE_REGENERATE_GOLDEN") == "1":
        reference.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(reference)
        return
    if not reference.exists():
        raise AssertionError(f"golden image {reference} is missing (make it with `make golden`)")
    expected = np.asarray(Image.open(reference).convert("RGB"))
    assert expected.shape == image.shape, (
        f"{name}: size {image.shape} differs from the golden {expected.shape}"
    )
    diff = np.abs(image.astype(np.int16) - expected.astype(np.int16))
    mean = float(diff.mean())
    fraction = float((diff.max(axis=2) > pixel_tolerance).mean())
    if mean > mean_tolerance or fraction > max_fraction:
        FAILED.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(FAILED / f"{name}.actual.png")
        Image.fromarray(np.clip(diff * 4, 0, 255).astype(np.uint8)).save(
            FAILED / f"{name}.diff.png"
        )
        raise AssertionError(
            f"{name}: differs from the golden image (mean |diff| {mean:.2f} > {mean_tolerance} or "
            f"{fraction:.2%} pixels > {pixel_tolerance} levels); see {FAILED}"
        )
