"""Sphere kind: φ = side·(‖x − center‖ − radius), an exact signed distance.

``SurfaceParams.p`` (length 5): ``cx, cy, cz, r, side`` (side +1 outside, −1 inside).
MuJoCo: a sphere of radius ``r − ρ`` (free space outside only).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from palpate._jit import inplace
from palpate.surfaces.base import (
    SIDES,
    Length,
    Side,
    SpecModel,
    Surface,
    SurfaceKind,
    SurfaceParams,
    Vec3,
    fmt,
    pack_params,
    positive,
    radial,
    side,
    vector,
)
from palpate.surfaces.mjgeom import require_outside, require_radius_above

if TYPE_CHECKING:
    import mujoco

CODE = 2
P_LENGTH = 5


@inplace
def eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """φ, normal and distance Hessian of the sphere ``S`` at ``x``, into ``n``/``hess``."""
    p = S.p
    r = p[3]
    sd = p[4]
    v0 = x[0] - p[0]
    v1 = x[1] - p[1]
    v2 = x[2] - p[2]
    return radial(v0, v1, v2, r, sd, 0.0, 0.0, 0.0, n, hess)


@dataclass(frozen=True)
class Sphere(Surface):
    """Sphere: φ = side·(‖x − center‖ − radius).

    Parameters
    ----------
    center : array_like
        Centre, metres.
    radius : float
        Radius > 0, metres.
    side : {"outside", "inside"}, default "outside"
        Where free space is.
    """

    center: tuple[float, float, float]
    radius: float
    side: Side = "outside"
    type_name: ClassVar[str] = "sphere"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", vector("center", self.center))
        object.__setattr__(self, "radius", positive("radius", self.radius))
        object.__setattr__(self, "side", side(self.side))

    def _build_params(self) -> SurfaceParams:
        return pack_params(CODE, [*self.center, self.radius, SIDES[self.side]])

    def describe(self) -> str:
        return f"sphere r={self.radius:.6g} m at {fmt(self.center)}, free space {self.side}"

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "center": list(self.center),
            "radius": self.radius,
            "side": self.side,
        }

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """A MuJoCo sphere of radius ``radius − rho``.

        Raises
        ------
        InputError
            For free space inside, or a radius not above ``rho``.
        """
        import mujoco

        require_outside(self)
        require_radius_above(self.radius, rho)
        geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
        geom.pos = np.asarray(self.center)
        geom.size = [self.radius - rho, 0.0, 0.0]


class SphereSpec(SpecModel):
    """``[surface] type = "sphere"``: keywords of :class:`Sphere`."""

    type: Literal["sphere"] = "sphere"
    center: Vec3
    radius: Length
    side: Side = "outside"

    surface_class = Sphere
    example: ClassVar[dict[str, Any]] = {
        "type": "sphere", "center": [0.2, 0.0, 0.0], "radius": 0.06}


KIND = SurfaceKind(code=CODE, name="sphere", p_length=P_LENGTH, eval_into=eval_into,
                   specs=(SphereSpec,))
