"""The rigid-contact plant: eq. (1)-(2) integrated by RK4 with an exact multiplier.

State ``(q, q̇, contact)``; the torque is held (zero-order hold) over each control sample,
which the plant covers in an integer number of RK4 substeps (``t_k = k · dt``). In contact
the constraint acceleration is that of :func:`palpate.sim.contact.contact_solve` (computed
from the shared factor by :func:`palpate.sim.contact.constrained_acceleration`) with
Baumgarte terms, and after every substep the state is projected back onto ``φ = 0`` and
``J_φ q̇ = 0`` (mass-weighted), which keeps ``|φ|`` at round-off level.

Unilateral contact: when the multiplier turns negative the tool leaves the surface. With
``on_separation = STOP`` the rollout stops and reports it; with ``FREE`` the plant continues
in free motion, detects re-contact (``φ ≤ 0`` at the end of a substep), projects onto the
surface and applies the inelastic impact map.

Speed: the compiled loop keeps the state in a :class:`PlantWork` and updates it in place.
Everything of eq. (1)-(2) that does not depend on τ (``H`` and its LDLᵀ factor, ``h``,
the contact terms, ``H⁻¹J_φᵀ`` and ``J_φH⁻¹J_φᵀ``) is evaluated once per state and kept
with it: the first RK4 stage of a substep, the separation check before it, the multiplier
logged after it, the projection's Newton step and the impact map all reuse that
evaluation, so each acceleration costs one triangular solve. The public functions below
are wrappers around the same kernels and give bit-identical results.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import allocating, inplace
from palpate.robots import chain
from palpate.robots.chain import ChainParams, ChainWork
from palpate.sim.contact import (
    constrained_acceleration,
    constraint_inertia_into,
    impact_from,
    surface_position_into,
    surface_velocity,
)
from palpate.small import copy_vector, ldl_solve_inplace
from palpate.surfaces import SurfaceParams

STOP = 0
FREE = 1

FREE_MOTION = 0
IN_CONTACT = 1

# entries of PlantWork.terms
PHI = 0
PHIDOT = 1
JDOT_PHI_QD = 2
INERTIA = 3

PROJECTION_TOL = 1e-14  # |φ| [m] at which the position projection stops


class RigidPlantParams(NamedTuple):
    """Frozen parameters of the rigid plant."""

    robot: ChainParams
    surface: SurfaceParams
    dt: float  # substep [s]
    alpha: float  # Baumgarte velocity gain [1/s]
    beta: float  # Baumgarte position gain [1/s]
    project: bool  # project onto the constraint after each substep
    on_separation: int  # STOP or FREE
    torque_limit: np.ndarray  # (n,) saturation [N m] (inf: none)


class PlantState(NamedTuple):
    """Ground truth of the plant (never given to the controller)."""

    q: np.ndarray
    qd: np.ndarray
    contact: int  # IN_CONTACT or FREE_MOTION


class PlantWork(NamedTuple):
    """The plant state, updated in place, with its evaluation and the integrator's scratch.

    ``chain`` .. ``g`` hold the τ-independent terms of eq. (1)-(2) at the last evaluated
    state (see :func:`evaluate_into`); ``φ̇`` and ``J̇_φ q̇`` in ``terms`` are valid only
    when that evaluation was in contact.
    """

    q: np.ndarray  # (n,) joint positions
    qd: np.ndarray  # (n,) joint velocities
    tau: np.ndarray  # (n,) held torque, saturated
    chain: ChainWork  # frames and bodies at the evaluated configuration
    H: np.ndarray  # (n, n) inertia matrix
    h: np.ndarray  # (n,) N(q, q̇)
    normal: np.ndarray  # (3,) outward unit normal at the tool point
    hess: np.ndarray  # (3, 3) distance Hessian at the tool point
    J_phi: np.ndarray  # (n,) constraint Jacobian nᵀ J_v
    terms: np.ndarray  # (4,) φ, φ̇, J̇_φ q̇, J_φ H⁻¹ J_φᵀ
    M: np.ndarray  # (n, n) LDLᵀ factor of H
    g: np.ndarray  # (n,) H⁻¹ J_φᵀ
    a1: np.ndarray  # (n,) RK4: acceleration at the state
    qs: np.ndarray  # (n,) RK4: stage positions
    vs: np.ndarray  # (n,) RK4: stage velocities
    acc: np.ndarray  # (n,) RK4: stage acceleration
    sum_v: np.ndarray  # (n,) RK4: q̇ + 2 v2 + 2 v3 + v4 so far
    sum_a: np.ndarray  # (n,) RK4: a1 + 2 a2 + 2 a3 + a4 so far


@allocating
def plant_work(n):
    """A zeroed :class:`PlantWork` for an ``n``-joint robot."""
    return PlantWork(np.zeros(n), np.zeros(n), np.zeros(n), chain.chain_work(n),
                     np.zeros((n, n)), np.zeros(n), np.zeros(3), np.zeros((3, 3)), np.zeros(n),
                     np.zeros(4), np.zeros((n, n)), np.zeros(n), np.zeros(n), np.zeros(n),
                     np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))


@inplace
def saturate_into(tau, limit, out, n):
    """Clip each torque to ``±limit`` into ``out`` (NaN stays NaN, as in NumPy)."""
    for i in range(n):
        v = tau[i]
        if v < -limit[i]:
            v = -limit[i]
        elif v > limit[i]:
            v = limit[i]
        out[i] = v


@allocating
def saturate(tau, limit):
    """Clip each torque to ``±limit``."""
    out = np.empty(tau.shape[0])
    saturate_into(tau, limit, out, tau.shape[0])
    return out


@inplace
def _position_terms(R, S, C, q, H, normal, hess, J_phi, M, g, terms):
    """The *position evaluation* at ``q``: frames and bodies in ``C``, ``H`` and its LDLᵀ
    factor ``M``, ``J_v``, ``φ``, ``n``, ``∇²φ``, ``J_φ``, ``g = H⁻¹J_φᵀ`` and
    ``J_φ g``; returns ``φ``."""
    chain.frames_into(R, q, C)
    chain.bodies_into(R, C)
    chain.mass_matrix_into(R, C, H)
    chain.tip_jacobian_into(R, C)
    phi = surface_position_into(R, S, C, normal, hess, J_phi)
    terms[INERTIA] = constraint_inertia_into(H, J_phi, M, g, len(R.joint_ids))
    terms[PHI] = phi
    return phi


@inplace
def _velocity_terms(R, C, qd, contact, normal, hess, J_phi, h, terms):
    """The *velocity evaluation* at ``q̇`` (position terms in place): ``h = N(q, q̇)`` and,
    in contact, ``φ̇`` and ``J̇_φ q̇``."""
    chain.newton_euler_into(R, C, qd, C.zero, True, h)
    if contact == IN_CONTACT:
        terms[PHIDOT], terms[JDOT_PHI_QD] = surface_velocity(R, C, normal, hess, J_phi, qd)


@allocating
def _evaluate_position(P, W, q):
    """:func:`_position_terms` on ``W``; returns ``φ``."""
    return _position_terms(P.robot, P.surface, W.chain, q, W.H, W.normal, W.hess, W.J_phi, W.M,
                           W.g, W.terms)


@allocating
def evaluate_into(P, W, q, qd, contact):
    """Everything of eq. (1)-(2) at ``(q, q̇)`` that does not depend on τ, into ``W``."""
    _evaluate_position(P, W, q)
    _velocity_terms(P.robot, W.chain, qd, contact, W.normal, W.hess, W.J_phi, W.h, W.terms)


@allocating
def accelerations_from(P, W, tau, contact, qdd):
    """:func:`accelerations` at the state evaluated in ``W``: ``q̈`` into ``qdd``; returns λ."""
    return _accelerations(W.M, W.g, W.h, W.J_phi, W.terms, tau, contact, P.alpha, P.beta, qdd,
                          len(P.robot.joint_ids))


@inplace
def _accelerations(M, g, h, J_phi, terms, tau, contact, alpha, beta, qdd, n):
    """``q̈`` of eq. (1) into ``qdd`` and λ (0 in free motion) from the τ-independent terms."""
    if contact == IN_CONTACT:
        return constrained_acceleration(M, g, terms[INERTIA], h, tau, J_phi, terms[JDOT_PHI_QD],
                                        terms[PHI], terms[PHIDOT], alpha, beta, qdd, n)
    for i in range(n):
        qdd[i] = tau[i] - h[i]
    ldl_solve_inplace(M, qdd, n)
    return 0.0


@allocating
def accelerations(P, q, qd, tau, contact):
    """``(q̈, λ)`` of eq. (1): constrained when in contact, free (λ = 0) otherwise."""
    n = q.shape[0]
    W = plant_work(n)
    evaluate_into(P, W, q, qd, contact)
    qdd = np.empty(n)
    lam = accelerations_from(P, W, tau, contact, qdd)
    return qdd, lam


@inplace
def _project(R, S, C, q, qd, H, normal, hess, J_phi, M, g, terms):
    """Mass-weighted projection of ``(q, q̇)`` onto ``φ = 0`` and ``J_φ q̇ = 0`` in place,
    position-evaluated at ``q`` on entry and at the projected ``q`` on return.

    Newton steps ``Δq = −H⁻¹J_φᵀ φ / (J_φH⁻¹J_φᵀ)`` on ``φ(q) = 0`` (from the drift of one
    substep, about 1e-12 m, one step lands at round-off), then the impact map on ``q̇``.
    """
    phi = terms[PHI]
    n = len(R.joint_ids)
    for _ in range(3):
        scale = phi / terms[INERTIA]
        moved = False
        for i in range(n):
            q_new = q[i] - g[i] * scale
            # (an exact zero may have flipped its sign, which == does not see)
            moved = moved or q_new != q[i] or q_new == 0.0
            q[i] = q_new
        # a step below round-off leaves q, and so the evaluation, unchanged
        if not moved:
            break
        phi = _position_terms(R, S, C, q, H, normal, hess, J_phi, M, g, terms)
        if abs(phi) < PROJECTION_TOL:
            break
    impact_from(g, terms[INERTIA], J_phi, qd, qd, n)  # J_φ q̇ = 0


@allocating
def _project_into(P, W):
    """:func:`_project` on ``(W.q, W.q̇)``."""
    _project(P.robot, P.surface, W.chain, W.q, W.qd, W.H, W.normal, W.hess, W.J_phi, W.M, W.g,
             W.terms)


@allocating
def project_onto_constraint(P, q, qd):
    """Mass-weighted projection onto ``φ(q) = 0`` (Newton) and ``J_φ q̇ = 0``."""
    n = q.shape[0]
    W = plant_work(n)
    copy_vector(q, W.q, n)
    copy_vector(qd, W.qd, n)
    _evaluate_position(P, W, W.q)
    _project_into(P, W)
    return W.q, W.qd


@allocating
def load_into(P, W, state, tau):
    """Copy a state and the saturated torque into ``W`` and evaluate it (the start of every
    in-place run: the public steps here and :func:`palpate.loop.rollout`)."""
    n = len(P.robot.joint_ids)
    copy_vector(state.q, W.q, n)
    copy_vector(state.qd, W.qd, n)
    saturate_into(tau, P.torque_limit, W.tau, n)
    evaluate_into(P, W, W.q, W.qd, state.contact)


@allocating
def plant_step(P, state, tau):
    """Advance one substep ``dt`` with the torque ``τ`` held; returns the new state."""
    W = plant_work(state.q.shape[0])
    load_into(P, W, state, tau)
    contact, _, _ = sample_step_into(P, W, state.contact, 1, False)
    return PlantState(W.q, W.qd, contact)


@allocating
def contact_force_from(P, W, contact):
    """True multiplier λ at the state evaluated in ``W`` for the torque ``W.tau``."""
    if contact == IN_CONTACT:
        return accelerations_from(P, W, W.tau, contact, W.acc)
    return 0.0


@allocating
def contact_force(P, state, tau):
    """True multiplier ``λ`` at the state for the held torque (0 in free motion)."""
    W = plant_work(state.q.shape[0])
    load_into(P, W, state, tau)
    return contact_force_from(P, W, state.contact)


@inplace
def sample_step_into(P, W, contact, substeps, check_separation):
    """``substeps`` RK4 substeps of the state in ``W`` (evaluated there), torque ``W.tau``:
    :func:`sample_step` in place (``check_separation``) or :func:`plant_step` (not).

    The evaluations (:func:`_position_terms`, :func:`_velocity_terms`), the accelerations
    and the projection are inlined into this one function (``inline="always"``): a numba
    call passes every array of its NamedTuple arguments by value (about 0.05-0.25 µs for
    ``(P, W)``), which would cost as much as the arithmetic of a 3-joint evaluation.

    Compiled without numba's reference counting (``_nrt=False``; it allocates nothing and
    returns no array): the counts on the arrays of ``P`` and ``W`` that numba keeps around
    the inlined kernels cost more than their arithmetic (1.5 instead of 3.3 µs per sample,
    measured on the paper-simulation).

    With ``check_separation`` (a sample), a negative multiplier at the start of a substep
    means separation (:func:`sample_step`); without (:func:`plant_step`), the contact mode
    is kept. Returns ``(contact, lam, separated)`` with λ at the end (0 in free motion);
    ``W`` ends evaluated at the new state (on a STOP separation, at the unchanged state).
    """
    R, S, C = P.robot, P.surface, W.chain
    q, qd, tau = W.q, W.qd, W.tau
    H, h, normal, hess, J_phi, terms, M, g = W.H, W.h, W.normal, W.hess, W.J_phi, W.terms, W.M, W.g
    a1, qs, vs, acc, sum_v, sum_a = W.a1, W.qs, W.vs, W.acc, W.sum_v, W.sum_a
    alpha, beta, dt = P.alpha, P.beta, P.dt
    n = len(R.joint_ids)
    separated = False
    for _ in range(substeps):
        lam = _accelerations(M, g, h, J_phi, terms, tau, contact, alpha, beta, a1, n)
        if check_separation and contact == IN_CONTACT and lam < 0.0:
            separated = True
            if P.on_separation == STOP:
                return contact, lam, separated
            contact = FREE_MOTION
            _accelerations(M, g, h, J_phi, terms, tau, contact, alpha, beta, a1, n)
        # --- classical RK4; stage k evaluates at (q + c_k dt v_{k−1}, q̇ + c_k dt a_{k−1}),
        # and the sums accumulate in the order of q̇ + 2 v2 + 2 v3 + v4
        for stage in range(3):
            step = dt if stage == 2 else 0.5 * dt
            for i in range(n):
                if stage == 0:
                    qs[i] = q[i] + step * qd[i]
                    vs[i] = qd[i] + step * a1[i]
                else:
                    qs[i] = q[i] + step * vs[i]
                    vs[i] = qd[i] + step * acc[i]
            _position_terms(R, S, C, qs, H, normal, hess, J_phi, M, g, terms)
            _velocity_terms(R, C, vs, contact, normal, hess, J_phi, h, terms)
            _accelerations(M, g, h, J_phi, terms, tau, contact, alpha, beta, acc, n)
            for i in range(n):
                if stage == 0:
                    sum_v[i] = qd[i] + 2.0 * vs[i]
                    sum_a[i] = a1[i] + 2.0 * acc[i]
                elif stage == 1:
                    sum_v[i] = sum_v[i] + 2.0 * vs[i]
                    sum_a[i] = sum_a[i] + 2.0 * acc[i]
        sixth = dt / 6.0
        for i in range(n):
            q[i] = q[i] + sixth * (sum_v[i] + vs[i])
            qd[i] = qd[i] + sixth * (sum_a[i] + acc[i])
        phi = _position_terms(R, S, C, q, H, normal, hess, J_phi, M, g, terms)
        # in contact: back onto φ = 0; in free motion φ ≤ 0 is a re-contact, put back on
        # the surface with an inelastic impact
        if (contact == IN_CONTACT and P.project) or (contact == FREE_MOTION and phi <= 0.0):
            _project(R, S, C, q, qd, H, normal, hess, J_phi, M, g, terms)
            contact = IN_CONTACT
        _velocity_terms(R, C, qd, contact, normal, hess, J_phi, h, terms)
    lam = 0.0
    if contact == IN_CONTACT:
        lam = _accelerations(M, g, h, J_phi, terms, tau, contact, alpha, beta, acc, n)
    return contact, lam, separated


@allocating
def sample_step(P, state, tau, substeps):
    """Advance one control sample (``substeps`` RK4 steps, torque held).

    Returns ``(state, lam, separated)``: the multiplier at the end of the sample and
    whether the tool left the surface during it (λ < 0 in contact).
    """
    W = plant_work(state.q.shape[0])
    load_into(P, W, state, tau)
    contact, lam, separated = sample_step_into(P, W, state.contact, substeps, True)
    return PlantState(W.q, W.qd, contact), lam, separated


def total_energy(robot, state: PlantState) -> float:
    """Kinetic plus gravitational energy of a plant state (for energy-balance checks)."""
    H = chain.mass_matrix(robot, state.q)
    return float(0.5 * state.qd @ H @ state.qd + chain.potential_energy(robot, state.q))
