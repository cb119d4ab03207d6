"""``palpate explore``: probe, map, choose the next probe where the map is least certain.

A probe is one closed-loop run of the scenario's controller (the compiled loop of
:func:`palpate.loop.simulate`, compiled once per scenario: every probe's parameters have
the same types, only their values differ): it starts at rest at a point of free space,
warms its observer up, approaches along a chosen direction until the force estimate
detects the touch (the robust start-up, :mod:`palpate.control.phases`), pushes
``explore.force_N`` and slides a short raster; the run ends there, in contact. The
explorer reads what the controller read (the joint readings and its estimates in the
log), never the true surface: the map of each probe
(:func:`palpate.mapping.samples.build_map`) is added to the explorer's map, the implicit
surface is fitted again (:func:`palpate.mapping.gpis.fit`), and the next probe goes where
its band is widest (:mod:`palpate.explore.planning`).

Between probes the tool lifts off along its normal estimate by ``contact.retreat_distance``
and moves through free space (to the free box, through it, and out to the next start).
That transit, the lift-off included, is not simulated (a planned release at the end of a
probe let the normal estimate (24), whose gain ``γ/λ̂`` grows as the force falls, turn by
30° within 0.1 s on the object's side, and the solved row jump after it): its length at
``transit_speed_mps``, with
a 0.3 s speed ramp at each end, is added to the simulated time, and each of its points
outside the box must lie at least ``clearance_m`` outside the fit's 2σ band; where it
does not, the probe's approach starts at the last point that does (a guarded move
through the unknown). The plant starts each probe at rest at the start's joint
positions. Simulated time counts each probe up to the end of its slide (or of an
approach line that touched nothing) plus the transits.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field, replace

import numpy as np

from palpate.errors import InputError
from palpate.explore import planning
from palpate.explore.planning import LEVEL_COS, Region

ACCEL_S = 0.3  # the speed ramps of a transit and of the probes' lines [s]
FRONTIER_M = 0.05  # the target region as the explorer predicts it: this close to a sample
REACH_M = 0.02  # a probe goes to a candidate this close to a sample (its normal predicted)
EXCLUSION_M = 0.02  # around a probe that touched nothing, or could not be planned
MAX_START_STANDOFF_M = 0.04
OVERSHOOT_M = 0.015  # an approach runs this far past the predicted surface (and its band)
MAX_TURN_DEG = 20.0  # a slide ends where the predicted normal has turned this far
MAX_LAG_DEG = 10.0  # the normal estimate's lag behind the predicted curvature on a slide
MIN_SLIDE_SPEED = 0.01  # [m/s]
FEW_SAMPLES = 10  # fewer map samples than this near a probe, and a line that leaves
CONVEX_M = 0.001  # the predicted surface by this much: the line's bound is the prior's
SHORT_GAMMA = 2.0  # the γ the short rasters' speeds were measured safe with
MIN_PROBE_S = 1.0  # a probe starts only with this much of the time budget left [s]
GUARDED_COS = np.cos(np.radians(45.0))  # a guarded approach this close to −n at most
MAX_REPLANS = 10  # candidates tried for one probe before an oblique one is taken
MAX_FINAL_SAMPLES = 1500  # the final map's (6000 observations: a 0.3 GB factor)


@dataclass
class Probe:
    """One probe: where it went, what it found, what it cost."""

    index: int
    start: np.ndarray
    direction: np.ndarray
    aim: np.ndarray
    touched: bool
    status: str
    probe_s: float  # simulated time of the probe itself [s]
    transit_s: float  # of the transit before it [s]
    end: np.ndarray  # tool point at the probe's end, from the readings [m]
    guarded: bool = False  # the approach started short of the planned start
    slide_m: float = 0.0  # planned slide length [m]
    slide_speed: float = 0.0  # its speed [m/s]
    lift: float = 0.0  # the path from its end to ``end``, before the next transit [m]
    log: object = field(default=None, repr=False)
    built: object = field(default=None, repr=False)

    def summary(self) -> dict:
        return {"index": self.index, "start_m": self.start.tolist(),
                "direction": self.direction.tolist(), "aim_m": self.aim.tolist(),
                "touched": self.touched, "status": self.status, "probe_s": self.probe_s,
                "transit_s": self.transit_s, "guarded_approach": self.guarded,
                "slide_m": self.slide_m, "slide_speed_mps": self.slide_speed}


@dataclass
class Exploration:
    """The outcome of :func:`explore`."""

    scenario: object  # the true scenario (jitter applied)
    probes: list
    reason: str
    simulated_s: float
    wall_s: float
    mean_band_m: float | None
    history: list  # (simulated time, mean band, candidates, predicted coverage) per fit


def explorable(sc):
    """The ``[explore]`` table, or an InputError naming what is missing."""
    if sc.explore is None:
        raise InputError(f"palpate explore: scenario {sc.name!r} has no [explore] table; "
                         "allowed: a scenario with one (unknown-object, pipe-inspection)")
    if sc.controller.startup != "robust":
        raise InputError("palpate explore: controller.startup must be 'robust' (the probes "
                         "start in free space); allowed: 'robust'")
    return sc.explore


def true_scenario(sc):
    """The scenario with the object moved and turned by ``explore.center_jitter_m`` and
    ``explore.yaw_jitter_deg``, drawn from the seed (its fourth stream; the run's own are
    untouched). Only an ellipsoid can be turned and moved this way."""
    spec = sc.explore
    if spec.center_jitter_m == 0.0 and spec.yaw_jitter_deg == 0.0:
        return sc
    if sc.surface.type != "ellipsoid":
        raise InputError(f"explore.center_jitter_m / yaw_jitter_deg: surface type "
                         f"{sc.surface.type!r}; allowed: only with an ellipsoid (or 0)")
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(3,)))
    dc = rng.uniform(-spec.center_jitter_m, spec.center_jitter_m, 3)
    dyaw = rng.uniform(-spec.yaw_jitter_deg, spec.yaw_jitter_deg)
    s = sc.surface
    surface = s.model_copy(update={
        "center": tuple(float(c) for c in np.asarray(s.center) + dc),
        "rpy_deg": (s.rpy_deg[0], s.rpy_deg[1], float(s.rpy_deg[2] + dyaw))})
    return sc.model_copy(update={"surface": surface})


def _segments(start, waypoints, speed, t0, rows):
    """Quintic segments per row through ``start + waypoints``, each leg at ``speed`` (one
    value, or one per leg)."""
    out = {r: [] for r in rows}
    t = t0
    speeds = np.broadcast_to(np.asarray(speed, float), (max(len(waypoints) - 1, 0),))
    for (a, b), v in zip(itertools.pairwise(waypoints), speeds, strict=True):
        dur = max(np.linalg.norm(b - a) / v, 0.2)
        for r in rows:
            out[r].append((t, t + dur, float(start[r] + a[r]), float(start[r] + b[r])))
        t += dur
    return out, t


def probe_scenario(sc, start: np.ndarray, normal: np.ndarray, direction: np.ndarray,
                   approach: float, waypoints: np.ndarray, speed: float | None = None):
    """The scenario of one probe (see the module docstring): start at ``start`` in free
    space, the normal guess ``normal`` (tool along ``−normal``), an approach of at most
    ``approach`` [m] along ``direction``, then the raster ``waypoints`` (relative to the
    touch) at ``explore.force_N`` and ``speed`` (default ``explore.slide_speed_mps``), a
    held to the end of the run."""
    from palpate.control.phases import ContactSpec  # noqa: F401 (the type of sc.contact)
    from palpate.scenarios.schema import RowSpec, TaskSpec

    spec = sc.explore
    k = sc.contact
    names = ("x", "y", "z")
    solved = int(np.argmax(np.abs(normal)))
    slide = [r for r in range(3) if r != solved]
    ramp = k.ramp_time_s
    speed = spec.slide_speed_mps if speed is None else speed
    segs, t_end = _segments(start, waypoints, speed, ramp, slide)
    rows = {names[solved]: RowSpec(type="solved")}
    for r in slide:
        rows[names[r]] = RowSpec(type="quintic", segments=tuple(segs[r]))
    F = spec.force_N
    force = ((0.0, t_end + 0.1, F, F),)
    speed = spec.approach_speed_mps
    approach_s = approach / speed + k.accel_time_s
    T = sc.controller.T
    duration = k.warmup_s + approach_s + t_end + 0.1
    duration = round(duration / T) * T
    task = TaskSpec(duration=duration, start=tuple(float(v) for v in start),
                    start_hint=sc.task.start_hint, rows=rows, force=force,
                    initial_normal=tuple(float(v) for v in normal))
    contact = k.model_copy(update={
        "approach_direction": tuple(float(v) for v in direction),
        "approach_speed": speed, "approach_max_distance": approach,
        "normal_guess": "force", "search_angles_deg": ()})
    update = {"task": task, "contact": contact, "settle_time_s": 0.0, "faults": ()}
    if abs(np.asarray(spec.target_up) @ np.eye(3)[solved]) < LEVEL_COS * np.linalg.norm(
            spec.target_up):  # a side: the tool as side_orientation says (docs/mapping.md)
        update["spatial"] = sc.spatial.model_copy(
            update={"orientation": spec.side_orientation})
    return sc.model_copy(update=update)


def _counted_end(log, built, touched: bool, slide_end: float) -> int:
    """The last sample a probe counts: the end of its slide (the task clock's last planned
    time), or, without a touch, the end of its approach line."""
    from palpate.control import phases

    K = len(log.t)
    if touched:  # the task clock runs in CONTACT and FREE (palpate.control.phases)
        clock = np.cumsum((log.phase == phases.CONTACT) | (log.phase == phases.FREE))
        done = np.flatnonzero(clock >= round(slide_end / built.scenario.controller.T))
        return int(done[0]) if done.size else K - 1
    k = built.scenario.contact
    P = built.core.phases
    line = k.approach_max_distance / P.speed + P.accel_time + k.warmup_s
    return min(K - 1, int(np.ceil(line / built.scenario.controller.T)))


def run_probe(sc, robot, index, start, normal, direction, approach, waypoints, aim,
              transit_s, guarded, speed=None, plant="rigid", remaining=np.inf) -> Probe:
    """Build and run one probe, cut after ``remaining`` [s] (the time budget's end); an
    InputError of its build (a start out of reach) is passed on."""
    from palpate import loop
    from palpate.control import phases
    from palpate.loop import truncate
    from palpate.scenarios.build import build
    from palpate.status import Status

    psc = probe_scenario(sc, start, normal, direction, approach, waypoints, speed)
    built = build(psc, robot=robot, free_start=True)
    status, log = loop.simulate(built, plant)
    touched = bool(np.any(log.phase == phases.CONTACT))
    end = _counted_end(log, built, touched, psc.task.force[-1][1])
    end = min(end, int(np.floor(remaining / psc.controller.T)))
    if end < len(log.t) - 1:  # the run's status is that of its end, after the part counted
        status = Status.OK
    log = truncate(log, end + 1)
    touched = bool(np.any(log.phase == phases.CONTACT))  # before the budget's end
    tip = robot.tip_position(log.y[-1])
    if touched:  # the lift-off along the normal estimate, the transit's first leg
        J = log.J_hat[-1] / np.linalg.norm(log.J_hat[-1])
        lift = psc.contact.retreat_distance
        tip = tip + lift * J
    else:  # back along the line it found free, the transit's first leg
        lift = float(np.linalg.norm(tip - start))
        tip = np.asarray(start, float)
    return Probe(index, np.asarray(start, float), np.asarray(direction, float),
                 np.asarray(aim, float), touched, status.name.lower(), float(log.t[-1]),
                 transit_s, tip, guarded, planning.path_length(waypoints),
                 float(np.max(sc.explore.slide_speed_mps if speed is None else speed)), lift,
                 log, built)


def transit_seconds(length: float, speed: float) -> float:
    """A rest-to-rest move of ``length`` at ``speed`` with a speed ramp at each end."""
    return 0.0 if length <= 0.0 else length / speed + 2.0 * ACCEL_S


def merge_maps(maps):
    """One :class:`~palpate.mapping.samples.ContactMap` of the probes' maps, their times
    offset so that the normal errors of different probes are not correlated."""
    from palpate.mapping.samples import ContactMap

    maps = [m for m in maps if m is not None and len(m)]
    if not maps:
        return None
    gap = 1e3 * maps[0].tau_s
    t, offset = [], 0.0
    for m in maps:
        t.append(m.t - m.t[0] + offset)
        offset = t[-1][-1] + gap
    cat = lambda name: np.concatenate([getattr(m, name) for m in maps])  # noqa: E731
    return ContactMap(t=np.concatenate(t), points=cat("points"), normals=cat("normals"),
                      force=cat("force"), phase=cat("phase"), speed=cat("speed"),
                      point_cov=cat("point_cov"), normal_cov=cat("normal_cov"),
                      force_std=cat("force_std"), tau_s=maps[0].tau_s, path=cat("path"))


def probe_map(probe, spacing: float):
    """The map of one probe's log at arc-length ``spacing`` (None without contact)."""
    from palpate.mapping.samples import MapOptions, build_map, signals_from_log

    if not probe.touched:
        return None
    try:
        return build_map(probe.built, signals_from_log(probe.log), MapOptions(spacing_m=spacing))
    except InputError:  # fewer than 3 samples in contact
        return None


@dataclass
class Belief:
    """The explorer's fit and what it predicts over the target region."""

    fit: object
    points: np.ndarray  # predicted target surface, near the samples
    normals: np.ndarray
    band: np.ndarray  # 2σ/‖∇μ‖ at them [m]
    covered: np.ndarray | None = None  # within the coverage radius of the touched path

    @property
    def predicted_coverage(self) -> float:
        """The share of the predicted target within the coverage radius of the touched
        path: ``map_coverage`` as the explorer can know it (on its prediction)."""
        return float(np.mean(self.covered)) if self.covered is not None and len(
            self.covered) else 0.0

    def done(self, goal: float, tolerance: float) -> bool:
        """The stopping rule: the predicted coverage at least ``goal`` and the mean band
        over the covered part below ``tolerance`` [m] (docs/mapping.md)."""
        if self.predicted_coverage < goal:
            return False
        return float(np.mean(self.band[self.covered])) < tolerance

    def normal_at(self, x: np.ndarray) -> np.ndarray:
        """The fit's unit normal ``∇μ/‖∇μ‖`` at ``x`` (K, 3)."""
        g = self.fit.gradient(x)
        return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)

    def clearance(self, x: np.ndarray) -> np.ndarray:
        """``(μ − 2σ)/‖∇μ‖``: how far ``x`` lies outside the 2σ band [m]."""
        g = np.linalg.norm(self.fit.gradient(x), axis=1)
        return (self.fit.mean(x) - 2.0 * self.fit.std(x)) / np.maximum(g, 1e-9)

    @property
    def mean_band(self) -> float:
        return float(np.mean(self.band)) if len(self.band) else float("inf")


def believe(cmap, region: Region, spacing: float, curvature: float = 0.0) -> Belief:
    """Fit the map and predict the target region near its samples (see
    :mod:`palpate.explore.planning`), the band widened by ``curvature d²/2`` at the
    distance ``d`` from the nearest sample (``explore.curvature_prior_per_m``)."""
    from palpate.mapping import gpis

    fit = gpis.fit(cmap)
    points, normals = planning.surface_candidates(fit.mean, fit.gradient, region, spacing)
    keep = planning.near(points, cmap.points, FRONTIER_M)
    points, normals = points[keep], normals[keep]
    g = np.linalg.norm(fit.gradient(points), axis=1) if len(points) else np.zeros(0)
    band = 2.0 * fit.std(points) / np.maximum(g, 1e-9) if len(points) else np.zeros(0)
    if len(points):
        band = band + 0.5 * curvature * planning.nearest_distance(points, cmap.points)**2
    covered = planning.near(points, cmap.path, planning.COVERAGE_RADIUS_M)
    return Belief(fit, points, normals, band, covered)


def plan_probe(belief: Belief, cmap, region: Region, spec, here: np.ndarray,
               excluded: list, gamma: float, lift: float = 0.0):
    """The next probe's ``(aim, normal, start, direction, approach, waypoints, transit
    length, guarded, slide speed, candidate)``, or None when no candidate is left (the
    candidate is the point chosen, the aim its long raster's start; ``gamma``: the
    normal estimator's gain, which bounds the slide's speed; ``lift``: the lift-off's
    length before ``here``, counted with the transit)."""
    tried, first = list(excluded), None
    for _ in range(MAX_REPLANS):
        i = _candidate(belief, cmap, tried)
        if i is None:
            break
        # the oblique test first at the candidate itself (a long raster is seconds of
        # fitted-surface evaluations: ten of them stalled the pipe's planning for minutes)
        if not _approach(belief, region, spec, here, belief.points[i], belief.normals[i],
                         float(belief.band[i]))[-1]:
            plan, oblique = _plan_at(belief, cmap, region, spec, here, i, gamma, lift)
            if not oblique:
                return plan
        first = i if first is None else first
        tried.append(belief.points[i])  # an oblique guarded approach: the next one first
    if first is None:
        return None
    # every candidate left oblique: the first of them, a touch and a push without a slide
    # (its raster's solved row may not be the touched normal's: sliding, seed 4 ended in a
    # velocity safe stop); the touch joins the map, and the next transit knows more
    plan = list(_plan_at(belief, cmap, region, spec, here, first, gamma, lift)[0])
    plan[5], plan[8] = np.zeros((2, 3)), spec.slide_speed_mps
    return tuple(plan)


def _candidate(belief: Belief, cmap, excluded: list) -> int | None:
    """The widest band near the map, away from ``excluded`` (with the open band around
    each candidate instead, four of six runs ended in velocity safe stops: it aims deeper
    into what the map has not seen)."""
    ex = np.array(excluded).reshape(-1, 3)
    return planning.choose_probe(belief.points, belief.band, cmap.points, REACH_M, ex,
                                 EXCLUSION_M)


def _approach(belief: Belief, region: Region, spec, here, p, n, band):
    """``(start, direction, distance, walked, guarded, oblique)`` of the approach to ``p``
    (normal ``n``) from ``here``: through the free box to ``standoff_m`` plus the band
    outside ``p``, or from the transit's last known-free point (guarded); ``oblique`` when
    that guarded line runs more than 45° off ``−n`` (from a start on the far side of the
    object such a line touched the top while the probe's rows were planned for a side: its
    solved row held 0.08 of the touched normal, a velocity safe stop)."""
    standoff = min(spec.standoff_m + band, MAX_START_STANDOFF_M)
    goal = p + standoff * n
    path = planning.transit_path(here, goal, region)
    samples = planning.sample_path(path, 0.005)
    free = planning.known_free(samples, belief.clearance, region, spec.clearance_m)
    free[0] = True  # the tool is there
    last = planning.last_free_index(free)
    guarded = last < len(samples) - 1
    start = samples[max(last, 0)] if guarded else goal
    direction = p - start if guarded else -n
    dist = float(np.linalg.norm(p - start)) if guarded else standoff
    direction = direction / np.linalg.norm(direction)
    walked = samples[:max(last, 0) + 1] if guarded else samples
    return start, direction, dist, walked, guarded, bool(guarded and direction @ -n
                                                        < GUARDED_COS)


def _plan_at(belief: Belief, cmap, region: Region, spec, here: np.ndarray, i: int,
             gamma: float, lift: float):
    """``(plan, oblique)``: :func:`plan_probe` at candidate ``i`` (its long raster's aim,
    or a short raster), ``oblique`` as in :func:`_approach`."""
    p, n, band = belief.points[i], belief.normals[i], float(belief.band[i])
    long = long_raster(belief, cmap, region, spec, p, n, gamma) \
        if spec.raster_reach_m > 0 else None
    if long is not None:
        p, n, band, waypoints, speed = long
    start, direction, dist, walked, guarded, oblique = _approach(belief, region, spec, here,
                                                                 p, n, band)
    approach = min(dist + band + OVERSHOOT_M, spec.max_approach_m)
    if long is None:
        waypoints, speed = short_raster(belief, cmap, region, spec, p, n, gamma)
    return (p, n, start, direction, approach, waypoints,
            planning.path_length(walked) + lift, guarded, speed, belief.points[i]), oblique


def short_raster(belief: Belief, cmap, region: Region, spec, p: np.ndarray, n: np.ndarray,
                 gamma: float):
    """The short raster of a probe at ``p`` (normal ``n``): ``(waypoints, speed)``, its
    lines bounded by the curvature seen and predicted (docs/mapping.md)."""
    # beyond the samples the fit is smoother than the object: the turn the map has seen
    # bounds the raster's lines too (the normal must keep its solved row)
    seen = planning.observed_curvature(cmap.points, cmap.normals, cmap.t, at=p)
    length = spec.slide_length_m if seen <= 0 else min(spec.slide_length_m,
                                                        np.radians(MAX_TURN_DEG) / seen)
    width = (spec.slide_lines - 1) * spec.line_spacing_m
    t1, t2 = planning.slide_frame(p, n, belief.points, belief.band, length, width,
                                  level=region.up)
    end = (p + length * t1)[None]
    few = np.count_nonzero(planning.near(cmap.points, p[None], REACH_M)) < FEW_SAMPLES
    if few and spec.curvature_prior_per_m > 0 \
            and belief.fit.mean(end)[0] > CONVEX_M * np.linalg.norm(belief.fit.gradient(end)):
        # where the map has hardly been and the line leaves the predicted surface (a convex
        # side), the prior's curvature bounds it: a straight line along the level of the
        # object's side left it, and the solved row went over its equator (a safe stop)
        length = min(length, np.radians(MAX_TURN_DEG) / spec.curvature_prior_per_m)
    waypoints = planning.raster(t1, t2, length, spec.slide_lines, spec.line_spacing_m)
    waypoints = planning.truncate_raster(waypoints, p, n, belief.normal_at, MAX_TURN_DEG)
    kappa = max(planning.max_curvature(waypoints, p, belief.normal_at), seen)
    # at the speed measured safe on the object's sides (seeds 0-4, γ = 2), whatever γ
    return waypoints, slide_speed(spec.slide_speed_mps, min(gamma, SHORT_GAMMA), kappa)


def axis_candidates(belief: Belief, region: Region, axis: np.ndarray, spacing: float):
    """The predicted target surface seen along the unit ``axis`` (a world axis, signed):
    ``(points, normals)`` of the first crossings on lines parallel to it (on a grid
    across it), their normals facing the target's up (the target's own candidates when
    ``axis`` is its up)."""
    if np.allclose(axis, region.up):
        return belief.points, belief.normals
    seen = replace(region, up=axis, min_cos=0.0)
    P, N = planning.surface_candidates(belief.fit.mean, belief.fit.gradient, seen, spacing)
    keep = N @ region.up >= region.min_cos
    return P[keep], N[keep]


def long_raster(belief: Belief, cmap, region: Region, spec, p: np.ndarray, n: np.ndarray,
                gamma: float):
    """A boustrophedon over all the predicted surface the probe's solved row can hold:
    ``(aim, normal, band, waypoints, speeds per leg)``, or None (fewer than 2 lines).

    The solved axis is the world axis nearest to ``n``; the grid is
    :func:`axis_candidates` along it; the lines run through the points within
    ``raster_reach_m`` of a sample whose normal has at least ``raster_min_cos`` along the
    solved axis and that lie farther than the coverage radius from the touched path (on
    a side, along its level lines, stepping in height), ``line_spacing_m`` apart; the
    aim is the first line's end nearest to ``p``. Each line's speed follows the turn of
    the predicted normal along it (:func:`slide_speed`)."""
    k = int(np.argmax(np.abs(n)))
    axis = np.sign(n[k]) * np.eye(3)[k]
    if abs(region.up @ axis) < LEVEL_COS and not spec.raster_sides:
        return None  # a side: the short raster (long ones on the object's side: safe stops)
    P, N = axis_candidates(belief, region, axis, spec.candidate_spacing_m)
    if len(P) == 0:
        return None
    top = abs(region.up @ axis) >= LEVEL_COS
    min_cos = spec.raster_min_cos if top else spec.raster_side_min_cos
    valid = (N @ axis >= min_cos) \
        & planning.near(P, cmap.points, spec.raster_reach_m) \
        & ~planning.near(P, cmap.path, planning.COVERAGE_RADIUS_M)
    others = [np.eye(3)[j] for j in range(3) if j != k]
    if not top:  # a side: along its level lines
        others = [o for o in others if abs(o @ region.up) < 0.5]
        frames = [(others[0], region.up)]
    else:
        frames = [(others[0], others[1]), (others[1], others[0])]
    best = None
    for t1, t2 in frames:
        rows = planning.grid_rows(P, valid, p, t1, t2, spec.line_spacing_m, N, axis,
                                  spec.candidate_spacing_m)
        if len(rows) < 2:
            continue
        line = _line_speeds(P, N, valid, cmap, spec, p, t1, t2, rows, gamma, top)
        # the frame that covers fastest: the lines' length per second (lines across a
        # pipe turn with it at 10 /m and ran at 7 cm/s; along it, at the cap)
        lengths = np.array([b - a for _, a, b in rows])
        rate = lengths.sum() / (np.maximum(lengths / line, 0.2).sum() + 0.2 * (len(rows) - 1))
        if best is None or rate > best[0]:
            best = (rate, t1, t2, rows, line)
    if best is None:
        return None
    _, t1, t2, rows, line = best
    u0 = v0 = 0.0
    if abs(rows[-1][0] - v0) < abs(rows[0][0] - v0):
        rows, line = rows[::-1], line[::-1]  # start at the edge row nearer to p
    v, a, b = rows[0]
    reverse = abs(b - u0) < abs(a - u0)
    corner = p + (b if reverse else a) * t1 + v * t2
    # the aim: the valid grid point nearest to that corner across the axis (the nearest of
    # all of them was a crossing off the object's side in seed 2: a velocity safe stop)
    ok = np.flatnonzero(valid)
    off = P[ok] - corner
    j = ok[int(np.argmin(np.linalg.norm(off - (off @ axis)[:, None] * axis, axis=1)))]
    aim, normal = P[j], solved_along(N[j], k)
    band = float(2.0 * belief.fit.std(aim[None])[0]
                 / max(np.linalg.norm(belief.fit.gradient(aim[None])[0]), 1e-9))
    waypoints = planning.row_raster(rows, t1, t2, reverse)
    speeds = np.empty(2 * len(rows) - 1)
    speeds[0::2] = line
    speeds[1::2] = np.minimum(line[:-1], line[1:])
    return aim, normal, band, waypoints, speeds


def solved_along(normal: np.ndarray, k: int, margin: float = 0.02) -> np.ndarray:
    """The unit ``normal`` tilted toward world axis ``k`` until that axis is its largest
    component by ``margin``: the probe's solved row is the normal guess's largest
    component, and must be the one its raster was planned for (at 45° on the pipe the aim
    of a bottom raster had n_y 0.711 > n_z 0.703, the probe solved y and its planned y
    steps were lost: the tool ran one line 20 times, then left the wall, a safe stop)."""
    others = np.delete(np.abs(normal), k)
    lack = float(np.max(others)) - abs(normal[k]) + margin
    if lack <= 0.0:
        return normal
    out = normal + np.sign(normal[k] if normal[k] != 0 else 1.0) * lack * np.eye(3)[k]
    return out / np.linalg.norm(out)


def _line_speeds(P, N, valid, cmap, spec, p, t1, t2, rows, gamma, top: bool) -> np.ndarray:
    """Each row's speed [m/s]: :func:`slide_speed` of the larger of the predicted normal's
    turn along it and the turn the map has seen near its middle."""
    kappa = planning.row_curvatures(P, N, valid, p, t1, t2, spec.candidate_spacing_m, rows)
    # beyond the samples the fit is smoother than the object: the turn the map has seen
    # along the lines' direction near each line's middle bounds its speed too (8 cm/s on
    # a line the fit said was flat ended in a velocity safe stop; on a side, the turn in
    # every direction: the level line's is not the top's)
    along = t1 if top or spec.raster_side_along else None
    prior = spec.curvature_prior_per_m if spec.curvature_prior_per_m > 0 else None
    # at both ends and the middle: a line's end 3 cm beyond the map, bounded by the turn
    # the map saw elsewhere, ran at 15 cm/s onto a side steeper than predicted (n_z 0.53
    # against 0.71) and left the surface, a safe stop; where the map has not been, the prior
    seen = [max(planning.observed_curvature(cmap.points, cmap.normals, cmap.t,
                                            at=p + u * t1 + v * t2, direction=along,
                                            sparse=prior)
                for u in (a, 0.5 * (a + b), b))
            for v, a, b in rows]
    lag = spec.raster_lag_deg if top else spec.raster_side_lag_deg
    return np.array([slide_speed(spec.raster_speed_mps, gamma, max(c, k), lag)
                     for c, k in zip(kappa, seen, strict=True)])


def slide_speed(top: float, gamma: float, kappa: float, lag_deg: float = MAX_LAG_DEG
                ) -> float:
    """The slide's speed: at most ``top``, and slow enough that the normal estimate (24),
    which turns at ``γ sin(lag)``, lags the predicted curvature ``κ`` [1/m] by at most
    ``lag_deg`` (default :data:`MAX_LAG_DEG`; the surface's normal turns at ``κ v``); not below
    :data:`MIN_SLIDE_SPEED`."""
    limit = gamma * np.sin(np.radians(lag_deg)) / max(kappa, 1e-9)
    return float(np.clip(limit, MIN_SLIDE_SPEED, top))


def explore(sc, plant: str | None = None, progress=None) -> Exploration:
    """Explore the scenario's object (see the module docstring) on ``plant`` (default
    ``plant.type``); ``progress(text)`` is told about every probe."""
    from palpate.mapping.samples import position_rows
    from palpate.scenarios.build import load_robot

    spec = explorable(sc)
    sc = true_scenario(sc)
    robot = load_robot(sc.robot)
    if len(position_rows(robot)) != 3 or robot.m != 3:
        raise InputError(f"palpate explore: robot {robot.name!r} has the task coordinates "
                         f"{list(robot.task_names)}; allowed: a spatial arm with x, y, z")
    region = Region.from_spec(spec)
    plant = plant or sc.plant.type
    wall0 = time.perf_counter()
    centre = 0.5 * (region.box_min + region.box_max)
    d0 = np.asarray(spec.first_direction, float)
    d0 = d0 / np.linalg.norm(d0)
    centre = centre + planning.exit_distance(centre, d0, region) * d0  # the box's face
    first = planning.raster(*planning.tangent_basis(-d0), spec.slide_length_m,
                            spec.slide_lines, spec.line_spacing_m)
    probes, maps, excluded, history = [], [], [], []
    simulated, reason, belief = 0.0, "time budget", None
    aim0 = centre + spec.max_approach_m * d0
    pending = (aim0, -d0, centre, d0, spec.max_approach_m, first, 0.0, False, None, aim0)
    while True:
        (aim, normal, start, direction, approach, waypoints, length, guarded, speed,
         candidate) = pending
        transit = transit_seconds(length, spec.transit_speed_mps)
        if simulated + transit + MIN_PROBE_S >= spec.time_budget_s:
            break
        try:
            probe = run_probe(sc, robot, len(probes), start, normal, direction, approach,
                              waypoints, aim, transit, guarded, speed, plant,
                              spec.time_budget_s - simulated - transit)
        except InputError as err:  # the start is out of the arm's reach: not this one
            excluded.extend(unreached(aim, candidate))
            if progress:
                progress(f"probe {len(probes)}: not planned ({err})")
            probe = None
        if probe is not None:
            probes.append(probe)
            simulated += transit + probe.probe_s
            if not probe.touched:
                excluded.extend(unreached(aim, candidate))
            if progress:
                progress(f"probe {probe.index}: {'touched' if probe.touched else 'no touch'}"
                         f", {probe.status}, t = {simulated:.1f} s")
            if probe.status.startswith("safe_stop") or probe.status not in ("ok",):
                reason = f"probe ended with {probe.status}"
                break
            maps.append(probe_map(probe, spec.map_spacing_m))
            here = probe.end
        else:
            here = probes[-1].end if probes else centre
        if simulated >= spec.time_budget_s:
            break
        if len(probes) >= spec.max_probes:
            reason = "max probes"
            break
        cmap = merge_maps(maps)
        if cmap is None:
            reason = "no touch"
            break
        belief = believe(cmap, region, spec.candidate_spacing_m, spec.curvature_prior_per_m)
        history.append((simulated, belief.mean_band, len(belief.points),
                        belief.predicted_coverage))
        if len(belief.points) and belief.done(spec.coverage_goal, spec.tolerance_m):
            reason = "tolerance"
            break
        lift = probes[-1].lift if probes else 0.0
        pending = plan_probe(belief, cmap, region, spec, here, excluded, sc.controller.gamma,
                             lift)
        if pending is None:
            reason = "no candidate left"
            break
    return Exploration(sc, probes, reason, simulated, time.perf_counter() - wall0,
                       None if belief is None else belief.mean_band, history)


def unreached(aim: np.ndarray, candidate: np.ndarray) -> list:
    """The points a probe that touched nothing (or could not be planned) excludes: its aim
    and the candidate it was planned for (with the aim alone, a long raster's aim more
    than :data:`EXCLUSION_M` from its candidate left the candidate open: seed 4 planned
    the same guarded approach ten times, 42 s of its budget, touching nothing)."""
    return [np.asarray(aim, float), np.asarray(candidate, float)]


def concatenated_log(probes):
    """The probes' logs as one, each probe's time shifted by the simulated time before it
    (the transits leave gaps)."""
    from palpate.loop import Log

    parts, offset = [], 0.0
    for p in probes:
        offset += p.transit_s
        parts.append(p.log._replace(t=p.log.t + offset))
        offset += p.probe_s
    return Log(*(np.concatenate([getattr(q, f) for q in parts]) for f in Log._fields))


def evaluate(result: Exploration, map_spacing: float = 0.003):
    """The final map of every probe (:mod:`palpate.mapping`, samples every ``map_spacing``
    [m], wider when that would keep more than :data:`MAX_FINAL_SAMPLES`) and its metrics
    against the true surface, with ``map_coverage``: a
    :class:`palpate.mapping.pipeline.MapResult`."""
    from palpate.explore.truth import target_points
    from palpate.mapping import pipeline

    touched = [p for p in result.probes if p.touched]
    cmap = merge_maps([probe_map(p, map_spacing) for p in touched])
    if cmap is not None and len(cmap) > MAX_FINAL_SAMPLES:
        # the fit's Cholesky factor grows as the samples squared: thinned along the path
        # to at most MAX_FINAL_SAMPLES (the coverage reads the unthinned path)
        map_spacing *= len(cmap) / MAX_FINAL_SAMPLES
        cmap = merge_maps([probe_map(p, map_spacing) for p in touched])
    if cmap is None:
        raise InputError("palpate explore: no probe touched the surface; nothing to map")
    surface = touched[0].built.surface
    true_path = np.concatenate([pipeline.true_contact_path(p.built, p.log.x, p.log.lam)
                                for p in touched])
    mapped = pipeline.fit_and_evaluate(cmap, surface, true_path)
    region = Region.from_spec(result.scenario.explore)
    target = target_points(surface, region)
    mapped.metrics["map_coverage"] = planning.coverage(target, cmap.path)
    mapped.metrics["map_target_points"] = len(target)
    return replace(mapped)


def explore_metrics(result: Exploration) -> dict:
    """The exploration's own numbers (units in docs/mapping.md)."""
    return {"explore_probes": len(result.probes),
            "explore_touches": sum(p.touched for p in result.probes),
            "explore_guarded_approaches": sum(p.guarded for p in result.probes),
            "explore_simulated_time_s": result.simulated_s,
            "explore_transit_time_s": sum(p.transit_s for p in result.probes),
            "explore_wall_time_s": result.wall_s,
            "explore_end_reason": result.reason,
            "explore_mean_band_m": result.mean_band_m,
            "explore_predicted_coverage": result.history[-1][3] if result.history else None,
            "explore_safe_stops": sum(p.status.startswith("safe_stop")
                                      for p in result.probes)}
