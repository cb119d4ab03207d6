"""Contact-force estimate (23) and surface-normal estimator (24)-(26).

Both read the observer's ``ẑ1``. By (22), ``J_φxᵀ λ = J⁻ᵀ H z1``: the task-space force
vector ``f̂ = J⁻ᵀ(q1) H(q1) ẑ1`` points along the outward normal with magnitude λ (with
palpate's convention: outward ``∇φ``, ``λ ≥ 0`` the push on the surface).

* (23): ``λ̂ = ‖f̂‖``. It cannot see the sign of λ: after a contact loss (λ < 0) the
  force integral of (34) turns into positive feedback. The documented option ``signed``
  uses ``λ̂_s = Ĵ_φx f̂`` instead.
* (24)-(26): ``d/dt Ĵ_φxᵀ = γ/(λ̂ + ε) Q̂x f̂`` with ``Q̂x = I − Ĵ_φxᵀ Ĵ_φx``; the norm of
  ``Ĵ_φx`` is invariant (25) in continuous time, and renormalized after each Euler step
  against numerical drift.
* Remark 3.1 variant (``variant = LOWPASS``): without ``Q̂x`` the estimator is a filtered
  force direction; palpate reads it as ``d/dt Ĵ = γ (f̂/(λ̂ + ε) − Ĵ)`` (a first-order
  low-pass of the unit force direction) followed by normalization.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from palpate.robots import chain
from palpate.small import dot, matvec, solve

PROJECTED = 0  # eq. (24) with Q̂x
LOWPASS = 1  # Remark 3.1 reading


@njit(cache=True)
def force_vector(robot, q, zhat1):
    """``f̂ = J⁻ᵀ(q) H(q) ẑ1`` (eq. (22) with the estimate)."""
    H = chain.mass_matrix(robot, q)
    J = chain.jacobian(robot, q)
    return solve(J.T.copy(), matvec(H, zhat1))


@njit(cache=True)
def force_estimate(f_hat, J_hat, signed):
    """``λ̂`` of eq. (23) (``‖f̂‖``), or the signed ``Ĵ_φx f̂``."""
    if signed:
        return dot(J_hat, f_hat)
    return np.sqrt(dot(f_hat, f_hat))


@njit(cache=True)
def normal_rate(f_hat, lam_hat, J_hat, gamma, eps, variant):
    """``d/dt Ĵ_φxᵀ`` of eq. (24) (or its Remark 3.1 variant)."""
    scale = gamma / (abs(lam_hat) + eps)
    if variant == LOWPASS:
        return scale * f_hat - gamma * J_hat
    # Q̂x f̂ with Q̂x = I − Ĵ_φxᵀ Ĵ_φx (eq. (26))
    return scale * (f_hat - J_hat * dot(J_hat, f_hat))


@njit(cache=True)
def normal_step(J_hat, rate, T):
    """Forward-Euler step of the normal estimate, renormalized (‖Ĵ_φx‖ = 1, eq. (25))."""
    J_new = J_hat + T * rate
    return J_new / np.sqrt(dot(J_new, J_new))
