"""The `assemblage` command: a thin layer over the library that reports errors as one line."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import List, Optional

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


def _fail(message: str, code: int = 1):
    errors.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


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

    return wrapper


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=console, transient=True, disable=not console.is_terminal,
    )


def _open_canvas(path: Optional[Path]):
    from assemblage.canvas import ImageCanvas
    from assemblage.defaults import bundled_image

    return ImageCanvas.open(path if path is not None else bundled_image())


def _indices(text: Optional[str], what: str) -> list[int]:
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


def _names(text: Optional[str]) -> list[str]:
    from assemblage.genome import check_chromosome

    return [check_chromosome(p) for p in (text or "").split(",") if p.strip()]


@app.command()
@reports_errors
def random(
    out: Path = typer.Option(..., "--out", help="Folder to write the genome files to."),
    seed: Optional[int] = typer.Option(None, help="Seed (random when omitted; recorded in the files)."),
    count: int = typer.Option(9, "--count", min=1, max=10000, help="Number of genomes."),
):
    """Write COUNT random genomes (a generation-0 population) to OUT as 00.json, 01.json, ...

    Example: assemblage random --seed 7 --count 9 --out pop
    """
    from assemblage.evolution import Population

    pop = Population.random(count, seed=seed)
    paths = pop.save(out)
    console.print(f"wrote {len(paths)} genomes to {out} (seed {pop.seed})")


@app.command()
@reports_errors
def visualize(
    genome: Path = typer.Argument(..., help="Genome file (.json)."),
    input: Optional[Path] = typer.Option(None, "--input", help="Source image (default: the bundled astronaut)."),
    n: int = typer.Option(256, "--n", min=1, max=4096, help="Grid size: each map is n×n."),
    out: Path = typer.Option(..., "--out", help="Folder for type.png rotation.png size.png x.png y.png sheet.png."),
    avg_window: int = typer.Option(5, "--avg-window", min=1, max=255, help="Window m of avg, in grid cells."),
):
    """Write the function visualiser's maps of GENOME (paper Fig. 2) and a labelled sheet.

    Example: assemblage visualize pop/00.json --input photo.png --n 256 --out vis
    """
    from assemblage.genome import Genome
    from assemblage.visualiser import write_visualisation

    g = Genome.load(genome)
    canvas = _open_canvas(input)
    paths = write_visualisation(g, canvas, out, n, title=f"{genome.name} · {g.id}", avg_window=avg_window)
    console.print(f"wrote {len(paths)} images to {out}")


@app.command()
@reports_errors
def breed(
    population: Path = typer.Argument(..., help="Population folder (00.json, 01.json, ...)."),
    select: Optional[str] = typer.Option(None, "--select", help="Parents, 0-based indices: 2,5"),
    keep: Optional[str] = typer.Option(None, "--keep", help="Individuals kept unchanged: 5"),
    lock: Optional[str] = typer.Option(None, "--lock", help="Chromosomes not varied: x,y"),
    replicate: Optional[str] = typer.Option(None, "--replicate", help="INDEX:CHROMOSOME copied into all and mutated: 3:rotation"),
    seed: Optional[int] = typer.Option(None, help="Seed of this step (random when omitted; recorded)."),
    crossover: float = typer.Option(0.25, min=0.0, max=1.0, help="Crossover probability per chromosome pair."),
    mutation: float = typer.Option(0.01, min=0.0, max=1.0, help="Mutation probability per node."),
    size: Optional[int] = typer.Option(None, min=1, max=10000, help="Size of the next generation (default: same)."),
    out: Path = typer.Option(..., "--out", help="Folder for the next generation."),
):
    """Breed the next generation of a population folder from scripted choices.

    Example: assemblage breed pop --select 2,5 --keep 5 --lock x,y --replicate 3:rotation --seed 1 --out pop2
    """
    from assemblage.evolution import BreedingSettings, Population

    settings = BreedingSettings(crossover=crossover, mutation=mutation)
    pop = Population.load(population, settings=settings)
    rep = None
    if replicate:
        index, sep, chromosome = replicate.partition(":")
        if not sep or not index.strip().isdigit() or not chromosome.strip():
            raise AssemblageError(f"--replicate {replicate!r}: expected INDEX:CHROMOSOME, e.g. 3:rotation")
        rep = (int(index), chromosome.strip())
    nxt = pop.breed(
        _indices(select, "--select"), keep=_indices(keep, "--keep"), lock=_names(lock),
        replicate=rep, seed=seed, size=size,
    )
    if Path(out).resolve() == Path(population).resolve():
        raise AssemblageError("--out must differ from the population folder (the parents would be lost)")
    nxt.save(out)
    console.print(f"generation {nxt.generation}: wrote {len(nxt)} genomes to {out} (seed {nxt.seed})")


def _library(path: Optional[Path]):
    from assemblage.library import ObjectLibrary

    return ObjectLibrary.load(path) if path is not None else ObjectLibrary.default()


def _size(width: int, height: int) -> tuple[int, int]:
    return int(width), int(height)


@app.command("assemble")
@reports_errors
def assemble_command(
    genome: Path = typer.Argument(..., help="Genome file (.json)."),
    input: Optional[Path] = typer.Option(None, "--input", help="Source image (default: the bundled astronaut)."),
    n: int = typer.Option(256, "--n", min=1, max=2048, help="Grid size: up to n² objects."),
    library: Optional[Path] = typer.Option(None, "--library", help="Object library file (.toml/.json); default cube, sphere, pyramid."),
    size_max: float = typer.Option(2.0, "--size-max", min=0.0, help="Largest object size, in grid cells."),
    out: Path = typer.Option(..., "--out", help="Arrays of the objects (.npz)."),
):
    """Place the objects of GENOME on INPUT and save their arrays; prints count and coverage.

    Example: assemblage assemble pop/03.json --input photo.png --n 256 --out objects.npz
    """
    from assemblage.assemble import assemble
    from assemblage.genome import Genome

    a = assemble(Genome.load(genome), _open_canvas(input), _library(library), n, size_max=size_max)
    a.save(out)
    console.print(f"{a.count:,} objects, coverage {a.coverage:.1%} → {out}")


@app.command()
@reports_errors
def render(
    genome: Path = typer.Argument(..., help="Genome file (.json)."),
    input: Optional[Path] = typer.Option(None, "--input", help="Source image (default: the bundled astronaut)."),
    n: int = typer.Option(256, "--n", min=1, max=2048, help="Grid size: up to n² objects."),
    library: Optional[Path] = typer.Option(None, "--library", help="Object library file (.toml/.json)."),
    size_max: float = typer.Option(2.0, "--size-max", min=0.0, help="Largest object size, in grid cells."),
    width: int = typer.Option(1280, "--width", min=1, max=32768, help="Image width in pixels."),
    height: int = typer.Option(720, "--height", min=1, max=32768, help="Image height in pixels."),
    quality: str = typer.Option("final", "--quality", help="draft (+Q4 -A) or final (+Q9 +A0.3 +AM2)."),
    ini: Optional[Path] = typer.Option(None, "--ini", help="POV-Ray INI overrides (allowed keys only)."),
    scene: Optional[Path] = typer.Option(None, "--scene", help="Also keep the POV-Ray scene here (.pov)."),
    out: Path = typer.Option(..., "--out", help="Output image (.png)."),
):
    """Render GENOME's assemblage on INPUT with POV-Ray.

    Example: assemblage render pop/03.json --input photo.png --n 256 --width 1280 --height 720 --quality final --out art.png
    """
    from assemblage.assemble import assemble
    from assemblage.genome import Genome
    from assemblage.render.povray import read_ini, render_povray

    if quality not in ("draft", "final"):
        raise AssemblageError(f"--quality {quality!r}: expected draft or final")
    if out.suffix.lower() != ".png":
        raise AssemblageError(f"--out {out}: renders are written as .png")
    settings = read_ini(ini) if ini is not None else None
    a = assemble(Genome.load(genome), _open_canvas(input), _library(library), n, size_max=size_max)
    with console.status(f"rendering {a.count:,} objects with POV-Ray ({quality})"):
        render_povray(a, out, size=_size(width, height), quality=quality, ini=settings, scene=scene)
    console.print(f"{a.count:,} objects → {out}")


@app.command()
@reports_errors
def demo(
    out: Path = typer.Option(Path("out"), "--out", help="Folder for the results."),
    input: Optional[Path] = typer.Option(None, "--input", help="Source image (default: the bundled astronaut)."),
    seed: int = typer.Option(2011, help="Seed of the random population and of the breeding step."),
    n: int = typer.Option(128, "--n", min=8, max=2048, help="Grid size of the visualiser maps."),
):
    """The main job on the default input: breed a random population, one step further, show both,
    and render the best-covering individual of the new generation with POV-Ray.

    Writes OUT/generation-0/ and OUT/generation-1/, each with the genome files and one function
    visualiser sheet per individual, and OUT/render.png. Example: assemblage demo --out out
    """
    from assemblage.assemble import assemble
    from assemblage.evolution import Population
    from assemblage.library import ObjectLibrary
    from assemblage.render.povray import render_povray
    from assemblage.visualiser import write_visualisation

    canvas = _open_canvas(input)
    pop = Population.random(seed=seed)
    nxt = pop.breed([0, 1], keep=[0], seed=seed + 1)
    with _progress() as progress:
        task = progress.add_task("visualising", total=len(pop) + len(nxt))
        for folder, population in ((out / "generation-0", pop), (out / "generation-1", nxt)):
            population.save(folder)
            for i, g in enumerate(population):
                write_visualisation(g, canvas, folder / f"{i:02d}", n, title=f"generation {population.generation} · #{i} · {g.operator_label()}")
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


def main(argv: Optional[List[str]] = None) -> int:
    """Console-script entry point."""
    try:
        app(args=argv, standalone_mode=True)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
