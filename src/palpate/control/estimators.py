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

from palpate._jit import fused
from palpate.robots import chain
from palpate.small import dot, solve_inplace

PROJECTED = 0  # eq. (24) with Q̂x
LOWPASS = 1  # Remark 3.1 reading


@fused
def force_vector_into(H, J, zhat1, M, out, n):
    """``f̂ = J⁻ᵀ H ẑ1`` into ``out`` from ``H(q)`` and ``J(q)``; ``M`` (n, n) is scratch."""
    for r in range(n):
        s = 0.0
        for c in range(n):
            M[r, c] = J[c, r]
            s += H[r, c] * zhat1[c]
        out[r] = s
    solve_inplace(M, out, n)


def force_vector(robot, q, zhat1):
    """``f̂ = J⁻ᵀ(q) H(q) ẑ1`` (eq. (22) with the estimate)."""
    n = q.shape[0]
    out = np.empty(n)
    force_vector_into(chain.mass_matrix(robot, q), chain.jacobian(robot, q), zhat1,
                      np.empty((n, n)), out, n)
    return out


@fused
def force_estimate(f_hat, J_hat, signed, n):
    """``λ̂`` of eq. (23) (``‖f̂‖``), or the signed ``Ĵ_φx f̂``."""
    if signed:
        return dot(J_hat, f_hat, n)
    return np.sqrt(dot(f_hat, f_hat, n))


@fused
def normal_rate_into(f_hat, lam_hat, J_hat, gamma, eps, variant, out, n):
    """:func:`normal_rate` into ``out``."""
    scale = gamma / (abs(lam_hat) + eps)
    if variant == LOWPASS:
        for i in range(n):
            out[i] = scale * f_hat[i] - gamma * J_hat[i]
        return
    # Q̂x f̂ with Q̂x = I − Ĵ_φxᵀ Ĵ_φx (eq. (26))
    along = dot(J_hat, f_hat, n)
    for i in range(n):
        out[i] = scale * (f_hat[i] - J_hat[i] * along)


def normal_rate(f_hat, lam_hat, J_hat, gamma, eps, variant):
    """``d/dt Ĵ_φxᵀ`` of eq. (24) (or its Remark 3.1 variant)."""
    out = np.empty(f_hat.shape[0])
    normal_rate_into(f_hat, lam_hat, J_hat, gamma, eps, variant, out, f_hat.shape[0])
    return out


@fused
def normal_step_into(J_hat, rate, T, out, n):
    """:func:`normal_step` into ``out`` (which may be ``J_hat`` itself)."""
    for i in range(n):
        out[i] = J_hat[i] + T * rate[i]
    norm = np.sqrt(dot(out, out, n))
    for i in range(n):
        out[i] = out[i] / norm


def normal_step(J_hat, rate, T):
    """Forward-Euler step of the normal estimate, renormalized (‖Ĵ_φx‖ = 1, eq. (25))."""
    out = np.empty(J_hat.shape[0])
    normal_step_into(J_hat, rate, T, out, J_hat.shape[0])
    return out
