"""The scenario's ``[explore]`` table: what ``palpate explore`` knows and may do.

The explorer knows a box of free space (``box_min`` .. ``box_max``, world frame [m]) and
the region it must map (``target_*``); nothing else about the surface. Every field has a
default except the two boxes; pydantic checks the ranges, :class:`ExploreSpec`'s validator
the boxes' corners (``min < max`` on every axis).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from palpate.specs import Strict

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
Positive = Annotated[float, Field(gt=0)]


class ExploreSpec(Strict):
    """``[explore]``: the explorer's knowledge, its stopping rule and its probes.

    Knowledge: ``box_min``/``box_max``, a box of free space the tool may move in (it
    starts at the box's centre); ``target_min``/``target_max``, the box of the region to
    map, and in it the part of the surface whose outward normal ``n`` has
    ``n·target_up ≥ target_min_cos`` (an upper half: ``up = z``, ``min_cos = 0``).

    Stopping: the predicted target's share within the coverage radius (3 mm) of the
    touched path at least ``coverage_goal`` and the fit's mean 2σ band over that share
    below ``tolerance_m`` [m], or ``time_budget_s`` [s] of simulated time spent, or
    ``max_probes`` probes.

    A probe: from a start ``standoff_m`` [m] (at least) outside the predicted surface, an
    approach at ``approach_speed_mps`` [m/s] along the predicted inward normal (at most
    ``max_approach_m`` [m]), a push of ``force_N`` [N], a slide of ``slide_lines`` lines of
    ``slide_length_m`` [m], ``line_spacing_m`` [m] apart, at ``slide_speed_mps`` [m/s], a
    lift-off; then a transit at ``transit_speed_mps`` [m/s] through the box (not
    simulated, counted; docs/mapping.md). ``first_direction`` is the first approach's
    direction from the box's centre. ``clearance_m`` [m]: how far outside the fit's 2σ
    band a transit path must stay. ``map_spacing_m`` [m]: arc length between the samples
    the explorer's own fit keeps. ``candidate_spacing_m`` [m]: the grid of the target's
    candidate points. ``curvature_prior_per_m`` [1/m]: how sharply the explorer assumes
    the surface may bend between its samples; it widens its band by ``κ d²/2`` at the
    distance ``d`` from the nearest sample (the fit's own curvature term follows the
    path's, which along a pipe is 0).

    Long rasters: with ``raster_reach_m > 0``, a probe after the first one slides a
    boustrophedon over the whole predicted surface it can reach with its solved row: the
    candidate points within ``raster_reach_m`` [m] of a sample, whose predicted normal has
    at least ``raster_min_cos`` (``raster_side_min_cos`` on a side) along the solved axis
    and that no touch has covered yet,
    one line every ``line_spacing_m`` (along the level lines on a side), at most
    ``raster_speed_mps`` [m/s] (less where the predicted normal turns; 0 reach: the short
    rasters above). Only on the top (the solved axis along ``target_up``) unless
    ``raster_sides`` (on a convex object's side they ended in safe stops; on a pipe's
    concave wall they did not). ``side_orientation``: the tool's orientation on a probe
    whose solved axis is not ``target_up`` (``"hold"``: the start's, pointing down, a
    stylus touching a side with its tip; ``"normal"``: turned to the estimated normal).

    The true object: ``center_jitter_m`` [m] and ``yaw_jitter_deg`` [deg] move and turn
    an ellipsoid surface by amounts drawn from the seed (uniform in ±), which the explorer
    is not told.
    """

    box_min: Vec3
    box_max: Vec3
    target_min: Vec3
    target_max: Vec3
    target_up: Vec3 = (0.0, 0.0, 1.0)
    target_min_cos: Annotated[float, Field(ge=-1.0, le=1.0)] = 0.0
    tolerance_m: Annotated[float, Field(gt=0, le=0.1)] = 0.001
    coverage_goal: Annotated[float, Field(gt=0, le=1.0)] = 0.95
    time_budget_s: Annotated[float, Field(gt=0, le=3600.0)] = 120.0
    max_probes: Annotated[int, Field(ge=1, le=1000)] = 200
    first_direction: Vec3 = (0.0, 0.0, -1.0)
    force_N: Annotated[float, Field(gt=0, le=100.0)] = 10.0
    approach_speed_mps: Annotated[float, Field(gt=0, le=0.1)] = 0.01
    max_approach_m: Annotated[float, Field(gt=0, le=1.0)] = 0.15
    standoff_m: Annotated[float, Field(gt=0, le=0.1)] = 0.008
    slide_length_m: Annotated[float, Field(ge=0, le=0.5)] = 0.06
    slide_lines: Annotated[int, Field(ge=1, le=20)] = 3
    line_spacing_m: Annotated[float, Field(gt=0, le=0.05)] = 0.005
    slide_speed_mps: Annotated[float, Field(gt=0, le=0.3)] = 0.04
    transit_speed_mps: Annotated[float, Field(gt=0, le=1.0)] = 0.1
    clearance_m: Annotated[float, Field(ge=0, le=0.1)] = 0.005
    map_spacing_m: Annotated[float, Field(ge=0.001, le=0.05)] = 0.006
    candidate_spacing_m: Annotated[float, Field(ge=0.001, le=0.05)] = 0.005
    curvature_prior_per_m: Annotated[float, Field(ge=0, le=1000.0)] = 25.0
    raster_min_cos: Annotated[float, Field(ge=0, le=1.0)] = 0.7
    raster_reach_m: Annotated[float, Field(ge=0, le=0.2)] = 0.03
    raster_speed_mps: Annotated[float, Field(gt=0, le=0.3)] = 0.15
    raster_sides: bool = False
    raster_side_min_cos: Annotated[float, Field(ge=0, le=1.0)] = 0.7
    raster_side_along: bool = False
    raster_lag_deg: Annotated[float, Field(gt=0, le=45.0)] = 10.0
    raster_side_lag_deg: Annotated[float, Field(gt=0, le=45.0)] = 10.0
    side_orientation: Literal["normal", "hold"] = "hold"
    center_jitter_m: Annotated[float, Field(ge=0, le=0.1)] = 0.0
    yaw_jitter_deg: Annotated[float, Field(ge=0, le=180.0)] = 0.0

    @model_validator(mode="after")
    def _corners(self):
        for lo, hi in (("box_min", "box_max"), ("target_min", "target_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            for axis, u, v in zip("xyz", a, b, strict=True):
                if not u < v:
                    raise ValueError(f"{hi} = {list(b)} must exceed {lo} = {list(a)} on every "
                                     f"axis ({axis}: {v} <= {u}); allowed: {lo} < {hi}")
        if not sum(u * u for u in self.target_up) > 0:
            raise ValueError("target_up: must be a non-zero vector")
        if not sum(u * u for u in self.first_direction) > 0:
            raise ValueError("first_direction: must be a non-zero vector")
        return self
