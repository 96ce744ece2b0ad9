"""The studio's logic, without any UI: one breeding session backed by the store.

Every method that changes something commits it to the store before returning, so the UI can
show the result knowing it is on disk. Heavy work (assembling, previews, final renders) is
done by methods that are safe to call from a worker thread.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import io
import json
import secrets
import tempfile
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from PIL import Image

from assemblage.assemble import Assemblage, assemble
from assemblage.canvas import open_canvas
from assemblage.canvas.image import SUFFIXES as IMAGE_SUFFIXES
from assemblage.canvas.meshio import SUFFIXES as MESH_SUFFIXES
from assemblage.errors import AssemblageError, InputError
from assemblage.evolution import BreedingSettings, Population, Selection
from assemblage.fileio import write_atomic
from assemblage.genome import CHROMOSOMES, Genome, check_chromosome
from assemblage.library import LibraryError, LibraryObject, ObjectLibrary, load_mesh
from assemblage.store import GenerationInfo, Store, StoreError

#: Largest upload accepted, in bytes.
MAX_UPLOAD = 64 * 1024 * 1024


@dataclass(frozen=True)
class StudioSettings:
    """What a person can set for a session (paper: population 9, crossover 0.25, mutation 0.01)."""

    population: int = 9
    n: int = 128
    size_max: float = 2.0
    crossover: float = 0.25
    mutation: float = 0.01
    avg_window: int = 5
    seed: int | None = None
    preview: tuple[int, int] = (320, 240)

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
        ]
        for ok, message in checks:
            if not ok:
                raise AssemblageError(message)
        object.__setattr__(self, "preview", tuple(int(v) for v in self.preview))

    def breeding(self) -> BreedingSettings:
        return BreedingSettings(crossover=self.crossover, mutation=self.mutation)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> StudioSettings:
        """Settings from stored JSON, each value converted to its type (AssemblageError if not)."""
        if not isinstance(d, dict):
            raise AssemblageError("settings must be an object")
        types = {
            "population": int,
            "n": int,
            "size_max": float,
            "crossover": float,
            "mutation": float,
            "avg_window": int,
        }
        known = {}
        try:
            for key, value in d.items():
                if key in types:
                    if isinstance(value, bool) or not isinstance(value, (int, float)):
                        raise TypeError(key)
                    known[key] = types[key](value)
                elif key == "seed":
                    known[key] = None if value is None else int(value)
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
        self._canvas_input: int | None = None
        self._assemblages: dict[tuple, Assemblage] = {}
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
        population = Population.random(settings.population, seed=seed, settings=settings.breeding())
        store.create_session(
            name,
            input_id=input_id,
            settings=replace(settings, seed=seed).to_dict(),
            library=(library or ObjectLibrary.default()).to_dict(),
            population=population,
        )
        return cls(store, name)

    def reload(self) -> None:
        """Read the session's state from the store (after another process changed it)."""
        with self._lock:
            row = self.store.session(self.name)
            self.id = row["id"]
            self.settings = StudioSettings.from_dict(row["settings"])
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
            if self._canvas is None or self._canvas_input != input_id:
                self._canvas = open_canvas(self.store.input_path(input_id))
                self._canvas_input = input_id
            return self._canvas

    def library(self, doc: dict | None = None) -> ObjectLibrary:
        """The session's object library (or the one `doc` describes); its meshes must live in
        the store's files."""
        from assemblage.assemble import _library_from_doc

        doc = self.library_doc if doc is None else doc
        root = self.store.files.resolve()
        for entry in doc.get("objects", []):
            if "mesh" in entry and root not in Path(entry["mesh"]).resolve().parents:
                raise StoreError(
                    f"library mesh {Path(entry['mesh']).name!r} is not kept in the session store"
                )
        return _library_from_doc(doc)

    def set_input(self, data: bytes, filename: str) -> None:
        """Switch the session to another input, keeping the population (paper: generalisation)."""
        if len(data) > MAX_UPLOAD:
            raise InputError(
                f"{filename!r}: {len(data):,} bytes is larger than the upload limit "
                f"of {MAX_UPLOAD:,}"
            )
        suffix = validated_suffix(filename)
        _validate_input(self.store, data, suffix)
        input_id = self.store.add_input(data, filename, suffix)
        self.store.set_input(self.name, input_id)
        self.reload()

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
        self.store.set_selection(self.generation_id, selection)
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
    def breed(self, seed: int | None = None) -> int:
        """Make the next generation from the current choices; it becomes the current one."""
        with self._lock:
            sel = self.selection
            seed = secrets.randbits(63) if seed is None else seed
            nxt = self.population.breed(
                sel, seed=seed, size=self.settings.population, settings=self.settings.breeding()
            )
            choices = {**sel.to_dict(), "seed": seed, "from_generation": self.population.generation}
            gid = self.store.add_generation(
                self.id,
                nxt,
                parent_id=self.generation_id,
                choices=choices,
                # The locks carry over: the person keeps evolving the same chromosomes.
                selection=Selection(locked=sel.locked),
                make_current=True,
            )
            self.reload()
            return gid

    def restart(self, seed: int | None = None) -> int:
        """A new random population (a new root of the history); it becomes the current one."""
        with self._lock:
            pop = Population.random(
                self.settings.population, seed=seed, settings=self.settings.breeding()
            )
            gid = self.store.add_generation(
                self.id,
                pop,
                parent_id=None,
                choices={"operator": "random", "seed": pop.seed},
                make_current=True,
            )
            self.reload()
            return gid

    def goto(self, generation_id: int) -> None:
        """Go back (or forward) to any generation; breeding from it starts a branch."""
        info = self.store.generation(generation_id)
        if info.id not in {g.id for g in self.history()}:
            raise StoreError(f"generation {generation_id} is not part of session {self.name!r}")
        self.store.set_current_generation(self.id, generation_id)
        self.reload()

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
                self.store.input_info(state.input_id)["sha256"],
                s.n,
                s.size_max,
                s.avg_window,
                state.library_doc,
                *extra,
            ]
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    def assemblage(
        self, index: int, population: Population | None = None, *, state: _State | None = None
    ) -> Assemblage:
        population = population or self.population
        genome = population[index]
        state = state or self._state()
        key = self._key(genome, state=state)
        with self._lock:
            if key in self._assemblages:
                return self._assemblages[key]
        s = state.settings
        a = assemble(
            genome,
            self.canvas(state.input_id),
            self.library(state.library_doc),
            s.n,
            size_max=s.size_max,
            avg_window=s.avg_window,
        )
        _ = a.coverage
        with self._lock:
            if len(self._assemblages) > 64:
                self._assemblages.clear()
            self._assemblages[key] = a
        return a

    def preview_path(self, index: int, population: Population | None = None) -> tuple[Path, dict]:
        """A PNG preview of individual `index` (cached on disk) and its stats (count, coverage)."""
        population = population or self.population
        genome = population[index]
        state = self._state()
        key = self._key(genome, list(state.settings.preview), state=state)
        folder = self.store.files / "previews"
        png, meta = folder / f"{key}.png", folder / f"{key}.json"
        if png.exists() and meta.exists():
            return png, json.loads(meta.read_text())
        a = self.assemblage(index, population, state=state)
        image = preview_image(a, state.settings.preview)
        folder.mkdir(parents=True, exist_ok=True)
        write_atomic(png, _png_bytes(image))
        stats = {"count": a.count, "coverage": a.coverage}
        write_atomic(meta, json.dumps(stats).encode())
        return png, stats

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

    def export(self, index: int, suffix: str) -> Path:
        """A download of individual `index`: `.json` genome, `.png` preview, `.pov`, `.glb`,
        `.usdc`, …"""
        genome = self.population[index]
        folder = self.store.files / "exports"
        folder.mkdir(parents=True, exist_ok=True)
        stem = f"{self.name.replace(' ', '_')}-g{self.population.generation}-{index:02d}"
        path = folder / f"{stem}-{genome.id}{suffix}"
        if suffix == ".json":
            genome.save(path)
        elif suffix == ".png":
            src, _ = self.preview_path(index)
            write_atomic(path, src.read_bytes())
        elif suffix == ".pov":
            from assemblage.render.povray import write_scene

            write_scene(self.assemblage(index), path, size=(1280, 720))
        elif suffix in (".glb", ".usdc", ".usda", ".obj", ".ply", ".stl"):
            from assemblage.export import export

            export(self.assemblage(index), path)
        else:
            raise AssemblageError(f"no download of type {suffix!r}")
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
        scheduler: str | None = None,
        on_slice: Callable | None = None,
        cancel: threading.Event | None = None,
    ) -> Path:
        """Render individual `index` with POV-Ray in slices on the farm (`scheduler`: "none" —
        threads of this process —, "local", "tcp://…"); recorded in the store.

        `on_slice(index, (start, stop), image_so_far)` reports each merged slice; setting
        `cancel` stops the render (RenderCancelled) and leaves no POV-Ray process behind.
        """
        from assemblage.render.farm import BackendSpec
        from assemblage.render.final import render_final
        from assemblage.render.request import RenderRequest

        genome = self.population[index]
        rid = self.store.add_render(
            self.id, self.generation_id, index, genome.id, size[0], size[1], quality
        )
        relative = f"renders/{rid:05d}-{genome.id}-{size[0]}x{size[1]}-{quality}.png"
        target = self.store.files / relative
        try:
            render_final(
                self.assemblage(index),
                target,
                RenderRequest(size=size, quality=quality, slices=slices),
                backend=BackendSpec(scheduler or "none"),
                on_slice=on_slice,
                cancel=cancel,
            )
        except BaseException as e:
            cancelled = cancel is not None and cancel.is_set()
            self.store.finish_render(
                rid, "cancelled" if cancelled else "failed", message=str(e)[:500]
            )
            raise
        self.store.finish_render(rid, "done", file=relative)
        return target

    def renders(self) -> list[dict]:
        """The session's final renders, newest first."""
        return self.store.renders(self.id)

    def last_render(self, index: int) -> dict | None:
        """The newest finished final render of individual `index` (its row and `path`), or None."""
        genome_id = self.population[index].id
        for r in self.renders():
            if r["genome_id"] == genome_id and r["status"] == "done":
                return {**r, "path": self.store.files / r["file"]}
        return None

    def partial_render_path(self, index: int) -> Path:
        """A fresh file for the image of a final render of `index` while it is in progress."""
        token = secrets.token_hex(4)
        return self.store.files / "renders" / f".partial-{self.population[index].id}-{token}.png"


def preview_image(a: Assemblage, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 preview: the instanced rasteriser (POV-Ray drafts where no OpenGL)."""
    from assemblage.render.preview import render_preview

    return render_preview(a, size=size)


def _png_bytes(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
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


def _validate_input(store: Store, data: bytes, suffix: str) -> None:
    """Open the bytes as an input of that type (in a private temporary folder), else InputError."""
    with tempfile.TemporaryDirectory(dir=store.files) as tmp:
        p = Path(tmp) / f"upload{suffix}"
        p.write_bytes(data)
        try:
            open_canvas(p)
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
