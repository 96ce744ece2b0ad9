"""The `assemblage` command: a thin layer over the library that reports errors as one line."""

from __future__ import annotations

import contextlib
import functools
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from assemblage.errors import AssemblageError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Breed large-scale assemblages of 3D objects from an image (paper: Graça & Machado).",
    pretty_exceptions_enable=False,
)
console = Console(stderr=False)
errors = Console(stderr=True)


#: Options shared by every command that builds assemblages.
InputOption = Annotated[
    Path | None,
    typer.Option(
        "--input",
        help="Source image, or a 3D model (.obj .ply .stl .off .glb .gltf) to cover (default: "
        "the bundled astronaut).",
    ),
]
UvOption = Annotated[
    str,
    typer.Option(
        "--uv",
        help="Parametrisation of a 3D model: auto (its own UVs, else LSCM for a disk, else an "
        "atlas), mesh, lscm or atlas.",
    ),
]
PlacementOption = Annotated[
    str,
    typer.Option(
        "--placement",
        help="Where a 3D model's grid points land: auto (uv where the file has its own UVs, else "
        "surface), uv (the paper's: points off the layout are dropped), surface (area-uniform, "
        "none dropped), cylindrical or spherical (angle and height / elevation around --up: the "
        "same genome looks alike on different models).",
    ),
]
UpOption = Annotated[
    str,
    typer.Option(
        "--up",
        help="A 3D model's up axis, for cylindrical/spherical placement and the camera: auto "
        "(z for STL, else y), y or z.",
    ),
]
ModelOption = Annotated[
    bool,
    typer.Option(
        "--model/--no-model",
        help="Previews: draw the source 3D model under the objects (its own colours, else grey).",
    ),
]
LibraryOption = Annotated[
    Path | None,
    typer.Option(
        "--library", help="Object library file (.toml/.json); default cube, sphere, pyramid."
    ),
]
SizeMaxOption = Annotated[
    float, typer.Option("--size-max", min=0.0, help="Largest object size, in grid cells.")
]


def _fail(message: str, code: int = 1):
    errors.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _save_image(image, out: Path) -> None:
    """Save a PIL image atomically: a failed or interrupted write leaves `out` as it was."""
    from assemblage.fileio import atomic_path

    with atomic_path(out) as part:
        image.save(part)  # the temporary name keeps the suffix, which picks the format


def reports_errors(command):
    """Turn library errors (and unreadable files) into one line on stderr and exit status 1."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except AssemblageError as e:
            _fail(str(e))
        except (OSError, MemoryError) as e:
            name = getattr(e, "filename", None)
            reason = getattr(e, "strerror", None) or str(e) or type(e).__name__
            _fail(f"{name}: {reason}" if name else reason)

    wrapper.__doc__ = _paragraphs(command.__doc__)
    return wrapper


def _paragraphs(doc: str | None) -> str | None:
    """A command's docstring with each paragraph on one line, so that `--help` wraps it to the
    terminal (Typer keeps single line breaks after the first paragraph)."""
    if doc is None:
        return None
    import inspect

    return "\n\n".join(" ".join(p.split()) for p in inspect.cleandoc(doc).split("\n\n"))


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )


def _input_canvas(path: Path | None, uv: str = "auto", placement: str = "auto", up: str = "auto"):
    """`open_canvas` on --input (default: the bundled image), with a progress bar while a mesh is
    prepared; Ctrl-C cancels the preparation (xatlas's child process is killed, nothing cached)."""
    from rich.progress import TaskProgressColumn

    from assemblage.canvas import open_canvas
    from assemblage.canvas.placement import check
    from assemblage.defaults import bundled_image
    from assemblage.errors import PreparationCancelled

    check(placement, up)
    path = Path(path) if path is not None else bundled_image()
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )
    try:
        with bar:
            task = bar.add_task(f"preparing {path.name}", total=1.0)

            def report(fraction: float, what: str) -> None:
                bar.update(task, completed=fraction, description=f"preparing {path.name}: {what}")

            return open_canvas(path, uv=uv, placement=placement, up=up, progress=report)
    except KeyboardInterrupt:
        raise PreparationCancelled(
            f"{path}: preparation cancelled (Ctrl-C); nothing was cached"
        ) from None


def _indices(text: str | None, what: str) -> list[int]:
    if not text:
        return []
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if not part.isdigit():
            raise AssemblageError(f"{what}: {part!r} is not an individual index (use e.g. 2,5)")
        out.append(int(part))
    return out


def _names(text: str | None) -> list[str]:
    from assemblage.genome import check_chromosome

    return [check_chromosome(p) for p in (text or "").split(",") if p.strip()]


@app.command()
@reports_errors
def random(
    out: Path = typer.Option(..., "--out", help="Folder to write the genome files to."),
    seed: int | None = typer.Option(
        None, help="Seed (random when omitted; recorded in the files)."
    ),
    count: int = typer.Option(9, "--count", min=1, max=10000, help="Number of genomes."),
    input: Path | None = typer.Option(
        None,
        "--input",
        help="Image or 3D model to screen generation 0 on: the breeder shows random genomes "
        "that cover it, spread out (writes breeder.json, so `breed OUT` continues the run).",
    ),
    uv: UvOption = "auto",
    n: int = typer.Option(
        128, "--n", min=8, max=2048, help="Breeder: grid size of the previews (default 128)."
    ),
    library: LibraryOption = None,
    paper: bool = typer.Option(
        False, "--paper", help="The paper's plain random genomes, unscreened (ignores --input)."
    ),
):
    """Write COUNT random genomes (a generation-0 population) to OUT as 00.json, 01.json, ...

    Example: assemblage random --seed 7 --count 9 --out pop

    Screened through the breeder: assemblage random --input photo.jpg --n 128 --out pop
    (then: assemblage breed pop --select 2,5)
    """
    from assemblage.evolution import Population

    if paper or input is None:
        pop = Population.random(count, seed=seed)
        paths = pop.save(out)
        console.print(f"wrote {len(paths)} genomes to {out} (seed {pop.seed})")
        return
    import json

    from assemblage.breeder import Breeder
    from assemblage.fileio import write_atomic

    state = {"input": str(Path(input).resolve()), "uv": uv}
    if library is not None:
        state["library"] = str(Path(library).resolve())
    canvas = _input_canvas(Path(input), uv)
    b = Breeder(canvas, _library(library), n=n, seed=seed, size=count)
    pop = b.start()
    paths = pop.save(out)
    state["run"] = b.to_dict()
    write_atomic(Path(out) / BREEDER_FILE, json.dumps(state) + "\n")
    r = b.report
    console.print(
        f"wrote {len(paths)} genomes to {out} (seed {pop.seed}); screened {r['screened']} "
        f"candidates, {r['viable']} viable"
    )
    if r.get("short"):
        errors.print(
            f"[bold yellow]warning:[/] only {r['viable']} candidates passed screening: the best "
            "available are shown",
            highlight=False,
            soft_wrap=True,
        )


@app.command()
@reports_errors
def visualize(
    genome: Path = typer.Argument(..., help="Genome file (.json)."),
    input: InputOption = None,
    uv: UvOption = "auto",
    placement: PlacementOption = "auto",
    up: UpOption = "auto",
    n: int = typer.Option(256, "--n", min=1, max=4096, help="Grid size: each map is n×n."),
    out: Path = typer.Option(
        ..., "--out", help="Folder for type.png rotation.png size.png x.png y.png sheet.png."
    ),
    avg_window: int = typer.Option(
        5, "--avg-window", min=1, max=255, help="Window m of avg, in grid cells."
    ),
):
    """Write the function visualiser's maps of GENOME (paper Fig. 2) and a labelled sheet.

    Example: assemblage visualize pop/00.json --input photo.png --n 256 --out vis
    """
    from assemblage.genome import Genome
    from assemblage.visualiser import write_visualisation

    g = Genome.load(genome)
    canvas = _input_canvas(input, uv, placement, up)
    paths = write_visualisation(
        g, canvas, out, n, title=f"{genome.name} · {g.id}", avg_window=avg_window
    )
    console.print(f"wrote {len(paths)} images to {out}")


@app.command()
@reports_errors
def breed(
    population: Path = typer.Argument(..., help="Population folder (00.json, 01.json, ...)."),
    select: str | None = typer.Option(None, "--select", help="Parents, 0-based indices: 2,5"),
    keep: str | None = typer.Option(None, "--keep", help="Individuals kept unchanged: 5"),
    lock: str | None = typer.Option(None, "--lock", help="Chromosomes not varied: x,y"),
    replicate: str | None = typer.Option(
        None, "--replicate", help="INDEX:CHROMOSOME copied into all and mutated: 3:rotation"
    ),
    seed: int | None = typer.Option(
        None, help="Seed of this step (random when omitted; recorded)."
    ),
    crossover: float | None = typer.Option(
        None,
        min=0.0,
        max=1.0,
        help="Crossover probability per chromosome pair (default 0.25; given, it replaces "
        "--strength).",
    ),
    mutation: float | None = typer.Option(
        None,
        min=0.0,
        max=1.0,
        help="Mutation probability per node (default 0.01; given, it replaces --strength).",
    ),
    size: int | None = typer.Option(
        None, min=1, max=10000, help="Size of the next generation (default: same)."
    ),
    input: Path | None = typer.Option(
        None,
        "--input",
        help="Image or 3D model to screen the offspring on: turns on the breeder (screening, "
        "pool, strength, learning from the picks). Remembered in the folder's breeder.json.",
    ),
    uv: UvOption = "auto",
    n: int | None = typer.Option(
        None,
        "--n",
        min=8,
        max=2048,
        help="Grid size of the previews the picks are made on (default 128).",
    ),
    library: LibraryOption = None,
    pool: int | None = typer.Option(
        None,
        "--pool",
        min=0,
        max=1000,
        help="Breeder: viable candidates the offspring are chosen from, spread out (default 36).",
    ),
    strength: float | None = typer.Option(
        None,
        "--strength",
        min=0.0,
        max=1.0,
        help="Breeder: variation from gentle (0) to wild (1) (default 0.5).",
    ),
    paper: bool = typer.Option(
        False,
        "--paper",
        help="The paper's exact scheme (pc 0.25, pm 0.01; no screening, pool or learning), as "
        "without --input.",
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Folder for the next generation (default: beside the population, named after the "
        "generation: pop -> pop-01).",
    ),
):
    """Breed the next generation of a population folder from scripted choices.

    Without --input this is the paper's scheme (as `Population.breed`). With --input (or in a
    folder written by such a call) a breeder screens the offspring on that input for coverage
    and near-duplicates, shows the ones that spread out most over a pool of candidates, and
    learns from the picks recorded in the folder's breeder.json which offspring to suggest.

    Example: assemblage breed pop --select 2,5 --keep 5 --lock x,y --replicate 3:rotation
    --seed 1 --out pop2

    With the breeder: assemblage breed pop --select 2,5 --input photo.jpg --n 128 --pool 36
    --strength 0.5 (writes pop-01/ with its breeder.json; breed pop-01 next, without --input)
    """
    from assemblage.evolution import BreedingSettings, Population, new_seed

    rep = None
    if replicate:
        index, sep, chromosome = replicate.partition(":")
        if not sep or not index.strip().isdigit() or not chromosome.strip():
            raise AssemblageError(
                f"--replicate {replicate!r}: expected INDEX:CHROMOSOME, e.g. 3:rotation"
            )
        rep = (int(index), chromosome.strip())
    choices = {
        "keep": _indices(keep, "--keep"),
        "lock": _names(lock),
        "replicate": rep,
        "seed": new_seed() if seed is None else seed,
    }
    parents = _indices(select, "--select")
    state_file = Path(population) / BREEDER_FILE
    breeder_asked = input is not None or pool is not None or strength is not None
    if paper and breeder_asked:
        raise AssemblageError(
            "--paper is the paper's scheme: leave out --input, --pool and --strength"
        )
    if paper or not (breeder_asked or state_file.is_file()):
        settings = BreedingSettings(
            crossover=0.25 if crossover is None else crossover,
            mutation=0.01 if mutation is None else mutation,
        )
        pop = Population.load(population, settings=settings)
        nxt = pop.breed(parents, size=size, **choices)
        state = None
    else:
        pop = Population.load(population)
        b, state = _breeder(
            pop, state_file, input, uv, n, library, pool, strength, crossover, mutation
        )
        if size is not None:
            b.size = size
        nxt = b.next(parents, **choices)
    out = Path(out) if out is not None else _next_folder(Path(population), nxt.generation)
    if out.resolve() == Path(population).resolve():
        raise AssemblageError(
            "--out must differ from the population folder (the parents would be lost)"
        )
    nxt.save(out)
    console.print(
        f"generation {nxt.generation}: wrote {len(nxt)} genomes to {out} (seed {nxt.seed})"
    )
    if state is not None:
        import json

        from assemblage.fileio import write_atomic

        state["run"] = b.to_dict()
        write_atomic(out / BREEDER_FILE, json.dumps(state) + "\n")
        r = b.report
        line = f"screened {r['screened']} candidates, {r['viable']} viable"
        line += "; offspring ranked by the picks so far" if r.get("learnt") else ""
        console.print(line)
        if r.get("short"):
            errors.print(
                f"[bold yellow]warning:[/] only {r['viable']} candidates passed screening: the "
                "best available are shown",
                highlight=False,
                soft_wrap=True,
            )


#: The breeder's state in a population folder: input, library and the run with its picks.
BREEDER_FILE = "breeder.json"


def _breeder(pop, state_file, input, uv, n, library, pool, strength, crossover, mutation):
    """The Breeder of a population folder: its recorded run, or a new one adopting the folder's
    population; command-line options override the recorded ones. Returns (breeder, state)."""
    import json

    from assemblage.breeder import Breeder
    from assemblage.evolution import BreedingSettings

    state = {}
    if state_file.is_file():
        try:
            state = json.loads(state_file.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise AssemblageError(
                f"{state_file}: not a breeder file ({type(e).__name__})"
            ) from None
        if not isinstance(state, dict):
            raise AssemblageError(f"{state_file}: not a breeder file")
    if input is not None:
        state["input"], state["uv"] = str(Path(input).resolve()), uv
    if library is not None:
        state["library"] = str(Path(library).resolve())
    source = state.get("input")
    canvas = _input_canvas(Path(source) if source else None, state.get("uv", "auto"))
    lib = _library(Path(state["library"]) if state.get("library") else None)
    if "run" in state:
        b = Breeder.from_dict(state["run"], canvas, lib)
    else:
        b = Breeder(canvas, lib, settings=BreedingSettings(), seed=pop.seed or 1, size=len(pop))
    changes = {}
    if pool is not None:
        changes["pool"] = pool
    if strength is not None:
        changes["strength"] = strength
    if crossover is not None or mutation is not None:
        changes.update(
            strength=None,
            crossover=b.settings.crossover if crossover is None else crossover,
            mutation=b.settings.mutation if mutation is None else mutation,
        )
    if changes:
        from dataclasses import replace

        b.settings = replace(b.settings, **changes)
    if n is not None:
        b.n = n
    at = next((i for i, node in enumerate(b.history) if node.population == pop), None)
    if at is None:
        b.adopt(pop)
    else:
        b.branch(at)
    return b, state


def _next_folder(population: Path, generation: int) -> Path:
    """The default folder of the next generation: pop -> pop-01, pop-01 -> pop-02."""
    import re

    stem = re.sub(r"-\d+$", "", population.name) or "population"
    return population.with_name(f"{stem}-{generation:02d}")


def _library(path: Path | None):
    from assemblage.library import ObjectLibrary

    return ObjectLibrary.load(path) if path is not None else ObjectLibrary.default()


def _size(width: int, height: int) -> tuple[int, int]:
    return int(width), int(height)


@app.command("assemble")
@reports_errors
def assemble_command(
    genome: Path = typer.Argument(..., help="Genome file (.json)."),
    input: InputOption = None,
    uv: UvOption = "auto",
    placement: PlacementOption = "auto",
    up: UpOption = "auto",
    n: int = typer.Option(256, "--n", min=1, max=2048, help="Grid size: up to n² objects."),
    library: LibraryOption = None,
    size_max: SizeMaxOption = 2.0,
    out: Path = typer.Option(..., "--out", help="Arrays of the objects (.npz)."),
):
    """Place the objects of GENOME on INPUT and save their arrays; prints count and coverage.

    Example: assemblage assemble pop/03.json --input photo.png --n 256 --out objects.npz
    """
    from assemblage.assemble import assemble
    from assemblage.genome import Genome

    a = assemble(
        Genome.load(genome),
        _input_canvas(input, uv, placement, up),
        _library(library),
        n,
        size_max=size_max,
    )
    a.save(out)
    console.print(f"{a.count:,} objects, coverage {a.coverage:.1%} → {out}")


@app.command()
@reports_errors
def render(
    genome: Path = typer.Argument(..., help="Genome file (.json)."),
    input: InputOption = None,
    uv: UvOption = "auto",
    placement: PlacementOption = "auto",
    up: UpOption = "auto",
    n: int = typer.Option(256, "--n", min=1, max=2048, help="Grid size: up to n² objects."),
    library: LibraryOption = None,
    size_max: SizeMaxOption = 2.0,
    width: int = typer.Option(1280, "--width", min=1, max=32768, help="Image width in pixels."),
    height: int = typer.Option(720, "--height", min=1, max=32768, help="Image height in pixels."),
    quality: str = typer.Option(
        "final", "--quality", help="draft (+Q4 -A) or final (+Q9 +A0.3 +AM2)."
    ),
    ini: Path | None = typer.Option(
        None, "--ini", help="POV-Ray INI overrides (allowed keys only)."
    ),
    scene: Path | None = typer.Option(
        None, "--scene", help="Also keep the POV-Ray scene here (.pov)."
    ),
    renderer: str | None = typer.Option(
        None,
        "--renderer",
        help=(
            "preview (fast OpenGL; the default for draft), povray (the default for final) or "
            "cycles (Blender's ray tracer, needs the extra assemblage[blender])."
        ),
    ),
    samples: int | None = typer.Option(
        None,
        "--samples",
        min=1,
        max=65536,
        help="Cycles: samples per pixel (default 16 for draft, 128 for final).",
    ),
    slices: int | None = typer.Option(
        None,
        "--slices",
        min=1,
        max=4096,
        help="POV-Ray: render in K row slices on a render farm (default: adapted to the workers).",
    ),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        help="POV-Ray farm: none (in-process), local (a Dask LocalCluster) or a scheduler address "
        "tcp://host:8786 (tls://host:8786 with --security).",
    ),
    workers: int | None = typer.Option(
        None,
        "--workers",
        min=1,
        max=4096,
        help="POV-Ray farm: workers of --scheduler local (default: one per core) or threads "
        "of none.",
    ),
    cluster: str | None = typer.Option(
        None,
        "--cluster",
        help="POV-Ray farm on a batch system: htcondor or slurm (needs --cluster-config).",
    ),
    cluster_config: Path | None = typer.Option(
        None,
        "--cluster-config",
        help="TOML/YAML settings of the --cluster jobs (cores, memory, jobs, ...).",
    ),
    security: Path | None = typer.Option(
        None,
        "--security",
        help="POV-Ray farm over TLS: a TOML file naming the PEM files ca, cert and key "
        "(for --scheduler tls://host:8786 or --cluster).",
    ),
    azimuth: float | None = typer.Option(
        None,
        "--azimuth",
        help="Camera: degrees around the model (default 30; an image is seen top-down unless "
        "given).",
    ),
    elevation: float | None = typer.Option(
        None,
        "--elevation",
        min=-90.0,
        max=90.0,
        help="Camera: degrees above the model's horizontal plane (default 20).",
    ),
    distance: float | None = typer.Option(
        None,
        "--distance",
        min=0.0,
        help="Camera: distance from the centre, in the model's units (default: just fits).",
    ),
    with_model: bool = typer.Option(
        False,
        "--with-model",
        help=(
            "POV-Ray: also render the source 3D model, in grey, under the objects (paper Fig. 11 "
            "a)."
        ),
    ),
    model: ModelOption = True,
    out: Path = typer.Option(..., "--out", help="Output image (.png)."),
):
    """Render GENOME's assemblage on INPUT: drafts with the fast preview renderer, final with
    POV-Ray (or Blender's Cycles).

    Example: assemblage render pop/03.json --input photo.png --n 256 --width 1280 --height 720
    --quality final --out art.png

    On a render farm: assemblage render pop/03.json --renderer povray --slices 8
    --scheduler local --out art.png

    With Blender's Cycles: assemblage render pop/03.json --renderer cycles --samples 64
    --out art.png
    """
    from assemblage.assemble import assemble
    from assemblage.genome import Genome
    from assemblage.render.final import render_final
    from assemblage.render.povray import read_ini, source_model
    from assemblage.render.request import RenderRequest

    if quality not in ("draft", "final"):
        raise AssemblageError(f"--quality {quality!r}: expected draft or final")
    if out.suffix.lower() != ".png":
        raise AssemblageError(f"--out {out}: renders are written as .png")
    farm = any(
        v is not None for v in (slices, scheduler, workers, cluster, cluster_config, security)
    )
    if farm and renderer == "cycles":
        raise AssemblageError(
            "--slices, --scheduler, --workers and --cluster: POV-Ray is the render farm's "
            "renderer; Cycles renders on this machine (use --renderer povray on a farm)"
        )
    if samples is not None and renderer != "cycles":
        raise AssemblageError("--samples is a Cycles setting: use it with --renderer cycles")
    if farm and renderer == "preview":
        raise AssemblageError(
            "--slices, --scheduler, --workers and --cluster are POV-Ray farm settings: use "
            "them with --renderer povray"
        )
    renderer = _renderer(
        "povray" if farm and renderer is None else renderer, quality, ini=ini, scene=scene
    )
    if with_model and renderer == "preview":
        raise AssemblageError(
            "--with-model is a POV-Ray setting: use it with --renderer povray or --quality final"
        )
    settings = read_ini(ini) if ini is not None else {}
    canvas = _input_canvas(input, uv, placement, up)
    a = assemble(
        Genome.load(genome), canvas, _library(library), n, size_max=size_max, coverage=False
    )
    if with_model and a.canvas.kind != "mesh":
        raise AssemblageError("--with-model needs a 3D model as --input")
    size = _size(width, height)
    request = RenderRequest(size=size, quality=quality, ini=settings, slices=slices)
    if azimuth is not None or elevation is not None or distance is not None:
        from assemblage.render.camera import Camera

        camera = Camera.for_assemblage(
            a, request.aspect, azimuth=azimuth, elevation=elevation, distance=distance
        )
        request = replace(request, camera=camera)
    if renderer == "cycles":
        from assemblage.render.cycles import render_cycles

        with console.status(f"rendering {a.count:,} objects with Cycles ({quality})"):
            render_cycles(
                a,
                out,
                size=size,
                quality=quality,
                samples=samples,
                camera=request.camera,
                model=with_model,
                source=canvas if a.canvas.kind == "mesh" else None,
            )
        console.print(f"{a.count:,} objects → {out}")
        return
    if renderer == "preview":
        from PIL import Image

        with console.status(f"previewing {a.count:,} objects"):
            source = canvas if model and a.canvas.kind == "mesh" else None
            image = _preview(a, size, camera=request.camera, model=source)
        _save_image(Image.fromarray(image), out)
        console.print(f"{a.count:,} objects → {out}")
        return
    if with_model:
        request = replace(request, model=source_model(a, canvas))
    if farm:
        from assemblage.render.farm import BackendSpec

        spec = BackendSpec(scheduler, workers, cluster, cluster_config, security)
        _render_farm(a, out, request, spec, scene=scene)
        console.print(f"{a.count:,} objects → {out}")
        return
    with console.status(f"rendering {a.count:,} objects with POV-Ray ({quality})"):
        render_final(a, out, request, scene=scene)
    console.print(f"{a.count:,} objects → {out}")


def _render_farm(a, out, request, spec, *, scene=None) -> None:
    """POV-Ray in slices on the farm back end `spec`, with a progress bar of the rows merged."""
    from assemblage.render.farm import RenderCancelled, render_sliced

    if spec.scheduler is None and spec.cluster is None and request.slices == 1:
        spec = replace(spec, scheduler="none")  # one slice needs no cluster
    with console.status("starting the render farm"):
        backend = spec.open()
    try:
        with _progress() as progress:
            task = progress.add_task(
                f"POV-Ray {request.quality}, {a.count:,} objects (rows)", total=request.size[1]
            )
            render_sliced(
                a,
                out,
                request,
                backend=backend,
                scene=scene,
                on_slice=lambda index, rows, image: progress.advance(task, rows[1] - rows[0]),
            )
    except KeyboardInterrupt:
        raise RenderCancelled("render cancelled; no POV-Ray process is left running") from None
    finally:
        backend.close()


def _renderer(
    name: str | None, quality: str, *, ini: Path | None = None, scene: Path | None = None
) -> str:
    """The renderer of `render`: preview for drafts unless told otherwise, POV-Ray for final."""
    if name is not None and name not in ("preview", "povray", "cycles"):
        raise AssemblageError(f"--renderer {name!r}: expected preview, povray or cycles")
    if name == "cycles":
        if ini is not None or scene is not None:
            raise AssemblageError(
                "--ini and --scene are POV-Ray settings: use them with --renderer povray"
            )
        return name
    if quality == "final":
        if name == "preview":
            raise AssemblageError(
                "--renderer preview: final renders use POV-Ray or Cycles (use --quality draft for "
                "a preview)"
            )
        return "povray"
    if name is None:
        name = "povray" if (ini is not None or scene is not None) else "preview"
    if name == "preview" and (ini is not None or scene is not None):
        raise AssemblageError(
            "--ini and --scene are POV-Ray settings: use them with --renderer povray"
        )
    return name


@contextlib.contextmanager
def _fallback_notice():
    """Show the previews' POV-Ray fallback notice once, as one warning line."""
    import warnings

    from assemblage.render.preview import PreviewFallbackWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PreviewFallbackWarning)
        yield
    shown = False
    for w in caught:
        if not issubclass(w.category, PreviewFallbackWarning):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        elif not shown:
            errors.print(f"[bold yellow]warning:[/] {w.message}", highlight=False, soft_wrap=True)
            shown = True


def _preview(a, size: tuple[int, int], **options):
    from assemblage.render.preview import render_preview

    with _fallback_notice():
        return render_preview(a, size, **options)


@app.command()
@reports_errors
def sheet(
    population: Path = typer.Argument(..., help="Population folder (00.json, 01.json, ...)."),
    input: InputOption = None,
    uv: UvOption = "auto",
    placement: PlacementOption = "auto",
    up: UpOption = "auto",
    n: int = typer.Option(
        256, "--n", min=1, max=2048, help="Grid size: up to n² objects per individual."
    ),
    library: LibraryOption = None,
    size_max: SizeMaxOption = 2.0,
    width: int = typer.Option(
        320, "--width", min=16, max=4096, help="Width of each preview in pixels."
    ),
    height: int = typer.Option(
        240, "--height", min=16, max=4096, help="Height of each preview in pixels."
    ),
    model: ModelOption = True,
    out: Path = typer.Option(..., "--out", help="Contact sheet image (.png)."),
):
    """Preview every individual of a population folder on INPUT in one labelled 3-column sheet
    (index, object count, coverage; paper Fig. 10).

    Example: assemblage sheet pop --input photo.png --n 256 --out sheet.png
    """
    from assemblage.evolution import Population
    from assemblage.render.sheet import population_sheet

    if out.suffix.lower() != ".png":
        raise AssemblageError(f"--out {out}: contact sheets are written as .png")
    pop = Population.load(population)
    canvas = _input_canvas(input, uv, placement, up)
    with console.status(f"previewing {len(pop)} individuals"), _fallback_notice():
        image = population_sheet(
            pop,
            canvas,
            _library(library),
            n,
            size=_size(width, height),
            size_max=size_max,
            model=model,
        )
    _save_image(image, out)
    console.print(f"{len(pop)} previews → {out}")


@app.command("export")
@reports_errors
def export_command(
    genome: Path = typer.Argument(
        ..., help="Genome file (.json), or an assemblage saved by `assemble` (.npz)."
    ),
    input: InputOption = None,
    uv: UvOption = "auto",
    placement: PlacementOption = "auto",
    up: UpOption = "auto",
    n: int = typer.Option(256, "--n", min=1, max=2048, help="Grid size: up to n² objects."),
    library: LibraryOption = None,
    size_max: SizeMaxOption = 2.0,
    force: bool = typer.Option(
        False, "--force", help="Write a merged mesh (.obj/.ply/.stl) above the size limit."
    ),
    palette: int = typer.Option(
        256,
        "--palette",
        min=0,
        max=65536,
        help=(
            "glTF/USD: group objects into materials of at most this many colours, for viewers that "
            "ignore per-object colours (0: one white material)."
        ),
    ),
    width: int | None = typer.Option(
        None, "--width", min=1, max=32768, help=".blend/.pov: width the camera is framed for."
    ),
    height: int | None = typer.Option(
        None, "--height", min=1, max=32768, help=".blend/.pov: height the camera is framed for."
    ),
    out: Path = typer.Option(
        ..., "--out", help="Output file: .glb .gltf .usdc .usda .usd .obj .ply .stl .pov .blend"
    ),
):
    """Export GENOME's assemblage on INPUT to another tool; the extension of OUT picks the format.

    .glb/.gltf: glTF with GPU instancing; .usdc/.usda: USD PointInstancer; .obj/.ply/.stl: one
    merged mesh for fabrication (warns when large, refuses very large ones without --force);
    .pov: a POV-Ray scene; .blend: a Blender scene ready to render (needs assemblage[blender]).

    Example: assemblage export pop/03.json --input photo.png --n 256 --out art.glb
    """
    import warnings

    from assemblage.export import ExportSizeWarning, export, writer_for

    writer_for(out)  # an unsupported extension (or option) fails before the work
    suffix = out.suffix.lower()
    options = {"force": force} if suffix in (".obj", ".ply", ".stl") else {}
    if suffix in (".glb", ".gltf", ".usdc", ".usda", ".usd"):
        options["palette"] = palette
    if width is not None or height is not None:
        if suffix not in (".blend", ".pov"):
            raise AssemblageError(
                f"--width and --height frame the camera of .blend and .pov files, not {suffix}"
            )
        options["size"] = _size(width or 1280, height or 720)
    if genome.suffix.lower() == ".npz":
        from assemblage.assemble import Assemblage

        a = Assemblage.load(genome, library=_library(library) if library is not None else None)
    else:
        from assemblage.assemble import assemble
        from assemblage.genome import Genome

        canvas = _input_canvas(input, uv, placement, up)
        a = assemble(
            Genome.load(genome), canvas, _library(library), n, size_max=size_max, coverage=False
        )
    if suffix == ".blend" and genome.suffix.lower() != ".npz" and a.canvas.kind == "mesh":
        options["source"] = canvas  # the source model goes into the scene as its own object
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ExportSizeWarning)
        export(a, out, **options)
    for w in caught:
        if issubclass(w.category, ExportSizeWarning):
            errors.print(f"[bold yellow]warning:[/] {w.message}", highlight=False, soft_wrap=True)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    console.print(f"{a.count:,} objects → {out}")


@app.command()
@reports_errors
def demo(
    out: Path = typer.Option(Path("out"), "--out", help="Folder for the results."),
    input: InputOption = None,
    uv: UvOption = "auto",
    placement: PlacementOption = "auto",
    up: UpOption = "auto",
    seed: int = typer.Option(2011, help="Seed of the random population and of the breeding step."),
    n: int = typer.Option(128, "--n", min=8, max=2048, help="Grid size of the visualiser maps."),
):
    """The main job on the default input: breed a random population, one step further, show both,
    and render the best-covering individual of the new generation with POV-Ray.

    Writes OUT/generation-0/ and OUT/generation-1/, each with the genome files and one function
    visualiser sheet per individual, and OUT/render.png.

    Example: assemblage demo --out out
    """
    from assemblage.assemble import assemble
    from assemblage.evolution import Population
    from assemblage.library import ObjectLibrary
    from assemblage.render.final import render_povray
    from assemblage.visualiser import write_visualisation

    canvas = _input_canvas(input, uv, placement, up)
    pop = Population.random(seed=seed)
    nxt = pop.breed([0, 1], keep=[0], seed=seed + 1)
    with _progress() as progress:
        task = progress.add_task("visualising", total=len(pop) + len(nxt))
        for folder, population in ((out / "generation-0", pop), (out / "generation-1", nxt)):
            population.save(folder)
            for i, g in enumerate(population):
                write_visualisation(
                    g,
                    canvas,
                    folder / f"{i:02d}",
                    n,
                    title=f"generation {population.generation} · #{i} · {g.operator_label()}",
                )
                progress.advance(task)
    library = ObjectLibrary.default()
    assemblages = [assemble(g, canvas, library, n) for g in nxt]
    best = max(range(len(nxt)), key=lambda i: (assemblages[i].coverage, assemblages[i].count))
    with console.status(f"rendering individual {best} of generation 1 with POV-Ray"):
        render_povray(assemblages[best], out / "render.png", size=(640, 640), quality="final")
    console.print(f"wrote generations 0 and 1 ({len(pop)} individuals each) to {out}/")
    console.print(
        f"rendered generation 1 #{best} ({assemblages[best].count:,} objects, coverage "
        f"{assemblages[best].coverage:.1%}) → {out / 'render.png'}"
    )


@app.command()
@reports_errors
def studio(
    input: Path | None = typer.Option(
        None,
        "--input",
        help="Image or mesh to start a new session on (default: the bundled astronaut).",
    ),
    session: str = typer.Option(
        "default", "--session", help="Session name: resumed when it exists, created otherwise."
    ),
    port: int = typer.Option(8080, "--port", min=1, max=65535, help="Port of the web studio."),
    host: str = typer.Option(
        "127.0.0.1", "--host", help="Address to listen on (default: this machine only)."
    ),
    data: Path | None = typer.Option(
        None,
        "--data",
        help="Folder of the session store (default: $ASSEMBLAGE_DATA or "
        "~/.local/share/assemblage).",
    ),
    scheduler: str = typer.Option(
        "none",
        "--scheduler",
        help=(
            "Where final renders run: none (threads of the studio), local (a Dask LocalCluster) or "
            "tcp://host:8786."
        ),
    ),
    allow_host: list[str] = typer.Option(
        [],
        "--allow-host",
        help="Another host name the studio answers to (repeatable; loopback names always).",
    ),
    require_token: bool = typer.Option(
        False,
        "--require-token",
        help="Require the printed token also on loopback (always beyond loopback).",
    ),
    cluster: str | None = typer.Option(
        None,
        "--cluster",
        help="Final renders on a batch system instead: htcondor or slurm (needs --cluster-config).",
    ),
    cluster_config: Path | None = typer.Option(
        None,
        "--cluster-config",
        help="TOML/YAML settings of the --cluster jobs (cores, memory, jobs, ...).",
    ),
):
    """Start the breeding studio in the browser on http://HOST:PORT.

    Example: assemblage studio --input photo.jpg --session portrait --port 8080

    Final renders on SLURM: assemblage studio --cluster slurm --cluster-config slurm.yaml
    """
    from assemblage.store import default_folder
    from assemblage.studio.app import serve
    from assemblage.studio.security import StudioAccess

    folder = data or default_folder()
    if scheduler not in ("none", "local") and not scheduler.startswith("tcp://"):
        raise AssemblageError(f"--scheduler {scheduler!r}: expected none, local or tcp://host:port")
    farm = _studio_farm(scheduler, cluster, cluster_config)
    access = StudioAccess.for_listening(host, allow_hosts=allow_host, require_token=require_token)
    console.print(
        f"assemblage studio: {access.url(host, port)}  (session {session!r}, data in {folder})",
        soft_wrap=True,
    )
    if access.token is not None:
        console.print("open the address above once: the studio needs its token", soft_wrap=True)
    serve(folder, session, input_path=input, host=host, port=port, scheduler=farm, access=access)


def _studio_farm(scheduler: str, cluster: str | None, cluster_config: Path | None):
    """Where the studio's final renders run: the scheduler's name, or a cluster's BackendSpec
    (its configuration file checked now, so that a bad key fails before the studio starts)."""
    if cluster is None and cluster_config is None:
        return scheduler
    from assemblage.render.farm import BackendSpec, read_cluster_config

    if cluster is None:
        raise AssemblageError("--cluster-config needs --cluster htcondor or slurm")
    if cluster_config is None:
        raise AssemblageError(f"--cluster {cluster} needs --cluster-config FILE")
    if scheduler != "none":
        raise AssemblageError(
            f"give either --scheduler ({scheduler}) or --cluster ({cluster}), not both"
        )
    read_cluster_config(cluster, cluster_config)
    return BackendSpec(cluster=cluster.lower(), cluster_config=cluster_config)


sessions_app = typer.Typer(help="List, export and import studio sessions.", no_args_is_help=True)
app.add_typer(sessions_app, name="sessions")


def _store(data: Path | None):
    from assemblage.store import Store, default_folder

    return Store(data or default_folder())


@sessions_app.command("list")
@reports_errors
def sessions_list(
    data: Path | None = typer.Option(None, "--data", help="Folder of the session store."),
):
    """List the sessions of the store, most recent first.

    Example: assemblage sessions list
    """
    rows = _store(data).sessions()
    if not rows:
        console.print("no sessions")
    for r in rows:
        console.print(
            f"{r['name']}\tgeneration {r['current']}\t{r['generations']} generations\tinput "
            f"{r['input']}",
            highlight=False,
        )


@sessions_app.command("export")
@reports_errors
def sessions_export(
    name: str = typer.Argument(..., help="Session name."),
    out: Path = typer.Option(..., "--out", help="JSON file to write (the input file is embedded)."),
    data: Path | None = typer.Option(None, "--data", help="Folder of the session store."),
):
    """Export a session to one JSON file.

    Example: assemblage sessions export portrait --out portrait.json
    """
    import json

    from assemblage.fileio import write_atomic

    doc = _store(data).export_session(name)
    write_atomic(out, json.dumps(doc, indent=1))
    console.print(f"exported {name!r} ({len(doc['generations'])} generations) → {out}")


@sessions_app.command("import")
@reports_errors
def sessions_import(
    file: Path = typer.Argument(..., help="A file written by `sessions export`."),
    name: str | None = typer.Option(None, "--name", help="Import under another name."),
    data: Path | None = typer.Option(None, "--data", help="Folder of the session store."),
):
    """Import an exported session.

    Example: assemblage sessions import portrait.json --name portrait-copy
    """
    import json

    from assemblage.fileio import read_text
    from assemblage.store import MAX_EXPORT_BYTES, StoreError

    if not file.exists():
        raise StoreError(f"{file}: no such file")
    text = read_text(file, "exported session", error=StoreError, limit=MAX_EXPORT_BYTES)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise StoreError(
            f"{file}: not an exported session (not JSON: {e.msg} at line {e.lineno})"
        ) from None
    from assemblage.studio.session import import_session

    imported = import_session(_store(data), doc, name=name)
    console.print(f"imported session {imported!r}")


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point."""
    try:
        app(args=argv, standalone_mode=True)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
