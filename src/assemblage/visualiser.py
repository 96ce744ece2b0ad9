"""The function visualiser (paper Fig. 2): each chromosome as a greyscale image over [0, 1]²."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from assemblage.genome import CHROMOSOMES, Genome, evaluate_genomes

LABELS = {
    "type": "type",
    "rotation": "rotation",
    "size": "size",
    "x": "x-position",
    "y": "y-position",
}


def to_grey(values: np.ndarray) -> Image.Image:
    """(n, n) values in [0, 1] -> greyscale image, value·255 (row 0 at the top)."""
    a = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float32)), 0.0, 1.0)
    return Image.fromarray(np.round(a * 255.0).astype(np.uint8), mode="L")


def chromosome_images(
    genome: Genome, canvas, n: int = 256, *, avg_window: int = 5
) -> dict[str, Image.Image]:
    """Chromosome name -> (n×n) greyscale image of its values."""
    maps = evaluate_genomes([genome], canvas, n, avg_window=avg_window)[0]
    return {c: to_grey(maps[c]) for c in CHROMOSOMES}


def _font(size: int) -> ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def sheet(
    genome: Genome,
    canvas,
    n: int = 256,
    *,
    panel: int = 200,
    title: str | None = None,
    images: dict[str, Image.Image] | None = None,
    avg_window: int = 5,
) -> Image.Image:
    """A labelled sheet: the five chromosome images side by side, each with its expression text."""
    images = images or chromosome_images(genome, canvas, n, avg_window=avg_window)
    pad, label_h = 12, 22
    small = _font(13)
    big = _font(16)
    chars = max(12, int(panel / 7.2))
    texts = genome.texts()
    wrapped = {
        c: textwrap.wrap(texts[c], chars, break_on_hyphens=False)[:14] or [""] for c in CHROMOSOMES
    }
    for c, lines in wrapped.items():
        if len(textwrap.wrap(texts[c], chars, break_on_hyphens=False)) > 14:
            lines[-1] = lines[-1][: max(0, chars - 1)] + "…"
    text_h = 16 * max(len(v) for v in wrapped.values())
    title_h = 26 if title else 0
    width = pad + len(CHROMOSOMES) * (panel + pad)
    height = pad + title_h + label_h + panel + 6 + text_h + pad
    out = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(out)
    if title:
        draw.text((pad, pad), title, fill=(0, 0, 0), font=big)
    for k, c in enumerate(CHROMOSOMES):
        x0 = pad + k * (panel + pad)
        y0 = pad + title_h
        draw.text((x0, y0), LABELS[c], fill=(0, 0, 0), font=big)
        tile = images[c].resize(
            (panel, panel),
            Image.Resampling.NEAREST if images[c].width < panel else Image.Resampling.BOX,
        )
        out.paste(tile.convert("RGB"), (x0, y0 + label_h))
        draw.rectangle(
            [x0 - 1, y0 + label_h - 1, x0 + panel, y0 + label_h + panel], outline=(120, 120, 120)
        )
        for j, line in enumerate(wrapped[c]):
            draw.text((x0, y0 + label_h + panel + 6 + 16 * j), line, fill=(40, 40, 40), font=small)
    return out


def write_visualisation(
    genome: Genome,
    canvas,
    out_dir: str | os.PathLike,
    n: int = 256,
    *,
    title: str | None = None,
    avg_window: int = 5,
) -> list[Path]:
    """Write `type.png rotation.png size.png x.png y.png` and `sheet.png` into `out_dir`."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    images = chromosome_images(genome, canvas, n, avg_window=avg_window)
    paths = []
    for c, im in images.items():
        paths.append(out_dir / f"{c}.png")
        im.save(paths[-1])
    paths.append(out_dir / "sheet.png")
    sheet(genome, canvas, n, title=title or f"genome {genome.id}", images=images).save(paths[-1])
    return paths
