"""The holonomic contact of eq. (1)-(2): constraint terms, Lagrange multiplier, impact map.

Sign convention (project-wide): ``φ > 0`` in free space, ``∇φ`` is the outward unit normal
``n``, and ``λ ≥ 0`` is the push of the tool on the surface. The surface then pushes the
tool with ``+λ n``, whose generalized force is ``J_φᵀ λ`` with ``J_φ = nᵀ J_v`` (eq. (4)
with ``‖J_φx‖ = 1``), exactly the term of eq. (1). Eliminating ``q̈`` from (1) and the
twice-differentiated constraint ``J_φ q̈ + J̇_φ q̇ = −2α φ̇ − β² φ`` gives the multiplier
(the paper's eq. (63) with this sign convention, plus Baumgarte stabilization):

``λ = −(J_φ H⁻¹ J_φᵀ)⁻¹ (J_φ H⁻¹ (τ − N) + J̇_φ q̇ + 2α φ̇ + β² φ)``.
"""

from __future__ import annotations

from numba import njit

from palpate.robots import chain
from palpate.small import dot, matvec, quad, solve, tmatvec
from palpate.surfaces import surface_eval


@njit(cache=True)
def surface_terms(R, S, q, qd):
    """Constraint quantities at ``(q, q̇)``.

    Returns
    -------
    phi : float
        Constraint value at the tool point (normalized: ``‖∇φ‖ = 1`` on the surface).
    normal : (3,) outward unit normal in the base frame.
    J_phi : (n,) ``∂φ/∂q = nᵀ J_v``.
    phidot : float ``J_φ q̇``.
    Jdot_phi_qd : float ``J̇_φ q̇ = ṗᵀ ∇²φ ṗ + nᵀ J̇_v q̇``.
    """
    n = q.shape[0]
    origins, axes, _, tip, _ = chain.link_frames(R, q)
    phi, normal, hess = surface_eval(S, tip)
    Jv = chain.point_jacobian(origins, axes, tip, n - 1)
    J_phi = tmatvec(Jv, normal)
    pdot = matvec(Jv, qd)
    acc_bias = chain.point_acceleration_bias(origins, axes, tip, qd)
    return phi, normal, J_phi, dot(J_phi, qd), quad(pdot, hess, pdot) + dot(normal, acc_bias)


@njit(cache=True)
def contact_solve(H, h, tau, J_phi, Jdot_phi_qd, phi, phidot, alpha, beta):
    """Constrained acceleration and multiplier: ``(H, h, τ, J_φ, J̇_φq̇, ...) -> (q̈, λ)``.

    Satisfies ``H q̈ + h = τ + J_φᵀ λ`` and ``J_φ q̈ = −J̇_φ q̇ − 2α φ̇ − β² φ``.
    """
    Hinv_f = solve(H, tau - h)
    Hinv_Jt = solve(H, J_phi)
    inertia = dot(J_phi, Hinv_Jt)
    lam = -(dot(J_phi, Hinv_f) + Jdot_phi_qd + 2.0 * alpha * phidot + beta * beta * phi) / inertia
    return Hinv_f + Hinv_Jt * lam, lam


@njit(cache=True)
def impact_map(H, J_phi, qd):
    """Inelastic impact ``q̇⁺ = (I − H⁻¹J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φ) q̇⁻``.

    Zeroes the normal tool velocity and changes the momentum ``H q̇`` only along ``J_φᵀ``.
    """
    Hinv_Jt = solve(H, J_phi)
    return qd - Hinv_Jt * (dot(J_phi, qd) / dot(J_phi, Hinv_Jt))
