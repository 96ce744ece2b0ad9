"""The studio's logic, without any UI: one breeding session backed by the store.

Every method that changes something commits it to the store before returning, so the UI can
show the result knowing it is on disk. Heavy work (assembling, previews, final renders) is
done by methods that are safe to call from a worker thread.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import heapq
import io
import itertools
import json
import math
import secrets
import struct
import tempfile
import threading
import zlib
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image

from assemblage import jit
from assemblage.assemble import Assemblage, assemble
from assemblage.breeder import FEATURES, Breeder, Node
from assemblage.breeder import FORMAT as BREEDER_FORMAT
from assemblage.canvas import open_canvas
from assemblage.canvas.image import SUFFIXES as IMAGE_SUFFIXES
from assemblage.canvas.meshio import SUFFIXES as MESH_SUFFIXES
from assemblage.canvas.placement import PLACEMENTS, UPS
from assemblage.errors import AssemblageError, InputError, PreparationCancelled
from assemblage.evolution import BreedingSettings, Population, Selection
from assemblage.fileio import write_atomic
from assemblage.genome import CHROMOSOMES, Genome, check_chromosome
from assemblage.library import LibraryError, LibraryObject, ObjectLibrary, load_mesh
from assemblage.store import GenerationInfo, Store, StoreError
from assemblage.studio.trace import span

if TYPE_CHECKING:
    from assemblage.render.farm import BackendSpec

#: Largest upload accepted, in bytes.
MAX_UPLOAD = 64 * 1024 * 1024
#: Backgrounds of previews and renders: name -> sRGB in [0, 1] ("source": the input, dimmed,
#: behind the objects of an image; black behind a mesh's objects).
BACKGROUNDS = {
    "black": (0.0, 0.0, 0.0),
    "white": (1.0, 1.0, 1.0),
    "grey": (0.5, 0.5, 0.5),
    "source": (0.0, 0.0, 0.0),
}
#: Size of the lightbox's large view, (width, height) pixels.
LARGE_VIEW = (1280, 960)
#: Seconds a large view's draft (drawn without antialiasing, shown first) is kept on disk.
DRAFT_KEPT = 30.0
#: JPEG quality of a large view's draft (it is replaced on the page by the lossless PNG).
DRAFT_QUALITY = 90
#: Slices of a studio render when the person leaves it automatic: enough for progress to move.
AUTO_SLICES = 8
#: Largest pool of candidates a person may ask the Breeder for.
MAX_POOL = 512
#: Generations of picks after which "suggest" ranks the pool by the learnt taste.
SUGGEST_AFTER = 2
#: Worker threads that make a session's previews: one assembles while another's image is drawn
#: (the drawing itself is served one at a time by the preview renderer's OpenGL thread); few
#: enough that the page's own thread stays responsive while nine previews are made.
PREVIEW_WORKERS = 2
#: Assemblages a session keeps in memory (the newest): at most this many, of at most this many
#: objects in all (~66 bytes each: 64 assemblages of a million objects were 4 GB).
CACHED_ASSEMBLAGES, CACHED_OBJECTS = 64, 12_000_000
#: Longest a preview-pool job waits for the person's large views to finish before it goes on.
FOREGROUND_WAIT = 10.0
#: Priorities of the preview pool's work (lower first; in the order submitted within one):
#: previews' images, then their stats (coverage), then the history's thumbnails.
IMAGE, STATS, THUMBNAIL = 0, 1, 2


class _ViewPool:
    """Worker threads that take the most urgent job first (`submit(priority, fn, *args)` ->
    Future); daemon threads, so a studio stopping does not wait for queued previews.

    A job never starts beside a more urgent one: while the last of nine images is being made,
    the other worker waits instead of measuring stats or composing a thumbnail, which left the
    last image (assembling and drawing a million objects is CPU work) and the browser showing
    the nine one core between them on this 2-core machine. A job can wait for a more urgent
    one, never the other way round, and deferred jobs (stats, thumbnails) run one of a
    priority at a time: none of them waits for one of its own priority (no deadlock)."""

    def __init__(self, workers: int, name: str):
        self._queue: list = []
        self._running: list[int] = []  # priorities of the jobs being run
        self._ready = threading.Condition()
        self._order = itertools.count()
        for k in range(workers):
            threading.Thread(target=self._work, name=f"{name}_{k}", daemon=True).start()

    def submit(self, priority: int, fn: Callable, *args) -> Future:
        future: Future = Future()
        with self._ready:
            heapq.heappush(self._queue, (priority, next(self._order), future, fn, args))
            self._ready.notify()
        return future

    def _startable(self) -> bool:
        if not self._queue:
            return False
        head = self._queue[0][0]
        if head > min(self._running, default=math.inf):
            return False
        # deferred work (stats, thumbnails) one job of a kind at a time: the other core stays
        # with the page and the browser (an undo right after the nine waited for two stats)
        return head == IMAGE or head not in self._running

    def _work(self) -> None:
        while True:
            with self._ready:
                self._ready.wait_for(self._startable)
                priority, _, future, fn, args = heapq.heappop(self._queue)
                self._running.append(priority)
            try:
                if future.set_running_or_notify_cancel():
                    try:
                        future.set_result(fn(*args))
                    except BaseException as e:  # noqa: BLE001 (the Future holds it)
                        future.set_exception(e)
            finally:
                with self._ready:
                    self._running.remove(priority)
                    self._ready.notify_all()


class ViewJob:
    """A view (preview or large view) being made: `draft` resolves to the path of a first image
    of it as soon as one is written (a large view is drawn without antialiasing first, in about
    half the time; other views' draft is their image), `image` to its PNG's path as soon as the
    file is written, `done` to (path, stats) once its stats (count, coverage) are measured; all
    raise the error that stopped it."""

    def __init__(self):
        self.draft: Future = Future()
        self.image: Future = Future()
        self.done: Future = Future()

    @classmethod
    def finished(cls, png: Path, stats: dict) -> ViewJob:
        job = cls()
        job.draft.set_result(png)
        job.image.set_result(png)
        job.done.set_result((png, stats))
        return job

    def fail(self, error: BaseException) -> None:
        for future in (self.draft, self.image, self.done):
            if not future.done():
                future.set_exception(error)


@dataclass(frozen=True)
class StudioSettings:
    """What a person can set for a session (paper: population 9, crossover 0.25, mutation 0.01).

    paper : breed with the paper's exact scheme (`BreedingSettings.paper()` with this
        crossover and mutation), no screening, pool, strength or learning.
    strength : gentle (0) ↔ wild (1) variation of the Breeder (it sets crossover, mutation and
        the size of mutated subtrees; `crossover` and `mutation` apply in paper mode).
    pool : viable offspring the shown ones are chosen from, for diversity (0: the first ones).
    suggest : rank the pool by the taste learnt from the person's picks (it starts once there
        are `SUGGEST_AFTER` generations of picks), keeping two exploration slots.
    min_coverage : least share of the canvas (or surface) a candidate must cover to pass
        screening.
    """

    population: int = 9
    n: int = 128
    size_max: float = 2.0
    crossover: float = 0.25
    mutation: float = 0.01
    avg_window: int = 5
    seed: int | None = None
    preview: tuple[int, int] = (320, 240)
    background: str = "black"
    #: where a mesh input's grid points land, its up axis, and whether previews draw the model
    placement: str = "auto"
    up: str = "auto"
    show_model: bool = True
    paper: bool = False
    strength: float = 0.5
    pool: int = 36
    suggest: bool = True
    min_coverage: float = 0.05

    def __post_init__(self):
        checks = [
            (1 <= self.population <= 64, "population size must be 1–64"),
            (4 <= self.n <= 1024, "grid n must be 4–1024"),
            (0 < self.size_max <= 64, "size max must be in (0, 64] grid cells"),
            (0 <= self.crossover <= 1, "crossover probability must be in [0, 1]"),
            (0 <= self.mutation <= 1, "mutation probability must be in [0, 1]"),
            (1 <= self.avg_window <= 255, "avg window must be 1–255 cells"),
            (
                self.seed is None or 0 <= self.seed < 2**63,
                "seed must be a whole number in [0, 2**63)",
            ),
            (
                self.background in BACKGROUNDS,
                f"background must be one of {', '.join(BACKGROUNDS)}",
            ),
            (self.placement in PLACEMENTS, f"placement must be one of {', '.join(PLACEMENTS)}"),
            (self.up in UPS, f"up axis must be one of {', '.join(UPS)}"),
            (0 <= self.strength <= 1, "strength must be in [0, 1] (gentle to wild)"),
            (0 <= self.pool <= MAX_POOL, f"pool size must be 0–{MAX_POOL}"),
            (0 <= self.min_coverage <= 1, "least coverage must be in [0, 1]"),
        ]
        for ok, message in checks:
            if not ok:
                raise AssemblageError(message)
        object.__setattr__(self, "preview", tuple(int(v) for v in self.preview))

    def breeding(self) -> BreedingSettings:
        """The Breeder's settings: the paper's exact scheme in paper mode, else screening, the
        pool, the strength and (with `suggest`) the learnt taste."""
        if self.paper:
            return replace(
                BreedingSettings.paper(), crossover=self.crossover, mutation=self.mutation
            )
        return BreedingSettings(
            crossover=self.crossover,
            mutation=self.mutation,
            strength=self.strength,
            pool=self.pool,
            candidates=max(144, 4 * self.pool),
            learning=self.suggest,
            learn_after=SUGGEST_AFTER,
            min_coverage=self.min_coverage,
        )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StudioSettings:
        """Settings from stored JSON, each value converted to its type (AssemblageError if not);
        an old session's settings lack the Breeder's fields and get their defaults."""
        if not isinstance(d, dict):
            raise AssemblageError("settings must be an object")
        types = {
            "population": int,
            "n": int,
            "size_max": float,
            "crossover": float,
            "mutation": float,
            "avg_window": int,
            "strength": float,
            "pool": int,
            "min_coverage": float,
        }
        known = {}
        try:
            for key, value in d.items():
                if key in types:
                    if isinstance(value, bool) or not isinstance(value, (int, float)):
                        raise TypeError(key)
                    known[key] = types[key](value)
                elif key in ("placement", "up"):
                    if not isinstance(value, str):
                        raise TypeError(key)
                    known[key] = value
                elif key in ("show_model", "paper", "suggest"):
                    if not isinstance(value, bool):
                        raise TypeError(key)
                    known[key] = value
                elif key == "seed":
                    known[key] = None if value is None else int(value)
                elif key == "background":
                    if not isinstance(value, str):
                        raise TypeError(key)
                    known[key] = value
                elif key == "preview":
                    w, h = (int(v) for v in value)
                    if not (16 <= w <= 4096 and 16 <= h <= 4096):
                        raise ValueError(key)
                    known[key] = (w, h)
        except (TypeError, ValueError) as e:
            raise AssemblageError(
                f"setting {e.args[0] if e.args else ''!s} has a value of the wrong type"
            ) from None
        return cls(**known)


def mesh_suffix(filename: str) -> str:
    """The lower-case extension of an uploaded library mesh's name, if it is a mesh format."""
    name = str(filename).replace("\\", "/").rsplit("/", 1)[-1]
    suffix = Path(name).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise LibraryError(f"{name!r}: not a mesh file ({' '.join(sorted(MESH_SUFFIXES))})")
    return suffix


def validated_suffix(filename: str) -> str:
    """The lower-case extension of an uploaded file name if it is an accepted input type."""
    name = str(filename).replace("\\", "/").rsplit("/", 1)[-1]
    suffix = Path(name).suffix.lower()
    if suffix not in IMAGE_SUFFIXES | MESH_SUFFIXES:
        accepted = ", ".join(sorted(IMAGE_SUFFIXES | MESH_SUFFIXES))
        raise InputError(f"{name!r}: not an image or mesh (accepted: {accepted})")
    return suffix


@dataclass(frozen=True)
class _State:
    """What a session's phenotypes depend on, read at one moment."""

    settings: StudioSettings
    library_doc: dict
    input_id: int


class StudioSession:
    """One named session: its input, library, settings, generations and the person's choices."""

    def __init__(self, store: Store, name: str):
        self.store = store
        self.name = name
        self._lock = threading.RLock()
        self._canvas = None
        self._canvas_input: tuple | None = None
        #: hooks of a mesh preparation, for the UI: `progress(fraction, what)` and an Event
        #: that cancels it (PreparationCancelled in the caller of `canvas()`)
        self.preparation_progress = None
        self.cancel_preparation = threading.Event()
        self._assemblages: dict[tuple, Assemblage] = {}
        self._libraries: dict[str, ObjectLibrary] = {}  # library doc (JSON) -> its objects
        self._sha: dict[int, str] = {}  # input id -> the input file's sha256
        self._jobs: dict[Path, ViewJob] = {}  # views being made, by their PNG's path
        self._pool: _ViewPool | None = None
        # Large views the person is waiting for: the pool's deferred work (coverage, thumbnails,
        # previews not yet started) waits while there are any, so a click gets both cores.
        self._foreground = 0
        self._quiet = threading.Condition()
        self._breeder: tuple[tuple, Breeder] | None = None  # (what it was built from, the run)
        # Held while the Breeder is built or breeds, taken before `_lock` (never while holding
        # it): building it (`warm`) must not block the person's choices, which take `_lock`.
        self._breeder_lock = threading.RLock()
        self.reload()

    # -- opening -----------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        store: Store,
        name: str,
        *,
        input_path: Path | None = None,
        settings: StudioSettings | None = None,
        library: ObjectLibrary | None = None,
    ) -> StudioSession:
        """Resume session `name`, or create it on `input_path` (default: the bundled image)."""
        if store.has_session(name):
            session = cls(store, name)
            if input_path is not None:
                session.set_input(Path(input_path).read_bytes(), Path(input_path).name)
            return session
        from assemblage.defaults import bundled_image

        path = Path(input_path) if input_path is not None else bundled_image()
        settings = settings or StudioSettings()
        data = _read_upload(path)
        suffix = validated_suffix(path.name)
        _validate_input(store, data, suffix)
        input_id = store.add_input(data, path.name, suffix)
        seed = settings.seed if settings.seed is not None else secrets.randbits(63)
        library = library or ObjectLibrary.default()
        breeder = Breeder(
            open_canvas(store.input_path(input_id)),
            library,
            settings.n,
            settings.breeding(),
            seed,
            size=settings.population,
            size_max=settings.size_max,
            avg_window=settings.avg_window,
        )
        population = breeder.start()
        store.create_session(
            name,
            input_id=input_id,
            settings=replace(settings, seed=seed).to_dict(),
            library=library.to_dict(),
            population=population,
        )
        session = cls(store, name)
        node = breeder.history[-1]
        session.store.set_breeder_state(session.generation_id, node.features, node.report)
        return session

    def reload(self) -> None:
        """Read the session's state from the store (after another process changed it)."""
        with self._lock:
            row = self.store.session(self.name)
            self.id = row["id"]
            self.settings = StudioSettings.from_dict(row["settings"])
            if self.settings.n**2 >= jit.JIT_LOAD_MIN:  # large assemblies to come: numba now
                jit.preload_in_background()
            self.library_doc = row["library"]
            self.input_id = row["input_id"]
            self.generation_id = row["current_generation"]
            self.population = self.store.population(self.generation_id, self.settings.breeding())
            self.selection = self.store.selection(self.generation_id)

    # -- inputs and settings -----------------------------------------------------------------
    @property
    def input_path(self) -> Path:
        return self.store.input_path(self.input_id)

    @property
    def input_name(self) -> str:
        return self.store.input_info(self.input_id)["filename"]

    def canvas(self, input_id: int | None = None):
        """The canvas of the session's input (or of input `input_id`), opened once."""
        with self._lock:
            input_id = self.input_id if input_id is None else input_id
            wanted = (input_id, self.settings.placement, self.settings.up)
            if self._canvas is None or self._canvas_input != wanted:
                self.cancel_preparation.clear()
                self._canvas = open_canvas(
                    self.store.input_path(input_id),
                    placement=self.settings.placement,
                    up=self.settings.up,
                    progress=self.preparation_progress,
                    cancel=self.cancel_preparation,
                )
                self._canvas_input = wanted
            return self._canvas

    def library(self, doc: dict | None = None) -> ObjectLibrary:
        """The session's object library (or the one `doc` describes); its meshes must live in
        the store's files."""
        from assemblage.assemble import _library_from_doc

        doc = self.library_doc if doc is None else doc
        text = json.dumps(doc, sort_keys=True)
        with self._lock:  # built once per library: making primitives and loading meshes is slow
            if text in self._libraries:
                return self._libraries[text]
        root = self.store.files.resolve()
        for entry in doc.get("objects", []):
            if "mesh" in entry and root not in Path(entry["mesh"]).resolve().parents:
                raise StoreError(
                    f"library mesh {Path(entry['mesh']).name!r} is not kept in the session store"
                )
        library = _library_from_doc(doc)
        with self._lock:
            if len(self._libraries) > 8:
                self._libraries.clear()
            return self._libraries.setdefault(text, library)

    def _input_sha(self, input_id: int) -> str:
        """The sha256 of input `input_id` (an input's file never changes: asked once)."""
        sha = self._sha.get(input_id)
        if sha is None:
            sha = self._sha[input_id] = self.store.input_info(input_id)["sha256"]
        return sha

    def set_input(self, data: bytes, filename: str, *, progress=None, cancel=None) -> None:
        """Switch the session to another input, keeping the population (paper: generalisation).

        A mesh is prepared first (with the session's placement and up axis), told to
        `progress(fraction, what)`; setting `cancel` (an Event) stops it with
        PreparationCancelled, and the session keeps its input."""
        if len(data) > MAX_UPLOAD:
            raise InputError(
                f"{filename!r}: {len(data):,} bytes is larger than the upload limit "
                f"of {MAX_UPLOAD:,}"
            )
        suffix = validated_suffix(filename)
        _validate_input(
            self.store,
            data,
            suffix,
            placement=self.settings.placement,
            up=self.settings.up,
            progress=progress,
            cancel=cancel,
        )
        input_id = self.store.add_input(data, filename, suffix)
        self.store.set_input(self.name, input_id)
        self.reload()

    def set_placement(
        self, placement: str, up: str = "auto", *, progress=None, cancel=None
    ) -> dict | None:
        """Where a mesh input's grid points land ("auto", "uv", "surface", "cylindrical",
        "spherical") and its up axis ("auto", "y", "z"): the mesh is prepared for them first
        (`progress`, `cancel` as in `set_input`; a cancelled preparation leaves the session's
        placement as it was), then they become the session's. Returns the mesh's canvas
        report (None for an image input, which has no placement)."""
        from assemblage.canvas.placement import check

        check(placement, up)
        canvas = None
        if Path(self.input_path).suffix.lower() in MESH_SUFFIXES:
            canvas = open_canvas(
                self.input_path, placement=placement, up=up, progress=progress, cancel=cancel
            )
        with self._lock:
            self.update_settings(placement=placement, up=up)
            if canvas is not None:
                self._canvas, self._canvas_input = canvas, (self.input_id, placement, up)
        return None if canvas is None else dict(getattr(canvas, "report", {}) or {})

    def update_settings(self, **changes) -> None:
        settings = replace(self.settings, **changes)
        self.store.set_settings(self.name, settings.to_dict())
        self.reload()

    def set_library(self, library: ObjectLibrary) -> None:
        self.store.set_library(self.name, library.to_dict())
        self.reload()

    def library_mesh(self, data: bytes, filename: str) -> LibraryObject:
        """An uploaded mesh as a library object, its file kept in the store (not yet added to
        the library: `set_library` does that); LibraryError naming the upload if it is not one."""
        name = str(filename).replace("\\", "/").rsplit("/", 1)[-1]
        suffix = mesh_suffix(name)
        if len(data) > MAX_UPLOAD:
            raise InputError(
                f"{name!r}: {len(data):,} bytes is larger than the upload limit of {MAX_UPLOAD:,}"
            )
        path = self.store.library_file(data, suffix)
        try:
            return load_mesh(path, name=Path(name).stem[:40])
        except LibraryError as err:
            path.unlink(missing_ok=True)
            raise LibraryError(str(err).replace(str(path), repr(name))) from None

    # -- choices -----------------------------------------------------------------------------
    def _save_selection(self, selection: Selection) -> None:
        if selection == self.selection:
            return
        self.store.set_selection(self.generation_id, selection, undo_session=self.id)
        self.selection = selection

    def toggle_parent(self, index: int) -> Selection:
        with self._lock:
            self._check_index(index)
            parents = set(self.selection.parents) ^ {index}
            self._save_selection(replace(self.selection, parents=tuple(sorted(parents))))
            return self.selection

    def toggle_keep(self, index: int) -> Selection:
        with self._lock:
            self._check_index(index)
            keep = set(self.selection.keep) ^ {index}
            self._save_selection(replace(self.selection, keep=tuple(sorted(keep))))
            return self.selection

    def set_parent(self, index: int, chosen: bool = True) -> Selection:
        """Make individual `index` a parent, or not (a checkbox); unchanged if it already is."""
        with self._lock:
            self._check_index(index)
            if (int(index) in self.selection.parents) != bool(chosen):
                self.toggle_parent(int(index))
            return self.selection

    def set_keep(self, index: int, keep: bool = True) -> Selection:
        """Keep individual `index` unchanged into the next generation, or not."""
        with self._lock:
            self._check_index(index)
            if (int(index) in self.selection.keep) != bool(keep):
                self.toggle_keep(int(index))
            return self.selection

    def set_evolving(self, chromosomes) -> Selection:
        """The chromosomes that evolve this generation (the others are locked)."""
        evolving = {check_chromosome(c) for c in chromosomes}
        locked = tuple(c for c in CHROMOSOMES if c not in evolving)
        self._save_selection(replace(self.selection, locked=locked))
        return self.selection

    def set_replicate(self, index: int | None, chromosome: str | None = None) -> Selection:
        if index is None:
            rep = None
        else:
            self._check_index(index)
            rep = (int(index), check_chromosome(chromosome or "rotation"))
        self._save_selection(replace(self.selection, replicate=rep))
        return self.selection

    def clear_selection(self) -> Selection:
        self._save_selection(Selection(locked=self.selection.locked))
        return self.selection

    def _check_index(self, index: int) -> None:
        if not 0 <= int(index) < len(self.population):
            raise AssemblageError(
                f"individual {index} is out of range (0–{len(self.population) - 1})"
            )

    # -- breeding and history ----------------------------------------------------------------
    def breeder(self) -> Breeder:
        """The session's Breeder, its current generation the session's: its history is the
        store's tree of generations (undone branches included, deleted ones gone), each with the
        picks that bred its children and its phenotype features, so the taste it learns is
        refit from the store. Generations of an old store, which have no features yet, are
        adopted (features computed once and recorded)."""
        with self._breeder_lock:
            with self._lock:  # one snapshot of what it is built from
                st = self.settings
                settings = st.breeding()
                gens = self.history()
                current = self.generation_id
                key = (
                    tuple(g.id for g in gens),
                    settings,
                    st.n,
                    st.size_max,
                    st.avg_window,
                    self.input_id,
                    json.dumps(self.library_doc),
                )
            index = {g.id: k for k, g in enumerate(gens)}
            if self._breeder is not None and self._breeder[0] == key:
                breeder = self._breeder[1]
                breeder.branch(index[current])
                return breeder
            self._breeder = None
            state = self.store.breeder_state(self.id)
            populations = {g.id: self.store.population(g.id, settings) for g in gens}
            canvas, library = self.canvas(), self.library()
            if not settings.is_paper:
                # None: an old store's; another width: features of an earlier feature set.
                missing = [
                    g
                    for g in gens
                    if state[g.id]["features"] is None
                    or any(len(row) != len(FEATURES) for row in state[g.id]["features"])
                ]
                if missing:
                    scratch = Breeder(
                        canvas,
                        library,
                        st.n,
                        settings,
                        0,
                        size_max=st.size_max,
                        avg_window=st.avg_window,
                    )
                    for g in missing:
                        k = scratch.adopt(populations[g.id])
                        features = scratch.history[k].features
                        self.store.set_breeder_state(g.id, features)
                        state[g.id]["features"] = features.tolist()
            doc = {
                "format": BREEDER_FORMAT,
                "n": st.n,
                "size": st.population,
                "seed": st.seed,
                "size_max": st.size_max,
                "avg_window": st.avg_window,
                "settings": settings.to_dict(),
                "current": index.get(current),
                "generations": [
                    {
                        "parent": index.get(g.parent_id),
                        "generation": g.number,
                        "seed": g.seed,
                        "picks": _picks(g.choices),
                        "report": state[g.id]["report"],
                        "genomes": [x.to_dict() for x in populations[g.id]],
                        "features": state[g.id]["features"],
                    }
                    for g in gens
                ],
            }
            with span("breeder-from-store", generations=len(gens)):
                breeder = Breeder.from_dict(doc, canvas, library)
            self._breeder = (key, breeder)
            return breeder

    def warm(self) -> None:
        """Do now what the first "next generation" would otherwise wait for: open the canvas
        and the library, assemble once at the session's grid size, make the OpenGL context,
        and build the Breeder from the store (its generations' features, for an old store).
        Safe to run in a background thread; errors are left for the person's first action."""
        with span("warm"):
            self._warm()

    def _warm(self) -> None:
        try:
            self.canvas()
            self.library()
            from assemblage.render.preview import default_renderer, warm_splat

            try:
                default_renderer()
            except AssemblageError:  # no OpenGL: previews fall back to POV-Ray drafts
                pass
            if self.settings.n**2 >= jit.JIT_LOAD_MIN:  # previews of objects below a pixel
                warm_splat()
            if not self.settings.breeding().is_paper:
                self.breeder()  # first: the first breed waits for it
            # the first assembly at a grid size builds its tables (most of a second at n =
            # 1024); the first individual's assemblage is kept for its large view
            if len(self.population):
                self.assemblage(0, coverage=False)
        except Exception:  # noqa: BLE001 (shown by the action that needs it)
            pass

    def report(self) -> dict:
        """The Breeder's account of the current generation: screened, viable, short (fewer
        viable candidates than shown), learnt (ranked by the learnt taste); {} when unknown."""
        return self.store.generation_report(self.generation_id)

    def picked_generations(self) -> int:
        """How many generations the person has picked in (what "suggest" learns from)."""
        return sum(1 for g in self.history() if g.parent_id is not None and _picks(g.choices))

    def breed(self, seed: int | None = None) -> int:
        """Make the next generation from the current choices with the Breeder (the paper's
        exact scheme in paper mode); it becomes the current one."""
        with self._breeder_lock, self._lock, span("breed"):
            sel = self.selection
            seed = secrets.randbits(63) if seed is None else seed
            sel.validate(len(self.population))
            settings = self.settings.breeding()
            if settings.is_paper:  # what Breeder.next is in paper mode, at the session's size
                nxt = self.population.breed(
                    sel, seed=seed, size=self.settings.population, settings=settings
                )
                breeder, key, node = None, None, Node(nxt)
            else:
                breeder = self.breeder()
                key = self._breeder[0]
                self._breeder = None  # until the new generation is in the store too
                nxt = breeder.next(sel, seed=seed)
                node = breeder.history[-1]
            choices = {**sel.to_dict(), "seed": seed, "from_generation": self.population.generation}
            # Locks hold for the generation they were set on (README): the new one starts with
            # an empty selection, every chromosome evolving.
            gid = self.store.add_generation(
                self.id,
                nxt,
                parent_id=self.generation_id,
                choices=choices,
                selection=Selection(),
                make_current=True,
                undoable=True,
                features=node.features,
                report=node.report,
            )
            ids = (*(g.id for g in self.history()),)
            if key is not None and ids[:-1] == key[0]:  # the cached run is the store's again
                self._breeder = ((ids, *key[1:]), breeder)
            self.reload()
            return gid

    def restart(self, seed: int | None = None) -> int:
        """A new random population (a new root of the history); it becomes the current one."""
        with self._lock:
            seed = secrets.randbits(63) if seed is None else int(seed)
            breeder = Breeder(
                self.canvas(),
                self.library(),
                self.settings.n,
                self.settings.breeding(),
                seed,
                size=self.settings.population,
                size_max=self.settings.size_max,
                avg_window=self.settings.avg_window,
            )
            pop = breeder.start()
            node = breeder.history[-1]
            gid = self.store.add_generation(
                self.id,
                pop,
                parent_id=None,
                choices={"operator": "random", "seed": pop.seed},
                make_current=True,
                features=node.features,
                report=node.report,
            )
            self.reload()
            return gid

    def goto(self, generation_id: int) -> None:
        """Go back (or forward) to any generation; breeding from it starts a branch.

        The generation opens with an empty selection (what was chosen there before stays in its
        children's records: `chosen_then`); undo returns to where the person was."""
        info = self.store.generation(generation_id)
        if info.id not in {g.id for g in self.history()}:
            raise StoreError(f"generation {generation_id} is not part of session {self.name!r}")
        with self._lock:
            self.store.open_generation(self.id, generation_id)
        self.reload()

    def chosen_then(self, generation_id: int | None = None) -> dict[str, tuple[int, ...]]:
        """What was chosen on a generation when its children were bred: parents and keep."""
        gid = self.generation_id if generation_id is None else generation_id
        parents: set[int] = set()
        keep: set[int] = set()
        for g in self.history():
            if g.parent_id == gid and "parents" in g.choices:
                parents.update(int(i) for i in g.choices.get("parents") or ())
                keep.update(int(i) for i in g.choices.get("keep") or ())
        return {"parents": tuple(sorted(parents)), "keep": tuple(sorted(keep))}

    def can_undo(self) -> str | None:
        """What `undo` would undo ("breed", "selection", "goto"), or None."""
        last = self.store.last_undo(self.id)
        return None if last is None else last["kind"]

    def undo(self) -> str | None:
        """Undo the last breed (back to the previous generation and its selection; the undone
        generation stays in the history as a branch), selection change or history jump.
        Returns what was undone, or None when there is nothing to undo."""
        with self._lock:
            kind = self.store.undo(self.id)
            self.reload()
            return kind

    def branch(self, generation_id: int) -> list[int]:
        """A generation and all its descendants (ids)."""
        children: dict[int | None, list[int]] = {}
        for g in self.history():
            children.setdefault(g.parent_id, []).append(g.id)
        out, todo = [], [int(generation_id)]
        while todo:
            gid = todo.pop()
            out.append(gid)
            todo.extend(children.get(gid, ()))
        return out

    def delete_branch(self, generation_id: int) -> int:
        """Delete a generation and its descendants (never the current one's ancestors or the
        last root); returns how many generations went."""
        with self._lock:
            ids = self.branch(generation_id)
            if self.generation_id in ids:
                raise AssemblageError(
                    "this branch holds the generation on screen; open another one first"
                )
            if generation_id not in {g.id for g in self.history()}:
                raise StoreError(f"generation {generation_id} is not part of session {self.name!r}")
            self.store.delete_generations(self.id, ids)
            self.reload()
            return len(ids)

    def history(self) -> list[GenerationInfo]:
        return self.store.generations(self.id)

    def lineage(self, index: int, depth: int = 12) -> list[dict]:
        """The ancestry of an individual: each step's generation, index, operator and parents."""
        out = []
        frontier = [(self.generation_id, index)]
        seen = set()
        for _ in range(depth):
            nxt = []
            for gid, idx in frontier:
                if (gid, idx) in seen:
                    continue
                seen.add((gid, idx))
                g = self.store.population(gid)[idx]
                info = self.store.generation(gid)
                parents = []
                for pid in g.meta.get("parents", []):
                    where = self.store.find_individual(self.id, pid)
                    if where is not None and where[0] != gid:
                        parents.append(
                            {
                                "genome": pid,
                                "generation": self.store.generation(where[0]).number,
                                "index": where[1],
                            }
                        )
                        nxt.append(where)
                out.append(
                    {
                        "generation": info.number,
                        "index": idx,
                        "genome": g.id,
                        "operator": g.meta.get("operator", "?"),
                        "parents": parents,
                    }
                )
            if not nxt:
                break
            frontier = nxt
        return out

    def import_genome(
        self, data: bytes, filename: str = "genome.json", slot: int | None = None
    ) -> int:
        """Bring a saved genome into the session: a new generation with it in `slot` (default:
        the last)."""
        try:
            doc = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise InputError(f"{filename!r}: not a genome file ({type(e).__name__})") from None
        genome = Genome.from_dict(doc, source=repr(filename))
        with self._lock:
            slot = len(self.population) - 1 if slot is None else slot
            self._check_index(slot)
            pop = self.population.with_genome(genome, slot, settings=self.settings.breeding())
            gid = self.store.add_generation(
                self.id,
                pop,
                parent_id=self.generation_id,
                choices={"import": genome.id, "slot": slot},
                make_current=True,
            )
            self.reload()
            return gid

    # -- phenotypes and previews (thread-safe) -----------------------------------------------
    def _state(self) -> _State:
        """One consistent snapshot of what a phenotype depends on (settings may change at any
        moment from the UI thread: a cache key and the work it names must come from one)."""
        with self._lock:
            return _State(self.settings, self.library_doc, self.input_id)

    def _key(self, genome: Genome, *extra, state: _State | None = None) -> str:
        state = state or self._state()
        s = state.settings
        blob = json.dumps(
            [
                genome.id,
                self._input_sha(state.input_id),
                s.n,
                s.size_max,
                s.avg_window,
                s.placement,
                s.up,
                state.library_doc,
                *extra,
            ]
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    def assemblage(
        self,
        index: int,
        population: Population | None = None,
        *,
        state: _State | None = None,
        coverage: bool = True,
    ) -> Assemblage:
        """The assemblage of individual `index` (cached); `coverage=False` may leave its
        coverage unmeasured (None) for a caller that measures it later (`_covered`)."""
        population = population or self.population
        genome = population[index]
        state = state or self._state()
        key = self._key(genome, state=state)
        with self._lock:
            cached = self._assemblages.get(key)
        if cached is not None:
            return self._covered(cached, state) if coverage else cached
        s = state.settings
        canvas = self.canvas(state.input_id)
        a = assemble(
            genome,
            canvas,
            self.library(state.library_doc),
            s.n,
            size_max=s.size_max,
            avg_window=s.avg_window,
            coverage=coverage,
        )
        with self._lock:
            self._assemblages.pop(key, None)
            self._assemblages[key] = a  # the newest last; the oldest go first
            cached = list(self._assemblages.values())
            total = sum(x.count for x in cached)
            for old in list(self._assemblages)[:-1]:
                if len(self._assemblages) <= CACHED_ASSEMBLAGES and total <= CACHED_OBJECTS:
                    break
                total -= self._assemblages.pop(old).count
        return a

    def _covered(self, a: Assemblage, state: _State | None = None) -> Assemblage:
        """`a` with its coverage measured (once)."""
        if a.coverage is None:
            state = state or self._state()
            a.coverage = float(self.canvas(state.input_id).coverage(a))
        return a

    def preview_path(self, index: int, population: Population | None = None) -> tuple[Path, dict]:
        """A PNG preview of individual `index` (cached on disk) and its stats (count, coverage)."""
        return self._view(index, population, self.settings.preview, "previews")

    def cached_preview(self, index: int, population: Population | None = None) -> Path | None:
        """The preview of `index` if it is on disk already (never renders), else None."""
        genome = (population or self.population)[index]
        key = self._view_key(genome, self.settings.preview, 0)
        path = self.store.files / "previews" / f"{key}.png"
        return path if path.exists() else None

    def thumbnail_path(self, generation_id: int, cell: tuple[int, int] = (64, 48)) -> Path:
        """Where the history's thumbnail sheet of a generation is kept (a generation's
        individuals never change, so its id and the look settings name it; no query needed)."""
        s = self.settings
        blob = json.dumps(
            [
                "thumbs",
                generation_id,
                self._input_sha(self.input_id),
                s.n,
                s.size_max,
                s.avg_window,
                self.library_doc,
                list(s.preview),
                list(cell),
                s.background,
            ]
        )
        key = hashlib.sha256(blob.encode()).hexdigest()[:24]
        return self.store.files / "thumbs" / f"{key}.png"

    def thumbnail_job(self, generation_id: int) -> Future:
        """The history thumbnail of a generation, composed in the preview pool: a Future of its
        path (done at once when it is on disk)."""
        path = self.thumbnail_path(generation_id)
        if path.exists():
            done: Future = Future()
            done.set_result(path)
            return done
        return self._preview_pool().submit(THUMBNAIL, self._background_thumbnail, generation_id)

    def _background_thumbnail(self, generation_id: int) -> Path:
        self._yield_to_foreground()
        return self.generation_thumbnail(generation_id)

    def generation_thumbnail(self, generation_id: int, cell: tuple[int, int] = (64, 48)) -> Path:
        """A small sheet of a generation's previews (3 per row, cached), for the history tree;
        previews not yet on disk are rendered."""
        path = self.thumbnail_path(generation_id, cell)
        if path.exists():
            return path
        population = self.store.population(generation_id, self.settings.breeding())
        cols = 3
        rows = -(-len(population) // cols)
        sheet = Image.new("RGB", (cols * cell[0] + cols - 1, rows * cell[1] + rows - 1), "#334155")
        for i in range(len(population)):
            png, _ = self.preview_path(i, population)
            with Image.open(png) as im:
                small = im.convert("RGB").resize(cell, Image.Resampling.BOX, reducing_gap=2.0)
            sheet.paste(small, ((i % cols) * (cell[0] + 1), (i // cols) * (cell[1] + 1)))
        buffer = io.BytesIO()
        sheet.save(buffer, format="PNG", compress_level=1)
        write_atomic(path, buffer.getvalue())
        return path

    def large_view(self, index: int, population: Population | None = None) -> tuple[Path, dict]:
        """The lightbox's large view of `index` (LARGE_VIEW pixels, the preview renderer with
        antialiasing, cached on disk) and its stats."""
        return self.large_view_job(index, population).done.result()

    def large_view_job(self, index: int, population: Population | None = None) -> ViewJob:
        """The large view of `index` as a job, started at once in a thread of its own unless it
        is on disk or being made: the person waits for it, so the preview pool's deferred work
        (previews not started, stats, thumbnails) waits while it is made."""
        return self._view_job(index, population, LARGE_VIEW, "large", 4, False, foreground=True)

    def _yield_to_foreground(self) -> None:
        """In the preview pool: wait (at most FOREGROUND_WAIT) while a large view is made."""
        with self._quiet:
            self._quiet.wait_for(lambda: self._foreground == 0, timeout=FOREGROUND_WAIT)

    def _view_key(self, genome: Genome, size, msaa: int, state: _State | None = None) -> str:
        """The cache key of a view of `genome`: its phenotype's key and the view's look."""
        state = state or self._state()
        s = state.settings
        return self._key(genome, list(size), s.background, msaa, s.show_model, state=state)

    def preview_job(self, index: int, population: Population | None = None) -> ViewJob:
        """The preview of `index` as a job of the session's preview pool (started now unless it
        is on disk or being made already): the page shows `job.image` as soon as it is written
        and the stats when `job.done` resolves."""
        return self._view_job(index, population, self.settings.preview, "previews", 0, pool=True)

    def start_previews(self, population: Population | None = None) -> list[ViewJob]:
        """Start making every preview of `population` (default: the current generation) in the
        preview pool, in index order, without waiting for them."""
        population = population or self.population
        return [self.preview_job(i, population) for i in range(len(population))]

    def start_generation(self) -> list[ViewJob]:
        """Start the current generation's previews, then its history thumbnail once they are
        all made (so the history tree has it on disk)."""
        gid = self.generation_id
        jobs = self.start_previews()
        left = [len(jobs)]
        lock = threading.Lock()

        def one_done(_):
            with lock:
                left[0] -= 1
                last = left[0] == 0
            if last and all(j.done.exception() is None for j in jobs):
                self._preview_pool().submit(THUMBNAIL, self._background_thumbnail, gid)

        for job in jobs:
            job.done.add_done_callback(one_done)
        return jobs

    def _view(
        self, index: int, population: Population | None, size, folder: str, msaa: int = 0
    ) -> tuple[Path, dict]:
        """A view made in the calling thread (or waited for where it is being made already)."""
        return self._view_job(index, population, size, folder, msaa, pool=False).done.result()

    def _view_job(
        self,
        index: int,
        population: Population | None,
        size,
        folder: str,
        msaa: int,
        pool: bool,
        *,
        foreground: bool = False,
    ) -> ViewJob:
        """The job of a view: found on disk or being made, else started (`pool`: in the preview
        pool, image before stats; else in the calling thread, or a thread of its own when the
        person waits for it, `foreground`)."""
        population = population or self.population
        genome = population[index]
        state = self._state()  # the key and the work it names come from one snapshot
        key = self._view_key(genome, size, msaa, state)
        folder = self.store.files / folder
        png, meta = folder / f"{key}.png", folder / f"{key}.json"
        with self._lock:
            job = self._jobs.get(png)
            if job is not None:
                return job
            if png.exists() and meta.exists():
                try:
                    return ViewJob.finished(png, json.loads(meta.read_text()))
                except (OSError, ValueError):
                    pass  # a damaged stats file: made again
            job = self._jobs[png] = ViewJob()
        work = (job, index, population, tuple(size), msaa, state, png, meta)
        if pool:
            self._preview_pool().submit(IMAGE, self._pool_image, *work)
        elif foreground:
            with self._quiet:  # counted before the thread starts: no deferred job slips in
                self._foreground += 1
            threading.Thread(
                target=self._foreground_view, args=work, name="studio-large", daemon=True
            ).start()
        else:
            self._make_view(*work)
        return job

    def _preview_pool(self) -> _ViewPool:
        with self._lock:
            if self._pool is None:
                self._pool = _ViewPool(PREVIEW_WORKERS, "studio-view")
            return self._pool

    def _foreground_view(self, *work) -> None:
        try:
            self._make_view(*work)
        finally:
            with self._quiet:
                self._foreground -= 1
                self._quiet.notify_all()

    def _pool_image(self, job: ViewJob, index, population, size, msaa, state, png, meta) -> None:
        """The preview pool's first half of a view: its image; the stats are queued behind
        every image waiting (a person wants to see the nine before their numbers)."""
        self._yield_to_foreground()
        a = self._draw_view(job, index, population, size, msaa, state, png)
        if a is not None:
            self._preview_pool().submit(STATS, self._pool_stats, job, a, state, png, meta)

    def _pool_stats(self, job: ViewJob, a: Assemblage, state, png, meta) -> None:
        self._yield_to_foreground()
        self._measure_view(job, a, state, png, meta)

    def _make_view(self, job: ViewJob, index, population, size, msaa, state, png, meta) -> None:
        """Render a view to `png`, then measure its stats into `meta`; resolves `job`."""
        a = self._draw_view(job, index, population, size, msaa, state, png)
        if a is not None:
            self._measure_view(job, a, state, png, meta)

    def _draw_view(self, job: ViewJob, index, population, size, msaa, state, png):
        """Render a view to `png` and resolve `job.image`; returns its assemblage (None after
        an error, which `job` holds)."""
        try:
            with span("assemble", index=index, size=size[0]):
                a = self.assemblage(index, population, state=state, coverage=False)
            background = state.settings.background
            model = None
            if state.settings.show_model and a.canvas.kind == "mesh":
                model = self.canvas(state.input_id)  # the source model drawn under the objects
            png.parent.mkdir(parents=True, exist_ok=True)
            large = tuple(size) == LARGE_VIEW  # stored, not compressed: it is waited for
            draft = None
            if large and msaa and background != "source":  # ("source" draws without MSAA)
                # antialiasing doubles a large view's draw: the person sees it without first
                draft = png.with_name(f"{png.stem}-draft.jpg")
                with span("draw", index=index, size=size[0], count=a.count, msaa=0):
                    image = preview_image(a, size, background=background, model=model)
                with span("jpeg", index=index, size=size[0], draft=1):
                    write_atomic(draft, _jpeg_bytes(image))
                job.draft.set_result(draft)
            with span("draw", index=index, size=size[0], count=a.count, msaa=msaa):
                image = preview_image(a, size, background=background, msaa=msaa, model=model)
            if background == "source":
                image = behind_source(a, image, self.store.input_path(state.input_id))
            with span("png", index=index, size=size[0]):
                write_atomic(png, _png_bytes(image, level=0 if large else 1))
            if not job.draft.done():
                job.draft.set_result(png)
            job.image.set_result(png)  # shown now; the stats follow
            if draft is not None:  # replaced on the page by now: gone once surely fetched
                timer = threading.Timer(DRAFT_KEPT, draft.unlink, kwargs={"missing_ok": True})
                timer.daemon = True
                timer.start()
            return a
        except BaseException as e:
            job.fail(e)
            with self._lock:
                self._jobs.pop(png, None)
            return None

    def _measure_view(self, job: ViewJob, a: Assemblage, state, png, meta) -> None:
        """Measure a drawn view's stats (count, coverage) into `meta`; resolves `job.done`."""
        try:
            with span("coverage", count=a.count):
                stats = {"count": a.count, "coverage": self._covered(a, state).coverage}
            write_atomic(meta, json.dumps(stats).encode())
            job.done.set_result((png, stats))
        except BaseException as e:
            job.fail(e)
        finally:
            with self._lock:
                self._jobs.pop(png, None)

    def visualiser_sheet(self, index: int) -> Path:
        from assemblage.visualiser import sheet

        genome = self.population[index]
        key = self._key(genome, "sheet")
        path = self.store.files / "sheets" / f"{key}.png"
        if not path.exists():
            image = sheet(
                genome,
                self.canvas(),
                128,
                panel=160,
                title=f"generation {self.population.generation} · #{index} · {genome.id}",
                avg_window=self.settings.avg_window,
            )
            path.parent.mkdir(parents=True, exist_ok=True)
            buffer = io.BytesIO()
            image.save(buffer, format="PNG")
            write_atomic(path, buffer.getvalue())
        return path

    def export(self, index: int, suffix: str, population: Population | None = None) -> Path:
        """A download of individual `index`: `.json` genome, `.png` (the newest full-size
        render, else the large view), `.gif` turntable, `.pov`, `.glb`, `.usdc`, …

        The file is kept in the store's `exports/` under a name that depends only on the
        individual, so its download URL can be fetched any number of times."""
        population = population or self.population
        genome = population[index]
        folder = self.store.files / "exports"
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"{self.name.replace(' ', '_')}-g{population.generation}-{index:02d}"
        path = folder / f"{stem}-{genome.id}{suffix}"
        if suffix == ".json":
            genome.save(path)
        elif suffix == ".png":
            last = self.last_render(index, population)
            if last is not None:
                write_atomic(path, last["path"].read_bytes())
            else:  # the large view, kept stored (uncompressed) for the lightbox: compressed
                with Image.open(self.large_view(index, population)[0]) as im:
                    write_atomic(path, _png_bytes(np.asarray(im.convert("RGB"))))
        elif suffix == ".gif":
            return self.turntable(index, population)
        elif suffix == ".pov":
            from assemblage.render.povray import write_scene

            write_scene(self.assemblage(index, population), path, size=(1280, 720))
        elif suffix in (".glb", ".usdc", ".usda", ".obj", ".ply", ".stl"):
            from assemblage.export import export

            export(self.assemblage(index, population), path)
        else:
            raise AssemblageError(f"no download of type {suffix!r}")
        return path

    def png_label(self, index: int, population: Population | None = None) -> str:
        """What "download .png" gives for `index`: the full-size render or the large view."""
        last = self.last_render(index, population)
        if last is not None:
            return f"download .png (render {last['width']}×{last['height']})"
        return f"download .png (large preview {LARGE_VIEW[0]}×{LARGE_VIEW[1]})"

    def turntable(
        self,
        index: int,
        population: Population | None = None,
        *,
        frames: int = 60,
        size: tuple[int, int] = (640, 480),
        elevation: float | None = None,
    ) -> Path:
        """A looping orbit animation of `index` from the preview renderer (GIF, cached): a full
        turn about the model for a mesh input, about the image's normal for an image."""
        from assemblage.render.camera import Camera

        population = population or self.population
        genome = population[index]
        key = self._key(
            genome,
            "turntable",
            frames,
            list(size),
            elevation,
            self.settings.background,
            self.settings.show_model,
        )
        path = self.store.files / "turntables" / f"{key}.gif"
        if path.exists():
            return path
        a = self.assemblage(index, population)
        aspect = size[0] / size[1]
        mesh = a.canvas.kind == "mesh"
        model = self.canvas() if mesh and self.settings.show_model else None
        base = 30.0 if mesh else -90.0
        images = []
        for k in range(int(frames)):
            camera = Camera.for_assemblage(
                a,
                aspect,
                azimuth=base + 360.0 * k / frames,
                elevation=(20.0 if mesh else 50.0) if elevation is None else elevation,
            )
            frame = preview_image(
                a, size, background=self.settings.background, camera=camera, model=model
            )
            images.append(
                Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.FASTOCTREE)
            )
        buffer = io.BytesIO()
        images[0].save(
            buffer,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=max(20, int(4000 / frames)),
            loop=0,
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, buffer.getvalue())
        return path

    def source_view(self, size: tuple[int, int] = (640, 480)) -> Path:
        """The input as a picture for the page (beside the previews, in the comparison): the
        image file itself, or a mesh input's model rendered by the preview renderer from the
        previews' default view (cached)."""
        if self.input_path.suffix.lower() not in MESH_SUFFIXES:
            return self.input_path
        s = self.settings
        background = "black" if s.background == "source" else s.background
        blob = json.dumps(["source", self._input_sha(self.input_id), s.up, list(size), background])
        path = self.store.files / "views" / f"{hashlib.sha256(blob.encode()).hexdigest()[:24]}.png"
        if not path.exists():
            nothing = Genome.from_texts(
                {"type": "0", "rotation": "0", "size": "0", "x": "x", "y": "y"}
            )
            a = assemble(nothing, self.canvas(), self.library(), 8, coverage=False)
            image = preview_image(a, size, background=background, msaa=4, model=self.canvas())
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(path, _png_bytes(image, fast=True))
        return path

    def view_source_model(self) -> Path | None:
        """A `.glb` of the input's source 3D model (its own colours per vertex, else light grey)
        for the 3D view to draw under the objects; None for an image input or when the
        `show_model` setting is off."""
        if not self.settings.show_model:
            return None
        canvas = self.canvas()
        if not callable(getattr(canvas, "model", None)):
            return None
        key = self.store.input_info(self.input_id)["sha256"][:24]
        path = self.store.files / "views" / f"model-{key}.glb"
        if not path.exists():
            import trimesh

            vertices, faces = canvas.model()
            colours = canvas.model_colours()
            rgb = np.full((len(vertices), 3), 0.8)
            if colours is not None:
                total = np.zeros((len(vertices), 3))
                np.add.at(total, faces.reshape(-1), colours.reshape(-1, 3))
                count = np.bincount(faces.reshape(-1), minlength=len(vertices))[:, None]
                rgb = total / np.maximum(count, 1)
            mesh = trimesh.Trimesh(
                vertices,
                faces,
                vertex_colors=np.c_[np.round(rgb * 255), np.full(len(vertices), 255)].astype(
                    np.uint8
                ),
                process=False,
            )
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(path, mesh.export(file_type="glb"))
        return path

    def view_model(self, index: int) -> Path:
        """A light `.glb` of individual `index` for the browser's 3D view: each library object
        replaced by its low-polygon proxy (the downloads keep the full meshes)."""
        from dataclasses import replace as replace_fields

        from assemblage.export import export
        from assemblage.library import LibraryObject, ObjectLibrary, proxy_mesh

        genome = self.population[index]
        path = self.store.files / "views" / f"{self._key(genome, 'view')}.glb"
        if not path.exists():
            a = self.assemblage(index)
            proxies = []
            for obj in a.library:
                v, f = proxy_mesh(obj, 80)
                proxies.append(
                    LibraryObject(obj.name, v, f, obj.primitive, obj.colour, obj.source, obj.sha256)
                )
            path.parent.mkdir(parents=True, exist_ok=True)
            export(replace_fields(a, library=ObjectLibrary(tuple(proxies))), path)
        return path

    def final_render(
        self,
        index: int,
        *,
        size: tuple[int, int] = (1280, 720),
        quality: str = "final",
        slices: int | None = None,
        scheduler: str | BackendSpec | None = None,
        on_slice: Callable | None = None,
        cancel: threading.Event | None = None,
    ) -> Path:
        """Render individual `index` with POV-Ray in slices on the farm (`scheduler`: "none" —
        threads of this process —, "local", "tcp://…", or a BackendSpec such as a SLURM
        cluster's); recorded in the store, with its progress slice by slice (`begin_render` +
        `run_render`).

        `on_slice(index, (start, stop), image_so_far)` reports each merged slice (a fresh array
        each time); setting `cancel` stops the render (RenderCancelled) and leaves no POV-Ray
        process behind.
        """
        rid = self.begin_render(
            index, size=size, quality=quality, slices=slices, scheduler=scheduler
        )
        return self.run_render(rid, on_slice=on_slice, cancel=cancel)

    def begin_render(
        self,
        index: int,
        *,
        size: tuple[int, int] = (1280, 720),
        quality: str = "final",
        slices: int | None = None,
        scheduler=None,
    ) -> int:
        """Record a final render of `index` as running, with its slice plan; returns its id.
        Automatic slices (None) are AUTO_SLICES, so the progress moves slice by slice."""
        from assemblage.render.farm import plan_slices

        self._check_index(index)
        width, height = int(size[0]), int(size[1])
        if not (16 <= width <= 16384 and 16 <= height <= 16384):
            raise AssemblageError(f"render size {width}×{height} must be 16–16384 pixels a side")
        if quality not in ("final", "draft"):
            raise AssemblageError(f"render quality must be 'final' or 'draft', not {quality!r}")
        genome = self.population[index]
        plan = plan_slices(height, slices=int(slices or AUTO_SLICES))
        return self.store.add_render(
            self.id,
            self.generation_id,
            int(index),
            genome.id,
            width,
            height,
            quality,
            plan=[(sl.start, sl.stop) for sl in plan],
            options={
                "background": self.settings.background,
                "model": bool(self.settings.show_model),  # a mesh input's model under the objects
                **_farm_options(scheduler),
                "key": self._key(genome),
            },
        )

    def resume_render(
        self,
        render_id: int,
        *,
        on_slice: Callable | None = None,
        cancel: threading.Event | None = None,
    ) -> Path:
        """Finish an interrupted render: only its missing slices are rendered."""
        self.store.restart_render(render_id)
        return self.run_render(render_id, on_slice=on_slice, cancel=cancel)

    def run_render(
        self,
        render_id: int,
        *,
        on_slice: Callable | None = None,
        cancel: threading.Event | None = None,
    ) -> Path:
        """Render the slices of render `render_id` that are not done yet, on the farm back end
        it was begun with (a resumed render too); each merged slice is recorded in the store
        with the image so far (`partial`), so any page can show it.

        Behind the objects is the render's background: black, white, grey, or the source image
        dimmed ("source": POV-Ray renders with a transparent background, which is composited
        over the dimmed source as the previews show it)."""
        from assemblage.render.farm import BackendSpec, plan_slices, render_sliced
        from assemblage.render.povray import source_model
        from assemblage.render.request import RenderRequest

        row = self.store.render(render_id)
        population = self.store.population(row["generation_id"], self.settings.breeding())
        genome = population[row["idx"]]
        options = row["options"]
        size = (row["width"], row["height"])
        try:
            if genome.id != row["genome_id"] or options.get("key", self._key(genome)) != (
                self._key(genome)
            ):
                raise AssemblageError(
                    "the input, library or settings changed since this render began; "
                    "start a new render"
                )
            relative = f"renders/{render_id:05d}-{genome.id}-{size[0]}x{size[1]}-{row['quality']}"
            partial = f"{relative}.partial.png"
            raw = self.store.files / f"{relative}.raw.png"  # the merged rows (RGBA: "source")
            target = self.store.files / f"{relative}.png"
            plan = [(s.start, s.stop) for s in plan_slices(size[1], slices=len(row["plan"]))]
            if plan != [tuple(p) for p in row["plan"]]:
                raise AssemblageError("this render's slice plan is not the farm's; render again")
            assemblage = self.assemblage(row["idx"], population)
            source = options.get("background", "black") == "source"
            backdrop = None
            if source:
                backdrop = source_backdrop(assemblage, size, self.store.input_path(self.input_id))
            done = set(row["done"])
            resume = None
            if done and raw.exists():
                with Image.open(raw) as im:
                    resume = (np.array(im), sorted(done))
            else:
                done = set()

            def merged(slice_index: int, rows: tuple[int, int], so_far: np.ndarray) -> None:
                done.add(int(slice_index))
                write_atomic(raw, _png_bytes(so_far, fast=True))
                shown = over(so_far, backdrop)  # a new array every time: pages compare by identity
                write_atomic(self.store.files / partial, _png_bytes(shown, fast=True))
                self.store.render_progress(render_id, done, partial)
                if on_slice is not None:
                    on_slice(slice_index, rows, shown)

            model = None
            if options.get("model") and assemblage.canvas.kind == "mesh":
                model = source_model(assemblage, self.canvas())
            request = RenderRequest(
                size=size,
                quality=row["quality"],
                ini={"Output_Alpha": "on"} if source else {},
                background=(0.0, 0.0, 0.0, 1.0)
                if source
                else BACKGROUNDS[options.get("background", "black")],
                model=model,
                slices=len(row["plan"]),
            )
            backend = BackendSpec(
                options.get("scheduler", "none"),
                None,
                options.get("cluster"),
                options.get("cluster_config"),
            )
            render_sliced(
                assemblage,
                raw,
                request,
                backend=backend,
                on_slice=merged,
                cancel=cancel,
                resume=resume,
            )
            if source:
                with Image.open(raw) as im:
                    write_atomic(target, _png_bytes(over(np.array(im), backdrop)))
            else:  # the farm's file as it is, with POV-Ray's gamma chunks
                raw.replace(target)
        except BaseException as e:
            cancelled = cancel is not None and cancel.is_set()
            self.store.finish_render(
                render_id, "cancelled" if cancelled else "failed", message=str(e)[:500]
            )
            raise
        self.store.finish_render(render_id, "done", file=f"{relative}.png")
        (self.store.files / partial).unlink(missing_ok=True)
        raw.unlink(missing_ok=True)
        return target

    def renders(self) -> list[dict]:
        """The session's final renders, newest first."""
        return self.store.renders(self.id)

    def renders_of(self, index: int, population: Population | None = None) -> list[dict]:
        """The final renders of individual `index` (any status), newest first, each with its
        `progress` (fraction of rows done) and `path` / `partial_path` where there are files."""
        genome_id = (population or self.population)[index].id
        out = []
        for r in self.renders():
            if r["genome_id"] != genome_id:
                continue
            rows = sum(r["plan"][i][1] - r["plan"][i][0] for i in r["done"] if i < len(r["plan"]))
            out.append(
                {
                    **r,
                    "progress": 1.0 if r["status"] == "done" else rows / max(r["height"], 1),
                    "path": self.store.files / r["file"] if r["file"] else None,
                    "partial_path": self.store.files / r["partial"] if r["partial"] else None,
                }
            )
        return out

    def last_render(self, index: int, population: Population | None = None) -> dict | None:
        """The newest finished final render of individual `index` (its row and `path`), or None."""
        for r in self.renders_of(index, population):
            if r["status"] == "done" and r["path"] is not None and r["path"].exists():
                return r
        return None

    def partial_render_path(self, index: int) -> Path:
        """A fresh file for the image of a final render of `index` while it is in progress."""
        token = secrets.token_hex(4)
        return self.store.files / "renders" / f".partial-{self.population[index].id}-{token}.png"

    def default_render_size(self, long_side: int = 1280) -> tuple[int, int]:
        """A render size with the input's aspect ratio, `long_side` pixels on the longer side."""
        return render_size(self.input_aspect(), long_side)

    def input_aspect(self) -> float:
        """Width / height of the input (images) or of the default view (meshes: 4:3)."""
        canvas = self.canvas()
        extent = getattr(canvas, "extent", None)
        if extent is not None and not hasattr(canvas, "faces"):
            return float(extent[0]) / float(extent[1])
        return 4 / 3


#: Render size presets: name -> (long side in pixels, or a print's (long, short) at 300 dpi).
RENDER_PRESETS = {
    "screen (1920)": 1920,
    "preview (1280)": 1280,
    "4K (3840)": 3840,
    "A3 at 300 dpi": (4961, 3508),
    "A2 at 300 dpi": (7016, 4961),
}


def render_size(aspect: float, preset) -> tuple[int, int]:
    """(width, height) for a preset: a long side (the aspect kept), or a print sheet turned to
    the aspect's orientation."""
    if isinstance(preset, tuple):
        long, short = preset
        return (long, short) if aspect >= 1 else (short, long)
    long = int(preset)
    if aspect >= 1:
        return long, max(16, int(round(long / aspect)))
    return max(16, int(round(long * aspect))), long


def _farm_options(scheduler) -> dict:
    """Where a final render runs, as JSON for the store: a scheduler's name, or a cluster's
    BackendSpec (its kind and configuration file)."""
    from assemblage.render.farm import BackendSpec

    if isinstance(scheduler, BackendSpec) and scheduler.cluster is not None:
        config = scheduler.cluster_config
        return {
            "scheduler": None,
            "cluster": scheduler.cluster,
            "cluster_config": config if isinstance(config, dict) else str(config),
        }
    if isinstance(scheduler, BackendSpec):
        return {"scheduler": scheduler.scheduler or "local"}
    return {"scheduler": scheduler or "none"}


def preview_image(
    a: Assemblage,
    size: tuple[int, int],
    *,
    background: str = "black",
    msaa: int = 0,
    camera=None,
    model=None,
) -> np.ndarray:
    """(H, W, 3) uint8 preview: the instanced rasteriser (POV-Ray drafts where no OpenGL), with
    the source model `model` (a mesh canvas) drawn under the objects where given. With
    background "source" the empty pixels are the key colour SOURCE_KEY (`behind_source`)."""
    from assemblage.render.preview import render_preview

    colour = SOURCE_KEY if background == "source" else BACKGROUNDS[background]
    msaa = 0 if background == "source" else msaa
    return render_preview(a, size=size, camera=camera, background=colour, msaa=msaa, model=model)


#: The key colour behind the objects while the source is put in (exact pure magenta).
SOURCE_KEY = (1.0, 0.0, 1.0)


def source_backdrop(a: Assemblage, size: tuple[int, int], source: Path, dim: float = 0.35):
    """(H, W, 3) uint8: the source image, dimmed, where the default top-down view of `a` (the
    previews' and the final render's camera) shows the canvas, black elsewhere; all black for
    an assemblage that is not on an image."""
    w, h = int(size[0]), int(size[1])
    behind = np.zeros((h, w, 3), np.uint8)
    if a.canvas is not None and a.canvas.kind == "image" and a.canvas.bounds is not None:
        from assemblage.render.camera import Camera

        (left, bottom, _), (right, top, _) = a.canvas.bounds  # image top-left at (left, top)
        camera = Camera.for_assemblage(a, w / h)
        corners = np.array([[left, top, 0], [right, bottom, 0]], float)
        (x0, y0), (x1, y1) = camera.project(corners, (w, h))
        x0, x1 = sorted((int(round(x0)), int(round(x1))))
        y0, y1 = sorted((int(round(y0)), int(round(y1))))
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if cx1 > cx0 and cy1 > cy0:
            with Image.open(source) as src:
                fitted = np.asarray(src.convert("RGB").resize((x1 - x0, y1 - y0)), np.float32)
            part = fitted[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0] * dim
            behind[cy0:cy1, cx0:cx1] = part.astype(np.uint8)
    return behind


def behind_source(a: Assemblage, image: np.ndarray, source: Path, dim: float = 0.35) -> np.ndarray:
    """The preview `image` (H, W, 3) uint8 with its key-coloured empty pixels replaced by the
    source image, dimmed, where the top-down view shows the canvas (black elsewhere)."""
    h, w = image.shape[:2]
    empty = np.all(image == np.array([255, 0, 255], np.uint8), axis=-1)
    behind = source_backdrop(a, (w, h), source, dim)
    return np.where(empty[..., None], behind, image)


def over(image: np.ndarray, backdrop: np.ndarray | None) -> np.ndarray:
    """An (H, W, 3) uint8 copy of a render: an RGBA one (straight alpha, as POV-Ray writes it)
    composited over `backdrop` (H, W, 3) uint8 (black where None), an RGB one as it is."""
    image = np.asarray(image)
    if image.shape[-1] != 4:
        return np.array(image[..., :3])
    alpha = image[..., 3:].astype(np.float32) / 255.0
    behind = 0.0 if backdrop is None else backdrop.astype(np.float32)
    out = image[..., :3].astype(np.float32) * alpha + behind * (1.0 - alpha)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _picks(choices: dict) -> dict | None:
    """The Breeder's picks from a stored generation's choices (None: not bred from picks)."""
    if "parents" not in choices:
        return None
    rep = choices.get("replicate")
    return {
        "select": [int(i) for i in choices.get("parents") or ()],
        "keep": [int(i) for i in choices.get("keep") or ()],
        "lock": list(choices.get("locked") or ()),
        "replicate": None if rep is None else [int(rep[0]), str(rep[1])],
    }


def _png_bytes(image: np.ndarray, *, fast: bool = False, level: int | None = None) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 image; `fast` (previews, made while a person waits)
    compresses at zlib level 1, about five times faster for files a third larger; `level`
    sets the zlib level (0: stored, what a large view is written as: 1280×960 at level 1
    took 0.4–0.7 s of the lightbox's wait, stored 0.1–0.2 s). Levels 0 and 1 are written here
    without row filters (`_plain_png`), higher ones by Pillow (which picks a filter per row)."""
    level = (1 if fast else 6) if level is None else int(level)
    image = np.asarray(image)
    if level <= 1 and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
        return _plain_png(image, level)
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=level)
    return buffer.getvalue()


def _plain_png(image: np.ndarray, level: int) -> bytes:
    """An 8-bit RGB PNG of `image` (H, W, 3) uint8, every row unfiltered, deflated at zlib
    `level`: a 320×240 preview in ~3 ms where Pillow's encoder took ~11 ms (its per-row filter
    search; the files are as large for the studio's previews) — nine a generation."""
    height, width = image.shape[:2]
    rows = np.zeros((height, 1 + 3 * width), np.uint8)  # each row: filter type 0, its pixels
    rows[:, 1:] = image.reshape(height, -1)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB, no interlace
    idat = zlib.compress(rows.data, level)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    )


def _jpeg_bytes(image: np.ndarray, quality: int = DRAFT_QUALITY) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 image (a large view's draft: 1280×960 in ~10 ms and
    ~0.35 MB, where a stored PNG took 0.15–0.25 s and 3.7 MB for the browser to fetch)."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="JPEG", quality=int(quality))
    return buffer.getvalue()


def _read_upload(path: Path) -> bytes:
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    size = path.stat().st_size
    if size > MAX_UPLOAD:
        raise InputError(
            f"{path}: {size:,} bytes is larger than the upload limit of {MAX_UPLOAD:,}"
        )
    return path.read_bytes()


def _validate_input(store: Store, data: bytes, suffix: str, **options) -> None:
    """Open the bytes as an input of that type (in a private temporary folder), else InputError;
    `options` go to `open_canvas` (placement, up, progress, cancel): a mesh's preparation is
    cached by its content, so opening the stored input later is quick."""
    with tempfile.TemporaryDirectory(dir=store.files) as tmp:
        p = Path(tmp) / f"upload{suffix}"
        p.write_bytes(data)
        try:
            open_canvas(p, **options)
        except PreparationCancelled:
            raise
        except InputError as e:
            raise InputError(str(e).replace(str(p), "the uploaded file")) from None


def import_session(store: Store, doc, *, name: str | None = None) -> str:
    """Check an exported session (settings, selections) and import it into `store`."""
    from assemblage.store import EXPORT_FORMAT, check_import_counts, input_suffixes

    if not isinstance(doc, dict) or doc.get("format") != EXPORT_FORMAT:
        raise StoreError(f"not an exported session (expected format {EXPORT_FORMAT!r})")
    check_import_counts(doc)
    try:
        StudioSettings.from_dict(doc.get("settings"))
        inp = doc["input"]
        suffix = str(inp["suffix"]).lower()
        if suffix not in input_suffixes():
            raise StoreError(
                f"the embedded input has type {suffix[:12]!r}, not an image or mesh "
                f"({' '.join(sorted(input_suffixes()))})"
            )
        try:
            data = base64.b64decode(inp["data"], validate=True)
        except (binascii.Error, ValueError):
            raise StoreError("the embedded input file is not valid base64") from None
        _validate_input(store, data, suffix)  # the same openers as an upload
        for g in doc["generations"]:
            size = len(g["individuals"])
            try:
                Selection.from_dict(g.get("selection") or {}).validate(size)
            except AssemblageError as e:
                raise StoreError(f"generation {g.get('number')}: {e}") from None
    except (KeyError, TypeError) as e:
        raise StoreError(
            f"the exported session is incomplete or damaged ({type(e).__name__}: {e})"
        ) from None
    except StoreError:
        raise
    except AssemblageError as e:
        raise StoreError(f"the exported session is not valid: {e}") from None
    return store.import_session(doc, name=name)
