"""Contact sheets: a population's previews in a labelled grid (paper Fig. 10)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from assemblage.visualiser import _font


def contact_sheet(
    images: Sequence[np.ndarray | Image.Image],
    labels: Sequence[str],
    *,
    columns: int = 3,
    title: str | None = None,
    pad: int = 10,
    background=(255, 255, 255),
) -> Image.Image:
    """Images in a grid of `columns`, each with its label underneath.

    images : (H, W, 3) uint8 arrays or PIL images; tiles take the size of the largest.
    labels : one line of text per image.
    """
    if len(images) != len(labels):
        raise ValueError(f"{len(images)} images but {len(labels)} labels")
    tiles = [
        im if isinstance(im, Image.Image) else Image.fromarray(np.asarray(im, np.uint8))
        for im in images
    ]
    tiles = [t.convert("RGB") for t in tiles]
    tw = max((t.width for t in tiles), default=1)
    th = max((t.height for t in tiles), default=1)
    columns = max(1, min(int(columns), len(tiles) or 1))
    rows = max(1, -(-len(tiles) // columns))
    font, big = _font(14), _font(16)
    label_h, title_h = 22, (28 if title else 0)
    width = pad + columns * (tw + pad)
    height = pad + title_h + rows * (th + label_h + pad)
    out = Image.new("RGB", (width, height), tuple(background))
    draw = ImageDraw.Draw(out)
    if title:
        draw.text((pad, pad), title, fill=(0, 0, 0), font=big)
    for i, (tile, label) in enumerate(zip(tiles, labels, strict=True)):
        r, c = divmod(i, columns)
        x0 = pad + c * (tw + pad)
        y0 = pad + title_h + r * (th + label_h + pad)
        out.paste(tile, (x0 + (tw - tile.width) // 2, y0 + (th - tile.height) // 2))
        draw.rectangle([x0 - 1, y0 - 1, x0 + tw, y0 + th], outline=(150, 150, 150))
        draw.text((x0, y0 + th + 4), str(label), fill=(30, 30, 30), font=font)
    return out


def population_sheet(
    population,
    canvas,
    library=None,
    n: int = 256,
    *,
    size: tuple[int, int] = (320, 240),
    title: str | None = None,
    avg_window: int = 5,
    size_max: float | None = None,
    **preview,
) -> Image.Image:
    """The previews of a population's individuals on `canvas`, 3 per row, each labelled with its
    index, object count and coverage (paper Fig. 10).

    population : a `Population` or a sequence of genomes. `preview` options go to `render_preview`.
    """
    from assemblage.assemble import SIZE_MAX_CELLS, assemble
    from assemblage.genome import evaluate_genomes
    from assemblage.library import ObjectLibrary
    from assemblage.render.preview import render_preview

    genomes = list(population)
    library = library if library is not None else ObjectLibrary.default()
    size_max = SIZE_MAX_CELLS if size_max is None else size_max
    maps = evaluate_genomes(genomes, canvas, n, avg_window=avg_window) if genomes else []
    images, labels = [], []
    for i, (g, m) in enumerate(zip(genomes, maps, strict=True)):
        a = assemble(g, canvas, library, n, size_max=size_max, maps=m)
        images.append(render_preview(a, size, **preview))
        labels.append(f"#{i} · {a.count:,} objects · coverage {a.coverage:.1%}")
    if title is None and hasattr(population, "generation"):
        title = f"generation {population.generation}"
    return contact_sheet(images, labels, columns=3, title=title)
