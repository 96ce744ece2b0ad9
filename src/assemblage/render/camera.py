"""One camera model for every renderer, so the preview and POV-Ray show the same view.

World coordinates are right-handed. A camera looks from `position` towards `target`; `up`
fixes its roll. `orthographic` cameras see a rectangle `extent` world units high; `perspective`
cameras have a vertical field of view `fov` in degrees. The image's aspect ratio (width/height)
is given when a camera is used, so one camera serves any output size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def object_bounds(assemblage) -> tuple[np.ndarray, np.ndarray]:
    """`Assemblage.bounds()`: the world box around every object, ((3,), (3,)) float."""
    return assemblage.bounds()


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not n > 0:
        raise ValueError("camera vectors must be non-zero")
    return v / n


@dataclass(frozen=True)
class Camera:
    """A view of the world.

    position, target, up : (3,) float — eye, point looked at, roll reference.
    projection : "orthographic" or "perspective".
    extent : height of the view in world units (orthographic).
    fov : vertical field of view in degrees (perspective).
    """

    position: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    projection: str = "orthographic"
    extent: float = 1.0
    fov: float = 35.0

    def __post_init__(self):
        if self.projection not in ("orthographic", "perspective"):
            raise ValueError(
                f"projection must be 'orthographic' or 'perspective', not {self.projection!r}"
            )
        for name in ("position", "target", "up"):
            object.__setattr__(
                self,
                name,
                tuple(float(c) for c in np.asarray(getattr(self, name), float).reshape(3)),
            )
        if not self.extent > 0 or not 0 < self.fov < 179:
            raise ValueError("camera extent must be > 0 and fov in (0, 179) degrees")
        f = _unit(np.subtract(self.target, self.position))
        if abs(float(np.dot(f, _unit(self.up)))) > 0.999999:
            raise ValueError("camera 'up' must not be parallel to the viewing direction")

    # -- basis -------------------------------------------------------------------------------
    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit (right, up, forward) vectors of the image in world coordinates."""
        f = _unit(np.subtract(self.target, self.position))
        r = _unit(np.cross(f, self.up))
        u = np.cross(r, f)
        return r, u, f

    def view_size(self, aspect: float, distance: float | None = None) -> tuple[float, float]:
        """(width, height) of the view in world units: at `distance` for perspective."""
        if self.projection == "orthographic":
            return self.extent * aspect, self.extent
        d = (
            distance
            if distance is not None
            else float(np.linalg.norm(np.subtract(self.target, self.position)))
        )
        h = 2 * d * math.tan(math.radians(self.fov) / 2)
        return h * aspect, h

    # -- matrices (OpenGL conventions: camera looks down -z, clip space in [-1, 1]) ----------
    def view_matrix(self) -> np.ndarray:
        """(4, 4) world → camera."""
        r, u, f = self.basis()
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = -m[:3, :3] @ np.asarray(self.position)
        return m

    def projection_matrix(self, aspect: float, near: float, far: float) -> np.ndarray:
        """(4, 4) camera → clip space for an image of `aspect` = width / height."""
        m = np.zeros((4, 4))
        if self.projection == "orthographic":
            w, h = self.view_size(aspect)
            m[0, 0], m[1, 1] = 2 / w, 2 / h
            m[2, 2] = -2 / (far - near)
            m[2, 3] = -(far + near) / (far - near)
            m[3, 3] = 1
        else:
            t = 1 / math.tan(math.radians(self.fov) / 2)
            m[0, 0], m[1, 1] = t / aspect, t
            m[2, 2] = -(far + near) / (far - near)
            m[2, 3] = -2 * far * near / (far - near)
            m[3, 2] = -1
        return m

    def depth_range(self, lo, hi) -> tuple[float, float]:
        """Near and far distances that enclose the box (lo, hi) seen from this camera."""
        corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        _, _, f = self.basis()
        d = (corners - np.asarray(self.position)) @ f
        span = max(float(d.max() - d.min()), 1e-6)
        near = float(d.min()) - 0.05 * span
        far = float(d.max()) + 0.05 * span
        if self.projection == "perspective":
            near = max(near, far * 1e-4)
        return near, far

    def project(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """(k, 3) world points → (k, 2) pixel coordinates (x right, y down; pixel centres at .5)."""
        w, h = size
        p = np.c_[np.asarray(points, float), np.ones(len(points))]
        cam = p @ self.view_matrix().T
        clip = cam @ self.projection_matrix(w / h, 0.01, 100.0).T
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) / 2 * w, (1 - ndc[:, 1]) / 2 * h]

    # -- framing -----------------------------------------------------------------------------
    @classmethod
    def top_down(cls, lo, hi, aspect: float, *, margin: float = 0.03) -> Camera:
        """Orthographic view from +z onto the rectangle (lo, hi) of the plane, +y up, filled."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        centre = (lo + hi) / 2
        w, h = max(hi[0] - lo[0], 1e-9), max(hi[1] - lo[1], 1e-9)
        extent = max(h, w / aspect) * (1 + 2 * margin)
        height = max(w, h, float(hi[2] - lo[2])) * 2 + 1
        return cls(tuple(centre + [0, 0, height]), tuple(centre), (0, 1, 0), "orthographic", extent)

    @classmethod
    def orbit(
        cls,
        lo,
        hi,
        aspect: float,
        *,
        azimuth: float = 30.0,
        elevation: float = 20.0,
        distance: float | None = None,
        fov: float = 35.0,
        up=(0.0, 1.0, 0.0),
        margin: float = 0.05,
    ) -> Camera:
        """Perspective view of the box (lo, hi) from `azimuth` degrees about `up` and `elevation`
        degrees above the plane ⟂ up; by default as close as keeps the whole box in view."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        centre = (lo + hi) / 2
        up = _unit(up)
        ref = _unit(np.cross(up, [1, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 0, 1]))
        ref = np.cross(ref, up)  # a horizontal direction: azimuth 0
        side = np.cross(up, ref)
        az, el = math.radians(azimuth), math.radians(elevation)
        direction = math.cos(el) * (math.cos(az) * ref + math.sin(az) * side) + math.sin(el) * up
        if abs(float(np.dot(direction, up))) > 0.9999:  # straight above or below: roll about `ref`
            up = ref
        if distance is None:
            distance = _fitting_distance(lo, hi, centre, direction, up, fov, aspect, margin)
        return cls(
            tuple(centre + distance * direction), tuple(centre), tuple(up), "perspective", 1.0, fov
        )

    @classmethod
    def for_assemblage(
        cls,
        assemblage,
        aspect: float,
        *,
        azimuth: float | None = None,
        elevation: float | None = None,
        distance: float | None = None,
        fov: float = 35.0,
    ) -> Camera:
        """The default view of an assemblage: top-down on the image plane, an orbit around a mesh
        (azimuth 30°, elevation 20°, about the mesh's up axis: +y, or +z where its canvas says
        so). With `azimuth` or `elevation` an image assemblage is seen in perspective too,
        orbiting about +z (azimuth −90° looks from below the image)."""
        info = assemblage.canvas
        box = info.box if info is not None else None  # None: the canvas' box is not recorded
        own = object_bounds(assemblage)  # once: it reads every object
        lo, hi = box if box is not None else own
        if len(assemblage):
            lo, hi = np.minimum(lo, own[0]), np.maximum(hi, own[1])
        if info is None or info.kind == "image":
            if azimuth is None and elevation is None and distance is None:
                return cls.top_down(*(box if box is not None else (lo, hi)), aspect)
            return cls.orbit(
                lo,
                hi,
                aspect,
                azimuth=-90.0 if azimuth is None else azimuth,
                elevation=50.0 if elevation is None else elevation,
                distance=distance,
                fov=fov,
                up=(0, 0, 1),
            )
        return cls.orbit(
            lo,
            hi,
            aspect,
            azimuth=30.0 if azimuth is None else azimuth,
            elevation=20.0 if elevation is None else elevation,
            distance=distance,
            fov=fov,
            up=(0, 0, 1) if getattr(info, "up", None) == "z" else (0, 1, 0),
        )


def _fitting_distance(
    lo, hi, centre, direction, up, fov: float, aspect: float, margin: float
) -> float:
    """Smallest distance from `centre` along `direction` at which the box (lo, hi) fills the view
    without leaving it (its 8 corners checked against both half-angles), plus `margin`."""
    forward = -np.asarray(direction, float)
    right = _unit(np.cross(forward, up))
    true_up = np.cross(right, forward)
    tan_y = math.tan(math.radians(fov) / 2) / (1 + margin)
    tan_x = tan_y * aspect
    corners = (
        np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        - centre
    )
    towards = corners @ -forward  # how far each corner stands out towards the camera
    need = np.maximum(
        towards + np.abs(corners @ right) / tan_x, towards + np.abs(corners @ true_up) / tan_y
    )
    return max(float(need.max()), 1e-6)
