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

from numba import njit

from palpate.small import dot, tmatvec


@njit(cache=True)
def hybrid_torque(J, J_hat, e1, qd_hat, qd_d, int_e1, lam_d, dF, Kp, Kv, Ki, kFi, free_motion):
    """Torque of eq. (29) from the estimate-based terms; ``J`` is ``J(q1)`` at the reading."""
    tau = -Kp * e1 - Kv * (qd_hat - qd_d)
    if free_motion:
        return tau - Ki * int_e1
    J_phi = tmatvec(J, J_hat)  # (30), as a vector (the row Ĵ_φ transposed)
    J_pinv = J_phi / dot(J_phi, J_phi)  # (31)
    integral = Ki * int_e1
    projected = integral - J_pinv * dot(J_phi, integral)  # Q̂ K_i ∫e1 with Q̂ of (32)
    return tau - projected - J_phi * lam_d + J_pinv * (kFi * dF)
