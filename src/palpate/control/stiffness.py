"""Online estimate of a soft surface's stiffness and damping (issue 23, item 2: a building
block, not yet called by the controller).

The contact force of a Kelvin–Voigt surface is ``λ = k δ + c δ̇`` (:mod:`palpate.sim.
soft_contact`). From joint readings only, the controller knows the penetration up to an
offset: ``δ̂`` is the tool's displacement along the estimated normal since the touch, which
at the touch was already ``λ_touch / k`` deep. With the force estimate ``λ̂`` (eq. (23)) the
regression is then

``λ̂ = k δ̂ + c δ̂' + b``,  regressor ``φ = (δ̂, δ̂', 1)``, parameters ``θ = (k, c, b)``,

solved by recursive least squares with exponential forgetting ``ρ`` (a window of about
``T / (1 − ρ)`` seconds), so that a stiffness that changes along the path (a stiffness field)
is tracked. ``k`` is identifiable only while the force varies (a touch, a ramp, a changing
λ_d): at a constant force the covariance would grow without bound under forgetting
("wind-up"), so the forgetting stops while the covariance's trace is above ``max_trace``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import inplace


class RlsState(NamedTuple):
    """The estimator's state: parameters and covariance, updated in place."""

    theta: np.ndarray  # (3,) k [N/m], c [N s/m], b [N]
    P: np.ndarray  # (3, 3) covariance
    gain: np.ndarray  # (3,) scratch: the update's gain P φ / (ρ + φᵀ P φ)


def rls_state(k0: float, c0: float = 0.0, p0: float = 1e6) -> RlsState:
    """A fresh estimator at ``k0``, ``c0`` (offset 0) with covariance ``p0 I`` (large: the
    first samples decide)."""
    return RlsState(np.array([k0, c0, 0.0]), np.eye(3) * p0, np.zeros(3))


@inplace
def rls_update(S, delta, rate, force, forget, max_trace):
    """One RLS step on ``force ≈ k delta + c rate + b`` with forgetting ``forget`` ∈ (0, 1]
    while ``trace(P) < max_trace`` (1 above it: no wind-up at constant force); returns the
    prediction error before the update [N]."""
    phi0, phi1, phi2 = delta, rate, 1.0
    P, theta, gain = S.P, S.theta, S.gain
    for i in range(3):
        gain[i] = P[i, 0] * phi0 + P[i, 1] * phi1 + P[i, 2] * phi2
    info = phi0 * gain[0] + phi1 * gain[1] + phi2 * gain[2]
    error = force - (theta[0] * phi0 + theta[1] * phi1 + theta[2] * phi2)
    if not P[0, 0] + P[1, 1] + P[2, 2] < max_trace:
        forget = 1.0
    denom = forget + info
    for i in range(3):
        theta[i] = theta[i] + gain[i] * error / denom
    for i in range(3):
        for j in range(3):
            P[i, j] = (P[i, j] - gain[i] * gain[j] / denom) / forget
    return error
