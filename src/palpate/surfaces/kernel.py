"""Numba kernel evaluating every surface kind from one plain-data :class:`SurfaceParams`.

Conventions (project-wide): φ > 0 in free space, n = ∇φ is the outward unit normal
(pointing into free space), SI units, base-frame Cartesian coordinates.

Kinds whose raw function φ_r does not have unit gradient (sine wave, expression) are
normalized: φ = φ_r/‖∇φ_r‖ (first-order signed distance) and n = ∇φ_r/‖∇φ_r‖. Their
``hess`` is the Hessian of the *signed distance* to the surface, evaluated with the exact
on-surface formula ``hess = g·P·H_r·P`` (g = 1/‖∇φ_r‖, P = I − n nᵀ). On the surface this is
exact, symmetric, satisfies ``hess @ n = 0`` like every distance-function Hessian, matches
the exact plane/cylinder/sphere kernels, and equals the Jacobian of n along tangent
directions (the part a controller uses via ṅ = hess·ẋ). Off the surface it is that formula
applied at x, not the Hessian of the returned φ. (The Hessian of the first-order φ itself
differs on the surface only in the normal-normal entry, by −g·nᵀH_r n, which depends on how
φ_r was written, not on the geometry.)

Degenerate points (cylinder axis, sphere centre, ∇φ_r = 0) return ``n = 0`` and
``hess = 0`` as a sentinel; φ then keeps only its sign meaning (φ_r is returned).

Parameter layout of ``SurfaceParams.p`` per kind (``code``/``consts`` are empty unless
``kind == KIND_EXPRESSION``):

======== ===== ==============================================================
kind     len   p
======== ===== ==============================================================
0 plane   4    nx, ny, nz, d              (unit n; φ = n·x − d)
1 cyl     8    cx, cy, cz, ax, ay, az, r, side  (unit axis; side +1 outside, −1 inside)
2 sphere  5    cx, cy, cz, r, side
3 sine   11    ox, oy, oz, ux, uy, uz, kx, ky, kz, A, psi  (unit u, k ⟂ u)
4 expr    0    (program in ``code``/``consts``, see :mod:`palpate.surfaces.vm`)
======== ===== ==============================================================
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from palpate._jit import allocating, inplace
from palpate.surfaces.vm import verify_code, vm_eval_raw, vm_grad_norm

KIND_PLANE = 0
KIND_CYLINDER = 1
KIND_SPHERE = 2
KIND_SINE_WAVE = 3
KIND_EXPRESSION = 4

KIND_NAMES: dict[int, str] = {
    KIND_PLANE: "plane",
    KIND_CYLINDER: "cylinder",
    KIND_SPHERE: "sphere",
    KIND_SINE_WAVE: "sine_wave",
    KIND_EXPRESSION: "expression",
}

P_LENGTHS: dict[int, int] = {
    KIND_PLANE: 4,
    KIND_CYLINDER: 8,
    KIND_SPHERE: 5,
    KIND_SINE_WAVE: 11,
    KIND_EXPRESSION: 0,
}
"""Required ``len(p)`` per kind."""

PROJECT_OK = 0
PROJECT_DEGENERATE = 1
PROJECT_MAX_ITER = 2
PROJECT_NONFINITE = 3
"""Status codes returned by :func:`surface_project`."""

_TINY = 1e-300  # below this a gradient/radius is treated as exactly degenerate


class SurfaceParams(NamedTuple):
    """Plain-data description of one surface, passable to ``@njit`` functions.

    Attributes
    ----------
    kind : int
        Surface kind, one of the ``KIND_*`` constants.
    p : numpy.ndarray
        float64 1-D parameter vector, layout per kind in the module docstring.
    code : numpy.ndarray
        int64 1-D VM program (expression kind only, else empty).
    consts : numpy.ndarray
        float64 1-D VM constant pool (expression kind only, else empty).

    Notes
    -----
    Build it with :func:`make_params` so every array has the dtype and C layout of the one
    compiled signature; other layouts work but trigger a new numba compilation.
    """

    kind: int
    p: np.ndarray
    code: np.ndarray
    consts: np.ndarray


def make_params(
    kind: int,
    p: np.ndarray | list[float] | tuple[float, ...],
    code: np.ndarray | None = None,
    consts: np.ndarray | None = None,
) -> SurfaceParams:
    """Build a :class:`SurfaceParams` with canonical dtypes and layout.

    Parameters
    ----------
    kind : int
        ``KIND_*`` constant.
    p : array_like
        Parameter vector, length ``P_LENGTHS[kind]``.
    code, consts : numpy.ndarray, optional
        VM program and constants (expression kind).

    Returns
    -------
    SurfaceParams

    Raises
    ------
    ValueError
        On an unknown kind or a wrong ``p`` length.
    """
    if kind not in P_LENGTHS:
        raise ValueError(f"kind: expected one of {sorted(KIND_NAMES)} ({KIND_NAMES}), got {kind}")
    p_arr = np.ascontiguousarray(p, dtype=np.float64).reshape(-1)
    if len(p_arr) != P_LENGTHS[kind]:
        raise ValueError(
            f"p: {KIND_NAMES[kind]} needs {P_LENGTHS[kind]} parameters, got {len(p_arr)}"
        )
    code_arr = np.ascontiguousarray(
        np.empty(0, np.int64) if code is None else code, dtype=np.int64
    ).reshape(-1)
    consts_arr = np.ascontiguousarray(
        np.empty(0, np.float64) if consts is None else consts, dtype=np.float64
    ).reshape(-1)
    return SurfaceParams(int(kind), p_arr, code_arr, consts_arr)


# ----------------------------------------------------------------------------------------
# Per-kind evaluators: write n (3,) and hess (3, 3) in place, return φ.
# They are inlined into surface_eval_into (inline="always"): a call per evaluation
# costs numba reference-count updates comparable to the arithmetic of the plane/radial cases.
# ----------------------------------------------------------------------------------------


@inplace
def _zero_outputs(n: np.ndarray, hess: np.ndarray) -> None:
    n[:] = 0.0
    hess[:, :] = 0.0


@inplace
def _plane(p: np.ndarray, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    hess[:, :] = 0.0
    for i in range(3):
        n[i] = p[i]
    return p[0] * x[0] + p[1] * x[1] + p[2] * x[2] - p[3]


@inplace
def _radial(w0, w1, w2, r, side, a0, a1, a2, n, hess) -> float:
    """Signed distance ``side·(ρ − r)`` from the radial offset ``w`` (ρ = ‖w‖).

    Shared by the cylinder (unit axis ``a``) and the sphere (``a = 0``): the Hessian of the
    distance is ``side·(I − aaᵀ − uuᵀ)/ρ`` with ``u = w/ρ``.
    """
    rho = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    phi = side * (rho - r)
    if not rho > _TINY:
        _zero_outputs(n, hess)
        return phi
    n[0] = w0 / rho
    n[1] = w1 / rho
    n[2] = w2 / rho
    a = (a0, a1, a2)
    scale = side / rho
    for i in range(3):
        for j in range(3):
            delta = 1.0 if i == j else 0.0
            hess[i, j] = scale * (delta - a[i] * a[j] - n[i] * n[j])
    for i in range(3):
        n[i] *= side
    return phi


@inplace
def _cylinder(p: np.ndarray, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    r = p[6]
    side = p[7]
    v0 = x[0] - p[0]
    v1 = x[1] - p[1]
    v2 = x[2] - p[2]
    s = p[3] * v0 + p[4] * v1 + p[5] * v2
    # radial offset w = (I − a aᵀ)(x − c)
    w0 = v0 - s * p[3]
    w1 = v1 - s * p[4]
    w2 = v2 - s * p[5]
    return _radial(w0, w1, w2, r, side, p[3], p[4], p[5], n, hess)


@inplace
def _sphere(p: np.ndarray, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    r = p[3]
    side = p[4]
    v0 = x[0] - p[0]
    v1 = x[1] - p[1]
    v2 = x[2] - p[2]
    return _radial(v0, v1, v2, r, side, 0.0, 0.0, 0.0, n, hess)


@inplace
def _sine_wave_raw(p: np.ndarray, x: np.ndarray, grad: np.ndarray, hess: np.ndarray) -> float:
    """Raw φ_r = u·(x−o) − A sin(k·(x−o) + ψ); writes ∇φ_r and H_r."""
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
def _normalize(phi_r: float, n: np.ndarray, hess: np.ndarray) -> float:
    """Turn raw (φ_r, ∇φ_r, H_r) held in (n, hess) into (φ, n, distance Hessian) in place.

    Uses hess = g·P·H_r·P with g = 1/‖∇φ_r‖, P = I − n nᵀ (see module docstring).
    """
    gnorm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    if not gnorm > _TINY:
        _zero_outputs(n, hess)
        return phi_r
    g = 1.0 / gnorm
    for i in range(3):
        n[i] *= g
    hn0 = hess[0, 0] * n[0] + hess[0, 1] * n[1] + hess[0, 2] * n[2]
    hn1 = hess[1, 0] * n[0] + hess[1, 1] * n[1] + hess[1, 2] * n[2]
    hn2 = hess[2, 0] * n[0] + hess[2, 1] * n[1] + hess[2, 2] * n[2]
    nhn = n[0] * hn0 + n[1] * hn1 + n[2] * hn2
    hn = (hn0, hn1, hn2)
    for i in range(3):
        for j in range(3):
            # P H P expanded: H − n(Hn)ᵀ − (Hn)nᵀ + (nᵀHn) n nᵀ
            hess[i, j] = g * (hess[i, j] - n[i] * hn[j] - hn[i] * n[j] + nhn * n[i] * n[j])
    return phi_r * g


# ----------------------------------------------------------------------------------------
# Public kernels
# ----------------------------------------------------------------------------------------


@inplace
def surface_eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """Evaluate surface ``S`` at ``x`` into caller-provided buffers (allocation-free
    except the small VM work array of expression surfaces).

    Parameters
    ----------
    S : SurfaceParams
        Surface description.
    x : numpy.ndarray
        Point, float64 of shape (3,).
    n : numpy.ndarray
        Output, shape (3,): outward unit normal (zeros where undefined).
    hess : numpy.ndarray
        Output, shape (3, 3): signed-distance Hessian (zeros where undefined).

    Returns
    -------
    float
        φ(x): exact signed distance (plane, cylinder, sphere) or φ_r/‖∇φ_r‖; NaN (with
        zero outputs) for an unknown kind, which :func:`check_params` rejects at the edge.

    Notes
    -----
    This kernel is inlined into the closed loop's hot path, so it holds no ``raise`` (a
    raise path keeps numba from pruning reference counts in reference-counted callers;
    :func:`surface_eval` checks the shape of ``x``) and calls the expression VM out of
    line (:func:`_expression_eval_into`): inlined, that branch made every surface kind
    pay for it (frames, ``H``, ``J`` and the circle at one configuration: 313 ns, 197 ns
    with the VM out of line, measured in a compiled loop).
    """
    kind = S.kind
    if kind == KIND_PLANE:
        return _plane(S.p, x, n, hess)
    if kind == KIND_CYLINDER:
        return _cylinder(S.p, x, n, hess)
    if kind == KIND_SPHERE:
        return _sphere(S.p, x, n, hess)
    if kind == KIND_SINE_WAVE:
        phi_r = _sine_wave_raw(S.p, x, n, hess)
        return _normalize(phi_r, n, hess)
    if kind == KIND_EXPRESSION:
        return _expression_eval_into(S, x, n, hess)
    _zero_outputs(n, hess)
    return np.nan


@allocating
def _expression_eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray,
                          hess: np.ndarray) -> float:
    """The expression kind of :func:`surface_eval_into`, kept out of line: its VM call and
    work array, inlined, would cost the other kinds' hot path reference counts."""
    phi_r = vm_eval_raw(S.code, S.consts, x, n, hess)
    return _normalize(phi_r, n, hess)


@allocating
def surface_eval(S: SurfaceParams, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Evaluate surface ``S`` at ``x``.

    Parameters
    ----------
    S : SurfaceParams
        Surface description.
    x : numpy.ndarray
        Point, float64 of shape (3,).

    Returns
    -------
    phi : float
        Signed distance (first-order for sine wave / expression); > 0 in free space.
    n : numpy.ndarray
        Outward unit normal, shape (3,) (zeros where undefined).
    hess : numpy.ndarray
        Signed-distance Hessian, shape (3, 3), exact on the surface.
    """
    if x.shape[0] != 3:
        raise ValueError("surface_eval: x must have shape (3,)")
    n = np.empty(3, dtype=np.float64)
    hess = np.empty((3, 3), dtype=np.float64)
    phi = surface_eval_into(S, x, n, hess)
    return phi, n, hess


@allocating
def surface_grad_norm(S: SurfaceParams, x: np.ndarray) -> float:
    """Return ‖∇φ_r(x)‖ of the raw function (1 for exact distance kinds, 0 where their
    normal is undefined)."""
    kind = S.kind
    if kind == KIND_SINE_WAVE:
        grad = np.empty(3, dtype=np.float64)
        hess = np.empty((3, 3), dtype=np.float64)
        _sine_wave_raw(S.p, x, grad, hess)
        return math.sqrt(grad[0] ** 2 + grad[1] ** 2 + grad[2] ** 2)
    if kind == KIND_EXPRESSION:
        return vm_grad_norm(S.code, S.consts, x)
    n = np.empty(3, dtype=np.float64)
    hess = np.empty((3, 3), dtype=np.float64)
    surface_eval_into(S, x, n, hess)
    return math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)


@allocating
def surface_project(
    S: SurfaceParams, x0: np.ndarray, tol: float, max_iter: int
) -> tuple[np.ndarray, int, int]:
    """Project ``x0`` onto the surface by Newton iterations along the normal.

    Each step is y ← y − φ(y)·n(y), the minimum-norm Newton step for φ_r = 0. For plane,
    cylinder and sphere one step lands on the exact closest point; for normalized kinds
    the result is a nearby surface point (the closest point to first order in distance).

    Parameters
    ----------
    S : SurfaceParams
        Surface description.
    x0 : numpy.ndarray
        Start point, shape (3,).
    tol : float
        Stop when |φ(y)| ≤ tol.
    max_iter : int
        Maximum number of Newton steps.

    Returns
    -------
    y : numpy.ndarray
        Last iterate, shape (3,).
    iterations : int
        Newton steps taken.
    status : int
        ``PROJECT_OK``, ``PROJECT_DEGENERATE`` (normal undefined), ``PROJECT_MAX_ITER``
        or ``PROJECT_NONFINITE``.
    """
    y = x0.copy()
    n = np.empty(3, dtype=np.float64)
    hess = np.empty((3, 3), dtype=np.float64)
    for it in range(max_iter + 1):
        phi = surface_eval_into(S, y, n, hess)
        if not math.isfinite(phi):
            return y, it, PROJECT_NONFINITE
        if abs(phi) <= tol:
            return y, it, PROJECT_OK
        if n[0] == 0.0 and n[1] == 0.0 and n[2] == 0.0:
            return y, it, PROJECT_DEGENERATE
        if it == max_iter:
            break
        for i in range(3):
            y[i] -= phi * n[i]
    return y, max_iter, PROJECT_MAX_ITER


def check_params(S: SurfaceParams) -> None:
    """Validate a hand-built :class:`SurfaceParams` before it reaches the unchecked kernel.

    Raises
    ------
    ValueError
        On an unknown kind, wrong array dtypes/lengths, or a malformed VM program.
    """
    if S.kind not in P_LENGTHS:
        raise ValueError(f"kind: expected one of {KIND_NAMES}, got {S.kind}")
    for name, arr, dtype in (
        ("p", S.p, np.float64),
        ("code", S.code, np.int64),
        ("consts", S.consts, np.float64),
    ):
        if not isinstance(arr, np.ndarray) or arr.ndim != 1 or arr.dtype != dtype:
            raise ValueError(f"{name}: expected a 1-D {np.dtype(dtype).name} array")
    if len(S.p) != P_LENGTHS[S.kind]:
        raise ValueError(
            f"p: {KIND_NAMES[S.kind]} needs {P_LENGTHS[S.kind]} parameters, got {len(S.p)}"
        )
    if S.kind == KIND_EXPRESSION:
        verify_code(S.code, S.consts)
