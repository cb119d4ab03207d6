"""Sine-wave kind: φ_r = u·(x − o) − A·sin(k·(x − o) + ψ), normalized.

φ = φ_r/‖∇φ_r‖ (a first-order signed distance), n = ∇φ_r/‖∇φ_r‖, ``hess`` the
on-surface distance Hessian (:func:`palpate.surfaces.base.normalize`).
``SurfaceParams.p`` (length 11): ``ox, oy, oz, ux, uy, uz, kx, ky, kz, A, psi`` (unit u,
k ⟂ u). MuJoCo: a height field of the inward offset curve (never a mesh).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from pydantic import FiniteFloat

from palpate._jit import allocating, inplace
from palpate.errors import InputError
from palpate.surfaces.base import (
    SpecModel,
    Surface,
    SurfaceKind,
    SurfaceParams,
    Vec3,
    finite,
    fmt,
    normalize,
    pack_params,
    unit,
    vector,
)
from palpate.surfaces.mjgeom import frame_with_z, quat

if TYPE_CHECKING:
    import mujoco

CODE = 3
P_LENGTH = 11

PERP_TOL = 1e-9
"""Absolute tolerance on |k·û| / ‖k‖ for the wave vector to count as perpendicular."""

HFIELD = "surface_hfield"
"""Name of the MuJoCo height-field asset."""
HFIELD_MAX_SPACING = 5e-4  # m, at most this between height-field samples
HFIELD_SAMPLES_PER_WAVELENGTH = 100
HFIELD_MAX_SAMPLES = 20001


@inplace
def raw_into(S: SurfaceParams, x: np.ndarray, grad: np.ndarray, hess: np.ndarray) -> float:
    """Raw φ_r = u·(x−o) − A sin(k·(x−o) + ψ); writes ∇φ_r and H_r."""
    p = S.p
    v0 = x[0] - p[0]
    v1 = x[1] - p[1]
    v2 = x[2] - p[2]
    amp = p[9]
    theta = p[6] * v0 + p[7] * v1 + p[8] * v2 + p[10]
    s = math.sin(theta)
    c = math.cos(theta)
    for i in range(3):
        grad[i] = p[3 + i] - amp * c * p[6 + i]
        for j in range(3):
            hess[i, j] = amp * s * p[6 + i] * p[6 + j]
    return p[3] * v0 + p[4] * v1 + p[5] * v2 - amp * s


@inplace
def eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """φ, normal and distance Hessian of the sine wave ``S`` at ``x``, into ``n``/``hess``."""
    phi_r = raw_into(S, x, n, hess)
    return normalize(phi_r, n, hess)


@allocating
def grad_norm(S: SurfaceParams, x: np.ndarray) -> float:
    """‖∇φ_r(x)‖ of the raw function."""
    grad = np.empty(3, dtype=np.float64)
    hess = np.empty((3, 3), dtype=np.float64)
    raw_into(S, x, grad, hess)
    return math.sqrt(grad[0] ** 2 + grad[1] ** 2 + grad[2] ** 2)


@dataclass(frozen=True)
class SineWave(Surface):
    """Sinusoidal height field: φ_r = u·(x − o) − A·sin(k·(x − o) + phase), normalized.

    Parameters
    ----------
    origin : array_like
        Reference point o, metres.
    up : array_like
        Height direction u, pointing into free space; normalized, must be non-zero.
    wave_vector : array_like
        k (rad/m), perpendicular to ``up`` (|k·û| <= 1e-9·‖k‖); ‖k‖ = 2π/wavelength.
    amplitude : float
        A, metres (finite).
    phase : float, default 0.0
        Phase offset, radians (finite).
    """

    origin: tuple[float, float, float]
    up: tuple[float, float, float]
    wave_vector: tuple[float, float, float]
    amplitude: float
    phase: float = 0.0
    type_name: ClassVar[str] = "sine_wave"

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", vector("origin", self.origin))
        object.__setattr__(self, "up", unit("up", self.up))
        k = vector("wave_vector", self.wave_vector)
        k_norm = math.hypot(*k)  # no underflow to 0 for tiny k (nor overflow for huge)
        along = abs(sum(a * b for a, b in zip(k, self.up, strict=True)))
        if along > PERP_TOL * k_norm:
            raise InputError(
                f"wave_vector: must be perpendicular to up (|k·up|/|k| <= {PERP_TOL:g}), "
                f"got k={k} with |k·up|/|k| = {along / k_norm:.3g}"
            )
        object.__setattr__(self, "wave_vector", k)
        object.__setattr__(self, "amplitude", finite("amplitude", self.amplitude))
        object.__setattr__(self, "phase", finite("phase", self.phase))

    def _build_params(self) -> SurfaceParams:
        return pack_params(
            CODE,
            [*self.origin, *self.up, *self.wave_vector, self.amplitude, self.phase],
        )

    def describe(self) -> str:
        k_norm = math.hypot(*self.wave_vector)
        wavelength = 2 * math.pi / k_norm if k_norm > 0 else math.inf
        return (
            f"sine wave A={self.amplitude:.6g} m, wavelength {wavelength:.6g} m, up "
            f"{fmt(self.up)} from {fmt(self.origin)}"
        )

    def spec(self) -> dict[str, Any]:
        return {
            "type": self.type_name,
            "origin": list(self.origin),
            "up": list(self.up),
            "wave_vector": list(self.wave_vector),
            "amplitude": self.amplitude,
            "phase": self.phase,
        }

    def offset_heights(self, s_grid: np.ndarray, rho: float) -> np.ndarray:
        """Heights (along ``up``) of the inward offset curve by ``rho`` on ``s_grid``.

        Parameters
        ----------
        s_grid : numpy.ndarray
            Increasing, evenly spaced wave coordinates s = k̂·(x − o) [m].
        rho : float
            Offset (tool radius) [m].

        Returns
        -------
        numpy.ndarray
            Offset heights at ``s_grid`` [m].

        Raises
        ------
        InputError
            When the smallest radius of curvature is not above ``rho``.
        """
        k = float(np.linalg.norm(self.wave_vector))
        A = self.amplitude
        if k == 0.0 or A == 0.0:
            return np.full_like(s_grid, -rho)
        if rho * abs(A) * k * k >= 1.0:
            raise InputError(f"surface: the sine wave's smallest radius of curvature "
                             f"{1.0 / (abs(A) * k * k):.4g} m is below the tool radius {rho} m")
        # dense parametric offset curve σ -> (σ + ρ h'/w, h − ρ/w), w = sqrt(1 + h'^2)
        step = (s_grid[1] - s_grid[0]) / 4.0
        sigma = np.arange(s_grid[0] - 2 * rho, s_grid[-1] + 2 * rho + step, step)
        h = A * np.sin(k * sigma + self.phase)
        dh = A * k * np.cos(k * sigma + self.phase)
        w = np.sqrt(1.0 + dh * dh)
        return np.interp(s_grid, sigma + rho * dh / w, h - rho / w)

    def build_mujoco_geom(
        self, spec: mujoco.MjSpec, geom: mujoco.MjsGeom, rho: float, reach: float
    ) -> None:
        """A height field (asset :data:`HFIELD`) of the inward-offset wave around the base.

        The patch is ``2.2·reach`` wide, centred on the base origin's projection; samples
        at most :data:`HFIELD_MAX_SPACING` apart and 1/:data:`HFIELD_SAMPLES_PER_WAVELENGTH`
        of a wavelength; three rows (the wave is constant across).
        """
        import mujoco

        up = np.asarray(self.up)
        kvec = np.asarray(self.wave_vector)
        k = float(np.linalg.norm(kvec))
        along = kvec / k if k > 0 else frame_with_z(up)[:, 0]
        R = frame_with_z(up, along)
        o = np.asarray(self.origin)
        half = 1.1 * reach
        spacing = HFIELD_MAX_SPACING if k == 0 else min(
            HFIELD_MAX_SPACING, 2 * np.pi / k / HFIELD_SAMPLES_PER_WAVELENGTH)
        ncol = int(min(HFIELD_MAX_SAMPLES, np.ceil(2 * half / spacing) + 1))
        # patch centred on the base origin's projection, wave coordinate s = k̂·(x − o)
        s_c = float(R[:, 0] @ (-o))
        y_c = float(R[:, 1] @ (-o))
        s_grid = s_c + np.linspace(-half, half, ncol)
        z = self.offset_heights(s_grid, rho)
        z_min = float(z.min())
        elevation = max(float(z.max()) - z_min, 1e-9)
        nrow = 3  # constant across the wave: three rows are exact
        data = np.tile((z - z_min) / elevation, (nrow, 1))
        hf = spec.add_hfield()
        hf.name = HFIELD
        hf.nrow = nrow
        hf.ncol = ncol
        hf.size = [half, half, elevation, 0.2 * reach]
        hf.userdata = data.ravel().tolist()
        geom.type = mujoco.mjtGeom.mjGEOM_HFIELD
        geom.hfieldname = HFIELD
        geom.pos = o + s_c * R[:, 0] + y_c * R[:, 1] + z_min * up
        geom.quat = quat(R)


class SineWaveSpec(SpecModel):
    """``[surface] type = "sine_wave"``: keywords of :class:`SineWave`."""

    type: Literal["sine_wave"] = "sine_wave"
    origin: Vec3
    up: Vec3
    wave_vector: Vec3
    amplitude: FiniteFloat
    phase: FiniteFloat = 0.0

    surface_class = SineWave
    example: ClassVar[dict[str, Any]] = {
        "type": "sine_wave", "origin": [0.0, 0.08, 0.0], "up": [0.0, 1.0, 0.0],
        "wave_vector": [31.41592653589793, 0.0, 0.0], "amplitude": 0.005}


KIND = SurfaceKind(code=CODE, name="sine_wave", p_length=P_LENGTH, eval_into=eval_into,
                   specs=(SineWaveSpec,), grad_norm=grad_norm)
