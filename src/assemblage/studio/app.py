"""The studio's web UI (NiceGUI): breeding view, individual view, history, inputs, library, renders.

The UI holds no state of its own: every page is built from the session in the store, and every
action goes through `StudioSession`, which commits it before the page shows the result. Previews
are made in worker threads and appear one by one; the page never waits for them.
"""

from __future__ import annotations

import asyncio
import functools
import importlib
import threading
from pathlib import Path

from nicegui import app, run, ui

from assemblage.errors import AssemblageError, InputError, PreparationCancelled
from assemblage.genome import CHROMOSOMES
from assemblage.library import (
    PRIMITIVES,
    ObjectLibrary,
    colour_to_hex,
    primitive,
)
from assemblage.store import Store
from assemblage.studio import trace
from assemblage.studio.session import (
    MAX_POOL,
    MAX_UPLOAD,
    StudioSession,
    mesh_suffix,
    validated_suffix,
)
from assemblage.visualiser import LABELS  # the paper's chromosome names

PLACEHOLDER = "data:image/svg+xml;utf8," + (
    "<svg xmlns='http://www.w3.org/2000/svg' width='320' height='240'>"
    "<rect width='100%' height='100%' fill='%23222'/>"
    "<text x='50%' y='50%' fill='%23888' font-family='sans-serif' font-size='16' "
    "text-anchor='middle'>rendering…</text></svg>"
)


class Studio:
    """The running studio: one store, one current session, the final renders it runs."""

    def __init__(
        self, folder: Path, session: str, input_path: Path | None = None, *, scheduler: str = "none"
    ):
        self.scheduler = (
            scheduler  # where final renders run: "none" (threads here), "local", "tcp://…"
        )
        # The renderers are imported here, once: worker threads importing them for the first
        # time at once (the individual page's views) race on the render package's import cycle.
        for module in ("assemblage.render.povray", "assemblage.render.preview"):
            importlib.import_module(module)
        self.store = Store(folder)
        self.store.recover_renders()  # renders cut off by a restart become "interrupted"
        self.session = StudioSession.open(self.store, session, input_path=input_path)
        self.cancels: dict[int, threading.Event] = {}
        # the first breed would otherwise build the Breeder and the OpenGL context while the
        # person waits
        threading.Thread(target=self.session.warm, name="studio-warm", daemon=True).start()

    def file_url(self, path: Path) -> str:
        """The URL of a file in the store, with its modification time: a fresh URL whenever
        the file changes (progressive renders), the same one while it does not."""
        return (
            "/files/"
            + Path(path).resolve().relative_to(self.store.files.resolve()).as_posix()
            + f"?v={int(path.stat().st_mtime_ns)}"
        )

    def start_render(self, render_id: int, *, resume: bool = False) -> None:
        """Run (or resume) a recorded render in a thread of its own: it goes on when the page
        that started it is closed, and every page follows it through the store."""
        cancel = self.cancels[render_id] = threading.Event()
        s = self.session

        def work():
            try:
                if resume:
                    s.resume_render(render_id, cancel=cancel)
                else:
                    s.run_render(render_id, cancel=cancel)
            except BaseException:  # recorded in the store as failed or cancelled
                pass
            finally:
                self.cancels.pop(render_id, None)

        threading.Thread(target=work, name=f"render-{render_id}", daemon=True).start()


STUDIO: Studio | None = None

ZOOM_JS = """
<script>
window.asmZoom = function (box) {
  if (!box || box._z) return;
  box._z = {s: 1, x: 0, y: 0};
  const apply = () => {
    const img = box.querySelector('img');
    if (img) img.style.transform =
      `translate(${box._z.x}px, ${box._z.y}px) scale(${box._z.s})`;
    box.dataset.zoom = box._z.s.toFixed(2);
  };
  box.asmZoomBy = (f) => {
    box._z.s = Math.min(16, Math.max(1, box._z.s * f));
    if (box._z.s === 1) { box._z.x = 0; box._z.y = 0; }
    apply();
  };
  box.addEventListener('wheel', (e) => {
    e.preventDefault(); box.asmZoomBy(e.deltaY < 0 ? 1.25 : 0.8);
  }, {passive: false});
  let drag = null;
  box.addEventListener('pointerdown', (e) => {
    drag = [e.clientX - box._z.x, e.clientY - box._z.y]; box.setPointerCapture(e.pointerId);
  });
  box.addEventListener('pointermove', (e) => {
    if (drag) { box._z.x = e.clientX - drag[0]; box._z.y = e.clientY - drag[1]; apply(); }
  });
  box.addEventListener('pointerup', () => { drag = null; });
  box.addEventListener('dblclick', () => { box._z = {s: 1, x: 0, y: 0}; apply(); });
  apply();
};
document.addEventListener('pointerover', (e) => {
  const box = e.target.closest && e.target.closest('.asm-zoom');
  if (box) window.asmZoom(box);
}, true);
</script>
<style>
  .asm-zoom { overflow: hidden; cursor: grab; touch-action: none; background: #111; }
  .asm-zoom img { transform-origin: center; user-select: none; -webkit-user-drag: none;
                  width: 100%; height: 100%; object-fit: contain; }
</style>
"""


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


def header(title: str):
    """The page's header bar; returns its title label."""
    s = STUDIO.session
    ui.add_head_html(ZOOM_JS)
    with ui.header().classes("items-center gap-4 bg-slate-800 py-2 px-4"):
        ui.link("assemblage", "/").classes("text-white text-xl font-bold no-underline")
        label = ui.label(title).classes("text-white text-lg").props("data-testid=title")
        ui.space()
        ui.label(f"session {s.name} · input {s.input_name}").classes(
            "text-slate-300 text-sm"
        ).props("data-testid=session-label")
        ui.link("history", "/history").classes("text-white").props("data-testid=history-link")
        ui.link("input & library", "/setup").classes("text-white")
    return label


def zoom_box(classes: str, testid: str):
    """A box whose image zooms (wheel, + / − buttons) and pans (drag); double-click resets."""
    box = ui.element("div").classes(f"asm-zoom {classes}").props(f"data-testid={testid}")
    with box:
        img = ui.element("img").props("draggable=false")
    return box, img


def set_img(img, url: str) -> None:
    img._props["src"] = url
    img.update()


def zoom_by(box, factor: float) -> None:
    ui.run_javascript(
        f"(() => {{ const b = document.getElementById('c{box.id}'); window.asmZoom(b); "
        f"b.asmZoomBy({factor}); }})()"
    )


# -- breeding view ---------------------------------------------------------------------------------
def preview_style(s: StudioSession) -> str:
    """Preview size so that three rows fit the window (1400×950 and up); more rows scroll."""
    w, h = s.settings.preview
    return f"height: max(120px, calc(33.3vh - 74px)); aspect-ratio: {w} / {h}; width: auto;"


async def breeding_page():
    s = STUDIO.session
    s.reload()
    title = header(f"generation {s.population.generation}")
    keys = {}  # the body's key handlers, replaced whenever the body is drawn again

    async def on_key(e):
        if not e.action.keydown or e.action.repeat:
            return
        code = getattr(e.key, "code", "") or ""
        if code.startswith("Digit") and code[5:].isdigit() and code[5:] != "0":
            await keys["toggle"](int(code[5:]) - 1, keep=bool(e.modifiers.shift))
        elif e.key.name in ("u", "U") and not e.modifiers.ctrl:
            await keys["undo"]()

    ui.keyboard(on_key=on_key, ignore=["input", "select", "textarea"])

    @ui.refreshable
    def body() -> None:
        breeding_body(s, keys, title, body.refresh)

    body()


def breeding_body(s: StudioSession, keys: dict, title, redraw) -> None:
    """The nine previews with their toggles and the controls beside them. Another generation
    of the same size (next generation, undo, a jump) is shown by `show` in these elements: new
    image sources and texts, no new page or body (which kept the page's event loop and the
    browser busy for most of a second); `redraw` draws the body again for another size."""
    cards = {}
    then = s.chosen_then()
    population = s.population
    # what the cards show: its population, a token that outdated preview loads compare with,
    # and `quiet` while `show` sets controls (their handlers then change nothing)
    view = {"population": population, "token": 0, "quiet": False}
    title.set_text(f"generation {population.generation}")

    def refresh_marks():
        sel = s.selection
        for i, (card, parent_box, keep_box) in cards.items():
            card.classes(remove="ring-4 ring-amber-400 ring-sky-400")
            if i in sel.parents:
                card.classes(add="ring-4 ring-amber-400")
            elif i in sel.keep:
                card.classes(add="ring-4 ring-sky-400")
            parent_box.set_value(i in sel.parents)
            keep_box.set_value(i in sel.keep)
        chosen.set_text(
            f"parents: {', '.join(map(str, sel.parents)) or '—'} · "
            f"keep: {', '.join(map(str, sel.keep)) or '—'}"
            + (f" · replicate {sel.replicate[1]} of #{sel.replicate[0]}" if sel.replicate else "")
        )
        locked = [LABELS[c] for c in sel.locked]
        locks.set_text(
            "locked this generation: " + ", ".join(locked) if locked else "all chromosomes evolve"
        )
        locks.props(
            f"icon={'lock' if locked else 'lock_open'} color={'amber-3' if locked else 'grey-3'}"
        )
        kind = s.can_undo()
        undo_button.set_text(f"undo {UNDO_NAMES.get(kind, '')}".strip())
        undo_button.set_enabled(kind is not None)
        compare_button.set_enabled(2 <= len(sel.parents) <= 4)
        lightbox.sync()

    @notify_errors
    def set_parent(i, value):
        s.set_parent(i, value)
        refresh_marks()

    @notify_errors
    def set_keep(i, value):
        with trace.span("set-keep", index=i):
            s.set_keep(i, value)
            refresh_marks()

    @notify_errors
    def toggle(i, keep=False):
        if i < len(view["population"]):
            (s.toggle_keep if keep else s.toggle_parent)(i)
            refresh_marks()

    lightbox = Lightbox(s, population, on_change=lambda: refresh_marks())
    style = preview_style(s)

    shown = {}  # index -> (image, stats label, box of its "chosen then" badge)

    def then_badge(i: int, then: dict) -> None:
        if i in then["parents"] or i in then["keep"]:
            ui.badge(
                "chosen then" if i in then["parents"] else "kept then",
                color="grey-7",
            ).props(f"data-testid=chosen-then-{i}").tooltip(
                "chosen when this generation was bred from before"
            )

    def show(population) -> None:
        """Show `population` (the session's current generation) in the cards drawn."""
        view["population"] = population
        view["token"] += 1
        token = view["token"]
        title.set_text(f"generation {population.generation}")
        lightbox.population = population
        then = s.chosen_then()
        for i, (image, stats, then_box) in shown.items():
            cached = s.cached_preview(i, population)
            image.set_source(STUDIO.file_url(cached) if cached else PLACEHOLDER)
            stats.set_text(f"#{i} · rendering…")
            then_box.clear()
            with then_box:
                then_badge(i, then)
            asyncio.create_task(
                load_preview(
                    s, i, image, stats, population, current=lambda t=token: view["token"] == t
                )
            )
        look = controls_look(s, population)
        if look != view["controls"]:  # new sliders and switches only when they would differ
            view["controls"] = look
            controls.clear()
            with controls:
                view["suggest"] = breeding_controls(s, population)
        elif view["suggest"] is not None:
            view["suggest"].set_text(suggest_text(s))
        about.set_text(about_text())
        view["quiet"] = True
        try:
            for c, box in boxes.items():
                box.set_value(c not in s.selection.locked)
            rep = s.selection.replicate
            rep_from.set_value(rep[0] if rep else -1)
            rep_chrom.set_value(rep[1] if rep else "rotation")
        finally:
            view["quiet"] = False
        refresh_marks()

    def show_current() -> None:
        if len(s.population) == len(shown):
            show(s.population)
        else:
            redraw()

    def about_text() -> str:
        return f"input · {len(s.history())} generations · keys 1–9 parent, shift+1–9 keep, u undo"

    with ui.row().classes("w-full items-start no-wrap gap-4"):
        with ui.grid(columns=3).classes("gap-2"):
            for i in range(len(population)):
                with (
                    ui.card()
                    .classes("p-1 gap-0")
                    .props(f"data-testid=card-{i}")
                    .style("background: #1e293b") as card
                ):
                    cached = s.cached_preview(i, population)  # undo, reload: shown at once
                    image = (
                        ui.image(STUDIO.file_url(cached) if cached else PLACEHOLDER)
                        .style(style)
                        .classes("cursor-zoom-in")
                        .props(f"data-testid=preview-{i} fit=contain no-transition no-spinner")
                        .mark(f"preview-{i}")
                    )
                    image.on("click", lambda _, i=i: lightbox.open(i))
                    with (
                        ui.row()
                        .classes("items-center gap-1 no-wrap px-1")
                        .style("width: 0; min-width: 100%")  # as wide as the preview, no wider
                    ):
                        ui.label(f"{i + 1}").classes(
                            "text-xs font-bold text-slate-900 bg-slate-200 rounded px-1"
                        ).tooltip(f"key {i + 1}: parent · shift+{i + 1}: keep")
                        stats = (
                            ui.label(f"#{i} · rendering…")
                            .classes("text-xs text-slate-200 truncate")
                            .props(f"data-testid=stats-{i}")
                            .mark(f"stats-{i}")
                        )
                        ui.space()
                        with ui.element("span") as then_box:
                            then_badge(i, then)
                        parent_box = (
                            ui.checkbox("parent", on_change=lambda e, i=i: set_parent(i, e.value))
                            .props(f"dense dark size=sm color=amber data-testid=parent-{i}")
                            .classes("text-sm text-slate-100")
                            .mark(f"parent-{i}")
                        )
                        keep_box = (
                            ui.checkbox("keep", on_change=lambda e, i=i: set_keep(i, e.value))
                            .props(f"dense dark size=sm color=light-blue data-testid=keep-{i}")
                            .classes("text-sm text-slate-100")
                            .mark(f"keep-{i}")
                        )
                        ui.button(
                            icon="open_in_new",
                            on_click=lambda _, i=i: ui.navigate.to(f"/individual/{i}"),
                        ).props(f"flat dense round size=sm color=white data-testid=open-{i}").mark(
                            f"open-{i}"
                        ).tooltip("open: visualiser, 3D view, downloads, final render")
                cards[i] = (card, parent_box, keep_box)
                shown[i] = (image, stats, then_box)
                asyncio.create_task(load_preview(s, i, image, stats, population))
        with ui.column().classes("gap-2 w-72 shrink-0"):
            chosen = ui.label().classes("text-sm").props("data-testid=chosen").mark("chosen")
            locks = ui.chip("", icon="lock_open").props("data-testid=locks dense square")

            @notify_errors
            async def next_generation():
                trace.event("next-generation-click")
                breed_button.disable()
                breed_button.props("loading")
                try:  # in a worker thread: the page stays live while the Breeder screens
                    await run.io_bound(breed_and_start, s)  # committed before the page changes
                finally:
                    breed_button.props(remove="loading")
                    breed_button.enable()
                with trace.span("show"):
                    show_current()  # in place; the new previews are already being made

            @notify_errors
            def undo():
                trace.event("undo-click")
                with trace.span("undo"):
                    kind = s.undo()
                if kind == "selection":
                    refresh_marks()
                    ui.notify("selection change undone")
                elif kind is not None:
                    with trace.span("show"):
                        show_current()  # the previous generation, its previews cached

            with ui.row().classes("gap-2 items-center"):
                breed_button = (
                    ui.button("next generation", on_click=next_generation)
                    .props("color=primary data-testid=next-generation")
                    .mark("next-generation")
                )
                undo_button = (
                    ui.button("undo", icon="undo", on_click=undo)
                    .props("outline dense data-testid=undo")
                    .mark("undo")
                    .tooltip("undo the last breed, choice or jump (key u)")
                )
            compare_button = (
                ui.button("compare parents", icon="compare", on_click=lambda: lightbox.compare())
                .props("outline dense data-testid=compare")
                .tooltip("2–4 parents side by side with the input")
            )
            with ui.column().classes("gap-2 w-full") as controls:
                view["suggest"] = breeding_controls(s, population)
                view["controls"] = controls_look(s, population)
            ui.label("chromosomes that evolve (this generation)").classes("font-bold text-sm")
            evolving = [c for c in CHROMOSOMES if c not in s.selection.locked]

            @notify_errors
            def set_evolving(_=None):
                if view["quiet"]:
                    return
                s.set_evolving([c for c, box in boxes.items() if box.value])
                refresh_marks()

            with ui.grid(columns=2).classes("gap-0"):
                boxes = {
                    c: ui.checkbox(LABELS[c], value=c in evolving, on_change=set_evolving)
                    .props(f"dense data-testid=evolve-{c}")
                    .mark(f"evolve-{c}")
                    for c in CHROMOSOMES
                }
            ui.label("chromosome replication").classes("font-bold text-sm")
            options = {-1: "off", **{i: f"from #{i}" for i in range(len(population))}}
            rep = s.selection.replicate
            with ui.row().classes("gap-2 no-wrap w-full"):
                rep_from = (
                    ui.select(options, value=rep[0] if rep else -1, label="individual")
                    .classes("w-1/2")
                    .props("dense data-testid=replicate-from")
                )
                rep_chrom = (
                    ui.select(
                        {c: LABELS[c] for c in CHROMOSOMES},
                        value=rep[1] if rep else "rotation",
                        label="chromosome",
                    )
                    .classes("w-1/2")
                    .props("dense")
                )

            @notify_errors
            def set_replicate(_=None):
                if view["quiet"]:
                    return
                s.set_replicate(
                    None if rep_from.value in (-1, None) else int(rep_from.value), rep_chrom.value
                )
                refresh_marks()

            rep_from.on_value_change(set_replicate)
            rep_chrom.on_value_change(set_replicate)

            @notify_errors
            def set_background(e):
                if e.value != s.settings.background:
                    s.update_settings(background=e.value)
                    ui.navigate.to("/")

            ui.select(
                BACKGROUND_NAMES,
                value=s.settings.background,
                label="background",
                on_change=set_background,
            ).classes("w-full").props("dense data-testid=background").mark("background")
            ui.button(
                "clear choices",
                on_click=notify_errors(lambda: (s.clear_selection(), refresh_marks())),
            ).props("flat dense")
            with ui.row().classes("items-end gap-2 no-wrap"):
                ui.image(source_url(s)).classes("w-24").props(
                    "fit=contain no-transition data-testid=source"
                ).tooltip("the input")
                about = ui.label(about_text()).classes("text-xs text-slate-500")
    keys.update(toggle=toggle, undo=undo)
    refresh_marks()


def breed_and_start(s: StudioSession) -> None:
    """Breed the next generation and start making its previews at once (before the page has
    drawn its cards)."""
    s.breed()
    s.start_generation()


def short_notice(report: dict, room: int) -> str:
    """What to tell the person when screening found fewer viable candidates than it shows."""
    viable = int(report.get("viable", 0))
    return (
        f"Only {viable} of {report.get('screened', 0)} candidates passed screening "
        f"(enough coverage and objects, unlike the others): {max(room - viable, 0)} of these "
        "previews are the best of the rest. Try other parents, a wilder strength or a lower "
        "least coverage in settings."
    )


def controls_look(s: StudioSession, population) -> tuple:
    """What `breeding_controls` shows for `population` (but the suggest status, a text set in
    place): they are drawn again only when it changes."""
    st = s.settings
    report = s.report()
    kept = sum(1 for g in population if g.meta.get("operator") == "keep")
    notice = short_notice(report, len(population) - kept) if report.get("short") else None
    return notice, st.paper, st.strength, st.suggest


def breeding_controls(s: StudioSession, population):
    """The Breeder's controls: strength (gentle ↔ wild), "suggest" (the learnt taste), and the
    notice when screening found too few viable candidates; returns the suggest status label
    (None in paper mode)."""
    st = s.settings
    report = s.report()
    if report.get("short"):
        kept = sum(1 for g in population if g.meta.get("operator") == "keep")
        ui.label(short_notice(report, len(population) - kept)).classes(
            "text-xs text-amber-200 bg-amber-900 rounded p-1"
        ).props("data-testid=short-notice")
    if st.paper:
        ui.label("paper mode: the paper's exact scheme (settings)").classes(
            "text-xs text-slate-500"
        ).props("data-testid=paper-mode")
        return None

    @notify_errors
    def set_strength(e):
        value = round(float(e.value), 2)
        if value != s.settings.strength:
            s.update_settings(strength=value)

    @notify_errors
    def set_suggest(e):
        if bool(e.value) != s.settings.suggest:
            s.update_settings(suggest=bool(e.value))
        suggest_status.set_text(suggest_text(s))

    with ui.row().classes("items-center no-wrap gap-2 w-full"):
        ui.label("gentle").classes("text-xs")
        ui.slider(min=0, max=1, step=0.05, value=st.strength, on_change=set_strength).props(
            "dense label data-testid=strength"
        ).classes("grow").tooltip(
            "mutation strength: gentle (offspring close to their parents) to wild"
        )
        ui.label("wild").classes("text-xs")
    with ui.row().classes("items-center no-wrap gap-1 w-full"):
        ui.switch("suggest", value=st.suggest, on_change=set_suggest).props(
            "dense data-testid=suggest"
        ).tooltip(
            "show the offspring the breeder expects you to like more than the kept ones "
            "(at least two slots explore)"
        )
        suggest_status = (
            ui.label(suggest_text(s))
            .classes("text-xs text-slate-500")
            .props("data-testid=suggest-status")
        )
    return suggest_status


def suggest_text(s: StudioSession) -> str:
    from assemblage.studio.session import SUGGEST_AFTER

    if not s.settings.suggest:
        return "off: the nine spread out"
    picked = s.picked_generations()
    if picked < SUGGEST_AFTER:
        return f"learns your taste from {SUGGEST_AFTER} generations of picks ({picked} so far)"
    return f"on: learnt from {picked} generations of picks, at least 2 slots explore"


#: The swatch of a library object without a colour of its own (it takes the input's).
NO_COLOUR = "repeating-linear-gradient(45deg, #ddd 0 4px, #fff 4px 8px)"
UNDO_NAMES = {"breed": "breed", "selection": "choice", "goto": "jump"}
BACKGROUND_NAMES = {
    "black": "black",
    "white": "white",
    "grey": "grey",
    "source": "the input, dimmed",
}


def source_url(s: StudioSession) -> str:
    """The input as an image for the page: the image itself (as a browser shows it), or a
    rendered view of a mesh input's model."""
    path = s.input_path
    if path.suffix.lower() in (".png", ".jpg", ".jpeg", ".gif", ".webp", ".bmp"):
        return STUDIO.file_url(path)
    try:
        return STUDIO.file_url(s.source_view())
    except AssemblageError:
        return PLACEHOLDER


class Lightbox:
    """A large view of one individual (zoom, pan, Escape closes) and the comparison of 2–4."""

    def __init__(self, s: StudioSession, population, on_change=None):
        self.s, self.population = s, population
        self.on_change = on_change or (lambda: None)
        self.index = 0
        with (
            ui.dialog().props("maximized transition-duration=0") as self.dialog,
            ui.card()
            .classes("w-full h-full p-2 gap-2 bg-slate-900 text-white")
            .props("data-testid=lightbox"),
        ):
            with ui.row().classes("w-full items-center gap-3"):
                self.title = (
                    ui.label().classes("text-lg font-bold").props("data-testid=lightbox-title")
                )
                self.status = (
                    ui.label()
                    .classes("text-sm text-slate-300")
                    .props("data-testid=lightbox-status")
                )
                ui.space()
                self.parent = ui.checkbox("parent", on_change=self._parent).props(
                    "dark color=amber data-testid=lightbox-parent"
                )
                self.keep = ui.checkbox("keep", on_change=self._keep).props(
                    "dark color=light-blue data-testid=lightbox-keep"
                )
                self.with_source = ui.checkbox("input beside", on_change=self._layout).props(
                    "dark data-testid=lightbox-source"
                )
                ui.button(icon="zoom_in", on_click=lambda: zoom_by(self.box, 1.5)).props(
                    "flat round color=white data-testid=zoom-in"
                )
                ui.button(icon="zoom_out", on_click=lambda: zoom_by(self.box, 1 / 1.5)).props(
                    "flat round color=white data-testid=zoom-out"
                )
                ui.button(icon="chevron_left", on_click=lambda: self.show(self.index - 1)).props(
                    "flat round color=white"
                )
                ui.button(icon="chevron_right", on_click=lambda: self.show(self.index + 1)).props(
                    "flat round color=white"
                )
                ui.button(icon="close", on_click=self.dialog.close).props(
                    "flat round color=white data-testid=lightbox-close"
                )
            with ui.row().classes("w-full grow no-wrap gap-2").style("height: calc(100vh - 80px)"):
                self.box, self.img = zoom_box("grow h-full", "lightbox-image")
                self.source = (
                    ui.image(source_url(s))
                    .classes("w-1/3 h-full")
                    .props("fit=contain no-transition data-testid=lightbox-input")
                )
                self.source.set_visibility(False)
        with (
            ui.dialog().props("maximized transition-duration=0") as self.comparison,
            ui.card()
            .classes("w-full h-full p-2 gap-2 bg-slate-900 text-white")
            .props("data-testid=comparison"),
        ):
            with ui.row().classes("w-full items-center"):
                ui.label("comparison (scroll to zoom, drag to pan)").classes("font-bold")
                ui.space()
                ui.button(icon="close", on_click=self.comparison.close).props(
                    "flat round color=white"
                )
            self.panels = ui.row().classes("w-full grow no-wrap gap-2")

    def open(self, index: int) -> None:
        trace.event("lightbox-open", index=index)
        self.dialog.open()
        self.show(index)

    def show(self, index: int) -> None:
        self.index = index % len(self.population)
        i, s = self.index, self.s
        self.title.set_text(f"#{i}")
        self.status.set_text("rendering the large view…")
        self.parent.set_value(i in s.selection.parents)
        self.keep.set_value(i in s.selection.keep)
        self.img.props(remove="data-large")
        small = s.cached_preview(i, self.population)
        if small is not None:
            set_img(self.img, STUDIO.file_url(small))
        asyncio.create_task(self._load(i))

    async def _load(self, i: int) -> None:
        """Show the large view's draft as soon as it is written (`data-large=draft`), the view
        itself when it is (`data-large=final`), its stats when measured."""
        try:
            job = self.s.large_view_job(i, self.population)
            draft = await asyncio.wrap_future(job.draft)
            if i != self.index:
                return
            if not job.image.done():
                set_img(self.img, STUDIO.file_url(draft))
                self.img.props("data-large=draft")
                self.status.set_text("antialiasing the large view…")
                trace.event("large-draft-shown", index=i)
            path = await asyncio.wrap_future(job.image)
            if i != self.index:
                return
            set_img(self.img, STUDIO.file_url(path))
            self.img.props("data-large=final")
            trace.event("large-shown", index=i)
            path, stats = await asyncio.wrap_future(job.done)
        except AssemblageError as e:
            self.status.set_text(str(e))
            return
        if i != self.index:
            return
        self.status.set_text(
            f"{stats['count']:,} objects · coverage {stats['coverage']:.0%} · "
            "scroll to zoom, drag to pan, Esc closes"
        )

    def _parent(self, e) -> None:
        if (self.index in self.s.selection.parents) != bool(e.value):
            self.s.set_parent(self.index, e.value)
            self.on_change()

    def _keep(self, e) -> None:
        if (self.index in self.s.selection.keep) != bool(e.value):
            self.s.set_keep(self.index, e.value)
            self.on_change()

    def sync(self) -> None:
        """Show the current choices of the open individual (after a key or a card's toggle)."""
        self.parent.set_value(self.index in self.s.selection.parents)
        self.keep.set_value(self.index in self.s.selection.keep)

    def _layout(self, e) -> None:
        self.source.set_visibility(bool(e.value))

    @notify_errors
    async def compare(self) -> None:
        chosen = list(self.s.selection.parents)[:4]
        if len(chosen) < 2:
            raise AssemblageError("choose 2–4 parents to compare them")
        self.panels.clear()
        imgs = []
        with self.panels:
            for i in chosen:
                with ui.column().classes("grow h-full gap-1").style("flex-basis: 0"):
                    ui.label(f"#{i}").classes("text-sm")
                    box, img = zoom_box("w-full grow", f"compare-{i}")
                    box.style("height: calc(100vh - 120px)")
                    imgs.append((i, img))
            with ui.column().classes("grow h-full gap-1").style("flex-basis: 0"):
                ui.label("input").classes("text-sm")
                ui.image(source_url(self.s)).classes("w-full").style(
                    "height: calc(100vh - 120px)"
                ).props("fit=contain no-transition data-testid=compare-input")
        self.comparison.open()
        jobs = [(img, self.s.large_view_job(i, self.population)) for i, img in imgs]
        for img, job in jobs:  # each draft first (when the view is not there yet), then the view
            draft = await asyncio.wrap_future(job.draft)
            if not job.image.done():
                set_img(img, STUDIO.file_url(draft))
        for img, job in jobs:
            set_img(img, STUDIO.file_url(await asyncio.wrap_future(job.image)))


async def load_preview(
    s: StudioSession, i: int, image, stats, population, current=lambda: True
) -> None:
    """Make (or fetch from the cache) one preview in the session's preview pool; show the
    image as soon as it is written, its stats when they are measured (unless the card shows
    another generation by then: `current()` false)."""
    try:
        job = s.preview_job(i, population)
        path = await asyncio.wrap_future(job.image)
        if not current():
            return
        url = STUDIO.file_url(path)
        if image._props.get("src") != url:
            image.set_source(url)
        trace.event("preview-shown", index=i)
        path, info = await asyncio.wrap_future(job.done)
        if not current():
            return
        stats.set_text(f"#{i} · {info['count']:,} objects · {info['coverage']:.0%}")
    except AssemblageError as e:
        stats.set_text(f"#{i} · {e}")
    except RuntimeError:  # the page was closed or reloaded meanwhile
        pass
    except Exception as e:  # a failure of one preview must not break the page
        stats.set_text(f"#{i} · preview failed ({type(e).__name__})")


# -- individual view -------------------------------------------------------------------------------
DOWNLOADS = (".json", ".png", ".gif", ".pov", ".glb", ".usdc")


async def individual_page(index: str):
    s = STUDIO.session
    s.reload()
    if not index.isdigit() or not 0 <= int(index) < len(s.population):
        header("no such individual")
        with ui.column().classes("p-4 gap-2").props("data-testid=not-found"):
            ui.label(
                f"generation {s.population.generation} has no individual {index[:40]}: "
                f"individuals are numbered 0–{len(s.population) - 1}."
            ).classes("text-lg")
            ui.link("back to the breeding view", "/")
        return
    index = int(index)
    genome = s.population[index]
    gid = s.generation_id
    header(f"generation {s.population.generation} · individual #{index}")
    with ui.row().classes("w-full gap-6 items-start no-wrap"):
        with ui.column().classes("gap-2 grow").style("max-width: 880px"):
            ui.label("function visualiser").classes("font-bold")
            sheet = ui.image(PLACEHOLDER).classes("w-full").props("data-testid=sheet")
            with ui.expansion("expressions", value=False).classes("w-full"):
                for c, text in genome.texts().items():
                    ui.label(f"{LABELS[c]}: {text}").classes("font-mono text-xs break-all")
            ui.label("3D view (drag to orbit, scroll to zoom)").classes("font-bold")
            scene_box = ui.column()
        with ui.column().classes("gap-2 w-96 shrink-0"):
            ui.label("downloads").classes("font-bold")
            with ui.column().classes("gap-1"):
                for suffix in DOWNLOADS:
                    label = {
                        ".png": s.png_label(index),
                        ".gif": "download turntable .gif (60 frames, 640×480)",
                    }.get(suffix, f"download {suffix}")
                    ui.link(label, f"/download/{gid}/{index}{suffix}").props(
                        f"download data-testid=download{suffix.replace('.', '-')}"
                    ).classes("text-sm")
            ui.separator()
            render_panel(s, index)
            ui.separator()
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
    await ui.context.client.connected()  # the page is shown; the heavy parts follow
    path = await run.io_bound(s.visualiser_sheet, index)
    if path is not None:
        sheet.set_source(STUDIO.file_url(path))
    try:
        glb = await run.io_bound(s.view_model, index)
    except AssemblageError as e:
        with scene_box:
            ui.label(f"3D view unavailable: {e}").classes("text-sm text-slate-500")
        return
    source = await run.io_bound(s.view_source_model)
    if glb is not None:
        a = s.assemblage(index)
        lo, hi = a.bounds()
        centre = (lo + hi) / 2
        radius = float(max((hi - lo).max(), 1e-3))
        with scene_box:
            with ui.scene(width=880, height=480, grid=False, background_color="#111").props(
                "data-testid=scene"
            ) as scene:
                if source is not None:  # the source model under the objects
                    scene.gltf(STUDIO.file_url(source))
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


def render_panel(s: StudioSession, index: int) -> None:
    """The final render of `index`: its state and progress come from the store, so a reload or
    another tab shows a running render; an interrupted one can be resumed."""
    from assemblage.studio.session import RENDER_PRESETS, render_size

    aspect = s.input_aspect()
    ui.label("final render (POV-Ray)").classes("font-bold")
    w0, h0 = s.default_render_size(1280)

    def apply_preset(e):
        if e.value in RENDER_PRESETS:
            w, h = render_size(aspect, RENDER_PRESETS[e.value])
            width.set_value(w)
            height.set_value(h)

    ui.select(
        list(RENDER_PRESETS), value="preview (1280)", label="size preset", on_change=apply_preset
    ).classes("w-full").props("dense data-testid=render-preset").mark("render-preset")
    with ui.row().classes("w-full no-wrap gap-2"):
        width = (
            ui.number("width", value=w0, min=16, max=16384, step=16, format="%d")
            .classes("w-1/2")
            .props("dense data-testid=render-width")
            .mark("render-width")
        )
        height = (
            ui.number("height", value=h0, min=16, max=16384, step=16, format="%d")
            .classes("w-1/2")
            .props("dense data-testid=render-height")
            .mark("render-height")
        )
    with ui.row().classes("w-full no-wrap gap-2"):
        quality = (
            ui.select(
                {"final": "final (+Q9 +A0.3)", "draft": "draft (+Q4 -A)"},
                value="final",
                label="quality",
            )
            .classes("w-1/2")
            .props("dense")
            .mark("render-quality")
        )
        slices = (
            ui.number("slices (0 = automatic)", value=0, min=0, max=512, format="%d")
            .classes("w-1/2")
            .props("dense")
            .mark("render-slices")
        )
    ui.label(
        f"farm: {STUDIO.scheduler} · background: {BACKGROUND_NAMES[s.settings.background]}"
    ).classes("text-xs text-slate-500")
    buttons = ui.row()
    progress = ui.linear_progress(value=0, show_value=False).props(
        "data-testid=render-progress instant-feedback"
    )
    status = (
        ui.label("").classes("text-sm").props("data-testid=render-status").mark("render-status")
    )
    result = (
        ui.image(PLACEHOLDER)
        .classes("w-full")
        .props("data-testid=render-image no-transition no-spinner fit=contain")
    )
    result.set_visibility(False)
    links = ui.row().classes("gap-3")
    state = {"id": None, "shown": None, "finished": None}

    @notify_errors
    async def start():
        size = (int(width.value), int(height.value))
        rid = s.begin_render(
            index,
            size=size,
            quality=quality.value,
            slices=int(slices.value or 0) or None,
            scheduler=STUDIO.scheduler,
        )
        STUDIO.start_render(rid)
        state["id"] = rid
        status.set_text("rendering…")
        poll()

    @notify_errors
    def resume():
        rid = state["id"]
        if rid is not None:
            STUDIO.start_render(rid, resume=True)
            status.set_text("resuming…")

    def stop():
        event = STUDIO.cancels.get(state["id"])
        if event is not None:
            event.set()
            status.set_text("cancelling…")

    def poll():
        renders = s.renders_of(index)
        if state["id"] is None and renders:
            state["id"] = renders[0]["id"]
        r = next((r for r in renders if r["id"] == state["id"]), None)
        if r is None:
            return
        running = r["status"] == "running"
        go.set_enabled(not running)
        cancel.set_enabled(running and r["id"] in STUDIO.cancels)
        again.set_visibility(r["status"] == "interrupted")
        progress.set_value(r["progress"])
        done = len(r["done"])
        total = max(len(r["plan"]), 1)
        text = {
            "running": f"rendering {r['width']}×{r['height']}: slice {done} of {total}",
            "interrupted": f"interrupted at {r['progress']:.0%} ({done} of {total} slices)",
            "done": f"done: {r['width']}×{r['height']} {r['quality']}",
            "failed": f"failed: {r['message'] or ''}",
            "cancelled": "cancelled",
        }[r["status"]]
        status.set_text(text)
        shown = r["path"] if r["status"] == "done" else r["partial_path"]
        if shown is not None and shown.exists():
            url = STUDIO.file_url(shown)
            if url != state["shown"]:
                state["shown"] = url
                result.set_source(url)
                result.set_visibility(True)
        if r["status"] == "done" and state["finished"] != r["id"]:
            state["finished"] = r["id"]
            draw_links(renders)

    def draw_links(renders):
        links.clear()
        with links:
            for k, r in enumerate(x for x in renders if x["status"] == "done" and x["path"]):
                if not r["path"].exists():
                    continue
                url = STUDIO.file_url(r["path"])
                tag = f"{r['width']}×{r['height']} {r['quality']}"
                ui.link(f"full size {tag}", url, new_tab=True).props(
                    "data-testid=render-full" if k == 0 else ""
                ).classes("text-sm")
                ui.link("download", url.split("?")[0]).props(
                    f"download={r['path'].name}"
                    + (" data-testid=render-download" if k == 0 else "")
                ).classes("text-sm")

    with buttons:
        go = ui.button("render", on_click=start).props("data-testid=render").mark("render")
        cancel = ui.button("cancel", on_click=stop).props("flat data-testid=cancel").mark("cancel")
        cancel.disable()
        again = (
            ui.button("resume", on_click=resume).props("outline data-testid=resume").mark("resume")
        )
        again.set_visibility(False)
    draw_links(s.renders_of(index))
    poll()
    ui.timer(0.5, poll)


# -- history ---------------------------------------------------------------------------------------
async def history_page():
    s = STUDIO.session
    s.reload()
    header("history")
    gens = s.history()
    children: dict[int | None, list] = {}
    for g in gens:
        children.setdefault(g.parent_id, []).append(g)
    thumbs = []
    by_id = {g.id: g for g in gens}
    on_screen = set()  # the current generation and its ancestors: their branches stay
    gid = s.generation_id
    while gid is not None and gid not in on_screen:
        on_screen.add(gid)
        gid = by_id[gid].parent_id if gid in by_id else None

    def node(g):
        parent = by_id.get(g.parent_id)
        kids = children.get(g.id, [])
        current = g.id == s.generation_id
        what = (
            "random population"
            if parent is None and "import" not in g.choices
            else (
                f"imported {g.choices['import']}"
                if g.choices.get("import")
                else f"parents {g.choices.get('parents')}"
                + (f" · keep {g.choices.get('keep')}" if g.choices.get("keep") else "")
                + (f" · locked {g.choices.get('locked')}" if g.choices.get("locked") else "")
                + (f" · replicate {g.choices['replicate']}" if g.choices.get("replicate") else "")
            )
        )
        with (
            ui.card()
            .classes(
                "p-1 gap-0 cursor-pointer flex-row items-center no-wrap "
                + ("ring-4 ring-amber-400" if current else "")
            )
            .props(f"data-testid=history-node data-generation={g.id}")
            .on("click", lambda _, gid=g.id: goto(gid))
        ):
            cached = s.thumbnail_path(g.id)  # on disk: in the page at once, fetched in parallel
            thumb = (
                ui.element("img")
                .style("width: 96px; height: 72px; object-fit: contain")
                .props(f"src={STUDIO.file_url(cached) if cached.exists() else PLACEHOLDER}")
            )
            if not cached.exists():
                thumbs.append((g.id, thumb))
            with ui.column().classes("gap-0 px-2 w-44"):
                ui.label(f"{'▶ ' if current else ''}generation {g.number}").classes("font-bold")
                ui.label(what).classes("text-xs text-slate-600 break-all")
                if len(kids) > 1:
                    ui.badge(f"branch point · {len(kids)} branches", color="amber-8").props(
                        "data-testid=branch-point"
                    )
            if parent is not None and g.id not in on_screen:
                ui.button(icon="delete", on_click=lambda _, gid=g.id: delete(gid)).props(
                    f"flat dense round size=sm data-testid=delete-branch-{g.id}"
                ).on("click.stop", lambda: None).tooltip("delete this branch")

    def chain(g):
        """A line of descent, left to right (wrapping), then its branches below, indented."""
        with ui.row().classes("gap-1 items-center"):
            while True:
                node(g)
                kids = children.get(g.id, [])
                if len(kids) != 1:
                    break
                g = kids[0]
                ui.icon("arrow_forward", size="xs").classes("text-slate-400")
        if len(kids) > 1:
            with ui.column().classes("gap-2 ml-8 border-l-4 border-amber-400 pl-3"):
                for k, kid in enumerate(kids):
                    ui.label(f"branch {k + 1} of {len(kids)} from generation {g.number}").classes(
                        "text-xs text-amber-800"
                    )
                    chain(kid)

    with ui.column().classes("gap-1"):
        ui.label(
            "Every generation is kept. Open any of them (it starts with nothing chosen); "
            "breeding from it starts a branch. Undo on the breeding view goes back."
        ).classes("text-sm")
        with ui.column().classes("gap-4 w-full").props("data-testid=history-tree"):
            for root in children.get(None, []):
                with ui.column().classes("gap-1 w-full"):
                    chain(root)

    async def load_thumbnail(gid, thumb):
        try:
            path = await asyncio.wrap_future(s.thumbnail_job(gid))
            set_img(thumb, STUDIO.file_url(path))
        except Exception:  # the page was left, or a preview failed: the node keeps its text
            pass

    for gid, thumb in thumbs:  # the missing ones, composed in the preview pool
        asyncio.create_task(load_thumbnail(gid, thumb))


@notify_errors
def goto(generation_id: int):
    STUDIO.session.goto(generation_id)
    ui.navigate.to("/")


@notify_errors
async def delete(generation_id: int):
    s = STUDIO.session
    count = len(s.branch(generation_id))
    with ui.dialog() as dialog, ui.card():
        ui.label(f"Delete this branch ({count} generation{'s' if count != 1 else ''})?")
        ui.label("Its choices no longer count for breeding. This cannot be undone.").classes(
            "text-sm"
        )
        with ui.row():
            ui.button("delete", on_click=lambda: dialog.submit(True)).props(
                "color=negative data-testid=confirm-delete"
            )
            ui.button("keep it", on_click=lambda: dialog.submit(False)).props("flat")
    if await dialog:
        s.delete_branch(generation_id)
        ui.navigate.to("/history")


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
            prep = Preparation()
            bundled = {f"image:{k}": f"{k} (image)" for k in IMAGES}
            bundled.update({f"mesh:{k}": f"{k} (mesh)" for k in MESHES})
            choice = ui.select(bundled, label="bundled input").classes("w-full")

            @notify_errors
            async def use_bundled():
                if not choice.value:
                    raise AssemblageError("pick a bundled input first")
                kind, name = choice.value.split(":", 1)
                path = bundled_image(name) if kind == "image" else bundled_mesh(name)
                data = path.read_bytes()
                if await prep.run(f"preparing {path.name}", s.set_input, data, path.name):
                    ui.notify(f"input: {path.name}", type="positive")
                    ui.navigate.to("/setup")

            ui.button("use it", on_click=use_bundled)
            ui.upload(
                label="or upload an image or mesh",
                on_upload=upload_handler(lambda e: upload_input(e, prep)),
                on_rejected=rejected,
                max_file_size=MAX_UPLOAD,
                auto_upload=True,
            ).props(
                "accept='.png,.jpg,.jpeg,.tif,.tiff,.webp,.bmp,.gif,"
                ".obj,.ply,.stl,.glb,.gltf,.off' data-testid=upload-input"
            ).classes("w-full").mark("upload-input")
            placement_editor(s, prep)
            prep.draw()
            ui.label(
                "genome from a file (replaces the last individual in a new generation)"
            ).classes("text-sm")
            ui.upload(
                label="import genome .json",
                on_upload=upload_handler(upload_genome),
                on_rejected=rejected,
                max_file_size=4 * 1024 * 1024,
                auto_upload=True,
            ).classes("w-full").mark("upload-genome")
        with ui.column().classes("gap-2 w-96"):
            library_editor(s)
        with ui.column().classes("gap-2 w-80"):
            settings_editor(s)


def rejected(e=None):
    ui.notify(
        f"file refused: larger than {MAX_UPLOAD // (1024 * 1024)} MB "
        "or of a type that is not accepted",
        type="negative",
    )
    if e is not None and hasattr(e.sender, "reset"):
        e.sender.reset()  # the widget must not go on showing the refused file as uploaded


def upload_handler(fn):
    """An upload handler whose refusal is one red line naming the file, after which the upload
    widget is reset (it would otherwise show the refused file as uploaded)."""

    @functools.wraps(fn)
    async def wrapper(e):
        try:
            await fn(e)
        except AssemblageError as err:
            name = str(getattr(e.file, "name", "the file"))
            message = str(err)
            if name not in message:
                message = f"{name!r} refused: {message}"
            ui.notify(message, type="negative", multi_line=True)
            e.sender.reset()

    return wrapper


def _check_upload(e, limit: int | None = None) -> None:
    """Refuse an upload by its size before reading it (the browser's own limit can be bypassed)."""
    limit = MAX_UPLOAD if limit is None else limit
    size = e.file.size()
    if size > limit:
        raise InputError(
            f"{e.file.name!r}: {size:,} bytes is larger than the upload limit of {limit:,}"
        )


async def upload_input(e, prep):
    _check_upload(e)
    validated_suffix(e.file.name)
    data = await e.file.read()
    name = e.file.name
    if await prep.run(f"preparing {name}", STUDIO.session.set_input, data, name):
        ui.notify(f"input: {name}", type="positive")
        ui.navigate.to("/setup")
    else:
        e.sender.reset()


#: What each placement of a mesh input does, for the person choosing one.
PLACEMENT_NAMES = {
    "auto": "auto (the file's own UVs, else surface)",
    "uv": "uv: the paper's, through the layout",
    "surface": "surface: every grid point on the model",
    "cylindrical": "cylindrical: angle × height",
    "spherical": "spherical: angle × elevation",
}
UP_NAMES = {"auto": "auto (z for STL, else y)", "y": "y (glTF)", "z": "z (scans, CAD)"}


def placement_editor(s: StudioSession, prep) -> None:
    """Placement and up axis of a mesh input; the mesh is prepared for them (progress, cancel)
    before they become the session's."""
    mesh = s.input_path.suffix.lower() in mesh_suffixes()
    ui.label("mesh placement" + ("" if mesh else " (for mesh inputs)")).classes("font-bold")
    placement = (
        ui.select(PLACEMENT_NAMES, value=s.settings.placement, label="where objects land")
        .classes("w-full")
        .props("dense data-testid=setting-placement")
    )
    up = (
        ui.select(UP_NAMES, value=s.settings.up, label="up axis")
        .classes("w-full")
        .props("dense data-testid=setting-up")
    )

    @notify_errors
    async def apply(_=None):
        chosen = (placement.value, up.value)
        if chosen == (s.settings.placement, s.settings.up):
            return
        if not await prep.run(f"preparing {chosen[0]} placement", s.set_placement, *chosen):
            placement.value, up.value = s.settings.placement, s.settings.up  # kept as it was

    placement.on_value_change(apply)
    up.on_value_change(apply)


def mesh_suffixes() -> set[str]:
    from assemblage.canvas.meshio import SUFFIXES

    return set(SUFFIXES)


class Preparation:
    """A mesh preparation run from the page: its progress bar and what it is doing, and a
    cancel button (the session keeps its input and placement when it is cancelled)."""

    def __init__(self):
        self.state = {"fraction": 0.0, "what": ""}
        self.cancel = threading.Event()
        self.running = False

    def draw(self) -> None:
        with ui.column().classes("w-full gap-1") as self.box:
            self.status = ui.label("").classes("text-sm").props("data-testid=prepare-status")
            with ui.row().classes("w-full items-center no-wrap gap-2"):
                self.bar = (
                    ui.linear_progress(value=0, show_value=False)
                    .classes("grow")
                    .props("data-testid=prepare-progress instant-feedback")
                )
                self.stop = ui.button("cancel", icon="close", on_click=self.cancel.set).props(
                    "flat dense data-testid=prepare-cancel"
                )
        self.box.set_visibility(False)
        ui.timer(0.25, self._show)

    def _show(self) -> None:
        if self.running:
            self.bar.set_value(self.state["fraction"])
            self.status.set_text(
                f"{self.title}: {self.state['what'] or 'starting'} ({self.state['fraction']:.0%})"
            )

    def _progress(self, fraction: float, what: str) -> None:  # in the worker thread
        self.state.update(fraction=float(fraction), what=str(what))

    async def run(self, title: str, fn, *args) -> bool:
        """Run `fn(*args, progress=, cancel=)` in a worker thread, showing its progress; True
        when it finished, False when the person cancelled it (errors are raised)."""
        if self.running:
            raise AssemblageError("a mesh is being prepared; wait for it or cancel it")
        self.title, self.running = title, True
        self.state.update(fraction=0.0, what="")
        self.cancel.clear()
        self.box.set_visibility(True)
        self.stop.enable()
        try:
            await run.io_bound(fn, *args, progress=self._progress, cancel=self.cancel)
        except PreparationCancelled:
            self.status.set_text(f"{title}: cancelled; nothing changed")
            return False
        except AssemblageError:  # shown as the one red line of the handler that ran it
            self.status.set_text("")
            self.box.set_visibility(False)
            raise
        finally:
            self.running = False
            self.stop.disable()
        self.bar.set_value(1.0)
        self.status.set_text(f"{title}: ready")
        return True


async def upload_genome(e):
    _check_upload(e, 4 * 1024 * 1024)
    data = await e.file.read()
    await run.io_bound(STUDIO.session.import_genome, data, e.file.name)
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
                with ui.row().classes("items-center gap-2 w-full no-wrap"):
                    ui.label(f"{k}. {obj.name}").classes("w-28 truncate").mark(f"library-{k}")
                    hex_colour = colour_to_hex(obj.colour) if obj.colour else ""
                    ui.element("div").classes("w-6 h-6 rounded border border-slate-400").style(
                        f"background: {hex_colour or NO_COLOUR}"
                    ).props(f"data-testid=swatch-{k}").tooltip(
                        hex_colour or "no colour of its own: takes the input's colour"
                    )
                    ui.color_input(
                        label="colour",
                        value=hex_colour,
                        on_change=lambda e, k=k: set_colour(k, e.value),
                        preview=True,
                    ).props("dense clearable").classes("w-36")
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
        on_upload=upload_handler(upload_mesh),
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
        "pool": ui.number(
            "pool (viable offspring the nine are chosen from)",
            value=st.pool,
            min=0,
            max=MAX_POOL,
            format="%d",
        ),
        "min_coverage": ui.number(
            "least coverage to pass screening", value=st.min_coverage, min=0, max=1, step=0.01
        ),
    }
    for key, field in fields.items():
        field.classes("w-full").props(f"data-testid=setting-{key}")
    paper = (
        ui.switch("paper mode: the paper's exact scheme (crossover, mutation above)")
        .props("data-testid=setting-paper")
        .tooltip("no screening, pool, strength or suggest: as Graça & Machado bred")
    )
    paper.value = st.paper

    @notify_errors
    def save():
        values = {
            k: (int(f.value) if k in ("n", "avg_window", "population", "pool") else float(f.value))
            for k, f in fields.items()
        }
        s.update_settings(**values, paper=bool(paper.value))
        ui.notify("settings saved", type="positive")

    ui.button("save settings", on_click=save).props("color=primary")
    seed = ui.number("seed", value=None, format="%d")

    @notify_errors
    def restart():
        s.restart(int(seed.value) if seed.value is not None else None)
        ui.navigate.to("/")

    ui.button("new random population", on_click=restart).props("outline")


class ImmutableFiles:
    """ASGI middleware: the store's files fetched by a versioned URL (`Studio.file_url`:
    `/files/…?v=<mtime>`, a new URL whenever the file changes) may be kept by the browser for
    good. Without it every undo, jump or reload revalidated each preview (nine requests)."""

    CACHE = b"public, max-age=31536000, immutable"

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        versioned = (
            scope["type"] == "http"
            and scope.get("method") == "GET"
            and scope.get("path", "").startswith("/files/")
            and b"v=" in scope.get("query_string", b"")
        )
        if not versioned:
            await self.app(scope, receive, send)
            return

        async def send_cached(message):
            if message["type"] == "http.response.start" and message.get("status") in (200, 206):
                headers = [(k, v) for k, v in message.get("headers", []) if k != b"cache-control"]
                message = {**message, "headers": [*headers, (b"cache-control", self.CACHE)]}
            await send(message)

        await self.app(scope, receive, send_cached)


#: The page's utility classes (`text-sm`, `gap-2`, …) made in the browser by UnoCSS with its
#: Tailwind 4 preset instead of NiceGUI's default, the Tailwind "play" script: that one scans
#: the page again on every DOM change, and a "next generation" (nine new images, texts and
#: toggles) cost the browser 0.4–0.95 s of script on this machine.
CSS_ENGINE = "wind4"


def register_pages(studio: Studio) -> None:
    """Register the studio's pages and its file route with NiceGUI (no side effects at import)."""
    global STUDIO
    STUDIO = studio
    app.add_media_files("/files", studio.store.files)
    ui.page("/")(breeding_page)
    ui.page("/individual/{index}")(individual_page)
    app.get("/download/{generation_id}/{name}")(download)
    ui.page("/history")(history_page)
    ui.page("/setup")(setup_page)


async def download(generation_id: int, name: str):
    """A download that can be fetched any number of times: `/download/<generation>/<i><suffix>`
    (the file is made on first request and kept in the store)."""
    from fastapi import HTTPException
    from fastapi.responses import FileResponse

    s = STUDIO.session
    stem, dot, ext = name.partition(".")
    if not stem.isdigit() or not dot or f".{ext}" not in DOWNLOADS:
        raise HTTPException(404, f"no download {name!r} (try {', '.join(DOWNLOADS)})")
    if generation_id not in {g.id for g in s.history()}:
        raise HTTPException(404, f"no generation {generation_id} in session {s.name!r}")
    population = s.store.population(generation_id, s.settings.breeding())
    if not 0 <= int(stem) < len(population):
        raise HTTPException(404, f"generation {generation_id} has no individual {stem}")
    try:
        path = await run.io_bound(s.export, int(stem), f".{ext}", population)
    except AssemblageError as e:
        raise HTTPException(422, str(e)) from None
    return FileResponse(path, filename=path.name)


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
    if trace.enabled():
        app.on_startup(lambda: asyncio.create_task(trace.watch_loop()))
    app.add_middleware(ImmutableFiles)
    app.add_middleware(StudioGuard, access=access or StudioAccess.for_listening(host))
    ui.run(
        host=host,
        port=port,
        title="assemblage studio",
        reload=False,
        show=show,
        favicon="🧩",
        uvicorn_logging_level="warning",
        unocss=CSS_ENGINE,
    )
