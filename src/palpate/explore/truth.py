"""The target region on the true surface (ground truth: ``map_coverage`` only).

The points of the true surface inside the target box whose true outward normal ``n`` has
``n·up ≥ min_cos``, about :data:`TARGET_SPACING_M` apart: a coarse grid over the box
projected onto the surface, a finer grid in each coarse point's tangent plane projected
again, one point kept per cube of the spacing (so that their count measures area).
"""

from __future__ import annotations

import numpy as np

from palpate.errors import InputError
from palpate.explore.planning import Region, tangent_basis

TARGET_SPACING_M = 0.002
COARSE_M = 0.008


def _project_all(surface, points: np.ndarray) -> np.ndarray:
    out = []
    for c in points:
        try:
            out.append(surface.project(c))
        except (InputError, ValueError):  # on an axis, off the domain: no point
            continue
    return np.array(out).reshape(-1, 3)


def _one_per_cube(points: np.ndarray, spacing: float) -> np.ndarray:
    if len(points) == 0:
        return points
    _, first = np.unique(np.floor(points / spacing).astype(np.int64), axis=0,
                         return_index=True)
    return points[np.sort(first)]


def target_points(surface, region: Region, spacing: float = TARGET_SPACING_M) -> np.ndarray:
    """The true target region's points (M, 3) (see the module docstring)."""
    axes = [np.arange(lo, hi + 0.5 * COARSE_M, COARSE_M)
            for lo, hi in zip(region.target_min, region.target_max, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    coarse = _one_per_cube(_project_all(surface, grid), 0.5 * COARSE_M)
    coarse = coarse[region.in_target(coarse, tol=COARSE_M)]
    s = np.arange(-0.5 * COARSE_M, 0.5 * COARSE_M + 1e-12, spacing)
    U, V = (a.ravel() for a in np.meshgrid(s, s))
    fine = []
    for p in coarse:
        e1, e2 = tangent_basis(surface.normal(p))
        fine.append(p + U[:, None] * e1 + V[:, None] * e2)
    if not fine:
        return np.zeros((0, 3))
    P = _one_per_cube(_project_all(surface, np.concatenate(fine)), spacing)
    P = P[region.in_target(P)]
    up = np.array([surface.normal(p) @ region.up for p in P])
    return P[up >= region.min_cos]
