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

import numpy as np

from palpate._jit import fused, inplace
from palpate.robots import chain
from palpate.small import copy_vector, dot, ldl_factor_into, ldl_solve_inplace
from palpate.surfaces import surface_eval_into


@fused
def constraint_jacobian_into(Jv, normal, J_phi, n):
    """``J_φ = nᵀ J_v`` (eq. (4) with ``‖J_φx‖ = 1``) into ``J_phi``."""
    for j in range(n):
        J_phi[j] = Jv[0, j] * normal[0] + Jv[1, j] * normal[1] + Jv[2, j] * normal[2]


@fused
def surface_position_into(S, tip, Jv, normal, hess, J_phi, n):
    """Position-level constraint terms at the tool point ``tip`` with its Jacobian ``Jv``.

    Writes the outward unit normal ``n`` (3,), the distance Hessian ``∇²φ`` (3, 3) and
    ``J_φ = nᵀ J_v`` (n,); returns ``φ`` at the tool point.
    """
    phi = surface_eval_into(S, tip, normal, hess)
    constraint_jacobian_into(Jv, normal, J_phi, n)
    return phi


@fused
def surface_velocity(origins, axes, tip, Jv, normal, hess, J_phi, qd, n):
    """Velocity-level constraint terms ``(φ̇, J̇_φ q̇)`` with the position terms given
    (the frames ``origins``, ``axes``, the tool point and its Jacobian ``Jv``).

    ``φ̇ = J_φ q̇`` and ``J̇_φ q̇ = ṗᵀ ∇²φ ṗ + nᵀ J̇_v q̇`` (``ṗ = J_v q̇``).
    """
    v0 = v1 = v2 = 0.0
    phidot = 0.0
    for k in range(n):
        v0 += Jv[0, k] * qd[k]
        v1 += Jv[1, k] * qd[k]
        v2 += Jv[2, k] * qd[k]
        phidot += J_phi[k] * qd[k]
    b0, b1, b2 = chain._acceleration_bias(origins, axes, tip[0], tip[1], tip[2], v0, v1, v2,
                                          qd, n)
    hv0 = hess[0, 0] * v0 + hess[0, 1] * v1 + hess[0, 2] * v2
    hv1 = hess[1, 0] * v0 + hess[1, 1] * v1 + hess[1, 2] * v2
    hv2 = hess[2, 0] * v0 + hess[2, 1] * v1 + hess[2, 2] * v2
    curvature = v0 * hv0 + v1 * hv1 + v2 * hv2
    return phidot, curvature + (normal[0] * b0 + normal[1] * b1 + normal[2] * b2)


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
    W = chain.chain_work(n)
    chain.frames_into(R, q, W)
    chain.tip_jacobian_into(R, W)
    normal = np.empty(3)
    hess = np.empty((3, 3))
    J_phi = np.empty(n)
    phi = surface_position_into(S, W.tip, W.Jv, normal, hess, J_phi, n)
    phidot, jdqd = surface_velocity(W.origins, W.axes, W.tip, W.Jv, normal, hess, J_phi, qd, n)
    return phi, normal, J_phi, phidot, jdqd


@fused
def constraint_inertia_into(H, J_phi, L, g, n):
    """The τ-independent part of (63) at one configuration: ``L`` receives the LDLᵀ factor
    of ``H``, ``g`` receives ``H⁻¹ J_φᵀ``; returns ``J_φ H⁻¹ J_φᵀ``.

    Computed once per configuration and shared by every acceleration, projection step and
    impact at it.
    """
    ldl_factor_into(H, L, n)
    copy_vector(J_phi, g, n)
    ldl_solve_inplace(L, g, n)
    return dot(J_phi, g, n)


@fused
def constrained_acceleration(L, g, inertia, h, tau, J_phi, Jdot_phi_qd, phi, phidot, alpha,
                             beta, qdd, n):
    """``q̈`` of eq. (1) into ``qdd`` and λ of eq. (63), from the terms of
    :func:`constraint_inertia_into` (``L``, ``g = H⁻¹J_φᵀ``, ``inertia = J_φ g``)."""
    for i in range(n):
        qdd[i] = tau[i] - h[i]
    ldl_solve_inplace(L, qdd, n)  # H⁻¹(τ − h)
    lam = -(dot(J_phi, qdd, n) + Jdot_phi_qd + 2.0 * alpha * phidot + beta * beta * phi) / inertia
    for i in range(n):
        qdd[i] = qdd[i] + g[i] * lam
    return lam


@inplace
def contact_solve_into(H, h, tau, J_phi, Jdot_phi_qd, phi, phidot, alpha, beta, M, g, qdd, n):
    """:func:`contact_solve` into ``qdd`` with scratch ``M`` (n, n) and ``g`` (n,); returns λ.

    On return ``M`` holds the LDLᵀ factor of ``H`` and ``g`` holds ``H⁻¹ J_φᵀ``.
    """
    inertia = constraint_inertia_into(H, J_phi, M, g, n)
    return constrained_acceleration(M, g, inertia, h, tau, J_phi, Jdot_phi_qd, phi, phidot,
                                    alpha, beta, qdd, n)


def contact_solve(H, h, tau, J_phi, Jdot_phi_qd, phi, phidot, alpha, beta):
    """Constrained acceleration and multiplier: ``(H, h, τ, J_φ, J̇_φq̇, ...) -> (q̈, λ)``.

    Satisfies ``H q̈ + h = τ + J_φᵀ λ`` and ``J_φ q̈ = −J̇_φ q̇ − 2α φ̇ − β² φ``.
    """
    n = h.shape[0]
    qdd = np.empty(n)
    lam = contact_solve_into(H, h, tau, J_phi, Jdot_phi_qd, phi, phidot, alpha, beta,
                             np.empty((n, n)), np.empty(n), qdd, n)
    return qdd, lam


@fused
def impact_from(g, inertia, J_phi, qd, out, n):
    """:func:`impact_map` from ``g = H⁻¹J_φᵀ`` and ``inertia = J_φ g`` (``out`` may be ``qd``)."""
    scale = dot(J_phi, qd, n) / inertia
    for i in range(n):
        out[i] = qd[i] - g[i] * scale


@inplace
def impact_map_into(H, J_phi, qd, M, g, out, n):
    """:func:`impact_map` into ``out`` (may be ``qd`` itself) with scratch ``M``, ``g``."""
    impact_from(g, constraint_inertia_into(H, J_phi, M, g, n), J_phi, qd, out, n)


def impact_map(H, J_phi, qd):
    """Inelastic impact ``q̇⁺ = (I − H⁻¹J_φᵀ(J_φH⁻¹J_φᵀ)⁻¹J_φ) q̇⁻``.

    Zeroes the normal tool velocity and changes the momentum ``H q̇`` only along ``J_φᵀ``.
    """
    n = qd.shape[0]
    out = np.empty(n)
    impact_map_into(H, J_phi, qd, np.empty((n, n)), np.empty(n), out, n)
    return out
