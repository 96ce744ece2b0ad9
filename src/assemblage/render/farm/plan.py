"""The slice plan and the merge: rows cut into slices on POV-Ray's blocks, slice rows put back.

Pure functions and plain data, no I/O: `plan_slices` cuts an image's rows into slices starting on
32-row blocks (so merged slices are bit-identical to one render), `slice_jobs` pairs them with the
scenes of a render, and `Merge` assembles the rows that come back into whole images.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from assemblage.render.povray import RenderError

#: POV-Ray's render block (rows and columns); slice starts on its multiples merge bit-exactly.
BLOCK = 32
#: Slices per worker when the count is not given: enough that uneven rows balance, few enough
#: that re-parsing the scene for every slice stays cheap (see the README's scaling model).
PER_WORKER = 2


@dataclass(frozen=True)
class Slice:
    """Rows `start:stop` (0-based, half-open) of an image; slice `index` of its plan."""

    index: int
    start: int
    stop: int

    @property
    def rows(self) -> tuple[int, int]:
        """POV-Ray's +SR/+ER (1-based, inclusive)."""
        return self.start + 1, self.stop

    def __len__(self) -> int:
        return self.stop - self.start


def slice_count(
    height: int, workers: int = 1, *, per_worker: int = PER_WORKER, block: int = BLOCK
) -> int:
    """Slices of an image of `height` rows for `workers` parallel workers: one for a single
    worker, else `per_worker` per worker, never more than there are `block`-row blocks."""
    blocks = -(-int(height) // block)
    wanted = 1 if workers <= 1 else int(workers) * per_worker
    return max(1, min(wanted, blocks))


def plan_slices(
    height: int,
    workers: int = 1,
    *,
    slices: int | None = None,
    per_worker: int = PER_WORKER,
    block: int = BLOCK,
) -> list[Slice]:
    """Cut `height` rows into contiguous slices whose starts are multiples of `block`.

    Parameters
    ----------
    workers : parallel workers the slices are for (see `slice_count`).
    slices : the count asked for instead (an override; capped at the number of blocks).

    Returns the slices top to bottom; together they cover every row exactly once, and their
    sizes differ by at most one block.
    """
    if height < 1:
        raise RenderError(f"image height {height} must be at least 1 row")
    if block < 1:
        raise RenderError(f"render block size {block} must be at least 1")
    blocks = -(-int(height) // block)
    if slices is not None:
        if int(slices) < 1:
            raise RenderError(f"slices must be at least 1, not {slices}")
        k = min(int(slices), blocks)
    else:
        k = slice_count(height, workers, per_worker=per_worker, block=block)
    edges = [min(height, (i * blocks // k) * block) for i in range(k)] + [height]
    return [Slice(i, edges[i], edges[i + 1]) for i in range(k)]


def render_block(settings: dict[str, str]) -> int:
    """The block size slices must start on for INI `settings` (`Render_Block_Size`, else 32).

    Refuses settings a sliced render cannot merge (more than 8 bits per colour).
    """
    lower = {k.lower(): v for k, v in settings.items()}
    bits = lower.get("bits_per_color")
    if bits is not None and str(bits) != "8":
        raise RenderError(
            f"sliced renders are 8 bits per colour (the INI asks for {bits}); render with slices=1"
        )
    try:
        return int(lower.get("render_block_size", BLOCK))
    except ValueError:
        raise RenderError("INI Render_Block_Size must be a whole number") from None


# -- jobs and their results -------------------------------------------------------------------
@dataclass(frozen=True)
class SliceJob:
    """One task: render `slice` of image number `scene` of the current render.

    file : the scene file it renders, by index into the render's files: the image's own slice
        scene (`farm.cull`), or None for the image's whole scene (file number `scene`).
    switches : further POV-Ray switches (`povray.bounding_switches`).
    """

    scene: int
    slice: Slice
    size: tuple[int, int]
    quality: str
    ini: tuple[tuple[str, str], ...] = ()
    timeout: float | None = None
    threads: int | None = 1
    file: int | None = None
    switches: tuple[str, ...] = ()

    @property
    def source(self) -> int:
        """Index of the scene file this job renders."""
        return self.scene if self.file is None else self.file


def slice_jobs(
    scenes: int,
    plan: Sequence[Slice],
    size: tuple[int, int],
    quality: str,
    ini: tuple[tuple[str, str], ...] = (),
    timeout: float | None = None,
    threads: int | None = 1,
) -> list[SliceJob]:
    """Every slice of `plan` for each of `scenes` scenes, slice-major: every image's first slice
    comes first, so a studio watching the whole population sees all of them start."""
    return [
        SliceJob(i, s, (int(size[0]), int(size[1])), quality, tuple(ini), timeout, threads)
        for s in plan
        for i in range(scenes)
    ]


@dataclass
class SliceResult:
    """What a task sends back: only the rows of its slice.

    pixels : (len(slice), width, channels) uint8
    info : PNG metadata POV-Ray wrote (gamma, sRGB intent, software), kept on the merged file.
    seconds : wall time of the task; cpu : CPU seconds of its POV-Ray process (exact when the
        worker runs one task at a time, as the farm's own workers do).
    """

    job: SliceJob
    pixels: np.ndarray
    info: dict = field(default_factory=dict)
    seconds: float = 0.0
    cpu: float = 0.0
    worker: str = ""


@dataclass(frozen=True)
class LostSlice:
    """A job whose result was lost with the worker(s) that held it; the farm runs it again."""

    job: SliceJob
    reason: str = "lost with its worker"


# -- the merge --------------------------------------------------------------------------------
class Merge:
    """Slice rows assembled into `count` images of `height` rows as results arrive.

    Each image is allocated when its first slice arrives (its width and channels come from the
    rows); `add` pastes a result's rows in place and says whether its image is now complete.
    """

    def __init__(self, count: int, height: int, slices: int):
        self.height = int(height)
        self.images: list[np.ndarray | None] = [None] * count
        self.infos: list[dict] = [{} for _ in range(count)]
        self._left = [int(slices)] * count
        self._seen: list[set[int]] = [set() for _ in range(count)]

    def add(self, result: SliceResult) -> bool:
        """Paste `result`'s rows into its image; True when that image has all its slices.

        A slice that arrives twice (a rerun whose first result also came back) is pasted again
        but counted once: its rows are the same.
        """
        i, s = result.job.scene, result.job.slice
        rows = np.asarray(result.pixels)
        if rows.dtype != np.uint8 or rows.shape[0] != len(s):
            raise RenderError(
                f"slice {s.index} of image {i} came back as {rows.shape} {rows.dtype}, "
                f"expected {len(s)} rows of uint8"
            )
        image = self.images[i]
        if image is None:
            image = self.images[i] = np.zeros((self.height,) + rows.shape[1:], np.uint8)
        image[s.start : s.stop] = rows
        self.infos[i] = self.infos[i] or dict(result.info)
        if s.index not in self._seen[i]:
            self._seen[i].add(s.index)
            self._left[i] -= 1
        return self._left[i] == 0

    def done(self, index: int) -> bool:
        """Whether image `index` has all its slices."""
        return self._left[index] == 0

    def preset(self, index: int, image: np.ndarray, slices: Sequence[Slice]) -> bool:
        """Start image `index` from `image` (height, width, channels) uint8 with `slices`
        already in it (a render resumed); True when that leaves nothing to render."""
        image = np.array(image, np.uint8)  # a copy: the merge pastes into it
        if image.ndim != 3 or image.shape[0] != self.height:
            raise RenderError(
                f"an image to resume must be (height {self.height}, width, channels), "
                f"not {image.shape}"
            )
        self.images[index] = image
        for s in slices:
            if s.index not in self._seen[index]:
                self._seen[index].add(s.index)
                self._left[index] -= 1
        return self._left[index] == 0


def merge_slices(results: Sequence[SliceResult], height: int) -> np.ndarray:
    """One image (height, width, channels) uint8 from the results of its slices (one scene)."""
    if not results:
        raise RenderError("no slices to merge")
    merge = Merge(1, height, len(results))
    for r in results:
        merge.add(SliceResult(SliceJob(0, r.job.slice, r.job.size, r.job.quality), r.pixels))
    return merge.images[0]
