"""The map against the plant's true surface (ground truth: evaluation only).

The *touched area* is the set of true-surface points within :data:`TOUCH_RADIUS_M` of the
true tool path in contact (``λ > 0``). It is sampled by a grid in each path point's true
tangent plane, projected onto the true surface (``Surface.project``), kept when within the
radius of the path, and thinned to one point per cube of :data:`EVAL_SPACING_M`. At those
points ``p``:

* ``map_rms_distance_m``: RMS of ``|μ(p)| / ‖∇μ(p)‖``, the first-order distance from ``p``
  to the fitted surface ``μ = 0``;
* ``rms_map_normal_angle_error_deg``: RMS angle between ``∇μ(p)`` and the true normal;
* ``map_calibration``: the fraction of points inside the fit's 2σ band, ``|μ(p)| ≤ 2σ(p)``
  (≈ 0.95 for a calibrated fit).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from palpate.errors import InputError
from palpate.metrics import angle_between_deg

TOUCH_RADIUS_M = 0.005
EVAL_SPACING_M = 0.0015
PATH_SPACING_M = 0.001


def _tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def touched_area(surface, path: np.ndarray, radius: float = TOUCH_RADIUS_M,
                 spacing: float = EVAL_SPACING_M, plane_normal=None) -> np.ndarray:
    """True-surface points within ``radius`` of the true contact path ``path`` (K, 3).

    With ``plane_normal`` (a planar arm's, ẑ) the surface is the curve the arm's plane
    cuts from it: the grid is then the line along the in-plane tangent only."""
    from palpate.mapping.samples import thin_by_arc_length

    if len(path) == 0:
        return np.zeros((0, 3))
    dense = path[thin_by_arc_length(path, PATH_SPACING_M)]
    seeds = dense[thin_by_arc_length(dense, spacing)]
    s = np.arange(-radius, radius + 0.5 * spacing, spacing)
    U, V = np.meshgrid(s, s)
    disc = np.hypot(U, V) <= radius + 1e-12
    u, v = U[disc], V[disc]
    if plane_normal is not None:
        u = np.arange(-radius, radius + 0.5 * spacing, spacing)
        v = np.zeros_like(u)
    candidates = []
    for p in seeds:
        n = surface.normal(p)
        if plane_normal is None:
            e1, e2 = _tangent_basis(n)
        else:
            e1 = np.cross(np.asarray(plane_normal, dtype=float), n)
            e1, e2 = e1 / np.linalg.norm(e1), np.zeros(3)
        candidates.append(p + u[:, None] * e1 + v[:, None] * e2)
    C = np.concatenate(candidates)
    _, first = np.unique(np.round(C / spacing).astype(np.int64), axis=0, return_index=True)
    C = C[np.sort(first)]
    projected = []
    for c in C:
        try:
            projected.append(surface.project(c))
        except (InputError, ValueError):  # off the surface's domain: not touched
            continue
    P = np.array(projected).reshape(-1, 3)
    near = cKDTree(dense).query(P)[0] <= radius
    return P[near]


def map_metrics(surface, fit, points: np.ndarray) -> dict:
    """The three metrics of the module docstring at the true-surface ``points``."""
    if len(points) == 0:
        return {"map_rms_distance_m": None, "rms_map_normal_angle_error_deg": None,
                "map_calibration": None, "map_eval_points": 0}
    mu = fit.mean(points)
    grad = fit.gradient(points)
    sigma = fit.std(points)
    dist = np.abs(mu) / np.linalg.norm(grad, axis=1)
    true_n = np.array([surface.normal(p) for p in points])
    angle = angle_between_deg(grad, true_n)
    return {
        "map_rms_distance_m": float(np.sqrt(np.mean(dist**2))),
        "max_map_distance_m": float(dist.max()),
        "rms_map_normal_angle_error_deg": float(np.sqrt(np.mean(angle**2))),
        "map_calibration": float(np.mean(np.abs(mu) <= 2.0 * sigma)),
        "map_mean_band_m": float(np.mean(2.0 * sigma / np.linalg.norm(grad, axis=1))),
        "map_eval_points": len(points),
    }
