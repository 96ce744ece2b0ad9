"""Exports of an assemblage to files other tools open, the format chosen by the file's extension.

    .glb / .gltf        glTF 2.0, one mesh per library object, EXT_mesh_gpu_instancing  (gltf.py)
    .usdc / .usda / .usd  USD stage with a UsdGeom.PointInstancer                        (usd.py)
    .obj / .ply / .stl  one merged mesh of every instance, for fabrication               (merged.py)
    .pov                POV-Ray 3.7 scene (assemblage.render.povray.write_scene)
    .blend              Blender scene: point cloud + geometry-nodes instancing (blender.py;
                        needs the optional extra `blender`, run in a child process)

`export(assemblage, path, **options)` passes the options on to the format's writer (e.g.
`force=True` for a large merged mesh, `up_axis="Z"` for USD, `palette=64` for glTF and USD) and
rejects options the format does not take. Errors are `ExportError` (an `AssemblageError`) with
one line naming the problem.
"""

from __future__ import annotations

import importlib
import inspect
import os
from collections.abc import Callable
from pathlib import Path

from assemblage.export.common import ExportError, ExportSizeWarning, MeshTooLargeError

#: Suffix -> (module, writer function, what it writes).
FORMATS: dict[str, tuple[str, str, str]] = {
    ".glb": ("assemblage.export.gltf", "write_gltf", "binary glTF with GPU instancing"),
    ".gltf": ("assemblage.export.gltf", "write_gltf", "glTF JSON + .bin with GPU instancing"),
    ".usdc": ("assemblage.export.usd", "write_usd", "USD crate with a PointInstancer"),
    ".usda": ("assemblage.export.usd", "write_usd", "USD text with a PointInstancer"),
    ".usd": ("assemblage.export.usd", "write_usd", "USD crate with a PointInstancer"),
    ".obj": ("assemblage.export.merged", "write_obj", "merged mesh with vertex colours"),
    ".ply": ("assemblage.export.merged", "write_ply", "merged mesh with vertex colours"),
    ".stl": ("assemblage.export.merged", "write_stl", "merged mesh"),
    ".pov": ("assemblage.render.povray", "write_scene", "POV-Ray scene"),
    ".blend": ("assemblage.export.blender", "write_blend", "Blender scene, instanced by kind"),
}

__all__ = [
    "FORMATS",
    "ExportError",
    "ExportSizeWarning",
    "MeshTooLargeError",
    "export",
    "writer_for",
]


def writer_for(path: str | os.PathLike) -> Callable:
    """The writer function for a file name's extension (case-insensitive)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ExportError(
            f"{path}: unsupported export format {suffix or '(no extension)'!r} "
            f"(expected one of {', '.join(FORMATS)})"
        )
    module_name, function, _ = FORMATS[suffix]
    try:
        module = importlib.import_module(module_name)
        return getattr(module, function)
    except (ImportError, AttributeError) as e:
        raise ExportError(f"{path}: the {suffix} exporter is not available ({e})") from None


def export(assemblage, path: str | os.PathLike, **options) -> Path:
    """Write `assemblage` to `path` in the format its extension names.

    Parameters
    ----------
    options : keyword options of the format's writer (see `FORMATS`); others are an error.

    Returns
    -------
    The path written.
    """
    write = writer_for(path)
    accepted = [
        p.name
        for p in list(inspect.signature(write).parameters.values())[2:]
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        suffix = Path(path).suffix.lower()
        raise ExportError(
            f"option {unknown[0]!r} does not apply to {suffix} files "
            f"(they take: {', '.join(accepted) or 'no options'})"
        )
    result = write(assemblage, path, **options)
    return Path(result) if result is not None else Path(path)
