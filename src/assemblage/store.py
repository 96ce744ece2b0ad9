"""SQLite persistence of studio sessions: inputs, settings, generations, selections, renders.

One database file (WAL mode) plus a folder of content-addressed files (inputs, renders). Schema
changes are named, ordered migrations recorded in `schema_migrations`. Every change happens inside
`Store.atomic()`, a single-writer transaction, so each user action is on disk before the studio
shows its result; killing the process at any moment leaves the last committed state.

All SQL lives in this module: the studio and the CLI change a session only through `Store`'s
methods (`add_generation(..., selection=, make_current=True)`, `set_current_generation`,
`set_selection`, `set_input` / `set_settings` / `set_library`, `add_render` /
`render_progress` / `finish_render`, `push_undo` / `drop_undo`, `delete_generations`,
`set_breeder_state`), each one
transaction; nested calls join the caller's.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import os
import re
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from assemblage.errors import AssemblageError, StoreError
from assemblage.evolution import BreedingSettings, Population, Selection
from assemblage.genome import Genome

__all__ = ["EXPORT_FORMAT", "GenerationInfo", "Selection", "Store", "StoreError", "default_folder"]

EXPORT_FORMAT = "assemblage-session/1"
#: Most generations, and most individuals in one generation, that an imported session may hold.
MAX_IMPORT_GENERATIONS = 10_000
MAX_IMPORT_INDIVIDUALS = 64
#: Largest exported-session file read (its input and library meshes are embedded), bytes.
MAX_EXPORT_BYTES = 1024 * 1024 * 1024
#: Seeds are stored as SQLite integers: 0 ≤ seed < 2**63.
MAX_SEED = 2**63 - 1
_INSERT_SESSION = (
    "INSERT INTO sessions (name, input_id, settings, library, created, updated) "
    "VALUES (?, ?, ?, ?, ?, ?)"
)
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.-]{0,63}")

MIGRATIONS: list[tuple[str, str]] = [
    (
        "0001-initial",
        """
        CREATE TABLE inputs (
            id INTEGER PRIMARY KEY,
            sha256 TEXT NOT NULL UNIQUE,
            filename TEXT NOT NULL,          -- the name the person gave (display only)
            suffix TEXT NOT NULL,            -- validated extension, e.g. '.png'
            bytes INTEGER NOT NULL,
            created REAL NOT NULL
        );
        CREATE TABLE sessions (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE,
            input_id INTEGER REFERENCES inputs(id),
            settings TEXT NOT NULL,          -- JSON: n, size_max, crossover, mutation, ...
            library TEXT NOT NULL,           -- JSON: ObjectLibrary.to_dict()
            current_generation INTEGER,      -- generations.id
            created REAL NOT NULL,
            updated REAL NOT NULL
        );
        CREATE TABLE generations (
            id INTEGER PRIMARY KEY,
            session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
            number INTEGER NOT NULL,         -- 0 if random, else parent's + 1
            parent_id INTEGER REFERENCES generations(id),
            seed INTEGER,
            choices TEXT NOT NULL,           -- JSON: what the person chose to make it
            created REAL NOT NULL
        );
        CREATE TABLE individuals (
            id INTEGER PRIMARY KEY,
            generation_id INTEGER NOT NULL REFERENCES generations(id) ON DELETE CASCADE,
            idx INTEGER NOT NULL,
            genome_id TEXT NOT NULL,
            genome TEXT NOT NULL,            -- JSON genome document
            operator TEXT NOT NULL,
            parents TEXT NOT NULL,           -- JSON list of genome ids
            UNIQUE (generation_id, idx)
        );
        CREATE TABLE selections (
            generation_id INTEGER PRIMARY KEY REFERENCES generations(id) ON DELETE CASCADE,
            parents TEXT NOT NULL,           -- JSON list of indices
            keep TEXT NOT NULL,              -- JSON list of indices
            locked TEXT NOT NULL,            -- JSON list of chromosome names
            replicate TEXT,                  -- JSON [index, chromosome] or null
            updated REAL NOT NULL
        );
        CREATE TABLE renders (
            id INTEGER PRIMARY KEY,
            session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
            generation_id INTEGER NOT NULL REFERENCES generations(id) ON DELETE CASCADE,
            idx INTEGER NOT NULL,
            genome_id TEXT NOT NULL,
            width INTEGER NOT NULL,
            height INTEGER NOT NULL,
            quality TEXT NOT NULL,
            status TEXT NOT NULL,            -- running | done | failed | cancelled
            file TEXT,                       -- relative to the store's files folder
            message TEXT,
            created REAL NOT NULL
        );
        CREATE INDEX generations_by_session ON generations(session_id, number);
    """,
    ),
    (
        "0002-render-progress-and-undo",
        """
        ALTER TABLE renders ADD COLUMN plan TEXT;        -- JSON [[start, stop], ...] row slices
        ALTER TABLE renders ADD COLUMN done TEXT;        -- JSON list of finished slice indices
        ALTER TABLE renders ADD COLUMN partial TEXT;     -- the image so far, relative file
        ALTER TABLE renders ADD COLUMN options TEXT;     -- JSON: background, scheduler, ...
        ALTER TABLE renders ADD COLUMN updated REAL;
        CREATE TABLE undo_log (
            id INTEGER PRIMARY KEY,
            session_id INTEGER NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
            kind TEXT NOT NULL,              -- selection | breed | goto
            generation_id INTEGER,           -- where the change happened
            before TEXT NOT NULL,            -- JSON: what undo restores
            created REAL NOT NULL
        );
        CREATE INDEX undo_by_session ON undo_log(session_id, id);
    """,
    ),
    (
        "0003-breeder-state",
        """
        ALTER TABLE generations ADD COLUMN features TEXT;  -- JSON (size, F) phenotype features
        ALTER TABLE generations ADD COLUMN report TEXT;    -- JSON: the breeder's screening report
    """,
    ),
]

#: Statuses of a final render; "interrupted" ones (cut off by a restart) can be resumed.
RENDER_STATUSES = ("running", "done", "failed", "cancelled", "interrupted")


def check_name(name: str) -> str:
    """A session name: letters, digits, space, `_ . -`, at most 64 characters."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise StoreError(
            f"session name {name!r} must be 1–64 letters, digits, spaces or _ . - "
            "(starting with a letter or digit)"
        )
    return name


@dataclass(frozen=True)
class GenerationInfo:
    id: int
    number: int
    parent_id: int | None
    seed: int | None
    choices: dict
    created: float


class Store:
    """The studio's database and files.

    Parameters
    ----------
    folder : where `studio.sqlite3` and `files/` live (created if missing).
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.files = self.folder / "files"
        self.files.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / "studio.sqlite3"
        self._lock = threading.RLock()
        with _database_errors(self.path):
            self._db = sqlite3.connect(
                self.path, check_same_thread=False, isolation_level=None, timeout=30
            )
            self._db.row_factory = sqlite3.Row
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA foreign_keys=ON")
        self._migrate()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- transactions ------------------------------------------------------------------------
    @contextlib.contextmanager
    def atomic(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (nested calls join the outer one).

        An error inside it rolls it back and is raised as it was (SQLite's own errors as a
        StoreError), also where SQLite has already rolled the transaction back itself.
        """
        with self._lock:
            if self._db.in_transaction:
                yield self._db
                return
            with _database_errors(self.path):
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    yield self._db
                except BaseException:
                    if self._db.in_transaction:  # SQLite may have rolled back already (disk full)
                        with contextlib.suppress(sqlite3.Error):
                            self._db.execute("ROLLBACK")
                    raise
                self._db.execute("COMMIT")

    def _query(self, sql: str, args: Sequence[Any] = ()) -> list[sqlite3.Row]:
        with self._lock, _database_errors(self.path):
            return self._db.execute(sql, args).fetchall()

    def _migrate(self) -> None:
        with self.atomic() as db:
            db.execute(
                "CREATE TABLE IF NOT EXISTS schema_migrations "
                "(name TEXT PRIMARY KEY, applied REAL NOT NULL)"
            )
            done = {r["name"] for r in db.execute("SELECT name FROM schema_migrations")}
            for name, sql in MIGRATIONS:
                if name not in done:
                    for statement in (s.strip() for s in sql.split(";")):
                        if statement:
                            db.execute(statement)
                    db.execute("INSERT INTO schema_migrations VALUES (?, ?)", (name, time.time()))

    def migrations(self) -> list[str]:
        return [r["name"] for r in self._query("SELECT name FROM schema_migrations ORDER BY name")]

    # -- inputs ------------------------------------------------------------------------------
    def add_input(self, data: bytes, filename: str, suffix: str) -> int:
        """Keep an input file (content-addressed); returns its id. `suffix` must be validated."""
        if not re.fullmatch(r"\.[a-z0-9]{1,6}", suffix):
            raise StoreError(f"bad file suffix {suffix!r}")
        digest = hashlib.sha256(data).hexdigest()
        target = self.files / "inputs" / f"{digest}{suffix}"
        target.parent.mkdir(parents=True, exist_ok=True)
        if not target.exists():
            tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}-{threading.get_ident()}")
            tmp.write_bytes(data)
            os.replace(tmp, target)
        display = re.sub(r"[\x00-\x1f/\\]", "_", str(filename))[-120:] or "input"
        with self.atomic() as db:
            row = db.execute("SELECT id FROM inputs WHERE sha256 = ?", (digest,)).fetchone()
            if row:
                return int(row["id"])
            cur = db.execute(
                "INSERT INTO inputs (sha256, filename, suffix, bytes, created) "
                "VALUES (?, ?, ?, ?, ?)",
                (digest, display, suffix, len(data), time.time()),
            )
            return int(cur.lastrowid)

    def input_path(self, input_id: int) -> Path:
        row = self._one(
            "SELECT sha256, suffix FROM inputs WHERE id = ?", (input_id,), f"no input {input_id}"
        )
        return self.files / "inputs" / f"{row['sha256']}{row['suffix']}"

    def input_info(self, input_id: int) -> dict:
        return dict(
            self._one("SELECT * FROM inputs WHERE id = ?", (input_id,), f"no input {input_id}")
        )

    # -- sessions ----------------------------------------------------------------------------
    def create_session(
        self, name: str, *, input_id: int, settings: dict, library: dict, population: Population
    ) -> int:
        """A new session whose generation 0 is `population`."""
        check_name(name)
        now = time.time()
        with self.atomic() as db:
            if db.execute("SELECT 1 FROM sessions WHERE name = ?", (name,)).fetchone():
                raise StoreError(f"a session named {name!r} exists already")
            cur = db.execute(
                _INSERT_SESSION,
                (name, input_id, json.dumps(settings), json.dumps(library), now, now),
            )
            sid = int(cur.lastrowid)
            self.add_generation(
                sid, population, parent_id=None, choices={"operator": "random"}, make_current=True
            )
        return sid

    def session(self, name: str) -> dict:
        row = self._one(
            "SELECT * FROM sessions WHERE name = ?", (name,), f"no session named {name!r}"
        )
        d = dict(row)
        d["settings"] = json.loads(d["settings"])
        d["library"] = json.loads(d["library"])
        return d

    def has_session(self, name: str) -> bool:
        return bool(self._query("SELECT 1 FROM sessions WHERE name = ?", (name,)))

    def sessions(self) -> list[dict]:
        rows = self._query(
            "SELECT s.name, s.created, s.updated, i.filename AS input, "
            "(SELECT COUNT(*) FROM generations g WHERE g.session_id = s.id) AS generations, "
            "(SELECT number FROM generations g WHERE g.id = s.current_generation) AS current "
            "FROM sessions s LEFT JOIN inputs i ON i.id = s.input_id ORDER BY s.updated DESC"
        )
        return [dict(r) for r in rows]

    def update_session(self, name: str, **fields) -> None:
        """Set `input_id`, `settings` (dict), `library` (dict) or `current_generation`, in one
        transaction."""
        allowed = {"input_id", "settings", "library", "current_generation"}
        if set(fields) - allowed:
            raise StoreError(f"cannot update {sorted(set(fields) - allowed)}")
        current = fields.pop("current_generation", None)
        sets, args = [], []
        for k, v in fields.items():
            sets.append(f"{k} = ?")
            args.append(json.dumps(v) if k in ("settings", "library") else v)
        with self.atomic() as db:
            sid = self._session_id(name)
            if current is not None:
                self.set_current_generation(sid, current)
            db.execute(
                f"UPDATE sessions SET {', '.join([*sets, 'updated = ?'])} WHERE id = ?",
                (*args, time.time(), sid),
            )

    def set_input(self, name: str, input_id: int) -> None:
        """Switch session `name` to the input `input_id` (its generations stay)."""
        self.update_session(name, input_id=input_id)

    def set_settings(self, name: str, settings: dict) -> None:
        """Replace the settings of session `name`."""
        self.update_session(name, settings=settings)

    def set_library(self, name: str, library: dict) -> None:
        """Replace the object library (`ObjectLibrary.to_dict()`) of session `name`."""
        self.update_session(name, library=library)

    def set_current_generation(self, session_id: int, generation_id: int) -> None:
        """Make `generation_id` (one of the session's) the one the session shows and breeds from."""
        with self.atomic() as db:
            cur = db.execute(
                "UPDATE sessions SET current_generation = ?, updated = ? WHERE id = ? "
                "AND EXISTS (SELECT 1 FROM generations WHERE id = ? AND session_id = ?)",
                (generation_id, time.time(), session_id, generation_id, session_id),
            )
            if cur.rowcount != 1:
                raise StoreError(f"generation {generation_id} is not part of session {session_id}")

    def _session_id(self, name: str) -> int:
        return int(
            self._one(
                "SELECT id FROM sessions WHERE name = ?", (name,), f"no session named {name!r}"
            )["id"]
        )

    def delete_session(self, name: str) -> None:
        with self.atomic() as db:
            db.execute("DELETE FROM sessions WHERE name = ?", (name,))

    # -- generations -------------------------------------------------------------------------
    def add_generation(
        self,
        session_id: int,
        population: Population,
        *,
        parent_id: int | None,
        choices: dict,
        selection: Selection | None = None,
        make_current: bool = False,
        undoable: bool = False,
        features: Sequence[Sequence[float]] | None = None,
        report: dict | None = None,
    ) -> int:
        """Record a generation, its individuals and its pending `selection` (default: none), and
        with `make_current` make it the session's current one, all in one transaction; returns
        the generation id. `undoable` remembers the breed for undo (back to `parent_id`).
        `features` (size, F) and `report` are the Breeder's account of it (`breeder_state`)."""
        with self.atomic() as db:
            cur = db.execute(
                "INSERT INTO generations (session_id, number, parent_id, seed, choices, created, "
                "features, report) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    session_id,
                    population.generation,
                    parent_id,
                    population.seed,
                    json.dumps(choices),
                    time.time(),
                    _features_json(features),
                    None if report is None else json.dumps(report),
                ),
            )
            gid = int(cur.lastrowid)
            db.executemany(
                "INSERT INTO individuals (generation_id, idx, genome_id, genome, operator, "
                "parents) VALUES (?, ?, ?, ?, ?, ?)",
                [
                    (
                        gid,
                        i,
                        g.id,
                        json.dumps(g.to_dict()),
                        str(g.meta.get("operator", "")),
                        json.dumps(g.meta.get("parents", [])),
                    )
                    for i, g in enumerate(population)
                ],
            )
            db.execute(
                "INSERT INTO selections (generation_id, parents, keep, locked, replicate, updated) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (gid, *_selection_columns(selection or Selection()), time.time()),
            )
            db.execute("UPDATE sessions SET updated = ? WHERE id = ?", (time.time(), session_id))
            if make_current:
                self.set_current_generation(session_id, gid)
            if undoable:
                self.push_undo(session_id, "breed", gid, {"generation": parent_id})
        return gid

    def generation(self, generation_id: int) -> GenerationInfo:
        r = self._one(
            "SELECT * FROM generations WHERE id = ?",
            (generation_id,),
            f"no generation {generation_id}",
        )
        return GenerationInfo(
            r["id"], r["number"], r["parent_id"], r["seed"], json.loads(r["choices"]), r["created"]
        )

    def generations(self, session_id: int) -> list[GenerationInfo]:
        rows = self._query(
            "SELECT * FROM generations WHERE session_id = ? ORDER BY id", (session_id,)
        )
        return [
            GenerationInfo(
                r["id"],
                r["number"],
                r["parent_id"],
                r["seed"],
                json.loads(r["choices"]),
                r["created"],
            )
            for r in rows
        ]

    def population(
        self, generation_id: int, settings: BreedingSettings | None = None
    ) -> Population:
        info = self.generation(generation_id)
        rows = self._query(
            "SELECT genome FROM individuals WHERE generation_id = ? ORDER BY idx", (generation_id,)
        )
        genomes = tuple(
            Genome.from_dict(json.loads(r["genome"]), source=f"generation {info.number}")
            for r in rows
        )
        return Population(genomes, info.number, info.seed, settings or BreedingSettings())

    def breeder_state(self, session_id: int) -> dict[int, dict]:
        """The Breeder's state of each generation of a session: generation id -> {"features":
        (size, F) list of lists or None (not yet computed: an old store's), "report": dict}."""
        rows = self._query(
            "SELECT id, features, report FROM generations WHERE session_id = ? ORDER BY id",
            (session_id,),
        )
        return {
            r["id"]: {
                "features": None if r["features"] is None else json.loads(r["features"]),
                "report": {} if r["report"] is None else json.loads(r["report"]),
            }
            for r in rows
        }

    def generation_report(self, generation_id: int) -> dict:
        """The Breeder's screening report of one generation ({} when it has none)."""
        r = self._one(
            "SELECT report FROM generations WHERE id = ?",
            (generation_id,),
            f"no generation {generation_id}",
        )
        return {} if r["report"] is None else json.loads(r["report"])

    def set_breeder_state(
        self,
        generation_id: int,
        features: Sequence[Sequence[float]] | None,
        report: dict | None = None,
    ) -> None:
        """Record the Breeder's phenotype features (size, F) of a generation (one bred before the
        Breeder, or generation 0 of a new session) and, when given, its screening report."""
        with self.atomic() as db:
            db.execute(
                "UPDATE generations SET features = ? WHERE id = ?",
                (_features_json(features), generation_id),
            )
            if report is not None:
                db.execute(
                    "UPDATE generations SET report = ? WHERE id = ?",
                    (json.dumps(report), generation_id),
                )

    def find_individual(self, session_id: int, genome_id: str) -> tuple[int, int] | None:
        """(generation id, index) of the first individual with this genome id in the session."""
        rows = self._query(
            "SELECT i.generation_id, i.idx FROM individuals i "
            "JOIN generations g ON g.id = i.generation_id "
            "WHERE g.session_id = ? AND i.genome_id = ? ORDER BY g.id LIMIT 1",
            (session_id, genome_id),
        )
        return (rows[0]["generation_id"], rows[0]["idx"]) if rows else None

    # -- selections --------------------------------------------------------------------------
    def selection(self, generation_id: int) -> Selection:
        r = self._one(
            "SELECT * FROM selections WHERE generation_id = ?",
            (generation_id,),
            f"no generation {generation_id}",
        )
        fields = ("parents", "keep", "locked", "replicate")
        return Selection.from_dict({k: json.loads(r[k]) for k in fields if r[k] is not None})

    def set_selection(
        self, generation_id: int, selection: Selection, *, undo_session: int | None = None
    ) -> None:
        """Record the person's pending choices on a generation (one column per field, JSON);
        with `undo_session`, the previous choices are remembered for that session's undo."""
        with self.atomic() as db:
            if undo_session is not None:
                before = self.selection(generation_id)
                if before == selection:
                    return
                self.push_undo(
                    undo_session, "selection", generation_id, {"selection": before.to_dict()}
                )
            cur = db.execute(
                "UPDATE selections SET parents = ?, keep = ?, locked = ?, replicate = ?, "
                "updated = ? WHERE generation_id = ?",
                (*_selection_columns(selection), time.time(), generation_id),
            )
            if cur.rowcount != 1:
                raise StoreError(f"no generation {generation_id}")

    # -- renders ---------------------------------------------------------------------------
    def add_render(
        self,
        session_id: int,
        generation_id: int,
        idx: int,
        genome_id: str,
        width: int,
        height: int,
        quality: str,
        *,
        plan: Sequence[tuple[int, int]] = (),
        options: dict | None = None,
    ) -> int:
        """Record a running final render and its row slices `plan` ((start, stop) each)."""
        now = time.time()
        with self.atomic() as db:
            cur = db.execute(
                "INSERT INTO renders (session_id, generation_id, idx, genome_id, width, height, "
                "quality, status, created, plan, done, options, updated) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, 'running', ?, ?, '[]', ?, ?)",
                (
                    session_id,
                    generation_id,
                    idx,
                    genome_id,
                    width,
                    height,
                    quality,
                    now,
                    json.dumps([[int(a), int(b)] for a, b in plan]),
                    json.dumps(options or {}),
                    now,
                ),
            )
            return int(cur.lastrowid)

    def render_progress(self, render_id: int, done: Sequence[int], partial: str | None) -> None:
        """Record the finished slices of a render and the file of its image so far."""
        with self.atomic() as db:
            db.execute(
                "UPDATE renders SET done = ?, partial = ?, updated = ? WHERE id = ?",
                (json.dumps(sorted(int(i) for i in done)), partial, time.time(), render_id),
            )

    def restart_render(self, render_id: int) -> None:
        """Mark an interrupted render as running again (it is being resumed)."""
        with self.atomic() as db:
            cur = db.execute(
                "UPDATE renders SET status = 'running', message = NULL, updated = ? "
                "WHERE id = ? AND status = 'interrupted'",
                (time.time(), render_id),
            )
            if cur.rowcount != 1:
                raise StoreError(f"render {render_id} is not an interrupted render")

    def finish_render(
        self, render_id: int, status: str, file: str | None = None, message: str | None = None
    ) -> None:
        if status not in RENDER_STATUSES[1:]:
            raise StoreError(f"bad render status {status!r}")
        with self.atomic() as db:
            db.execute(
                "UPDATE renders SET status = ?, file = ?, message = ?, updated = ? WHERE id = ?",
                (status, file, message, time.time(), render_id),
            )

    def render(self, render_id: int) -> dict:
        """One render's row, `plan`, `done` and `options` decoded."""
        row = self._one(
            "SELECT * FROM renders WHERE id = ?", (render_id,), f"no render {render_id}"
        )
        return _render_row(row)

    def renders(self, session_id: int) -> list[dict]:
        return [
            _render_row(r)
            for r in self._query(
                "SELECT * FROM renders WHERE session_id = ? ORDER BY id DESC", (session_id,)
            )
        ]

    def recover_renders(self) -> int:
        """Mark renders left 'running' by a stopped server as interrupted (they can be resumed
        from their finished slices); returns how many."""
        with self.atomic() as db:
            return db.execute(
                "UPDATE renders SET status = 'interrupted', message = 'interrupted' "
                "WHERE status = 'running'"
            ).rowcount

    # -- undo --------------------------------------------------------------------------------
    def push_undo(self, session_id: int, kind: str, generation_id: int, before: dict) -> None:
        """Remember how to undo a change (`kind` selection, breed or goto) of a session."""
        with self.atomic() as db:
            db.execute(
                "INSERT INTO undo_log (session_id, kind, generation_id, before, created) "
                "VALUES (?, ?, ?, ?, ?)",
                (session_id, kind, generation_id, json.dumps(before), time.time()),
            )

    def last_undo(self, session_id: int) -> dict | None:
        """The newest undoable change of a session, or None."""
        rows = self._query(
            "SELECT * FROM undo_log WHERE session_id = ? ORDER BY id DESC LIMIT 1", (session_id,)
        )
        if not rows:
            return None
        d = dict(rows[0])
        d["before"] = json.loads(d["before"])
        return d

    def drop_undo(self, undo_id: int) -> None:
        with self.atomic() as db:
            db.execute("DELETE FROM undo_log WHERE id = ?", (undo_id,))

    def open_generation(self, session_id: int, generation_id: int) -> None:
        """Make `generation_id` current with an empty selection (a fresh start there), the jump
        and the selection it had remembered for undo; one transaction."""
        with self.atomic() as db:
            row = db.execute(
                "SELECT current_generation FROM sessions WHERE id = ?", (session_id,)
            ).fetchone()
            previous = None if row is None else row["current_generation"]
            if previous != generation_id:
                before = self.selection(generation_id).to_dict()
                self.push_undo(
                    session_id,
                    "goto",
                    generation_id,
                    {"generation": previous, "selection": before},
                )
            self.set_selection(generation_id, Selection())
            self.set_current_generation(session_id, generation_id)

    def undo(self, session_id: int) -> str | None:
        """Undo a session's newest undoable change in one transaction: a selection change (the
        old choices back, on their generation), a breed (back to the generation it was bred from,
        whose choices are still there; the bred one stays) or a jump in the history. Entries
        whose generations are gone are skipped. Returns the kind undone, or None."""
        with self.atomic() as db:
            known = {
                r["id"]
                for r in db.execute(
                    "SELECT id FROM generations WHERE session_id = ?", (session_id,)
                )
            }
            while True:
                last = self.last_undo(session_id)
                if last is None:
                    return None
                self.drop_undo(last["id"])
                before, gid = last["before"], last["generation_id"]
                if last["kind"] == "selection":
                    if gid not in known:
                        continue
                    self.set_current_generation(session_id, gid)
                    self.set_selection(gid, Selection.from_dict(before["selection"]))
                    return "selection"
                if before.get("generation") not in known:
                    continue
                if last["kind"] == "goto" and gid in known:
                    self.set_selection(gid, Selection.from_dict(before["selection"]))
                self.set_current_generation(session_id, before["generation"])
                return last["kind"]

    def delete_generations(self, session_id: int, generation_ids: Sequence[int]) -> None:
        """Delete generations of a session (a branch), their renders and undo entries."""
        ids = [int(g) for g in generation_ids]
        if not ids:
            return
        marks = ", ".join("?" * len(ids))
        with self.atomic() as db:
            current = db.execute(
                "SELECT current_generation FROM sessions WHERE id = ?", (session_id,)
            ).fetchone()
            if current is not None and current["current_generation"] in ids:
                raise StoreError("the current generation cannot be deleted; go elsewhere first")
            db.execute(
                f"DELETE FROM undo_log WHERE session_id = ? AND generation_id IN ({marks})",
                (session_id, *ids),
            )
            db.execute(
                f"UPDATE generations SET parent_id = NULL WHERE parent_id IN ({marks}) "
                f"AND id NOT IN ({marks})",
                (*ids, *ids),
            )
            db.execute(
                f"DELETE FROM generations WHERE session_id = ? AND id IN ({marks})",
                (session_id, *ids),
            )

    # -- export / import ---------------------------------------------------------------------
    def export_session(self, name: str) -> dict:
        """A self-contained JSON document of a session (the input file embedded)."""
        s = self.session(name)
        inputs = {}
        if s["input_id"] is not None:
            info = self.input_info(s["input_id"])
            inputs = {
                "filename": info["filename"],
                "suffix": info["suffix"],
                "sha256": info["sha256"],
                "data": base64.b64encode(self.input_path(s["input_id"]).read_bytes()).decode(),
            }
        generations = []
        for g in self.generations(s["id"]):
            pop = self.population(g.id)
            sel = self.selection(g.id)
            generations.append(
                {
                    "id": g.id,
                    "number": g.number,
                    "parent_id": g.parent_id,
                    "seed": g.seed,
                    "choices": g.choices,
                    "individuals": [ind.to_dict() for ind in pop],
                    "selection": sel.to_dict(),
                }
            )
        library = {"objects": []}
        for entry in s["library"].get("objects", []):
            entry = dict(entry)
            if "mesh" in entry:  # embed user meshes too, so the export is complete on its own
                data = Path(entry["mesh"]).read_bytes()
                entry.update(
                    mesh=Path(entry["mesh"]).name,
                    data=base64.b64encode(data).decode(),
                    sha256=hashlib.sha256(data).hexdigest(),
                )
            library["objects"].append(entry)
        return {
            "format": EXPORT_FORMAT,
            "name": s["name"],
            "settings": s["settings"],
            "library": library,
            "input": inputs,
            "current_generation": s["current_generation"],
            "generations": generations,
        }

    def import_session(self, doc: Any, *, name: str | None = None) -> str:
        """Recreate an exported session (under `name`, default its own); returns the name.

        Embedded library meshes are written into the store's files and the library made to point
        there; the studio's `import_session` checks settings and selections first.
        """
        if not isinstance(doc, dict) or doc.get("format") != EXPORT_FORMAT:
            raise StoreError(f"not an exported session (expected format {EXPORT_FORMAT!r})")
        name = check_name(name or doc.get("name", ""))
        check_import_counts(doc)
        try:
            for entry in doc["library"]["objects"]:
                _check_library_entry(entry)
            inp = doc["input"]
            data = base64.b64decode(inp["data"], validate=True)
            if hashlib.sha256(data).hexdigest() != inp["sha256"]:
                raise StoreError("the embedded input file does not match its checksum")
            suffix = str(inp["suffix"]).lower()
            if suffix not in input_suffixes():
                raise StoreError(
                    f"the embedded input has type {suffix[:12]!r}, not an image or mesh "
                    f"({' '.join(sorted(input_suffixes()))})"
                )
            generations = []  # every genome and selection checked before anything is written
            for g in doc["generations"]:
                genomes = tuple(
                    Genome.from_dict(d, source="imported session") for d in g["individuals"]
                )
                generations.append((g, genomes, _imported_selection(g, len(genomes))))
            doc = {
                **doc,
                "library": {
                    "objects": [self._import_library_entry(e) for e in doc["library"]["objects"]]
                },
            }
            with self.atomic() as db:
                if db.execute("SELECT 1 FROM sessions WHERE name = ?", (name,)).fetchone():
                    raise StoreError(f"a session named {name!r} exists already")
                input_id = self.add_input(data, inp["filename"], suffix)
                now = time.time()
                cur = db.execute(
                    _INSERT_SESSION,
                    (
                        name,
                        input_id,
                        json.dumps(doc["settings"]),
                        json.dumps(doc["library"]),
                        now,
                        now,
                    ),
                )
                sid = int(cur.lastrowid)
                ids: dict[int, int] = {}
                for g, genomes, selection in generations:
                    pop = Population(genomes, int(g["number"]), g.get("seed"))
                    gid = self.add_generation(
                        sid,
                        pop,
                        parent_id=ids.get(g.get("parent_id")),
                        choices=g.get("choices", {}),
                        selection=selection,
                    )
                    ids[int(g["id"])] = gid
                current = ids.get(doc.get("current_generation")) or max(ids.values())
                self.set_current_generation(sid, current)
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, AssemblageError):
                raise
            raise StoreError(
                f"the exported session is incomplete or damaged ({type(e).__name__}: {e})"
            ) from None
        return name

    def library_file(self, data: bytes, suffix: str) -> Path:
        """Keep a library mesh in the store (content-addressed); returns its path."""
        if not re.fullmatch(r"\.[a-z0-9]{1,6}", suffix):
            raise StoreError(f"bad file suffix {suffix!r}")
        target = self.files / "library" / f"{hashlib.sha256(data).hexdigest()}{suffix}"
        if not target.exists():
            from assemblage.fileio import write_atomic

            write_atomic(target, data)
        return target

    def _import_library_entry(self, entry: Any) -> dict:
        _check_library_entry(entry)
        if "mesh" not in entry:
            return dict(entry)
        if "data" not in entry or "sha256" not in entry:
            raise StoreError(
                f"library mesh {str(entry.get('mesh'))[:60]!r} "
                "is not embedded in the exported session"
            )
        data = base64.b64decode(entry["data"], validate=True)
        if hashlib.sha256(data).hexdigest() != entry["sha256"]:
            raise StoreError(
                f"library mesh {str(entry.get('mesh'))[:60]!r} does not match its checksum"
            )
        suffix = Path(str(entry["mesh"])).suffix.lower()
        out = {k: v for k, v in entry.items() if k not in ("data", "sha256")}
        out["mesh"] = str(self.library_file(data, suffix))
        return out

    def _one(self, sql: str, args: Sequence[Any], missing: str) -> sqlite3.Row:
        rows = self._query(sql, args)
        if not rows:
            raise StoreError(missing)
        return rows[0]


def input_suffixes() -> frozenset[str]:
    """The file types an input may have: those the image and mesh canvases open."""
    from assemblage.canvas.image import SUFFIXES as IMAGE_SUFFIXES
    from assemblage.canvas.meshio import SUFFIXES as MESH_SUFFIXES

    return frozenset(IMAGE_SUFFIXES) | frozenset(MESH_SUFFIXES)


def check_seed(seed: Any, what: str = "seed") -> int | None:
    """`seed` if it is None or a whole number in [0, 2**63), else a StoreError naming it."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise StoreError(f"{what} {str(seed)[:40]} is not a whole number in [0, 2**63)")
    return seed


def check_import_counts(doc: dict) -> None:
    """Generations and individuals of an exported session: lists of bounded length, seeds and
    numbers in range (before anything is written)."""
    generations = doc.get("generations")
    if not isinstance(generations, list) or not generations:
        raise StoreError("the exported session has no list of generations")
    if len(generations) > MAX_IMPORT_GENERATIONS:
        raise StoreError(
            f"the exported session has {len(generations):,} generations, more than the limit "
            f"of {MAX_IMPORT_GENERATIONS:,}"
        )
    for k, g in enumerate(generations):
        if not isinstance(g, dict):
            raise StoreError(f"generation {k + 1} of the exported session is not an object")
        individuals = g.get("individuals")
        if not isinstance(individuals, list) or not individuals:
            raise StoreError(f"generation {k + 1} has no list of individuals")
        if len(individuals) > MAX_IMPORT_INDIVIDUALS:
            raise StoreError(
                f"generation {k + 1} has {len(individuals):,} individuals, more than the "
                f"limit of {MAX_IMPORT_INDIVIDUALS}"
            )
        check_seed(g.get("seed"), f"generation {k + 1}: seed")
        for key in ("id", "number"):
            value = g.get(key)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
                raise StoreError(f"generation {k + 1}: {key} must be a whole number ≥ 0")
        parent = g.get("parent_id")
        if parent is not None and (isinstance(parent, bool) or not isinstance(parent, int)):
            raise StoreError(f"generation {k + 1}: parent_id must be a whole number or null")
        if not isinstance(g.get("choices", {}), dict):
            raise StoreError(f"generation {k + 1}: choices must be an object")
    library = doc.get("library")
    objects = library.get("objects") if isinstance(library, dict) else None
    if not isinstance(objects, list) or not objects:
        raise StoreError("the exported session's library has no list of objects")


def _check_library_entry(entry: Any) -> None:
    """A library entry of an exported session: exactly one of a known primitive or an embedded
    mesh of a mesh type, an optional text name and a valid colour."""
    from assemblage.canvas.meshio import SUFFIXES as MESH_SUFFIXES
    from assemblage.library import SHAPES, LibraryError, parse_colour

    if not isinstance(entry, dict):
        raise StoreError("a library entry of the exported session is not an object")
    unknown = set(entry) - {"primitive", "mesh", "name", "colour", "color", "data", "sha256"}
    if unknown:
        raise StoreError(f"a library entry has an unknown key {sorted(unknown)[0][:40]!r}")
    if ("primitive" in entry) == ("mesh" in entry):
        raise StoreError("a library entry must have exactly one of 'primitive' or 'mesh'")
    if "primitive" in entry and str(entry["primitive"]).strip().lower() not in SHAPES:
        raise StoreError(
            f"a library entry names an unknown primitive {str(entry['primitive'])[:40]!r}"
        )
    if "mesh" in entry:
        mesh = entry["mesh"]
        if not isinstance(mesh, str) or Path(mesh).suffix.lower() not in MESH_SUFFIXES:
            raise StoreError(
                f"library mesh {str(mesh)[:60]!r} is not a mesh file "
                f"({' '.join(sorted(MESH_SUFFIXES))})"
            )
    name = entry.get("name")
    if name is not None and (not isinstance(name, str) or len(name) > 200):
        raise StoreError("a library entry's name must be text of at most 200 characters")
    colour = entry.get("colour", entry.get("color"))
    if colour is not None:
        try:
            parse_colour(colour)
        except LibraryError as e:
            raise StoreError(f"a library entry's {e}") from None


@contextlib.contextmanager
def _database_errors(path: Path) -> Iterator[None]:
    """SQLite's own errors as a StoreError naming the database (one line, no traceback)."""
    try:
        yield
    except sqlite3.Error as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise StoreError(f"{path}: database error ({reason})") from e


def _features_json(features) -> str | None:
    if features is None:
        return None
    return json.dumps([[round(float(v), 6) for v in row] for row in features])


def _render_row(row: sqlite3.Row) -> dict:
    d = dict(row)
    d["plan"] = [tuple(p) for p in json.loads(d.get("plan") or "[]")]
    d["done"] = json.loads(d.get("done") or "[]")
    d["options"] = json.loads(d.get("options") or "{}")
    return d


def _imported_selection(generation: dict, size: int) -> Selection:
    """The checked selection of an exported generation, or a StoreError naming the generation."""
    try:
        return Selection.from_dict(generation.get("selection") or {}).validate(size)
    except AssemblageError as e:
        raise StoreError(f"generation {generation.get('number')}: {e}") from None


def _selection_columns(selection: Selection) -> tuple[str, str, str, str | None]:
    """A selection's `selections` columns: its `to_dict()` fields as JSON (NULL: no replicate)."""
    d = selection.to_dict()
    return (
        json.dumps(d["parents"]),
        json.dumps(d["keep"]),
        json.dumps(d["locked"]),
        None if d["replicate"] is None else json.dumps(d["replicate"]),
    )


def default_folder() -> Path:
    """`$ASSEMBLAGE_DATA`, else `$XDG_DATA_HOME/assemblage`, else `~/.local/share/assemblage`."""
    if os.environ.get("ASSEMBLAGE_DATA"):
        return Path(os.environ["ASSEMBLAGE_DATA"])
    base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "assemblage"
