"""The observer-based hybrid PID position / PI force control law, eqs. (29)-(34).

``τ = −K_p e1 − K_v (q̂2 − q̇_d) − Q̂ K_i ∫e1 − Ĵ_φᵀ λ_d + Ĵ_φ⁺ k_Fi ΔF̄``   (29)

with ``Ĵ_φᵀ = J(q)ᵀ Ĵ_φxᵀ`` (30; the paper prints ``J(q)``, but by (4) the transpose is
meant), ``Ĵ_φ⁺ = Ĵ_φᵀ (Ĵ_φ Ĵ_φᵀ)⁻¹`` (31), ``Q̂ = I − Ĵ_φ⁺ Ĵ_φ`` (32),
``Δλ̄ = λ̂ − λ_d`` (33) and ``ΔF̄ = ∫ Δλ̄`` (34). The term ``−Ĵ_φᵀ λ_d`` makes the tool push
with ``λ_d`` along ``−Ĵ_φx`` (into the surface); ``+Ĵ_φ⁺ k_Fi ΔF̄`` relieves the push when
the estimate exceeds the demand.

Free-motion mode (Remark 3.4, step 2): ``Q̂x ≡ I`` (``Ĵ_φx = 0``), ``λ_d = k_Fi = 0``, i.e.
a plain PID on the joints.
"""

from __future__ import annotations

import numpy as np

from palpate._jit import fused, inplace
from palpate.small import (
    copy_vector,
    dot,
    ldl_factor_into,
    ldl_solve_inplace,
    transpose_matvec_into,
)


@fused
def constraint_row_into(J, J_hat, J_phi, m, n):
    """``Ĵ_φᵀ = J(q)ᵀ Ĵ_φxᵀ`` of (30) into ``J_phi`` (n,), from the (m, n) task Jacobian
    (the tool point's ``J_v`` for a spatial arm, ``docs/spatial.md``)."""
    transpose_matvec_into(J, J_hat, J_phi, m, n)


@fused
def hybrid_torque_into(J_phi, e1, qd_hat, qd_d, int_e1, lam_d, dF, Kp, Kv, Ki, kFi,
                       free_motion, tau, n):
    """:func:`hybrid_torque` into ``tau`` from ``Ĵ_φᵀ`` of (30) in ``J_phi`` (not read in
    free motion)."""
    for i in range(n):
        tau[i] = -Kp[i] * e1[i] - Kv[i] * (qd_hat[i] - qd_d[i])
    if free_motion:
        for i in range(n):
            tau[i] = tau[i] - Ki[i] * int_e1[i]
        return
    norm2 = dot(J_phi, J_phi, n)
    along = 0.0  # Ĵ_φ K_i ∫e1
    for i in range(n):
        along += J_phi[i] * (Ki[i] * int_e1[i])
    for i in range(n):
        J_pinv = J_phi[i] / norm2  # (31)
        projected = Ki[i] * int_e1[i] - J_pinv * along  # Q̂ K_i ∫e1 with Q̂ of (32)
        tau[i] = tau[i] - projected - J_phi[i] * lam_d + J_pinv * (kFi * dF)


def hybrid_torque(J, J_hat, e1, qd_hat, qd_d, int_e1, lam_d, dF, Kp, Kv, Ki, kFi, free_motion):
    """Torque of eq. (29) from the estimate-based terms; ``J`` is the (m, n) task Jacobian
    ``J(q1)`` at the reading."""
    m, n = J.shape
    tau = np.empty(n)
    J_phi = np.zeros(n)
    constraint_row_into(J, J_hat, J_phi, m, n)
    hybrid_torque_into(J_phi, e1, qd_hat, qd_d, int_e1, lam_d, dF, Kp, Kv, Ki, kFi,
                       free_motion, tau, n)
    return tau


@inplace
def bumpless_force_integral_into(J_phi, H, L, u, tau_before, kFi, dynamic, tau, n):
    """The ``ΔF̄`` of (34) at a switch from the free-motion law to (29) that keeps the
    push of the command on the surface as it was; ``tau``, the command of (29) with
    ``ΔF̄ = 0``, receives the term ``Ĵ_φ⁺ k_Fi ΔF̄``. ``H`` is ``H(q1)``; ``L`` (n, n) and
    ``u`` (n,) are scratch.

    The push is measured as ``u · τ``: with ``dynamic`` ``u = H⁻¹ Ĵ_φᵀ``, through which the
    command sets the rigid contact's force by (63), else ``u = Ĵ_φᵀ``, the command's
    component along the constraint row. The term adds ``c k_Fi ΔF̄ / ‖Ĵ_φ‖²`` to it
    (``c = u · Ĵ_φᵀ``), so ``ΔF̄ = ‖Ĵ_φ‖² u · (τ_before − τ) / (c k_Fi)``: the switch drops
    the PD push of a reference an approach has pushed past the touch and the share of
    ``∫e1`` that (32)'s ``Q̂`` removes, and ``ΔF̄`` takes both over (0 without a force
    integral). ``docs/contact.md`` gives what each choice measured.
    """
    if kFi <= 0.0:
        return 0.0
    copy_vector(J_phi, u, n)
    if dynamic:
        ldl_factor_into(H, L, n)
        ldl_solve_inplace(L, u, n)
    norm2 = 0.0
    c = 0.0
    jump = 0.0
    for i in range(n):
        norm2 += J_phi[i] * J_phi[i]
        c += u[i] * J_phi[i]
        jump += u[i] * (tau_before[i] - tau[i])
    for i in range(n):
        tau[i] += J_phi[i] * jump / c
    return norm2 * jump / (c * kFi)


@inplace
def command_push(J_phi, H, L, u, tau, N, n):
    """The contact force the command ``τ`` holds on a rigid surface at rest along ``Ĵ_φ``,
    ``−Ĵ_φ H⁻¹ (τ − N) / (Ĵ_φ H⁻¹ Ĵ_φᵀ)`` [N] (eq. (63) without the velocity term: on a
    soft surface, the force at which the tool comes to rest); ``L`` (n, n) and ``u`` (n,)
    are scratch."""
    copy_vector(J_phi, u, n)
    ldl_factor_into(H, L, n)
    ldl_solve_inplace(L, u, n)
    c = 0.0
    push = 0.0
    for i in range(n):
        c += u[i] * J_phi[i]
        push -= u[i] * (tau[i] - N[i])
    return push / c


@inplace
def bumpless_position_integral_into(J_phi, Ki, int_e1, lam_d, kFi, dF, n):
    """Move the force loop's push into ``∫e1`` at a switch from (29) to the free-motion
    law, so that the torque stays continuous (the inverse of
    :func:`bumpless_force_integral`).

    Along ``Ĵ_φᵀ`` (29) applies ``Ĵ_φ⁺ (−‖Ĵ_φ‖² λ_d + k_Fi ΔF̄)`` and the free-motion law
    ``−Ĵ_φ⁺ a`` with ``a = Ĵ_φ K_i ∫e1``; ``∫e1 += c K_i⁻¹ Ĵ_φᵀ`` changes ``a`` by
    ``c ‖Ĵ_φ‖²`` and nothing across ``Ĵ_φᵀ``: ``c = (‖Ĵ_φ‖² λ_d − k_Fi ΔF̄ − a) / ‖Ĵ_φ‖²``.
    """
    norm2 = 0.0
    along = 0.0
    for j in range(n):
        norm2 += J_phi[j] * J_phi[j]
        along += J_phi[j] * (Ki[j] * int_e1[j])
    c = (norm2 * lam_d - kFi * dF - along) / norm2
    for j in range(n):
        int_e1[j] += c * J_phi[j] / Ki[j]
