"""Plane kind: φ = n·(x − point), an exact signed distance.

``SurfaceParams.p`` (length 4): ``nx, ny, nz, d`` with unit n and φ = n·x − d.
MuJoCo: a plane through ``point − ρ n``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from palpate._jit import inplace
from palpate.surfaces.base import (
    SpecModel,
    Surface,
    SurfaceKind,
    SurfaceParams,
    Vec3,
    Vector,
    fmt,
    pack_params,
    unit,
    vector,
)
from palpate.surfaces.mjgeom import frame_with_z, quat

if TYPE_CHECKING:
    import mujoco

CODE = 0
P_LENGTH = 4


@inplace
def eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """φ, normal and (zero) Hessian of the plane ``S`` at ``x``, written into ``n``/``hess``."""
    p = S.p
    hess[:, :] = 0.0
    for i in range(3):
        n[i] = p[i]
    return p[0] * x[0] + p[1] * x[1] + p[2] * x[2] - p[3]


@dataclass(frozen=True, init=False)
class Plane(Surface):
    """Plane through ``point`` with outward unit normal: φ = n·(x − point).

    Parameters
    ----------
    normal : array_like, default (0, 0, 1)
        Normal pointing into free space; normalized, must be non-zero. Stored as
        :attr:`unit_normal` because ``normal`` is the evaluation method
        :meth:`Surface.normal` shared by all surfaces.
    point : array_like, default (0, 0, 0)
        Any point of the plane, metres.
    """

    unit_normal: tuple[float, float, float]
    point: tuple[float, float, float]
    type_name: ClassVar[str] = "plane"

    def __init__(self, normal: Vector = (0.0, 0.0, 1.0), point: Vector = (0.0, 0.0, 0.0)) -> None:
        object.__setattr__(self, "unit_normal", unit("normal", normal))
        object.__setattr__(self, "point", vector("point", point))

    def _build_params(self) -> SurfaceParams:
        d = float(np.dot(self.unit_normal, self.point))
        return pack_params(CODE, [*self.unit_normal, d])

    def describe(self) -> str:
        return f"plane normal {fmt(self.unit_normal)} through {fmt(self.point)}"

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "normal": list(self.unit_normal),
            "point": list(self.point),
        }

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """A MuJoCo plane through ``point − rho·n`` (half-size ``reach``)."""
        import mujoco

        n = np.asarray(self.unit_normal)
        geom.type = mujoco.mjtGeom.mjGEOM_PLANE
        geom.pos = np.asarray(self.point) - rho * n
        geom.quat = quat(frame_with_z(n))
        geom.size = [reach, reach, 0.01 * reach]


class PlaneSpec(SpecModel):
    """``[surface] type = "plane"``: keywords of :class:`Plane`."""

    type: Literal["plane"] = "plane"
    normal: Vec3 = (0.0, 0.0, 1.0)
    point: Vec3 = (0.0, 0.0, 0.0)

    surface_class = Plane
    example: ClassVar[dict[str, Any]] = {
        "type": "plane", "normal": [0.0, 0.0, 1.0], "point": [0.0, 0.0, 0.06]}


KIND = SurfaceKind(code=CODE, name="plane", p_length=P_LENGTH, eval_into=eval_into,
                   specs=(PlaneSpec,))
