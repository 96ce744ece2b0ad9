"""Discrete Gaussian curvature of a triangle mesh: angle deficit over vertex area, boundary masked.

All functions take a mesh merged by position (see `assemblage.canvas.meshio`): on a copy split
along UV seams or normals every seam vertex would look like a boundary vertex.
"""

from __future__ import annotations

import numpy as np

from assemblage.geometry import boundary_vertices, vertex_areas

__all__ = [
    "angle_deficit",
    "boundary_vertices",
    "corner_angles",
    "curvature_parts",
    "gaussian_curvature",
    "vertex_areas",
]

#: Angle deficits below this (radians) are rounding noise of flat regions and count as 0.
DEFICIT_NOISE = 1e-10


def corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Interior angle at each corner of each triangle: (f, 3) float64 radians."""
    p = np.asarray(vertices, dtype=np.float64)[faces]
    out = np.zeros(faces.shape, dtype=np.float64)
    for i in range(3):
        a = p[:, (i + 1) % 3] - p[:, i]
        b = p[:, (i + 2) % 3] - p[:, i]
        # atan2(|a × b|, a · b) is accurate for small and obtuse angles alike
        out[:, i] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(1))
    return out


def angle_deficit(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """2π minus the sum of corner angles at each vertex: (v,) float64 — the integrated Gaussian
    curvature of an interior vertex (meaningless on the boundary; see `gaussian_curvature`)."""
    angles = corner_angles(vertices, faces)
    total = np.bincount(faces.reshape(-1), weights=angles.reshape(-1), minlength=len(vertices))
    return 2 * np.pi - total


def gaussian_curvature(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex Gaussian curvature K = angle deficit / barycentric area.

    Returns
    -------
    curvature : (v,) float64, 0 on boundary vertices and vertices without area
    boundary : (v,) bool
    """
    deficit = angle_deficit(vertices, faces)
    area = vertex_areas(vertices, faces)
    boundary = boundary_vertices(faces, len(vertices))
    usable = ~boundary & (area > 0) & (np.abs(deficit) > DEFICIT_NOISE)
    k = np.zeros(len(vertices), dtype=np.float64)
    k[usable] = deficit[usable] / area[usable]
    return k, boundary


def curvature_parts(curvature: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elliptical (K > 0) and hyperbolic (K < 0) parts, each divided by the 95th percentile of its
    non-zero values and clipped to [0, 1] (as the image canvas does): two (v,) float32."""
    return _normalise(np.maximum(curvature, 0.0)), _normalise(np.maximum(-curvature, 0.0))


def _normalise(part: np.ndarray) -> np.ndarray:
    nonzero = part[part > 0]
    if nonzero.size == 0:
        return np.zeros(part.shape, dtype=np.float32)
    scale = float(np.percentile(nonzero, 95))
    return np.clip(part / scale, 0.0, 1.0).astype(np.float32)
