"""The extended-state high-gain (GPI) observer, eqs. (16)-(21), of any Taylor order p.

State ``x̂`` is an array ``(p + 2, n)``: row 0 is ``q̂1``, row 1 is ``q̂2`` (the velocity
estimate) and rows ``2 .. p+1`` are ``ẑ1 .. ẑp`` (``ẑ1`` estimates ``z1 = H⁻¹J_φᵀλ`` of
eq. (10); ``ẑi`` its derivatives). With ``q̃1 = q1 − q̂1`` (eq. (16)-(21); the paper's
(21) is a hat, not a tilde)::

    q̂1' = q̂2 + λ_{p+1} q̃1
    q̂2' = H⁻¹(q1)(τ − N(q1, q̂2)) + ẑ1 + λ_p q̃1
    ẑi' = ẑ_{i+1} + λ_{p−i} q̃1        (i = 1 .. p−1)
    ẑp' = λ_0 q̃1

The error dynamics (44) have the characteristic polynomial
``s^{p+2} + λ_{p+1} s^{p+1} + ... + λ_0``; :func:`gains_from_poles` places its roots.

Discretization (documented choice): forward Euler once per control sample ``T`` with the
newest measurement in the innovation, ``x̂_k = x̂_{k−1} + T f(x̂_{k−1}, y_k, τ_{k−1})``
(the torque ``τ_{k−1}`` is the one held by the plant over the last sample). A reference
study found this matches the continuous loop, while RK4 with the measurement held
delayed the estimate by about T/2.
"""

from __future__ import annotations

import numpy as np

from palpate._jit import fused
from palpate.errors import InputError
from palpate.robots import chain
from palpate.small import ldl_factor_into, ldl_solve_inplace


def gains_from_poles(poles, p: int) -> np.ndarray:
    """Observer gains ``λ_0 .. λ_{p+1}`` placing the roots of (44) at ``poles``.

    Parameters
    ----------
    poles : float or sequence of complex
        Desired poles; a single number means ``p + 2`` equal poles (binomial gains of
        ``(s − a)^{p+2}``). Complex poles must come in conjugate pairs.
    p : int
        Taylor order of the internal model (11), ``p ≥ 1``.

    Returns
    -------
    ndarray (p + 2,)
        ``[λ_0, λ_1, ..., λ_{p+1}]``.
    """
    if int(p) != p or p < 1:
        raise InputError(f"observer.p must be an integer >= 1, got {p}")
    roots = np.atleast_1d(np.asarray(poles, dtype=complex))
    if roots.size == 1:
        roots = np.full(p + 2, roots[0])
    if roots.size != p + 2:
        raise InputError(f"observer.poles must hold 1 or p + 2 = {p + 2} values, got {roots.size}")
    if not np.all(roots.real < 0):
        raise InputError(f"observer.poles must lie in the open left half plane, got {roots}")
    coeffs = np.poly(roots)  # s^{p+2} + c1 s^{p+1} + ... + c_{p+2}
    if np.max(np.abs(coeffs.imag)) > 1e-9 * np.max(np.abs(coeffs)):
        raise InputError("observer.poles: complex poles must come in conjugate pairs")
    return coeffs.real[1:][::-1].copy()


@fused
def observer_derivative_into(gains, xhat, y, tau, H, N, M, v, d, n):
    """Right-hand side of eqs. (16)-(21) into ``d``, from ``H = H(q1)`` and
    ``N = N(q1, q̂2)`` at the reading ``q1 = y``; ``M`` (n, n) and ``v`` (n,) are scratch."""
    p = xhat.shape[0] - 2
    ldl_factor_into(H, M, n)
    for i in range(n):
        v[i] = tau[i] - N[i]
    ldl_solve_inplace(M, v, n)  # H⁻¹(τ − N), H symmetric positive definite
    for i in range(n):
        err = y[i] - xhat[0, i]
        d[0, i] = xhat[1, i] + gains[p + 1] * err
        d[1, i] = v[i] + xhat[2, i] + gains[p] * err
        for r in range(1, p):
            d[1 + r, i] = xhat[2 + r, i] + gains[p - r] * err
        d[p + 1, i] = gains[0] * err


def observer_derivative(robot, gains, xhat, y, tau):
    """Right-hand side of eqs. (16)-(21) at the measurement ``y`` and torque ``τ``."""
    n = y.shape[0]
    d = np.empty_like(xhat)
    H = chain.mass_matrix(robot, y)
    N = chain.nonlinear_effects(robot, y, xhat[1])
    observer_derivative_into(gains, xhat, y, tau, H, N, np.empty((n, n)), np.empty(n), d, n)
    return d


@fused
def observer_step_into(T, xhat, d, n):
    """The forward-Euler update ``x̂ ← x̂ + T d`` in place (see the module docstring)."""
    for r in range(xhat.shape[0]):
        for i in range(n):
            xhat[r, i] = xhat[r, i] + T * d[r, i]


def observer_step(robot, gains, T, xhat, y, tau_prev):
    """One forward-Euler sample of the observer (see the module docstring)."""
    return xhat + T * observer_derivative(robot, gains, xhat, y, tau_prev)


def initial_observer_state(q0: np.ndarray, p: int) -> np.ndarray:
    """A cold start: ``q̂1 = q0``, ``q̂2 = 0``, ``ẑ = 0``."""
    xhat = np.zeros((p + 2, q0.shape[0]))
    xhat[0] = q0
    return xhat
