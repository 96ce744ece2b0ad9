"""An image as canvas: luminance and curvature feature maps, colour lookup at (u, v)."""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image, UnidentifiedImageError
from scipy import ndimage

from assemblage import jit
from assemblage.blocks import carve
from assemblage.canvas.base import CanvasInfo, FeatureMaps
from assemblage.errors import InputError
from assemblage.footprint import planar_coverage
from assemblage.sampling import (
    Bilinear,
    bilinear,
    bilinear_grid,
    corner_table,
    point_corner,
    point_lerp,
)

#: Largest image accepted, in pixels (a guard against decompression bombs and typos).
MAX_PIXELS = 120_000_000
#: Image formats accepted, by Pillow's format name.
FORMATS = {"PNG", "JPEG", "TIFF", "WEBP", "BMP", "GIF", "MPO"}
#: File name suffixes accepted.
SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".webp", ".bmp", ".gif"}


class ImageCanvas:
    """A source image seen as the canvas of a planar assemblage.

    Canvas coordinates (u, v) span the unit square over the whole image; (0, 0) is the top-left
    corner and v grows downward.

    Attributes
    ----------
    rgb : (H, W, 3) float32 in [0, 1]
    luminance : (H, W) float32 in [0, 1] — Pillow's `L` conversion / 255 for 8-bit images
    path : the file it was read from, or None
    """

    def __init__(
        self, rgb: np.ndarray, luminance: np.ndarray | None = None, *, path: Path | None = None
    ):
        rgb = np.asarray(rgb, dtype=np.float32)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
            raise InputError(f"image array must be (H, W, 3) with H, W >= 1, got {rgb.shape}")
        self.rgb = np.clip(rgb, 0.0, 1.0)
        if luminance is None:
            luminance = self.rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        self.luminance = np.clip(np.asarray(luminance, dtype=np.float32), 0.0, 1.0)
        self.path = path
        self._maps: dict[int, FeatureMaps] = {}
        self._info: CanvasInfo | None = None

    # -- reading -----------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike) -> ImageCanvas:
        """Read an image file (PNG, JPEG, TIFF, WebP, BMP, GIF) in any mode.

        Raises
        ------
        InputError
            With one line naming the file and what is wrong with it.
        """
        path = Path(path)
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if path.is_dir():
            raise InputError(f"{path}: is a folder, expected an image file")
        suffix = path.suffix.lower()
        if suffix not in SUFFIXES:
            raise InputError(
                f"{path}: unsupported image type {suffix or '(no extension)'!r} "
                f"(expected one of {', '.join(sorted(SUFFIXES))})"
            )
        try:
            with warnings.catch_warnings():
                # Pillow's own bomb check warns from ~89M pixels, before ours (MAX_PIXELS) can
                # apply: the size is checked below; its error (twice its limit) is ours too.
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                with Image.open(path) as im:
                    if im.format not in FORMATS:
                        raise InputError(f"{path}: {im.format} images are not supported")
                    w, h = im.size
                    if w < 1 or h < 1:
                        raise InputError(f"{path}: image has no pixels ({w}×{h})")
                    if w * h > MAX_PIXELS:
                        raise InputError(
                            f"{path}: {w}×{h} pixels is larger than the limit of {MAX_PIXELS:,}"
                        )
                    im.load()
                    rgb, lum = _to_float_rgb(im)
        except InputError:
            raise
        except Image.DecompressionBombError as e:
            pixels = re.search(r"\((\d+) pixels\)", str(e))
            count = f"{int(pixels.group(1)):,} pixels" if pixels else "the image"
            raise InputError(
                f"{path}: {count} is larger than the limit of {MAX_PIXELS:,}"
            ) from None
        except UnidentifiedImageError:
            raise InputError(
                f"{path}: not a readable image (unknown format or corrupt header)"
            ) from None
        except PermissionError:
            raise InputError(f"{path}: permission denied") from None
        except (OSError, ValueError, SyntaxError) as e:
            reason = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise InputError(f"{path}: cannot read image ({reason})") from None
        return cls(rgb, lum, path=path)

    # -- geometry ----------------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.rgb.shape[1], self.rgb.shape[0]

    @property
    def aspect(self) -> float:
        """Width / height."""
        w, h = self.size
        return w / h

    @property
    def extent(self) -> tuple[float, float]:
        """World (width, height) of the image plane: the longer side is 1, the aspect ratio kept."""
        w, h = self.size
        return (1.0, h / w) if w >= h else (w / h, 1.0)

    @property
    def unit(self) -> float:
        """World length of the canvas' unit extent (the longer side); sizes are relative to it."""
        return 1.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box of the canvas: ((3,) min, (3,) max)."""
        w, h = self.extent
        return np.array([-w / 2, -h / 2, 0.0]), np.array([w / 2, h / 2, 0.0])

    @property
    def info(self) -> CanvasInfo:
        """This canvas as data: kind "image", bounds, extent, unit, source file and its sha256."""
        if self._info is None:
            sha = None
            if self.path is not None:
                try:
                    sha = hashlib.sha256(Path(self.path).read_bytes()).hexdigest()
                except OSError:
                    sha = None  # the file went away since it was read: the pixels are still here
            lo, hi = self.bounds()
            self._info = CanvasInfo(
                kind="image",
                bounds=(tuple(lo), tuple(hi)),
                extent=self.extent,
                unit=self.unit,
                source=str(self.path) if self.path is not None else None,
                sha256=sha,
            )
        return self._info

    def coverage(self, assemblage, resolution: int = 384) -> float:
        """Fraction of the image rectangle covered by the footprints seen from above
        (`footprint.planar_coverage`, a raster whose longer side has `resolution` cells)."""
        return planar_coverage(assemblage, resolution)

    def place(
        self, u: np.ndarray, v: np.ndarray, *, valid_only: bool = False
    ) -> dict[str, np.ndarray]:
        """World placement of canvas points: the plane z = 0, centred, upright seen from +z.

        Returns `position` (k, 3), `normal` (k, 3) = +z, `tangent` (k, 3) = +x (the zero-angle
        direction; both one read-only row seen k times, not k rows in memory), `colour` (k, 3)
        RGB in [0, 1], and `valid` (k,) bool (all true on an image, so `valid_only` changes
        nothing).
        """
        u = np.asarray(u, dtype=np.float32).reshape(-1)  # a strided column stays a view
        v = np.asarray(v, dtype=np.float32).reshape(-1)
        w, h = self.extent
        k = u.size
        normal, tangent = upright(k)
        if jit.wanted(k):  # one loop writes position and colour, carved from one block
            position, colour = carve(((k, 3), np.float32), ((k, 3), np.float32))
            rgb = self.rgb.reshape(-1, 3)
            if _place_kernel(u, v, *self.rgb.shape[:2], rgb, w, h, position, colour):
                return {
                    "position": position,
                    "normal": normal,
                    "tangent": tangent,
                    "colour": colour,
                    "valid": np.ones(k, dtype=bool),
                }
        position = np.empty((k, 3), dtype=np.float32)
        np.multiply(u - 0.5, w, out=position[:, 0])
        np.multiply(0.5 - v, h, out=position[:, 1])
        position[:, 2] = 0.0
        return {
            "position": position,
            "normal": normal,
            "tangent": tangent,
            "colour": self.colour(u, v),
            "valid": np.ones(k, dtype=bool),
        }

    def kernel_plane(self) -> KernelPlane:
        """This canvas' `place` as data for a compiled loop that places points itself (the
        image path of `assemble`, which samples the genome's maps and places each object in one
        loop): the pixels and the plane's size. A loop given it must compute what `place` does,
        in its float32 operations (`_place_kernel`'s)."""
        rows, cols = self.rgb.shape[:2]
        w, h = self.extent
        pixels = np.ascontiguousarray(self.rgb, dtype=np.float32).reshape(-1)
        return KernelPlane(pixels, rows, cols, np.float32(w), np.float32(h))

    # -- lookups -----------------------------------------------------------------------------
    def sample(self, channels: np.ndarray, u, v) -> np.ndarray:
        """Bilinear sample of an (H, W) or (H, W, C) pixel array at canvas points (u, v)."""
        return bilinear(channels, u, v)

    def colour(self, u, v) -> np.ndarray:
        """RGB in [0, 1] at canvas points: (..., 3) float32 (bilinear, from a table of each
        pixel's four corners built on first use: one gather per point)."""
        if getattr(self, "_rgb_corners", None) is None:
            self._rgb_corners = corner_table(self.rgb)
        return Bilinear(self.rgb.shape[:2], u, v).from_table(self._rgb_corners)

    def grid(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of the n×n grid centres, each (n, n) float32."""
        c = ((np.arange(n, dtype=np.float64) + 0.5) / n).astype(np.float32)
        return np.meshgrid(c, c)

    def feature_maps(self, n: int) -> FeatureMaps:
        """The terminals' maps at grid size n: `image`, `getElliptical`, `getHyperbolic`, each
        (n, n) float32, made on first use (a genome that reads no curvature never pays for it).

        `image` is the luminance sampled bilinearly at the grid centres. The curvature maps see the
        luminance as a height field: the determinant of the Hessian of the smoothed luminance is
        positive at bumps and dips (elliptical) and negative at saddles (hyperbolic); each part is
        divided by the 95th percentile of its non-zero values and clipped to [0, 1].
        """
        maps = self._maps.get(n)
        if maps is None:
            c = ((np.arange(n, dtype=np.float64) + 0.5) / n).astype(np.float32)
            parts: list = []

            def curvature(i: int):
                def make() -> np.ndarray:
                    if not parts:  # both parts at once, the first time either is read
                        sigma = max(1.0, n / 128)
                        parts.extend(height_field_curvature(maps["image"], sigma=sigma))
                    return parts[i]

                return make

            maps = FeatureMaps(
                {
                    "image": lambda: bilinear_grid(self.luminance, c, c),
                    "getElliptical": curvature(0),
                    "getHyperbolic": curvature(1),
                }
            )
            maps = self._maps.setdefault(n, maps)  # another thread's, where it came first
        return maps


def height_field_curvature(height: np.ndarray, *, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Elliptical and hyperbolic maps of a height field: positive / negative Hessian determinant.

    Returns two (n, n) float32 arrays in [0, 1].
    """
    if min(height.shape) < 3:  # too small to have a second derivative
        zero = np.zeros(height.shape, dtype=np.float32)
        return zero, zero.copy()
    # Central differences of the smoothed field: exactly zero on flat regions, unlike scipy's
    # truncated Gaussian-derivative kernels, which do not sum to zero.
    smooth = ndimage.gaussian_filter(height.astype(np.float64), sigma, mode="nearest")
    gy, gx = np.gradient(smooth)
    hxx = np.gradient(gx, axis=1)
    hxy = np.gradient(gx, axis=0)
    hyy = np.gradient(gy, axis=0)
    det = hxx * hyy - hxy * hxy
    return _normalise(np.maximum(det, 0.0)), _normalise(np.maximum(-det, 0.0))


def _normalise(part: np.ndarray) -> np.ndarray:
    """Divide by the 95th percentile of the non-zero values; clip to [0, 1]."""
    nonzero = part[part > 1e-12]
    if nonzero.size == 0:
        return np.zeros(part.shape, dtype=np.float32)
    scale = np.percentile(nonzero, 95)
    return np.clip(part / scale, 0.0, 1.0).astype(np.float32)


def _to_float_rgb(im: Image.Image) -> tuple[np.ndarray, np.ndarray]:
    """Any Pillow mode -> (rgb (H, W, 3) float32, luminance (H, W) float32), both in [0, 1].

    8-bit images use Pillow's own L conversion for luminance; 16- and 32-bit greyscale are scaled
    by their range; transparency is composited over white.
    """
    if getattr(im, "is_animated", False):
        im.seek(0)
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N", "I", "F"):
        a = np.asarray(im, dtype=np.float64)
        if mode == "F":
            lo, hi = float(np.nanmin(a)), float(np.nanmax(a))
            a = (a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)
            a = np.nan_to_num(a)
        else:
            a = a / (65535.0 if mode.startswith("I;16") or a.max() <= 65535 else max(a.max(), 1.0))
        lum = np.clip(a, 0, 1).astype(np.float32)
        return np.repeat(lum[..., None], 3, axis=2), lum
    if mode == "P":
        im = im.convert("RGBA")
    elif mode in ("1", "L", "CMYK", "YCbCr", "LAB", "HSV", "RGBX"):
        im = im.convert("RGB")
    elif mode in ("LA", "La", "PA", "RGBa"):
        im = im.convert("RGBA")
    elif mode not in ("RGB", "RGBA"):
        im = im.convert("RGBA")
    if im.mode == "RGBA":
        white = Image.new("RGBA", im.size, (255, 255, 255, 255))
        im = Image.alpha_composite(white, im).convert("RGB")
    rgb = np.asarray(im, dtype=np.float32) / 255.0
    lum = np.asarray(im.convert("L"), dtype=np.float32) / 255.0
    return rgb, lum


_ZERO, _HALF = np.float32(0), np.float32(0.5)


@jit.kernel
def _place_kernel(u, v, rows, cols, rgb, w, h, position, colour):
    """`ImageCanvas.place` in one loop over the points: position ((u − 0.5)·w, (0.5 − v)·h, 0)
    and the colour sampled bilinearly from the (rows·cols, 3) pixels — the float32 operations
    of the NumPy path (`corner_weights`, `lerp`; a corner table holds the same four pixels).
    False where a point is NaN (the NumPy path reports it)."""
    fw, fh = np.float32(w), np.float32(h)
    dx = 1 if cols > 1 else 0
    dy = cols if rows > 1 else 0
    for i in range(u.shape[0]):
        i00, tx, ty = point_corner(u[i], v[i], cols, rows)
        if i00 < 0:
            return False
        position[i, 0] = (u[i] - _HALF) * fw
        position[i, 1] = (_HALF - v[i]) * fh
        position[i, 2] = _ZERO
        i10 = i00 + dy
        for ch in range(3):
            a, b = rgb[i00, ch], rgb[i00 + dx, ch]
            colour[i, ch] = point_lerp(a, b, rgb[i10, ch], rgb[i10 + dx, ch], tx, ty)
    return True


class KernelPlane(NamedTuple):
    """An image canvas' `place` as data for compiled loops (`ImageCanvas.kernel_plane`).

    pixels : (rows · cols · 3,) float32 — the RGB pixels, row by row (`ImageCanvas.rgb`).
    rows, cols : the image's size in pixels.
    width, height : float32 world size of the plane (`ImageCanvas.extent`): a point (u, v) lies
        at ((u − 0.5) · width, (0.5 − v) · height, 0); its colour is the pixels' bilinear
        sample at (u, v), as `ImageCanvas.colour` gives it.
    """

    pixels: np.ndarray
    rows: int
    cols: int
    width: np.float32
    height: np.float32


def upright(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The normal (+z) and tangent (+x) of k objects on an image: (k, 3) float32 each, one
    read-only row seen k times (see `_rows`)."""
    return _rows((0.0, 0.0, 1.0), k), _rows((1.0, 0.0, 0.0), k)


def _rows(row, k: int) -> np.ndarray:
    """(k, len(row)) float32, every row `row`: one read-only row seen k times (stride 0), as
    every object on an image shares its normal and tangent (24 bytes an object less to write;
    `Assemblage` keeps such a view as it is, and writing into it raises)."""
    return np.broadcast_to(np.asarray(row, dtype=np.float32), (k, len(row)))
