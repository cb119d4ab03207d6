"""Palpation: a stiffer inclusion in a soft block, and where the k̂ map puts it (issue 23,
item 5; scenario ``tissue-palpation``, ``docs/soft.md``).

The scenario's ``[inclusion]`` table (:class:`InclusionSpec`) places a Gaussian bump in the
stiffness field of a flat face,

``k(x) = base + peak · exp(−r² / (2 σ²))``,  r the distance in the face's plane to the
centre,

with the centre drawn from the scenario's seed (its fourth stream: the model error's,
the sensor noise's and the baselines' are unchanged) uniformly over the face shrunk by
``margin``. The table becomes the surface's ``stiffness`` expression
(:func:`compose_surface`), so the plant, ``median_stiffness_error_rel`` and everything
else that reads ``surface.stiffness`` sees the field.

The map (:func:`stiffness_map`) reads the joint readings and the controller's own
estimates only: the tool points of the readings through the controller's model, λ̂, and
the stiffness stage's k̂ at the end of its learning window after the first touch (the
base stiffness, identified while the force changed). Why not the stage's k̂ along the path
itself: it is referenced to the plane through the touch with the current normal estimate
Ĵ_φx, whose error while sliding (≈1e-3 rad on the UR5 at 2 N, its sign following the
direction of motion) is 50 µm over 5 cm, half the 0.1 mm penetration over the inclusion
(measured: the stage's peak k̂ 1.33e4 for a true 2.0e4 N/m on a line over the centre).
The map instead fits the face's plane to the tool points of the slide (the pressed base
surface: a plane λ̂/k̂_base below the face) with the inclusion's raised points rejected,
and reads the penetration off the height above it:

``δᵢ = λ̂ᵢ / k̂_base − hᵢ``,  ``k̂ᵢ = λ̂ᵢ / δᵢ``,

``hᵢ`` the tool point's height above that plane. The raster's lines are 3 σ apart, so
the bump's peak lies between lines: :func:`fit_bump` fits
``k_b + A exp(−((u − u₀)² + (v − v₀)²)/(2 s²))`` to the map's samples (least squares,
scipy) and the peak is ``(u₀, v₀)``, the peak-to-base ratio ``(k_b + A)/k_b``.
"""

from __future__ import annotations

from typing import Annotated, Any, NamedTuple

import numpy as np
from pydantic import Field, ValidationError, model_validator

from palpate.errors import InputError
from palpate.specs import PositiveFloat, Strict

SEED_STREAM = 3
"""The seed's stream the inclusion's centre is drawn from (``SeedSequence(seed,
spawn_key=(3,))``; streams 0, 1 are the model error's and the sensor noise's, 2 the
baselines' sensors)."""


class InclusionSpec(Strict):
    """The ``[inclusion]`` table: a Gaussian bump in a flat face's stiffness field."""

    base: PositiveFloat = 2e3  # [N/m] the block's stiffness away from the inclusion
    peak: PositiveFloat = 1.8e4  # [N/m] the bump's height (the centre: base + peak)
    sigma: PositiveFloat = 0.005  # [m]
    face_center: tuple[float, float, float]  # [m] the face's centre, on the surface
    face_u: tuple[float, float, float] = (1.0, 0.0, 0.0)  # the face's in-plane axes (unit,
    face_v: tuple[float, float, float] = (0.0, 1.0, 0.0)  # orthogonal)
    face_size: tuple[PositiveFloat, PositiveFloat] = (0.1, 0.1)  # [m] along u, v
    margin: Annotated[float, Field(ge=0)] = 0.02  # [m] the centre stays this far inside
    # (u, v) of the centre [m] from the face's centre; None: drawn from the seed
    center: tuple[float, float] | None = None

    @model_validator(mode="after")
    def _axes(self):
        u, v = np.asarray(self.face_u), np.asarray(self.face_v)
        if abs(np.linalg.norm(u) - 1) > 1e-9 or abs(np.linalg.norm(v) - 1) > 1e-9 or abs(
                u @ v) > 1e-9:
            raise ValueError("inclusion.face_u, face_v: allowed: orthogonal unit vectors")
        if not all(2 * self.margin < s for s in self.face_size):
            raise ValueError(f"inclusion.margin = {self.margin} m: allowed below half the "
                             f"face_size {list(self.face_size)}")
        return self


def inclusion_center(spec: InclusionSpec, seed: int) -> np.ndarray:
    """The inclusion's centre (u₀, v₀) [m] in the face's axes from its centre: the spec's,
    or drawn uniformly over the face shrunk by ``margin`` from the seed's fourth stream."""
    if spec.center is not None:
        return np.asarray(spec.center, float)
    half = np.asarray(spec.face_size) / 2 - spec.margin
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SEED_STREAM,)))
    return rng.uniform(-half, half)


def center_point(spec: InclusionSpec, seed: int) -> np.ndarray:
    """The inclusion's centre as a point (3,) [m]."""
    u0, v0 = inclusion_center(spec, seed)
    return np.asarray(spec.face_center) + u0 * np.asarray(spec.face_u) + v0 * np.asarray(
        spec.face_v)


def stiffness_expression(spec: InclusionSpec, seed: int) -> str:
    """``surface.stiffness`` of the inclusion: ``base + peak exp(−r²/(2σ²))`` in x, y, z
    (the expression syntax of :mod:`palpate.surfaces.expr_parser`)."""
    c = [float(ci) for ci in center_point(spec, seed)]

    def along(axis) -> str:
        terms = [f"{float(a)!r}*({name} - {ci!r})"
                 for a, name, ci in zip(axis, "xyz", c, strict=True) if a != 0.0]
        return " + ".join(terms)

    r2 = f"({along(spec.face_u)})**2 + ({along(spec.face_v)})**2"
    return f"{spec.base!r} + {spec.peak!r}*exp(-({r2})/{2 * spec.sigma**2!r})"


def compose_surface(raw: Any) -> Any:
    """A raw scenario with its ``[inclusion]`` turned into ``surface.stiffness`` (before
    validation). A stiffness already there must be that one (a scenario written back from
    a run); another is an input error."""
    if not isinstance(raw, dict) or not isinstance(raw.get("inclusion"), dict):
        return raw
    try:
        spec = InclusionSpec.model_validate(raw["inclusion"])
    except ValidationError:
        return raw  # the field's own validation names the key
    expr = stiffness_expression(spec, int(raw.get("seed", 0)))
    surface = dict(raw.get("surface") or {})
    if surface.get("stiffness") not in (None, expr):
        raise InputError("surface.stiffness and inclusion: the inclusion sets the stiffness "
                         "field; allowed: one of them")
    surface["stiffness"] = expr
    return {**raw, "surface": surface}


# ----------------------------------------------------------------------------------------
# The map and its peak
# ----------------------------------------------------------------------------------------

PLANE_REJECT_M = 2e-5
"""[m] Tool points this far above the fitted plane are the inclusion's (rejected from the
plane's fit): 2 % of the base penetration at 2 N on 2e3 N/m."""


class StiffnessMap(NamedTuple):
    """The k̂ map: samples in the fitted plane's axes, and the plane."""

    u: np.ndarray  # (N,) [m] the samples' coordinates along the plane's first axis
    v: np.ndarray  # (N,) [m] ... and its second
    k: np.ndarray  # (N,) [N/m] k̂ at the samples
    origin: np.ndarray  # (3,) [m] the plane's point (the samples' mean)
    axes: np.ndarray  # (3, 3) rows: u, v and the outward normal


class BumpFit(NamedTuple):
    """:func:`fit_bump`'s result."""

    k_base: float  # [N/m]
    amplitude: float  # [N/m]
    u0: float  # [m]
    v0: float  # [m]
    sigma: float  # [m]

    @property
    def ratio(self) -> float:
        """The peak-to-base stiffness ratio ``(k_b + A)/k_b``."""
        return (self.k_base + self.amplitude) / self.k_base


def fit_plane(points: np.ndarray, outward: np.ndarray, reject: float = PLANE_REJECT_M,
              rounds: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The plane (origin, axes rows u, v, n) through ``points`` (N, 3) by least squares, its
    normal oriented along ``outward``; points more than ``reject`` above it are left out
    of the next round (a stiffer spot lets the pressed tool ride higher)."""
    keep = np.ones(len(points), bool)
    for _ in range(rounds):
        origin = points[keep].mean(axis=0)
        axes = np.linalg.svd(points[keep] - origin, full_matrices=False)[2]
        if axes[2] @ outward < 0:
            axes = np.array([axes[1], axes[0], -axes[2]])  # a right-handed frame, n outward
        height = (points - origin) @ axes[2]
        base = np.median(height[keep])
        keep = height < base + reject
    origin = origin + base * axes[2]
    return origin, axes


def stiffness_map(points: np.ndarray, lam_hat: np.ndarray, outward: np.ndarray,
                  k_base: float) -> StiffnessMap:
    """The k̂ map of a slide at a (near) constant force over a flat face: the tool points
    ``points`` (N, 3) of the readings, the force estimates ``lam_hat`` (N,), the mean
    estimated outward normal ``outward`` (3,) and the base stiffness ``k_base`` [N/m] (the
    stage's at its touch). The penetration is ``λ̂/k̂_base − h`` with ``h`` the height above
    the plane fitted to the base's points (the module docstring)."""
    if not k_base > 0:
        raise ValueError(f"k_base = {k_base}: the stiffness stage found no positive base "
                         "stiffness at the touch")
    origin, axes = fit_plane(points, outward)
    rel = points - origin
    height = rel @ axes[2]
    base_force = np.median(lam_hat)
    delta = base_force / k_base - height
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(delta > 0, lam_hat / delta, np.nan)
    ok = np.isfinite(k)
    return StiffnessMap(rel[ok] @ axes[0], rel[ok] @ axes[1], k[ok], origin, axes)


def fit_bump(u: np.ndarray, v: np.ndarray, k: np.ndarray) -> BumpFit:
    """The Gaussian bump ``k_b + A exp(−((u − u₀)² + (v − v₀)²)/(2 s²))`` through the map's
    samples (least squares; started at the samples' median and largest value, from a few
    widths, the best kept)."""
    from scipy.optimize import least_squares

    if len(k) < 6:
        raise ValueError(f"{len(k)} map samples: a bump has 5 parameters")
    i = int(np.argmax(k))
    k_b0 = float(np.median(k))
    span = float(max(np.ptp(u), np.ptp(v)))

    def residual(p):
        kb, amp, u0, v0, log_s = p
        s2 = np.exp(2 * log_s)
        return kb + amp * np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * s2)) - k

    best = None
    for s0 in (span / 40, span / 20, span / 10):
        p0 = [k_b0, max(k[i] - k_b0, 1e-9), u[i], v[i], np.log(s0)]
        sol = least_squares(residual, p0, x_scale=[k_b0, k_b0, s0, s0, 1.0])
        if best is None or sol.cost < best.cost:
            best = sol
    kb, amp, u0, v0, log_s = best.x
    return BumpFit(float(kb), float(amp), float(u0), float(v0), float(np.exp(log_s)))


def map_points(m: StiffnessMap) -> np.ndarray:
    """The map's samples as points (N, 3) on its fitted plane."""
    return m.origin + np.outer(m.u, m.axes[0]) + np.outer(m.v, m.axes[1])


def peak_point(m: StiffnessMap, fit: BumpFit) -> np.ndarray:
    """The bump's centre as a point (3,) on the fitted plane."""
    return m.origin + fit.u0 * m.axes[0] + fit.v0 * m.axes[1]


def in_plane_distance(spec: InclusionSpec, a: np.ndarray, b: np.ndarray) -> float:
    """The distance of two points in the face's plane (along its axes u, v)."""
    d = np.asarray(a) - np.asarray(b)
    return float(np.hypot(d @ np.asarray(spec.face_u), d @ np.asarray(spec.face_v)))


# ----------------------------------------------------------------------------------------
# From a run
# ----------------------------------------------------------------------------------------


def slide_samples(built, log) -> tuple[np.ndarray, int]:
    """The map's samples of a run (indices into the log) and the sample where the
    stiffness stage's learning window after the first touch ends: the contact samples
    after it with λ̂ within 20 % of λ_d (a slide at the desired force)."""
    from palpate.control import phases

    contact = log.phase.astype(np.int64) == phases.CONTACT
    if not np.any(contact):
        return np.zeros(0, np.int64), -1
    first = int(np.argmax(contact))
    end = min(first + int(built.core.stiffness.learn_samples) - 1, len(log.t) - 1)
    ok = contact & (np.abs(log.lam_hat - log.lam_d) < 0.2 * np.abs(log.lam_d))
    idx = np.flatnonzero(ok)
    return idx[idx > end], end


def run_map(built, log) -> tuple[StiffnessMap, BumpFit] | None:
    """The k̂ map of a run and its bump (None without the stiffness stage, a touch or
    enough samples). Reads the readings (through the controller's model), λ̂, Ĵ_φx and the
    stage's k̂ only."""
    from palpate.robots import chain

    if not np.any(np.isfinite(log.k_hat)):
        return None
    idx, end = slide_samples(built, log)
    if end < 0 or idx.size < 6 or not np.isfinite(log.k_hat[end]):
        return None
    idx = idx[:: max(1, idx.size // 20000)]  # the fit needs no more
    model = built.core.robot
    points = np.array([chain.tip_position(model, log.y[i]) for i in idx])
    outward = np.mean(log.J_hat[idx, :3], axis=0)
    try:
        m = stiffness_map(points, log.lam_hat[idx], outward, float(log.k_hat[end]))
        return m, fit_bump(m.u, m.v, m.k)
    except ValueError:
        return None


def inclusion_metrics(built, log) -> dict[str, float | None]:
    """``inclusion_location_error_m`` (the distance in the face's plane from the k̂ map's
    peak to the true centre) and ``inclusion_stiffness_ratio_error_rel`` (|estimated
    peak-to-base ratio − true| / true); None without a map."""
    sc = built.scenario
    spec = sc.inclusion
    found = run_map(built, log)
    if found is None:
        return {"inclusion_location_error_m": None, "inclusion_stiffness_ratio_error_rel": None}
    m, fit = found
    true_ratio = (spec.base + spec.peak) / spec.base
    return {
        "inclusion_location_error_m": in_plane_distance(spec, peak_point(m, fit),
                                                        center_point(spec, sc.seed)),
        "inclusion_stiffness_ratio_error_rel": abs(fit.ratio - true_ratio) / true_ratio,
        "inclusion_stiffness_ratio": fit.ratio,
    }


def check_inclusion(sc) -> None:
    """The inclusion needs the stiffness stage to map it (``controller.stiffness_adaptation``)."""
    if sc.inclusion is not None and not sc.controller.adapts_stiffness:
        raise InputError("inclusion: its map needs controller.stiffness_adaptation = true; "
                         "allowed with it off: no [inclusion] table")
