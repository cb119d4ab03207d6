"""Ellipsoid kind: φ_r = side·(‖A⁻¹ Rᵀ (x − c)‖ − 1), normalized.

``u = A⁻¹ Rᵀ (x − c)`` with ``A = diag(a, b, c)`` (the semi-axes) and ``R`` the rotation
of the ellipsoid's axes in the base frame; ``ρ = ‖u‖`` is 1 on the surface, above outside.
``∇φ_r = side · R A⁻¹ u / ρ`` and ``H_r = side · R A⁻¹ (I/ρ − u uᵀ/ρ³) A⁻¹ Rᵀ``; the kind
is normalized (φ = φ_r/‖∇φ_r‖, a first-order signed distance, n the outward unit normal,
:func:`palpate.surfaces.base.normalize`). With all semi-axes equal it is the sphere.

``SurfaceParams.p`` (length 16): ``cx, cy, cz, a, b, c, R (9, row-major), side``.
MuJoCo: an ellipsoid geom of semi-axes ``a − ρ, b − ρ, c − ρ`` (the tool ball's centre then
lies on a surface within ``ρ (1 − min/max of the axes)`` of the true offset surface; free
space outside only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np

from palpate._jit import allocating, inplace
from palpate.errors import InputError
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
    normalize,
    pack_params,
    positive,
    side,
    vector,
)
from palpate.surfaces.mjgeom import quat, require_outside

if TYPE_CHECKING:
    import mujoco

CODE = 5
P_LENGTH = 16


@inplace
def raw_into(S: SurfaceParams, x: np.ndarray, grad: np.ndarray, hess: np.ndarray) -> float:
    """Raw φ_r of the module docstring; writes ∇φ_r and H_r."""
    p = S.p
    sd = p[15]
    w0 = x[0] - p[0]
    w1 = x[1] - p[1]
    w2 = x[2] - p[2]
    # u = A⁻¹ Rᵀ w, and e = A⁻¹ u (so that ∇ρ = R e / ρ)
    u0 = (p[6] * w0 + p[9] * w1 + p[12] * w2) / p[3]
    u1 = (p[7] * w0 + p[10] * w1 + p[13] * w2) / p[4]
    u2 = (p[8] * w0 + p[11] * w1 + p[14] * w2) / p[5]
    rho = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    if not rho > 1e-300:
        grad[:] = 0.0
        hess[:, :] = 0.0
        return -sd
    u = (u0 / rho, u1 / rho, u2 / rho)  # unit u
    inv = (1.0 / p[3], 1.0 / p[4], 1.0 / p[5])
    for i in range(3):
        g = 0.0
        for k in range(3):
            g += p[6 + 3 * i + k] * inv[k] * u[k]
        grad[i] = sd * g
    # H_r = side/ρ · R A⁻¹ (I − û ûᵀ) A⁻¹ Rᵀ
    for i in range(3):
        for j in range(3):
            h = 0.0
            for k in range(3):
                rik = p[6 + 3 * i + k] * inv[k]
                for m in range(3):
                    delta = 1.0 if k == m else 0.0
                    h += rik * (delta - u[k] * u[m]) * inv[m] * p[6 + 3 * j + m]
            hess[i, j] = sd * h / rho
    return sd * (rho - 1.0)


@inplace
def eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """φ, normal and distance Hessian of the ellipsoid ``S`` at ``x``, into ``n``/``hess``."""
    phi_r = raw_into(S, x, n, hess)
    return normalize(phi_r, n, hess)


@allocating
def grad_norm(S: SurfaceParams, x: np.ndarray) -> float:
    """‖∇φ_r(x)‖ of the raw function."""
    grad = np.empty(3, dtype=np.float64)
    hess = np.empty((3, 3), dtype=np.float64)
    raw_into(S, x, grad, hess)
    return math.sqrt(grad[0] ** 2 + grad[1] ** 2 + grad[2] ** 2)


def rotation_rpy(rpy_deg) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` from ``(roll, pitch, yaw)`` in degrees."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True)
class Ellipsoid(Surface):
    """Ellipsoid: φ_r = side·(‖A⁻¹ Rᵀ (x − center)‖ − 1), normalized.

    Parameters
    ----------
    center : array_like
        Centre, metres.
    semi_axes : array_like
        ``(a, b, c)`` > 0, metres, along the ellipsoid's own x, y, z axes.
    rpy_deg : array_like, default (0, 0, 0)
        Roll, pitch, yaw of those axes in the base frame, degrees
        (``R = Rz(yaw) Ry(pitch) Rx(roll)``).
    side : {"outside", "inside"}, default "outside"
        Where free space is.
    """

    center: tuple[float, float, float]
    semi_axes: tuple[float, float, float]
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    side: Side = "outside"
    type_name: ClassVar[str] = "ellipsoid"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", vector("center", self.center))
        axes = vector("semi_axes", self.semi_axes)
        for name, value in zip(("a", "b", "c"), axes, strict=True):
            positive(f"semi_axes.{name}", value)
        object.__setattr__(self, "semi_axes", axes)
        object.__setattr__(self, "rpy_deg", vector("rpy_deg", self.rpy_deg))
        object.__setattr__(self, "side", side(self.side))

    @property
    def rotation(self) -> np.ndarray:
        """The axes' rotation ``R`` (3x3)."""
        return rotation_rpy(self.rpy_deg)

    def _build_params(self) -> SurfaceParams:
        return pack_params(CODE, [*self.center, *self.semi_axes, *self.rotation.ravel(),
                                  SIDES[self.side]])

    def describe(self) -> str:
        return (f"ellipsoid semi-axes {fmt(self.semi_axes)} m at {fmt(self.center)}, "
                f"rpy {fmt(self.rpy_deg)} deg, free space {self.side}")

    def spec(self) -> dict[str, Any]:
        return {"type": self.type_name, "center": list(self.center),
                "semi_axes": list(self.semi_axes), "rpy_deg": list(self.rpy_deg),
                "side": self.side}

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """A MuJoCo ellipsoid of semi-axes ``semi_axes − rho``.

        Raises
        ------
        InputError
            For free space inside, or a semi-axis not above ``rho``.
        """
        import mujoco

        require_outside(self)
        if min(self.semi_axes) <= rho:
            raise InputError(f"surface.semi_axes: each must exceed the tool radius {rho} m "
                             f"on the MuJoCo plant, got {list(self.semi_axes)}")
        geom.type = mujoco.mjtGeom.mjGEOM_ELLIPSOID
        geom.pos = np.asarray(self.center)
        geom.quat = quat(self.rotation)
        geom.size = [a - rho for a in self.semi_axes]


class EllipsoidSpec(SpecModel):
    """``[surface] type = "ellipsoid"``: keywords of :class:`Ellipsoid`."""

    type: Literal["ellipsoid"] = "ellipsoid"
    center: Vec3
    semi_axes: tuple[Length, Length, Length]
    rpy_deg: Vec3 = (0.0, 0.0, 0.0)
    side: Side = "outside"

    surface_class = Ellipsoid
    example: ClassVar[dict[str, Any]] = {
        "type": "ellipsoid", "center": [0.5, 0.0, 0.3], "semi_axes": [0.08, 0.06, 0.04],
        "rpy_deg": [0.0, 0.0, 20.0]}


KIND = SurfaceKind(code=CODE, name="ellipsoid", p_length=P_LENGTH, eval_into=eval_into,
                   specs=(EllipsoidSpec,), grad_norm=grad_norm)
