"""assemblage: breed large-scale assemblages of 3D objects from images (Graça & Machado)."""

from assemblage.assemble import Assemblage, assemble
from assemblage.canvas import ImageCanvas, MeshCanvas
from assemblage.errors import AssemblageError, EvolutionError, GenomeError, InputError, ParseError
from assemblage.evolution import BreedingSettings, Population, Selection
from assemblage.genome import CHROMOSOMES, Genome
from assemblage.library import ObjectLibrary

__version__ = "0.1.0"

__all__ = [
    "Assemblage",
    "AssemblageError",
    "BreedingSettings",
    "CHROMOSOMES",
    "EvolutionError",
    "Genome",
    "GenomeError",
    "ImageCanvas",
    "InputError",
    "MeshCanvas",
    "ObjectLibrary",
    "ParseError",
    "Population",
    "Selection",
    "assemble",
]
