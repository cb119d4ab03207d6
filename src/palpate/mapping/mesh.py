"""The fitted surface as a triangle mesh: marching cubes of μ over a box around the map."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

MARGIN_M = 0.01  # the box: the map's points' bounding box grown by this
TRIM_M = 0.01  # faces farther than this from every map point are dropped (no data there)
MAX_GRID = 120_000  # grid points of the box at most (the step grows to fit)
MIN_STEP_M = 0.002


def mesh_surface(fit, points: np.ndarray):
    """``(vertices (V, 3), faces (F, 3))`` of ``μ = 0`` near ``points``.

    Raises
    ------
    ValueError
        When μ has no zero crossing in the box (scikit-image's message).
    """
    from skimage.measure import marching_cubes

    lo = points.min(axis=0) - MARGIN_M
    hi = points.max(axis=0) + MARGIN_M
    step = max(MIN_STEP_M, float(np.prod(hi - lo) / MAX_GRID) ** (1.0 / 3.0))
    axes = [np.arange(a, b + step, step) for a, b in zip(lo, hi, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    values = fit.mean(grid.reshape(-1, 3)).reshape(grid.shape[:3])
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=(step, step, step))
    verts += lo
    near = cKDTree(points).query(verts)[0] <= TRIM_M
    faces = faces[np.all(near[faces], axis=1)]
    used = np.unique(faces)
    remap = np.full(len(verts), -1)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]
