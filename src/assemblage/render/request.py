"""What a POV-Ray render is asked for, as one frozen value: `RenderRequest`.

The CLI and the studio build a request; `render.final` and the farm read it. Where the render
runs is a separate small value, `farm.BackendSpec`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from assemblage.render.camera import Camera
from assemblage.render.povray import QUALITY, Lighting, RenderError, check_setting, ini_size


@dataclass(frozen=True, eq=False)
class RenderRequest:
    """The settings of one POV-Ray render (every image of a population render shares them).

    Attributes
    ----------
    size : (width, height) of the image in pixels. `Width` and `Height` in `ini` take precedence:
        they are applied when the request is made, so `size` is always the image's size.
    quality : "draft" (+Q4 -A) or "final" (+Q9 +A0.3 +AM2).
    ini : a person's INI overrides, applied after the preset: (key, value) pairs of allowed keys
        (`povray.INI_KEYS`), checked; a mapping is accepted and turned into pairs. Read a file
        with `povray.read_ini` first.
    camera : the view; None frames each assemblage (`Camera.for_assemblage` for the aspect).
    background : sRGB colour (3,) float in [0, 1].
    lighting : the key light and ambient (`povray.Lighting`).
    model : the source model drawn in grey under the objects (paper Fig. 11 a): vertices (m, 3)
        float and faces (f, 3) int in the assemblage's world frame; None draws none.
    slices : row slices per image on the farm; None adapts them to the back end's workers.
    timeout : seconds one POV-Ray run (one slice) may take; None waits as long as it takes.
    threads : POV-Ray threads (+WT) per slice on the farm, whose workers are one-thread slots
        (None: POV-Ray's default, every core). A single unsliced run always uses POV-Ray's default.
    """

    size: tuple[int, int] = (1280, 720)
    quality: str = "final"
    ini: tuple[tuple[str, str], ...] = ()
    camera: Camera | None = None
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lighting: Lighting = Lighting()
    model: tuple[np.ndarray, np.ndarray] | None = None
    slices: int | None = None
    timeout: float | None = None
    threads: int | None = 1

    def __post_init__(self):
        pairs = self.ini.items() if isinstance(self.ini, Mapping) else (self.ini or ())
        ini = tuple((str(k), str(v)) for k, v in pairs)
        for key, value in ini:
            check_setting(key, value)
        set_ = object.__setattr__  # frozen: normalised once, here
        set_(self, "ini", ini)
        if self.quality not in QUALITY:
            raise RenderError(f"unknown quality {self.quality!r} (expected {' or '.join(QUALITY)})")
        width, height = ini_size(dict(ini), self.size)
        if width < 1 or height < 1:
            raise RenderError(f"image size {width}×{height} must be at least 1×1 pixels")
        set_(self, "size", (width, height))
        set_(self, "background", tuple(float(c) for c in self.background))
        if self.slices is not None and int(self.slices) < 1:
            raise RenderError(f"slices must be at least 1, not {self.slices}")
        if self.model is not None:
            vertices, faces = np.asarray(self.model[0], float), np.asarray(self.model[1])
            if vertices.shape[1:] != (3,) or faces.shape[1:] != (3,):
                raise RenderError(
                    f"a source model is (m, 3) vertices and (f, 3) faces, not "
                    f"{vertices.shape} and {faces.shape}"
                )
            set_(self, "model", (vertices, faces))

    @property
    def settings(self) -> dict[str, str]:
        """The INI overrides as a dict (a new one)."""
        return dict(self.ini)

    @property
    def aspect(self) -> float:
        """Width over height of the image."""
        return self.size[0] / self.size[1]
