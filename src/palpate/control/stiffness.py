"""Online estimate of a soft surface's stiffness and damping, and the force loop scheduled on
it (issue 23, item 2; ``controller.stiffness_adaptation``).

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

from palpate._jit import fused, inplace
from palpate.control import phases
from palpate.control.stages import estimate_reader
from palpate.robots import chain


class RlsState(NamedTuple):
    """The estimator's state: parameters and covariance, updated in place."""

    theta: np.ndarray  # (3,) k [N/m], c [N s/m], b [N]
    P: np.ndarray  # (3, 3) covariance
    gain: np.ndarray  # (3,) scratch: the update's gain P φ / (ρ + φᵀ P φ)
    loss: np.ndarray  # (2,) the fit's residual sum of squares [N²] and its samples, forgotten


def rls_state(k0: float, c0: float = 0.0, p0: float = 1e6) -> RlsState:
    """A fresh estimator at ``k0``, ``c0`` (offset 0) with covariance ``p0 I`` (large: the
    first samples decide)."""
    return RlsState(np.array([k0, c0, 0.0]), np.eye(3) * p0, np.zeros(3), np.zeros(2))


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
    # the weighted least squares' residual sum, a priori error times a posteriori error
    S.loss[0] = forget * S.loss[0] + error * error * forget / denom
    S.loss[1] = forget * S.loss[1] + 1.0
    for i in range(3):
        theta[i] = theta[i] + gain[i] * error / denom
    for i in range(3):
        for j in range(3):
            P[i, j] = (P[i, j] - gain[i] * gain[j] / denom) / forget
    return error


TANGENTIAL_RATIO = 3.0
"""The stage learns while the tangential speed is below this multiple of the normal one
(or below ``still_speed``): the drift ε v_t of δ̂ from an error ε of Ĵ_φx stays small."""


class StiffnessParams(NamedTuple):
    """The stiffness stage's frozen parameters (``ControllerParams.stiffness``; without the
    stage, :data:`~palpate.control.stages.NO_STAGE`, the force loop is the paper's)."""

    forget: float  # ρ of the RLS, per sample
    max_trace: float  # the covariance trace above which the forgetting stops
    p0: float  # the covariance at a touch
    k0: float  # the prior k [N/m] at a touch
    k_min: float  # the scheduling's bounds on k̂ [N/m]
    k_max: float
    k_ref: float  # the stiffness the scenario's k_Fi was tuned for [N/m] (rigid: large)
    still_speed: float  # [m/s] the RLS learns only while the tangential speed is below it
    learn_samples: int  # ... and for this many samples after each touch (then k̂ is held)
    exponent: float  # the force integral's rate scales as (k̂ / k_ref)^exponent, at most 1
    track: int = 0  # 1: after the window k̂ follows a flat face's field (field_estimate)


class StiffnessBuffers(NamedTuple):
    """The stiffness stage's state, updated in place (scalars as arrays of shape (1,)); its
    first four fields are those of :class:`RlsState` (flat: one level of arrays)."""

    theta: np.ndarray  # (3,) k [N/m], c [N s/m], b [N]
    P: np.ndarray  # (3, 3) covariance
    gain: np.ndarray  # (3,) scratch of the update
    loss: np.ndarray  # (2,) the fit's residual sum of squares [N²] and its samples
    x_prev: np.ndarray  # (m,) the task coordinates at the last sample
    delta: np.ndarray  # (1,) δ̂: the tool's displacement along −Ĵ_φx since the touch [m]
    k_hat: np.ndarray  # (1,) k̂ [N/m] (NaN outside contact)
    scale: np.ndarray  # (1,) the force integral's rate factor of the last sample
    samples: np.ndarray  # (1,) int64: the contact samples since the touch
    x_touch: np.ndarray  # (m,) the task coordinates at the touch (field tracking's origin)


def stiffness_buffers(m: int = 6, k0: float = 1e4, p0: float = 1e6) -> StiffnessBuffers:
    """A fresh stage state for ``m`` task coordinates."""
    return StiffnessBuffers(*rls_state(k0, 0.0, p0), np.zeros(m), np.zeros(1),
                            np.array([np.nan]), np.ones(1), np.zeros(1, dtype=np.int64),
                            np.zeros(m))


def stiffness_state(Q: StiffnessParams, robot, q0: np.ndarray) -> StiffnessBuffers:
    """The stage's state at the start pose ``q0`` of the controller's model ``robot`` (a
    touch resets the estimate; until then it tracks the tool)."""
    S = stiffness_buffers(robot.task_rows.shape[0], Q.k0, Q.p0)
    S.x_prev[:] = chain.forward_kinematics(robot, q0)
    return S


k_estimate = estimate_reader(StiffnessBuffers, "k_hat", """``k̂`` held in the stiffness
stage's state ``S`` [N/m] (NaN outside contact); NaN without the stage.""")


@fused
def rls_reset(S, k0, p0):
    """The estimator at a touch: θ = (k0, 0, 0), P = p0 I."""
    for i in range(3):
        S.theta[i] = 0.0
        for j in range(3):
            S.P[i, j] = p0 if i == j else 0.0
    S.theta[0] = k0
    S.loss[0] = 0.0
    S.loss[1] = 0.0


@fused
def schedule(Q, k_hat):
    """The force integral's rate factor ``min(1, (k̂/k_ref)^exponent)`` with k̂ clipped to
    ``[k_min, k_max]``: on a surface of stiffness k the arm on it is a mass on a spring of
    natural frequency √(k/m), and the integral loop of (34) is stable only for
    ``k_Fi < 2 ζ √(k/m)`` (``docs/soft.md``)."""
    k = min(max(k_hat, Q.k_min), Q.k_max)
    return min(1.0, (k / Q.k_ref) ** Q.exponent)


IDENTIFIED_SD_REL = 0.25
"""k̂ is identified once its standard deviation is below this share of it."""


@fused
def k_variance(S):
    """The variance of k̂ [(N/m)²]: the RLS covariance ``P₀₀`` (that of unit residuals)
    times the fit's residual variance (its forgotten residual sum over its samples less the
    three parameters); infinite before three samples."""
    dof = S.loss[1] - 3.0
    return S.P[0, 0] * S.loss[0] / dof if dof > 0.0 else np.inf


@fused
def identified(Q, k_hat, var_k):
    """Whether ``k̂`` is identified: a plausible stiffness in ``[k_min, k_max]`` whose
    standard deviation ``√var_k`` is below ``IDENTIFIED_SD_REL k̂``. One that is not (at the
    touch, from the prior; on a rigid surface, where δ̂ barely moves and the force changes
    that it does not explain turn k̂ to anything, even negative) leaves (34) the paper's:
    :func:`stiffness_factor` is then 1, never the slow rate of a clipped ``k_min``."""
    return Q.k_min <= k_hat <= Q.k_max and var_k <= (IDENTIFIED_SD_REL * k_hat) ** 2


@fused
def stiffness_factor(Q, k_hat, var_k):
    """The rate factor on ΔF̄ of (34): :func:`schedule` of an :func:`identified` k̂, else 1
    (the paper's law)."""
    return schedule(Q, k_hat) if identified(Q, k_hat, var_k) else 1.0


@inplace
def stiffness_stage_into(Q, S, J_hat, x, J, qd_hat, phase, event, lam_hat, m, n):
    """One sample of the stiffness stage; returns the factor on the rate of ΔF̄ (34).

    δ̂ accumulates the tool's displacement along −Ĵ_φx (the reading's task coordinates ``x``
    sample to sample, so sliding along a curved surface adds nothing), δ̂' is −Ĵ_φx J q̂2
    (the observer's velocity); the RLS fits ``λ̂ = k δ̂ + c δ̂' + b`` from the touch on.
    Reads joint readings and the controller's own estimates only."""
    if event == phases.ENTERED_CONTACT:
        rls_reset(S, Q.k0, Q.p0)
        S.delta[0] = 0.0
        S.samples[0] = 0
        for i in range(m):
            S.x_prev[i] = x[i]
            S.x_touch[i] = x[i]
    if phase != phases.CONTACT:
        for i in range(m):
            S.x_prev[i] = x[i]
        S.k_hat[0] = np.nan
        S.scale[0] = 1.0
        return 1.0
    step = 0.0
    rate = 0.0
    speed2 = 0.0
    for i in range(m):
        step -= J_hat[i] * (x[i] - S.x_prev[i])
        S.x_prev[i] = x[i]
        v = 0.0
        for j in range(n):
            v += J[i, j] * qd_hat[j]
        rate -= J_hat[i] * v
        speed2 += v * v
    S.delta[0] += step
    # sliding, an error ε of Ĵ_φx turns the tangential speed v_t into a drift ε v_t of δ̂
    # that no force change explains: the estimate learns at (near) rest or while the normal
    # motion dominates (v_t < TANGENTIAL_RATIO |δ̂'|: a soft touch), while the touch's
    # force ramp excites it, and holds k̂ after (at a constant force k is not identifiable
    # and the drift would turn k̂ to anything, even negative), or with Q.track reads it off
    # the force and the penetration below the touch's plane (field_estimate)
    S.samples[0] += 1
    if (S.samples[0] <= Q.learn_samples
            and speed2 - rate * rate < Q.still_speed * Q.still_speed
            + (TANGENTIAL_RATIO * rate) ** 2):
        rls_update(S, S.delta[0], rate, lam_hat, Q.forget, Q.max_trace)
    if Q.track and S.samples[0] > Q.learn_samples:
        S.k_hat[0] = field_estimate(S, J_hat, x, rate, lam_hat, m)
    else:
        S.k_hat[0] = S.theta[0]
    # the RLS's covariance judges the fit behind either estimate
    S.scale[0] = stiffness_factor(Q, S.k_hat[0], k_variance(S))
    return S.scale[0]


FIELD_MIN_DEPTH = 1e-6
"""[m] Field tracking holds k̂ where the referenced penetration is below this (the tool
at or above the face's plane: no stiffness to read)."""


@fused
def field_estimate(S, J_hat, x, rate, lam_hat, m):
    """k̂ of a flat face's stiffness field at the tool (``controller.stiffness_field =
    "plane"``): ``(λ̂ − ĉ δ̂') / δ`` with the penetration ``δ = Ĵ_φx (x_touch − x) + b̂/k̂``
    referenced to the face's plane found at the touch (``b̂/k̂``: the depth at the touch
    that the window's fit of ``λ̂ = k δ̂ + c δ̂' + b`` found), not accumulated sample to
    sample: an error ε of Ĵ_φx then costs ε times the distance from the touch, not the
    integral of ε v_t along the path. Held where ``δ`` is below :data:`FIELD_MIN_DEPTH` or
    the window's k̂ is not positive."""
    k_touch = S.theta[0]
    if not k_touch > 0.0:
        return S.k_hat[0]
    depth = S.theta[2] / k_touch
    for i in range(m):
        depth += J_hat[i] * (S.x_touch[i] - x[i])
    if not depth > FIELD_MIN_DEPTH:
        return S.k_hat[0]
    return (lam_hat - S.theta[1] * rate) / depth


# --- the hook the stiffness stage fills (palpate.control.controller) --------------------
@fused
def stiffness_rate_factor(Q, P, W, B, t, y, m, n):
    """The stage one sample on (:func:`stiffness_stage_into`) at the step's estimates, with
    ``B.lam_hat`` this sample's λ̂; returns the factor on ΔF̄'s rate. A touch is the phase
    machine's: ``CONTACT`` entered at this sample (its clock still at 0), the event
    :data:`~palpate.control.phases.ENTERED_CONTACT`."""
    phase = B.phase.phase[0] if P.phases.enabled else phases.CONTACT
    touched = P.phases.enabled and phase == phases.CONTACT and B.phase.since[0] == 0.0
    event = phases.ENTERED_CONTACT if touched else phases.NO_EVENT
    return stiffness_stage_into(Q, B.stiffness, B.J_hat, B.x, W.J, B.xhat[1], phase, event,
                                B.lam_hat[0], m, n)


HOOKS = {"force_rate_factor": stiffness_rate_factor}
"""The hooks of :mod:`palpate.control.controller` this stage fills, by name."""
