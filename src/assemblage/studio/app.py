"""The studio's web UI (NiceGUI): breeding view, individual view, history, inputs, library, renders.

The UI holds no state of its own: every page is built from the session in the store, and every
action goes through `StudioSession`, which commits it before the page shows the result. Previews
are made in worker threads and appear one by one; the page never waits for them.
"""

from __future__ import annotations

import asyncio
import functools
import threading
from pathlib import Path

from nicegui import app, run, ui

from assemblage.errors import AssemblageError, InputError
from assemblage.genome import CHROMOSOMES
from assemblage.library import (
    PRIMITIVES,
    ObjectLibrary,
    colour_to_hex,
    primitive,
)
from assemblage.store import Store
from assemblage.studio.session import MAX_UPLOAD, StudioSession, mesh_suffix, validated_suffix

PLACEHOLDER = "data:image/svg+xml;utf8," + (
    "<svg xmlns='http://www.w3.org/2000/svg' width='320' height='240'>"
    "<rect width='100%' height='100%' fill='%23222'/>"
    "<text x='50%' y='50%' fill='%23888' font-family='sans-serif' font-size='16' "
    "text-anchor='middle'>rendering…</text></svg>"
)
LABELS = {
    "type": "type",
    "rotation": "rotation",
    "size": "size",
    "x": "x-position",
    "y": "y-position",
}


class Studio:
    """The running studio: one store, one current session."""

    def __init__(
        self, folder: Path, session: str, input_path: Path | None = None, *, scheduler: str = "none"
    ):
        self.scheduler = (
            scheduler  # where final renders run: "none" (threads here), "local", "tcp://…"
        )
        self.store = Store(folder)
        self.store.recover_renders()
        self.session = StudioSession.open(self.store, session, input_path=input_path)

    def file_url(self, path: Path) -> str:
        return (
            "/files/"
            + Path(path).resolve().relative_to(self.store.files.resolve()).as_posix()
            + f"?v={int(path.stat().st_mtime_ns)}"
        )


STUDIO: Studio | None = None


def notify_errors(fn):
    """Run a UI handler; library errors become a red notification instead of a traceback."""

    @functools.wraps(fn)  # NiceGUI passes the event only to handlers whose signature takes it
    async def wrapper(*args, **kwargs):
        try:
            result = fn(*args, **kwargs)
            if asyncio.iscoroutine(result):
                result = await result
            return result
        except AssemblageError as e:
            ui.notify(str(e), type="negative", multi_line=True)

    return wrapper


def header(title: str) -> None:
    s = STUDIO.session
    with ui.header().classes("items-center gap-4 bg-slate-800"):
        ui.link("assemblage", "/").classes("text-white text-xl font-bold no-underline")
        ui.label(title).classes("text-white")
        ui.space()
        ui.label(f"session {s.name} · input {s.input_name}").classes(
            "text-slate-300 text-sm"
        ).props("data-testid=session-label")
        ui.link("history", "/history").classes("text-white")
        ui.link("input & library", "/setup").classes("text-white")


# -- breeding view ---------------------------------------------------------------------------------
async def breeding_page():
    s = STUDIO.session
    s.reload()
    header(f"generation {s.population.generation}")
    cards = {}

    def refresh_marks():
        sel = s.selection
        for i, (card, parent_box, keep_box) in cards.items():
            card.classes(remove="ring-4 ring-amber-400")
            if i in sel.parents:
                card.classes(add="ring-4 ring-amber-400")
            parent_box.set_value(i in sel.parents)
            keep_box.set_value(i in sel.keep)
        chosen.set_text(
            f"parents: {', '.join(map(str, sel.parents)) or '—'} · "
            f"keep: {', '.join(map(str, sel.keep)) or '—'}"
            + (f" · replicate {sel.replicate[1]} of #{sel.replicate[0]}" if sel.replicate else "")
        )

    @notify_errors
    def toggle_parent(i):
        s.toggle_parent(i)
        refresh_marks()

    @notify_errors
    def set_parent(i, value):
        s.set_parent(i, value)
        refresh_marks()

    @notify_errors
    def set_keep(i, value):
        s.set_keep(i, value)
        refresh_marks()

    with ui.row().classes("w-full items-start no-wrap gap-6 p-4"):
        with ui.column().classes("gap-2"):
            with ui.grid(columns=3).classes("gap-3"):
                for i in range(len(s.population)):
                    with (
                        ui.card()
                        .classes("p-2 gap-1 cursor-pointer")
                        .props(f"data-testid=card-{i}") as card
                    ):
                        image = (
                            ui.image(PLACEHOLDER)
                            .classes("w-[320px] h-[240px]")
                            .props(f"data-testid=preview-{i} fit=contain no-transition no-spinner")
                            .mark(f"preview-{i}")
                        )
                        image.on("click", lambda _, i=i: toggle_parent(i))
                        stats = (
                            ui.label(f"#{i} · rendering…")
                            .classes("text-sm")
                            .props(f"data-testid=stats-{i}")
                            .mark(f"stats-{i}")
                        )
                        with ui.row().classes("items-center gap-2"):
                            parent_box = (
                                ui.checkbox(
                                    "parent", on_change=lambda e, i=i: set_parent(i, e.value)
                                )
                                .props(f"dense data-testid=parent-{i}")
                                .mark(f"parent-{i}")
                            )
                            keep_box = (
                                ui.checkbox("keep", on_change=lambda e, i=i: set_keep(i, e.value))
                                .props(f"dense data-testid=keep-{i}")
                                .mark(f"keep-{i}")
                            )
                            ui.button(
                                "open", on_click=lambda _, i=i: ui.navigate.to(f"/individual/{i}")
                            ).props(f"flat dense data-testid=open-{i}").mark(f"open-{i}")
                    cards[i] = (card, parent_box, keep_box)
                    asyncio.create_task(load_preview(s, i, image, stats, s.population))
        with ui.column().classes("gap-3 w-72"):
            chosen = ui.label().classes("text-sm").props("data-testid=chosen").mark("chosen")
            ui.label("chromosomes that evolve").classes("font-bold")
            evolving = [c for c in CHROMOSOMES if c not in s.selection.locked]

            @notify_errors
            def set_evolving(_=None):
                s.set_evolving([c for c, box in boxes.items() if box.value])

            boxes = {
                c: ui.checkbox(LABELS[c], value=c in evolving, on_change=set_evolving)
                .props(f"dense data-testid=evolve-{c}")
                .mark(f"evolve-{c}")
                for c in CHROMOSOMES
            }
            ui.label("chromosome replication").classes("font-bold")
            options = {-1: "off", **{i: f"from #{i}" for i in range(len(s.population))}}
            rep = s.selection.replicate
            rep_from = (
                ui.select(options, value=rep[0] if rep else -1, label="individual")
                .classes("w-full")
                .props("data-testid=replicate-from")
            )
            rep_chrom = ui.select(
                {c: LABELS[c] for c in CHROMOSOMES},
                value=rep[1] if rep else "rotation",
                label="chromosome",
            ).classes("w-full")

            @notify_errors
            def set_replicate(_=None):
                s.set_replicate(
                    None if rep_from.value in (-1, None) else int(rep_from.value), rep_chrom.value
                )
                refresh_marks()

            rep_from.on_value_change(set_replicate)
            rep_chrom.on_value_change(set_replicate)

            @notify_errors
            async def next_generation():
                breed_button.disable()
                try:
                    s.breed()  # committed before the page changes
                finally:
                    breed_button.enable()
                ui.navigate.to("/")

            breed_button = (
                ui.button("next generation", on_click=next_generation)
                .props("color=primary data-testid=breed")
                .mark("breed")
            )
            ui.button(
                "clear choices",
                on_click=notify_errors(lambda: (s.clear_selection(), refresh_marks())),
            ).props("flat")
            ui.separator()
            ui.label(f"{len(s.history())} generations in this session").classes(
                "text-sm text-slate-500"
            )
    refresh_marks()


async def load_preview(s: StudioSession, i: int, image, stats, population) -> None:
    """Render (or fetch from the cache) one preview in a worker thread, then show it."""
    try:
        result = await run.io_bound(s.preview_path, i, population)
    except AssemblageError as e:
        stats.set_text(f"#{i} · {e}")
        return
    except Exception as e:  # a failure of one preview must not break the page
        stats.set_text(f"#{i} · preview failed ({type(e).__name__})")
        return
    if result is None:
        return
    path, info = result
    try:
        image.set_source(STUDIO.file_url(path))
        stats.set_text(f"#{i} · {info['count']:,} objects · coverage {info['coverage']:.0%}")
    except Exception:  # the page was closed or reloaded meanwhile
        pass


# -- individual view -------------------------------------------------------------------------------
async def individual_page(index: int):
    s = STUDIO.session
    s.reload()
    if not 0 <= index < len(s.population):
        header("no such individual")
        ui.label(f"generation {s.population.generation} has no individual {index}")
        return
    genome = s.population[index]
    header(f"generation {s.population.generation} · individual #{index}")
    with ui.row().classes("w-full p-4 gap-6 items-start"):
        with ui.column().classes("gap-2"):
            ui.label("function visualiser").classes("font-bold")
            sheet = ui.image(PLACEHOLDER).classes("w-[880px]").props("data-testid=sheet")
            with ui.expansion("expressions", value=False).classes("w-[880px]"):
                for c, text in genome.texts().items():
                    ui.label(f"{LABELS[c]}: {text}").classes("font-mono text-xs break-all")
            ui.label("3D view (drag to orbit, scroll to zoom)").classes("font-bold")
            scene_box = ui.column()
            with ui.row():
                for suffix in (".json", ".png", ".pov", ".glb", ".usdc"):
                    ui.button(
                        f"download {suffix}", on_click=lambda _, x=suffix: download(s, index, x)
                    ).props(f"outline dense data-testid=download{suffix.replace('.', '-')}")
        with ui.column().classes("gap-2 w-80"):
            ui.label("lineage").classes("font-bold")
            for step in s.lineage(index):
                parents = (
                    ", ".join(f"gen {p['generation']} #{p['index']}" for p in step["parents"])
                    or "—"
                )
                ui.label(
                    f"gen {step['generation']} #{step['index']} · {step['operator']} "
                    f"· from {parents}"
                ).classes("text-sm")
            ui.separator()
            render_panel(s, index)
    path = await run.io_bound(s.visualiser_sheet, index)
    if path is not None:
        sheet.set_source(STUDIO.file_url(path))
    try:
        glb = await run.io_bound(s.view_model, index)
    except AssemblageError as e:
        with scene_box:
            ui.label(f"3D view unavailable: {e}").classes("text-sm text-slate-500")
        return
    if glb is not None:
        a = s.assemblage(index)
        lo, hi = a.bounds()
        centre = (lo + hi) / 2
        radius = float(max((hi - lo).max(), 1e-3))
        with scene_box:
            with ui.scene(width=880, height=480, grid=False, background_color="#111").props(
                "data-testid=scene"
            ) as scene:
                scene.gltf(STUDIO.file_url(glb))
                scene.move_camera(
                    x=float(centre[0]),
                    y=float(centre[1]) - radius * 0.8,
                    z=float(centre[2]) + radius * 1.2,
                    look_at_x=float(centre[0]),
                    look_at_y=float(centre[1]),
                    look_at_z=float(centre[2]),
                    duration=0,
                )


@notify_errors
async def download(s: StudioSession, index: int, suffix: str):
    path = await run.io_bound(s.export, index, suffix)
    if path is not None:
        ui.download.file(path)


def render_panel(s: StudioSession, index: int) -> None:
    ui.label("final render (POV-Ray)").classes("font-bold")
    width = (
        ui.number("width", value=1280, min=16, max=16384, step=16, format="%d")
        .classes("w-full")
        .mark("render-width")
    )
    height = (
        ui.number("height", value=720, min=16, max=16384, step=16, format="%d")
        .classes("w-full")
        .mark("render-height")
    )
    quality = (
        ui.select(
            {"final": "final (+Q9 +A0.3 +AM2)", "draft": "draft (+Q4 -A)"},
            value="final",
            label="quality",
        )
        .classes("w-full")
        .mark("render-quality")
    )
    slices = (
        ui.number("slices (0 = automatic)", value=0, min=0, max=512, format="%d")
        .classes("w-full")
        .mark("render-slices")
    )
    ui.label(f"farm: {STUDIO.scheduler}").classes("text-xs text-slate-500")
    progress = ui.linear_progress(value=0, show_value=False).props("data-testid=render-progress")
    status = (
        ui.label("").classes("text-sm").props("data-testid=render-status").mark("render-status")
    )
    result = ui.image(PLACEHOLDER).classes("w-80").props("data-testid=render-image no-transition")
    result.set_visibility(False)
    cancel = threading.Event()
    state = {"rows": 0, "height": 1, "partial": None, "shown": None}
    partial_path = s.partial_render_path(index)  # one per page

    def on_slice(_index, rows, image):  # called from the render thread as each slice merges
        state["rows"] += rows[1] - rows[0]
        state["partial"] = image

    async def poll():
        progress.set_value(min(state["rows"] / max(state["height"], 1), 1.0))
        image = state["partial"]
        if image is not None and image is not state["shown"]:
            state["shown"] = image
            await run.io_bound(_save_png, image, partial_path)
            result.set_source(STUDIO.file_url(partial_path))
            result.set_visibility(True)

    timer = ui.timer(0.5, poll, active=False)

    @notify_errors
    async def start():
        from assemblage.render.farm import RenderCancelled

        cancel.clear()
        size = (int(width.value), int(height.value))
        state.update(rows=0, height=size[1], partial=None, shown=None)
        go.disable()
        stop.enable()
        timer.activate()
        status.set_text("rendering…")
        try:
            path = await run.io_bound(
                s.final_render,
                index,
                size=size,
                quality=quality.value,
                slices=int(slices.value or 0) or None,
                scheduler=STUDIO.scheduler,
                on_slice=on_slice,
                cancel=cancel,
            )
        except RenderCancelled:
            status.set_text("cancelled")
            return
        except AssemblageError as e:
            status.set_text("cancelled" if cancel.is_set() else f"failed: {e}")
            if not cancel.is_set():
                raise
            return
        finally:
            timer.deactivate()
            go.enable()
            stop.disable()
            partial_path.unlink(missing_ok=True)
        if path is None:
            status.set_text("cancelled")
            return
        progress.set_value(1.0)
        status.set_text(f"done: {path.name}")
        result.set_source(STUDIO.file_url(path))
        result.set_visibility(True)

    with ui.row():
        go = ui.button("render", on_click=start).props("data-testid=render").mark("render")
        stop = (
            ui.button("cancel", on_click=lambda: (cancel.set(), status.set_text("cancelling…")))
            .props("flat data-testid=cancel")
            .mark("cancel")
        )
        stop.disable()
    last = s.last_render(index)
    if last is not None:
        result.set_source(STUDIO.file_url(last["path"]))
        result.set_visibility(True)
        status.set_text(f"last render: {last['width']}×{last['height']} {last['quality']}")


def _save_png(image, path: Path) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    Image.fromarray(image).save(tmp, format="PNG")
    tmp.replace(path)


# -- history ---------------------------------------------------------------------------------------
async def history_page():
    s = STUDIO.session
    s.reload()
    header("history")
    gens = s.history()
    by_id = {g.id: g for g in gens}
    with ui.column().classes("p-4 gap-1"):
        ui.label(
            "Every generation is kept. Go back to any of them; breeding from it starts a branch."
        ).classes("text-sm")
        for g in gens:
            parent = by_id.get(g.parent_id)
            what = (
                "random population"
                if parent is None
                else (
                    f"from gen {parent.number}: parents {g.choices.get('parents')}, "
                    f"keep {g.choices.get('keep')}, "
                    f"locked {g.choices.get('locked')}"
                    + (
                        f", replicate {g.choices['replicate']}"
                        if g.choices.get("replicate")
                        else ""
                    )
                    + (f", imported {g.choices['import']}" if g.choices.get("import") else "")
                )
            )
            current = g.id == s.generation_id
            with ui.row().classes("items-center gap-3"):
                ui.label(f"{'▶' if current else ' '} generation {g.number}").classes(
                    "font-mono w-40"
                )
                ui.label(what).classes("text-sm w-[640px]")
                ui.button("go here", on_click=lambda _, gid=g.id: goto(gid)).props(
                    f"dense flat data-testid=goto-{g.id}"
                )


@notify_errors
def goto(generation_id: int):
    STUDIO.session.goto(generation_id)
    ui.navigate.to("/")


# -- input, library, settings ----------------------------------------------------------------------
async def setup_page():
    from assemblage.defaults import IMAGES, MESHES, bundled_image, bundled_mesh

    s = STUDIO.session
    s.reload()
    header("input, library and settings")
    with ui.row().classes("p-4 gap-10 items-start"):
        with ui.column().classes("gap-2 w-80"):
            ui.label("input").classes("font-bold")
            ui.label(f"now: {s.input_name}").classes("text-sm").props("data-testid=input-name")
            bundled = {f"image:{k}": f"{k} (image)" for k in IMAGES}
            bundled.update({f"mesh:{k}": f"{k} (mesh)" for k in MESHES})
            choice = ui.select(bundled, label="bundled input").classes("w-full")

            @notify_errors
            def use_bundled():
                if not choice.value:
                    raise AssemblageError("pick a bundled input first")
                kind, name = choice.value.split(":", 1)
                path = bundled_image(name) if kind == "image" else bundled_mesh(name)
                s.set_input(path.read_bytes(), path.name)
                ui.notify(f"input: {path.name}", type="positive")
                ui.navigate.to("/setup")

            ui.button("use it", on_click=use_bundled)
            ui.upload(
                label="or upload an image or mesh",
                on_upload=notify_errors(upload_input),
                on_rejected=rejected,
                max_file_size=MAX_UPLOAD,
                auto_upload=True,
            ).props(
                "accept='.png,.jpg,.jpeg,.tif,.tiff,.webp,.bmp,.gif,"
                ".obj,.ply,.stl,.glb,.gltf,.off' data-testid=upload-input"
            ).classes("w-full").mark("upload-input")
            ui.label(
                "genome from a file (replaces the last individual in a new generation)"
            ).classes("text-sm")
            ui.upload(
                label="import genome .json",
                on_upload=notify_errors(upload_genome),
                on_rejected=rejected,
                max_file_size=4 * 1024 * 1024,
                auto_upload=True,
            ).classes("w-full").mark("upload-genome")
        with ui.column().classes("gap-2 w-96"):
            library_editor(s)
        with ui.column().classes("gap-2 w-72"):
            settings_editor(s)


def rejected(_=None):
    ui.notify(
        f"file refused: larger than {MAX_UPLOAD // (1024 * 1024)} MB "
        "or of a type that is not accepted",
        type="negative",
    )


def _check_upload(e, limit: int | None = None) -> None:
    """Refuse an upload by its size before reading it (the browser's own limit can be bypassed)."""
    limit = MAX_UPLOAD if limit is None else limit
    size = e.file.size()
    if size > limit:
        raise InputError(
            f"{e.file.name!r}: {size:,} bytes is larger than the upload limit of {limit:,}"
        )


async def upload_input(e):
    _check_upload(e)
    validated_suffix(e.file.name)
    data = await e.file.read()
    await run.io_bound(STUDIO.session.set_input, data, e.file.name)
    ui.notify(f"input: {e.file.name}", type="positive")
    ui.navigate.to("/setup")


async def upload_genome(e):
    _check_upload(e, 4 * 1024 * 1024)
    data = await e.file.read()
    STUDIO.session.import_genome(data, e.file.name)
    ui.notify("genome imported into a new generation", type="positive")
    ui.navigate.to("/")


def library_editor(s: StudioSession) -> None:
    """Objects in type order; every change is saved to the session at once."""
    from assemblage.library import LibraryObject, parse_colour

    ui.label("object library (type order, saved as you edit)").classes("font-bold")
    items = list(s.library())
    box = ui.column().classes("gap-1 w-full")

    def commit():
        s.set_library(ObjectLibrary(tuple(items)))  # on disk before the editor shows the change
        draw()

    def draw():
        box.clear()
        with box:
            for k, obj in enumerate(items):
                with ui.row().classes("items-center gap-2 w-full"):
                    ui.label(f"{k}. {obj.name}").classes("w-36 truncate").mark(f"library-{k}")
                    ui.color_input(
                        value=colour_to_hex(obj.colour) if obj.colour else "",
                        on_change=lambda e, k=k: set_colour(k, e.value),
                    ).props("dense clearable").classes("w-32")
                    ui.button(icon="arrow_upward", on_click=lambda _, k=k: move(k, -1)).props(
                        "flat dense"
                    )
                    ui.button(icon="delete", on_click=lambda _, k=k: remove(k)).props("flat dense")

    @notify_errors
    def set_colour(k, value):
        o = items[k]
        colour = parse_colour(value) if value else None
        if colour != o.colour:
            items[k] = LibraryObject(
                o.name, o.vertices, o.faces, o.primitive, colour, o.source, o.sha256
            )
            commit()

    @notify_errors
    def move(k, d):
        if 0 <= k + d < len(items):
            items[k], items[k + d] = items[k + d], items[k]
            commit()

    @notify_errors
    def remove(k):
        if len(items) < 2:
            raise AssemblageError("a library needs at least one object")
        items.pop(k)
        commit()

    draw()
    add = ui.select(list(PRIMITIVES), label="add a primitive").classes("w-full").mark("library-add")

    @notify_errors
    def add_primitive():
        if add.value:
            items.append(primitive(add.value))
            commit()

    ui.button("add", on_click=add_primitive).props("flat").mark("library-add-button")

    async def upload_mesh(e):
        _check_upload(e)
        mesh_suffix(e.file.name)  # refused before it is read
        data = await e.file.read()
        items.append(s.library_mesh(data, e.file.name))
        commit()

    ui.upload(
        label="add a mesh",
        on_upload=notify_errors(upload_mesh),
        on_rejected=rejected,
        max_file_size=MAX_UPLOAD,
        auto_upload=True,
    ).classes("w-full").mark("upload-mesh")


def settings_editor(s: StudioSession) -> None:
    st = s.settings
    ui.label("settings").classes("font-bold")
    fields = {
        "n": ui.number("grid n (up to n² objects)", value=st.n, min=4, max=1024, format="%d"),
        "size_max": ui.number(
            "largest object (grid cells)", value=st.size_max, min=0.1, max=64, step=0.1
        ),
        "crossover": ui.number(
            "crossover probability", value=st.crossover, min=0, max=1, step=0.05
        ),
        "mutation": ui.number(
            "mutation probability per node", value=st.mutation, min=0, max=1, step=0.005
        ),
        "avg_window": ui.number(
            "avg window m (cells)", value=st.avg_window, min=1, max=255, format="%d"
        ),
        "population": ui.number("population size", value=st.population, min=1, max=64, format="%d"),
    }

    @notify_errors
    def save():
        values = {
            k: (int(f.value) if k in ("n", "avg_window", "population") else float(f.value))
            for k, f in fields.items()
        }
        s.update_settings(**values)
        ui.notify("settings saved", type="positive")

    ui.button("save settings", on_click=save).props("color=primary")
    seed = ui.number("seed", value=None, format="%d")

    @notify_errors
    def restart():
        s.restart(int(seed.value) if seed.value is not None else None)
        ui.navigate.to("/")

    ui.button("new random population", on_click=restart).props("outline")


def register_pages(studio: Studio) -> None:
    """Register the studio's pages and its file route with NiceGUI (no side effects at import)."""
    global STUDIO
    STUDIO = studio
    app.add_media_files("/files", studio.store.files)
    ui.page("/")(breeding_page)
    ui.page("/individual/{index}")(individual_page)
    ui.page("/history")(history_page)
    ui.page("/setup")(setup_page)


def serve(
    folder: Path,
    session: str,
    *,
    input_path: Path | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    show: bool = False,
    scheduler: str = "none",
    access=None,
) -> None:
    """Start the studio (blocks until the server stops); `access` (a `security.StudioAccess`,
    default: the rules for `host`) says who may drive it."""
    from assemblage.studio.security import StudioAccess, StudioGuard

    register_pages(Studio(Path(folder), session, input_path, scheduler=scheduler))
    app.add_middleware(StudioGuard, access=access or StudioAccess.for_listening(host))
    ui.run(
        host=host,
        port=port,
        title="assemblage studio",
        reload=False,
        show=show,
        favicon="🧩",
        uvicorn_logging_level="warning",
    )
