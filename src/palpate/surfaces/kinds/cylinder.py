"""Cylinder kind (and the circle, a cylinder with a base axis): φ = side·(ρ − r).

ρ is the distance to the axis; an exact signed distance. ``SurfaceParams.p`` (length 8):
``cx, cy, cz, ax, ay, az, r, side`` (unit axis; side +1 outside, −1 inside). A
:class:`Circle` builds the equivalent :class:`Cylinder`'s parameters, so both share the
kernel and the MuJoCo geometry: a cylinder of radius ``r − ρ`` along the axis, half-length
twice the robot's reach (free space outside only).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from palpate._jit import inplace
from palpate.errors import InputError
from palpate.surfaces.base import (
    SIDES,
    Length,
    Side,
    SpecModel,
    Surface,
    SurfaceKind,
    SurfaceParams,
    Vec2,
    Vec3,
    fmt,
    pack_params,
    positive,
    radial,
    side,
    unit,
    vector,
)
from palpate.surfaces.mjgeom import frame_with_z, quat, require_outside, require_radius_above

if TYPE_CHECKING:
    import mujoco

CODE = 1
P_LENGTH = 8

CIRCLE_PLANES: dict[str, tuple[int, int, int]] = {"xy": (0, 1, 2), "yz": (1, 2, 0), "xz": (0, 2, 1)}
"""Circle plane → (index of first centre coordinate, of second, of the axis)."""


@inplace
def eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """φ, normal and distance Hessian of the cylinder ``S`` at ``x``, into ``n``/``hess``."""
    p = S.p
    r = p[6]
    sd = p[7]
    v0 = x[0] - p[0]
    v1 = x[1] - p[1]
    v2 = x[2] - p[2]
    s = p[3] * v0 + p[4] * v1 + p[5] * v2
    # radial offset w = (I − a aᵀ)(x − c)
    w0 = v0 - s * p[3]
    w1 = v1 - s * p[4]
    w2 = v2 - s * p[5]
    return radial(w0, w1, w2, r, sd, p[3], p[4], p[5], n, hess)


@dataclass(frozen=True)
class Cylinder(Surface):
    """Infinite circular cylinder: φ = side·(ρ − radius), ρ = distance to the axis.

    Parameters
    ----------
    center : array_like
        A point on the axis, metres.
    axis : array_like
        Axis direction; normalized, must be non-zero.
    radius : float
        Radius > 0, metres.
    side : {"outside", "inside"}, default "outside"
        Where free space is ("inside" e.g. for the bore of a pipe).
    """

    center: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    side: Side = "outside"
    type_name: ClassVar[str] = "cylinder"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", vector("center", self.center))
        object.__setattr__(self, "axis", unit("axis", self.axis))
        object.__setattr__(self, "radius", positive("radius", self.radius))
        object.__setattr__(self, "side", side(self.side))

    def _build_params(self) -> SurfaceParams:
        return pack_params(CODE, [*self.center, *self.axis, self.radius, SIDES[self.side]])

    def describe(self) -> str:
        return (
            f"cylinder r={self.radius:.6g} m, axis {fmt(self.axis)} through "
            f"{fmt(self.center)}, free space {self.side}"
        )

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "center": list(self.center),
            "axis": list(self.axis),
            "radius": self.radius,
            "side": self.side,
        }

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """A MuJoCo cylinder of radius ``radius − rho``, half-length ``2·reach``.

        Raises
        ------
        InputError
            For free space inside, or a radius not above ``rho``.
        """
        import mujoco

        require_outside(self)
        require_radius_above(self.radius, rho)
        axis = np.asarray(self.axis)
        # centre the finite cylinder at the point of its axis nearest the robot base
        c = np.asarray(self.center)
        geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        geom.pos = c - (c @ axis) * axis
        geom.quat = quat(frame_with_z(axis))
        geom.size = [self.radius - rho, 2.0 * reach, 0.0]


@dataclass(frozen=True)
class Circle(Surface):
    """Circle in a coordinate plane, i.e. a :class:`Cylinder` with axis normal to it.

    Parameters
    ----------
    center : array_like
        Two in-plane centre coordinates, in the order the plane names them
        (``plane="xz"``: (x, z)), metres.
    radius : float
        Radius > 0, metres.
    plane : {"xy", "yz", "xz"}, default "xy"
        Plane containing the circle; the cylinder axis is the remaining base axis.
    side : {"outside", "inside"}, default "outside"
        Where free space is.
    """

    center: tuple[float, float]
    radius: float
    plane: str = "xy"
    side: Side = "outside"
    type_name: ClassVar[str] = "circle"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", vector("center", self.center, dim=2))
        object.__setattr__(self, "radius", positive("radius", self.radius))
        if not isinstance(self.plane, str) or self.plane not in CIRCLE_PLANES:
            raise InputError(f"plane: expected one of {list(CIRCLE_PLANES)}, got {self.plane!r}")
        object.__setattr__(self, "side", side(self.side))

    @cached_property
    def cylinder(self) -> Cylinder:
        """The equivalent :class:`Cylinder`."""
        i, j, k = CIRCLE_PLANES[self.plane]
        center = [0.0, 0.0, 0.0]
        center[i], center[j] = self.center
        axis = [0.0, 0.0, 0.0]
        axis[k] = 1.0
        return Cylinder(tuple(center), tuple(axis), self.radius, self.side)  # type: ignore[arg-type]

    def _build_params(self) -> SurfaceParams:
        return self.cylinder.params

    def describe(self) -> str:
        return (
            f"circle r={self.radius:.6g} m at {fmt(self.center)} in the {self.plane} plane, "
            f"free space {self.side}"
        )

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "center": list(self.center),
            "radius": self.radius,
            "plane": self.plane,
            "side": self.side,
        }

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """The geometry of the equivalent :class:`Cylinder`."""
        require_outside(self)
        self.cylinder.build_mujoco_geom(spec, geom, rho, reach)


class CylinderSpec(SpecModel):
    """``[surface] type = "cylinder"``: keywords of :class:`Cylinder`."""

    type: Literal["cylinder"] = "cylinder"
    center: Vec3
    axis: Vec3
    radius: Length
    side: Side = "outside"

    surface_class = Cylinder
    example: ClassVar[dict[str, Any]] = {
        "type": "cylinder", "center": [0.2, 0.0, 0.0], "axis": [0.0, 1.0, 0.0], "radius": 0.06}


class CircleSpec(SpecModel):
    """``[surface] type = "circle"``: keywords of :class:`Circle` (the default surface)."""

    type: Literal["circle"] = "circle"
    center: Vec2
    radius: Length
    plane: Literal["xy", "yz", "xz"] = "xy"
    side: Side = "outside"

    surface_class = Circle
    example: ClassVar[dict[str, Any]] = {"type": "circle", "center": [0.15, 0.0], "radius": 0.1}


KIND = SurfaceKind(code=CODE, name="cylinder", p_length=P_LENGTH, eval_into=eval_into,
                   specs=(CircleSpec, CylinderSpec))
