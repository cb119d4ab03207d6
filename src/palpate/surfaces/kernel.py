"""Compiled entry points over every registered surface kind, and parameter checks.

Conventions (project-wide): φ > 0 in free space, n = ∇φ is the outward unit normal
(pointing into free space), SI units, base-frame Cartesian coordinates.

Each kind's own evaluator lives in its module (:mod:`palpate.surfaces.kinds`); the
dispatch over them, :func:`surface_eval_into` and :func:`surface_grad_norm`, in
:mod:`palpate.surfaces.registry` (re-exported here). This module builds on it:
:func:`surface_eval`, :func:`surface_project`, and :func:`make_params` /
:func:`check_params`, which validate a :class:`SurfaceParams` against the registry.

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

The layout of ``SurfaceParams.p`` of each kind is in its module's docstring (and in
``docs/surfaces.md``); ``code``/``consts`` are empty except for the expression kind.
"""

from __future__ import annotations

import math

import numpy as np

from palpate._jit import allocating
from palpate.surfaces.base import SurfaceParams, pack_params
from palpate.surfaces.kinds import cylinder, expression, plane, sine_wave, sphere
from palpate.surfaces.registry import (
    KIND_NAMES,
    P_LENGTHS,
    kind_of,
    surface_eval_into,
    surface_grad_norm,
)

__all__ = [
    "KIND_CYLINDER",
    "KIND_EXPRESSION",
    "KIND_NAMES",
    "KIND_PLANE",
    "KIND_SINE_WAVE",
    "KIND_SPHERE",
    "PROJECT_DEGENERATE",
    "PROJECT_MAX_ITER",
    "PROJECT_NONFINITE",
    "PROJECT_OK",
    "P_LENGTHS",
    "SurfaceParams",
    "check_params",
    "make_params",
    "surface_eval",
    "surface_eval_into",
    "surface_grad_norm",
    "surface_project",
]

KIND_PLANE = plane.CODE
KIND_CYLINDER = cylinder.CODE
KIND_SPHERE = sphere.CODE
KIND_SINE_WAVE = sine_wave.CODE
KIND_EXPRESSION = expression.CODE
"""Codes of the built-in kinds (``SurfaceParams.kind``)."""

PROJECT_OK = 0
PROJECT_DEGENERATE = 1
PROJECT_MAX_ITER = 2
PROJECT_NONFINITE = 3
"""Status codes returned by :func:`surface_project`."""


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
        Code of a registered kind (``KIND_*``).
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
    registered = kind_of(kind)
    S = pack_params(kind, p, code, consts)
    if len(S.p) != registered.p_length:
        raise ValueError(
            f"p: {registered.name} needs {registered.p_length} parameters, got {len(S.p)}"
        )
    return S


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
    registered = kind_of(S.kind)
    for name, arr, dtype in (
        ("p", S.p, np.float64),
        ("code", S.code, np.int64),
        ("consts", S.consts, np.float64),
    ):
        if not isinstance(arr, np.ndarray) or arr.ndim != 1 or arr.dtype != dtype:
            raise ValueError(f"{name}: expected a 1-D {np.dtype(dtype).name} array")
    if len(S.p) != registered.p_length:
        raise ValueError(
            f"p: {registered.name} needs {registered.p_length} parameters, got {len(S.p)}"
        )
    if registered.verify is not None:
        registered.verify(S)
