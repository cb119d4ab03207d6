"""Where to touch next: the pure functions of ``palpate explore`` (no simulation here).

The explorer's picture of the surface is the Gaussian-process implicit surface of
:mod:`palpate.mapping.gpis` fitted to its samples: the mean ``μ`` (zero on the surface,
``∇μ`` the outward normal) and its band ``2σ/‖∇μ‖`` [m]. The target region is searched
for along lines parallel to ``target_up`` (both targets of the built-in scenarios, the
upper half of an object and the lower half of a pipe, are height fields seen from above):
on each line the first crossing of ``μ`` from free (``μ > 0``) to inside is the predicted
surface point there (:func:`surface_candidates`). The next probe goes to the candidate
whose band is widest among those near the samples already taken (:func:`choose_probe`):
far from every sample the fit is its prior (a plane), not a prediction of this surface,
so the map grows from what it touched until its edge leaves the target (the normal turns
away from ``target_up``, or the target box ends).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

COVERAGE_RADIUS_M = 0.003
LEVEL_COS = 0.9  # slopes steeper than about 25 deg slide along their level lines


@dataclass(frozen=True)
class Region:
    """What the explorer knows of the world (from ``[explore]``), as arrays."""

    box_min: np.ndarray
    box_max: np.ndarray
    target_min: np.ndarray
    target_max: np.ndarray
    up: np.ndarray  # unit
    min_cos: float

    @classmethod
    def from_spec(cls, spec) -> Region:
        up = np.asarray(spec.target_up, dtype=float)
        return cls(np.asarray(spec.box_min, float), np.asarray(spec.box_max, float),
                   np.asarray(spec.target_min, float), np.asarray(spec.target_max, float),
                   up / np.linalg.norm(up), float(spec.target_min_cos))

    def in_target(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Points inside the target box."""
        return np.all((points >= self.target_min - tol) & (points <= self.target_max + tol),
                      axis=1)

    def in_box(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Points inside the free box."""
        return np.all((points >= self.box_min - tol) & (points <= self.box_max + tol), axis=1)

    def clamp_to_box(self, p: np.ndarray) -> np.ndarray:
        """The point of the free box nearest to ``p``."""
        return np.clip(p, self.box_min, self.box_max)


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``n`` (unit) to a right-handed orthonormal basis."""
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def line_grid(region: Region, spacing: float, step: float):
    """The search lines over the target box: ``(origins (L, 3), heights (H,))`` with the
    points ``origin + h · up``, ``h`` from the top of the box down (the box's corners in
    the basis ``(e1, e2, up)`` bound both)."""
    e1, e2 = tangent_basis(region.up)
    corners = np.array([[x, y, z] for x in (region.target_min[0], region.target_max[0])
                        for y in (region.target_min[1], region.target_max[1])
                        for z in (region.target_min[2], region.target_max[2])])
    B = np.stack([e1, e2, region.up])
    c = corners @ B.T
    u = np.arange(c[:, 0].min(), c[:, 0].max() + 0.5 * spacing, spacing)
    v = np.arange(c[:, 1].min(), c[:, 1].max() + 0.5 * spacing, spacing)
    h = np.arange(c[:, 2].max(), c[:, 2].min() - 0.5 * step, -step)
    U, V = np.meshgrid(u, v, indexing="ij")
    origins = U.ravel()[:, None] * e1 + V.ravel()[:, None] * e2
    return origins, h


def first_crossings(values: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """Per row of ``values`` (L, H) sampled at ``heights`` (falling), the height of the first
    change from ``> 0`` to ``≤ 0`` by linear interpolation; NaN where there is none."""
    free = values > 0.0
    change = free[:, :-1] & ~free[:, 1:]
    has = change.any(axis=1)
    k = np.argmax(change, axis=1)
    rows = np.arange(len(values))
    a, b = values[rows, k], values[rows, k + 1]
    frac = a / np.where(a - b > 0, a - b, 1.0)
    out = heights[k] + frac * (heights[k + 1] - heights[k])
    return np.where(has, out, np.nan)


def surface_candidates(mean, gradient, region: Region, spacing: float, step: float = 0.002):
    """The predicted surface in the target region: ``(points (M, 3), normals (M, 3))``.

    ``mean(x)`` and ``gradient(x)`` are the fit's ``μ`` and ``∇μ`` at points (K, 3). Kept:
    the first crossing from free to inside on each line of :func:`line_grid` that lies in
    the target box, with the unit normal ``∇μ/‖∇μ‖`` at least ``min_cos`` along ``up``."""
    origins, h = line_grid(region, spacing, step)
    X = origins[:, None, :] + h[None, :, None] * region.up[None, None, :]
    values = mean(X.reshape(-1, 3)).reshape(len(origins), len(h))
    hit = first_crossings(values, h)
    ok = np.isfinite(hit)
    points = origins[ok] + hit[ok, None] * region.up
    points = points[region.in_target(points)]
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    g = gradient(points)
    norm = np.linalg.norm(g, axis=1)
    normals = g / np.where(norm > 0, norm, 1.0)[:, None]
    keep = (norm > 0) & (normals @ region.up >= region.min_cos)
    return points[keep], normals[keep]


def nearest_distance(points: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Distance from each of ``points`` to the nearest of ``samples`` [m]."""
    return cKDTree(samples).query(points)[0]


def near(points: np.ndarray, samples: np.ndarray, radius: float) -> np.ndarray:
    """Mask of ``points`` within ``radius`` of any of ``samples``."""
    if len(samples) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    return cKDTree(samples).query(points)[0] <= radius


def choose_probe(points: np.ndarray, band: np.ndarray, samples: np.ndarray,
                 frontier: float, excluded: np.ndarray, exclusion: float) -> int | None:
    """Index of the candidate with the widest band among those within ``frontier`` of the
    map's samples and farther than ``exclusion`` from every ``excluded`` point (probes that
    found nothing, or could not be planned); None when no candidate is left."""
    ok = near(points, samples, frontier) & ~near(points, excluded, exclusion)
    if not np.any(ok):
        return None
    return int(np.argmax(np.where(ok, band, -np.inf)))


def slide_frame(p: np.ndarray, n: np.ndarray, points: np.ndarray, band: np.ndarray,
                length: float, width: float, directions: int = 8,
                level: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(t1, t2)``: the slide's line direction and its step direction, tangent at ``p``
    (unit normal ``n``), chosen among ``directions`` turns of the tangent basis so that the
    patch ``p + a t1 + b t2`` (``0 ≤ a ≤ length``, ``0 ≤ b ≤ width``) covers the largest
    sum of squared bands of the candidates ``points`` (their distance to the patch's
    plane ignored). With ``level`` (a unit vector, the target's up) and a slope steeper
    than ``acos(LEVEL_COS)``, the lines run along the level line ``level × n`` (the slide
    then turns the normal least on a pipe's wall or an object's side) and step uphill
    (stepping down an object's side, the solved row chased the surface over its equator)."""
    e1, e2 = tangent_basis(n)
    d = points - p
    best, frame = -1.0, (e1, e2)
    turns = 2.0 * np.pi * np.arange(directions) / directions
    slope = level is not None and abs(level @ n) < LEVEL_COS
    if slope:
        # on a slope: along the level line (both ways), where the normal turns least
        e1 = np.cross(level, n)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        turns = np.array([0.0, np.pi])
    for a in turns:
        t1 = np.cos(a) * e1 + np.sin(a) * e2
        for sign in (1.0, -1.0):
            t2 = sign * np.cross(n, t1)
            if slope and t2 @ level < 0.0:
                continue  # the lines step uphill, toward what the map knows
            s1, s2 = d @ t1, d @ t2
            inside = (s1 >= -0.003) & (s1 <= length + 0.003) & (s2 >= -0.003) \
                & (s2 <= width + 0.003)
            score = float(np.sum(band[inside] ** 2))
            if score > best:
                best, frame = score, (t1, t2)
    return frame


def raster(t1: np.ndarray, t2: np.ndarray, length: float, lines: int, spacing: float
           ) -> np.ndarray:
    """Waypoints (K, 3) of a boustrophedon from the origin: ``lines`` lines of ``length``
    along ``±t1``, ``spacing`` apart along ``t2``."""
    pts = [np.zeros(3)]
    for i in range(lines):
        sign = 1.0 if i % 2 == 0 else -1.0
        pts.append(pts[-1] + sign * length * t1)
        if i < lines - 1:
            pts.append(pts[-1] + spacing * t2)
    return np.array(pts)


def truncate_raster(waypoints: np.ndarray, p: np.ndarray, n: np.ndarray, normal_at,
                    max_turn_deg: float, step: float = 0.002) -> np.ndarray:
    """``waypoints`` (relative to ``p``) cut where the predicted normal ``normal_at(x)``
    (unit, (K, 3) for points (K, 3)) first turns more than ``max_turn_deg`` from ``n``:
    the slide keeps its solved row and tool orientation where they hold. At least the
    origin is kept."""
    dense = sample_path(waypoints, step)
    turn = np.degrees(np.arccos(np.clip(normal_at(p + dense) @ n, -1.0, 1.0)))
    bad = np.flatnonzero(turn > max_turn_deg)
    if bad.size == 0:
        return waypoints
    cut = dense[max(bad[0] - 1, 0)]
    # the vertices before the cut, then the cut point
    s_cut = path_length(dense[:max(bad[0] - 1, 0) + 1])
    s_vert = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(waypoints, axis=0),
                                                             axis=1))))
    kept = waypoints[s_vert < s_cut - 1e-12]
    return np.vstack([kept, cut]) if np.linalg.norm(cut - kept[-1]) > 1e-12 else kept


def observed_curvature(points: np.ndarray, normals: np.ndarray, t: np.ndarray,
                       at: np.ndarray | None = None, radius: float = 0.02,
                       gap: float = 1.0, quantile: float = 0.9,
                       direction: np.ndarray | None = None,
                       sparse: float | None = None) -> float:
    """A high quantile of the turn rate ``‖Δn̂‖/‖Δp‖`` [1/m] between successive map
    samples of one probe (``t`` jumps by more than ``gap`` between probes), among those
    within ``radius`` of ``at`` when there are any (else all of them); with the unit
    ``direction``, among the steps within 25° of it when there are at least 3 (the turn
    along a line: along a pipe, none). With ``sparse``, that value [1/m] where fewer
    than 3 steps lie within ``radius`` of ``at`` (a prior, not the rest of the map)."""
    same = np.diff(t) < gap
    dp = np.diff(points, axis=0)
    ds = np.linalg.norm(dp, axis=1)
    ok = same & (ds > 1e-4)
    if not np.any(ok):
        return 0.0
    if direction is not None:
        along = ok & (np.abs(dp @ direction) >= 0.9 * ds)
        if np.count_nonzero(along) >= 3:
            ok = along
    dn = np.linalg.norm(np.diff(normals, axis=0), axis=1)
    rate = dn[ok] / ds[ok]
    if at is not None:
        local = np.linalg.norm(points[:-1][ok] - at, axis=1) <= radius
        if np.count_nonzero(local) >= 3:
            rate = rate[local]
        elif sparse is not None:
            return sparse
    return float(np.quantile(rate, quantile))


def max_curvature(waypoints: np.ndarray, p: np.ndarray, normal_at, step: float = 0.002
                  ) -> float:
    """The largest turn rate ``‖Δn‖/Δs`` [1/m] of the predicted normal along the path."""
    dense = p + sample_path(waypoints, step)
    if len(dense) < 2:
        return 0.0
    dn = np.linalg.norm(np.diff(normal_at(dense), axis=0), axis=1)
    ds = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    ok = ds > 1e-9
    return float(np.max(dn[ok] / ds[ok])) if np.any(ok) else 0.0


def transit_path(start: np.ndarray, goal: np.ndarray, region: Region) -> np.ndarray:
    """Waypoints of a move in free space from ``start`` to ``goal``: to the nearest point of
    the free box, through it, and out to ``goal`` from the box's point nearest to it."""
    pts = [start, region.clamp_to_box(start), region.clamp_to_box(goal), goal]
    out = [pts[0]]
    for p in pts[1:]:
        if np.linalg.norm(p - out[-1]) > 1e-9:
            out.append(p)
    return np.array(out)


def exit_distance(p: np.ndarray, d: np.ndarray, region: Region) -> float:
    """How far ``p`` (in the box) can move along the unit ``d`` and stay in the free box."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (region.box_max - p) / d, np.where(d < 0, (region.box_min - p) / d,
                                                              np.inf))
    return float(max(np.min(t), 0.0))


def path_length(waypoints: np.ndarray) -> float:
    """Length of a polyline [m]."""
    return float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1)))


def sample_path(waypoints: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` along a polyline, its vertices included."""
    out = [waypoints[:1]]
    for a, b in itertools.pairwise(waypoints):
        k = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        s = np.linspace(0.0, 1.0, k + 1)[1:]
        out.append(a + s[:, None] * (b - a))
    return np.concatenate(out)


def known_free(points: np.ndarray, clearance_of, region: Region, clearance: float
               ) -> np.ndarray:
    """Mask of ``points`` known to be free: in the box, or at least ``clearance`` outside
    the fit's band (``clearance_of(x)`` = ``(μ − 2σ)/‖∇μ‖``, the distance by which ``x``
    is outside the surface's 2σ band)."""
    free = region.in_box(points)
    rest = ~free
    if np.any(rest):
        free[rest] = clearance_of(points[rest]) >= clearance
    return free


def last_free_index(mask: np.ndarray) -> int:
    """Index of the last point of the leading run of True in ``mask`` (−1: none)."""
    bad = np.flatnonzero(~mask)
    return (len(mask) if bad.size == 0 else int(bad[0])) - 1


def coverage(target: np.ndarray, touched: np.ndarray, radius: float = COVERAGE_RADIUS_M
             ) -> float:
    """``map_coverage``: the fraction of the target's points within ``radius`` of a touched
    point (0 without touched points; None-free: an empty target counts as covered)."""
    if len(target) == 0:
        return 1.0
    return float(np.mean(near(target, touched, radius)))


def arc_factors(normals: np.ndarray, axis: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Per point, the surface's arc length per unit step along ``t2`` when it is seen as a
    height field along the solved ``axis``: ``√(1 + (n·t2 / n·axis)²)`` (1 where flat
    across, √2 at 45°)."""
    a = np.maximum(np.abs(normals @ axis), 1e-3)
    return np.sqrt(1.0 + ((normals @ t2) / a) ** 2)


def grid_rows(points: np.ndarray, valid: np.ndarray, p: np.ndarray, t1: np.ndarray,
              t2: np.ndarray, spacing: float, normals: np.ndarray | None = None,
              axis: np.ndarray | None = None, bin_width: float | None = None
              ) -> list[tuple[float, float, float]]:
    """The rows of a long raster over the ``valid`` ones of ``points`` (a grid of predicted
    surface points): ``[(v, u_min, u_max), ...]`` with ``u`` along ``t1`` and ``v`` along
    ``t2`` from ``p``, in ``v`` order, each from the first to the last valid point within
    ``bin_width/2`` (default ``spacing/2``) of it; the rows form the contiguous run of
    non-empty rows that holds ``p``'s (an empty row is the region's edge).

    Without ``normals``, one row every ``spacing`` through ``p``'s. With the predicted
    ``normals`` and the solved ``axis``, the rows are ``spacing`` apart along the surface,
    not along ``t2``: each step is ``spacing`` over the largest :func:`arc_factors` of the
    valid points it crosses (at a 45° slope, world steps of ``spacing`` leave 1.4 times
    that on the surface: stripes beyond the coverage radius between the lines)."""
    d = points - p
    u, v = d @ t1, d @ t2
    half = 0.5 * (spacing if bin_width is None else bin_width)
    f = np.ones(len(points)) if normals is None or axis is None \
        else arc_factors(normals, axis, t2)

    def row_at(vr: float):
        sel = valid & (np.abs(v - vr) <= half + 1e-9)
        return (vr, float(u[sel].min()), float(u[sel].max())) if np.any(sel) else None

    first = row_at(0.0)
    if first is None:
        return []
    rows = [first]
    for sign in (1.0, -1.0):
        vr = 0.0
        while True:
            ahead = sign * (v - vr)
            window = valid & (ahead >= -half) & (ahead <= spacing + half)
            step = spacing / (float(np.max(f[window])) if np.any(window) else 1.0)
            vr += sign * step
            row = row_at(vr)
            if row is None:
                break
            rows.append(row)
    return sorted(rows)


def row_raster(rows: list[tuple[float, float, float]], t1: np.ndarray, t2: np.ndarray,
               reverse: bool = False) -> np.ndarray:
    """Waypoints (K, 3) of a boustrophedon through ``rows`` (from :func:`grid_rows`),
    relative to the first row's first end (its ``u_min``, or with ``reverse`` its
    ``u_max``): each row end to end, the rows alternating in direction, each joined to the
    next by a straight leg from its end to the next row's nearer end."""
    pts = []
    forward = not reverse
    for v, a, b in rows:
        ends = (a, b) if forward else (b, a)
        pts.extend([ends[0] * t1 + v * t2, ends[1] * t1 + v * t2])
        forward = not forward
    pts = np.array(pts)
    return pts - pts[0]


def row_curvatures(points: np.ndarray, normals: np.ndarray, valid: np.ndarray,
                   p: np.ndarray, t1: np.ndarray, t2: np.ndarray, spacing: float,
                   rows: list[tuple[float, float, float]]) -> np.ndarray:
    """Per row of ``rows``, the largest turn rate ``‖Δn‖/Δu`` [1/m] of the predicted
    normals between neighbouring valid grid points along it, those within ``spacing/2``
    of the row (the grid's bin; 0 for a single point)."""
    d = points - p
    u, v = d @ t1, d @ t2
    out = np.zeros(len(rows))
    for i, (vr, _, _) in enumerate(rows):
        sel = np.flatnonzero(valid & (np.abs(v - vr) <= 0.5 * spacing + 1e-9))
        order = sel[np.argsort(u[sel])]
        du = np.diff(u[order])
        ok = du > 1e-9
        if np.any(ok):
            dn = np.linalg.norm(np.diff(normals[order], axis=0), axis=1)
            out[i] = float(np.max(dn[ok] / du[ok]))
    return out
