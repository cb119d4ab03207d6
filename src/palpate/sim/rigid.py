"""The rigid-contact plant: eq. (1)-(2) integrated by RK4 with an exact multiplier.

State ``(q, q̇, contact)``; the torque is held (zero-order hold) over each control sample,
which the plant covers in an integer number of RK4 substeps (``t_k = k · dt``). In contact
the constraint acceleration comes from :func:`palpate.sim.contact.contact_solve` with
Baumgarte terms, and after every substep the state is projected back onto ``φ = 0`` and
``J_φ q̇ = 0`` (mass-weighted), which keeps ``|φ|`` at round-off level.

Unilateral contact: when the multiplier turns negative the tool leaves the surface. With
``on_separation = STOP`` the rollout stops and reports it; with ``FREE`` the plant continues
in free motion, detects re-contact (``φ ≤ 0`` at the end of a substep), projects onto the
surface and applies the inelastic impact map.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from palpate.robots import chain
from palpate.robots.chain import ChainParams
from palpate.sim.contact import contact_solve, impact_map, surface_terms
from palpate.small import dot, solve
from palpate.surfaces import SurfaceParams

STOP = 0
FREE = 1

FREE_MOTION = 0
IN_CONTACT = 1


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


@njit(cache=True)
def saturate(tau, limit):
    """Clip each torque to ``±limit``."""
    return np.minimum(np.maximum(tau, -limit), limit)


@njit(cache=True)
def accelerations(P, q, qd, tau, contact):
    """``(q̈, λ)`` of eq. (1): constrained when in contact, free (λ = 0) otherwise."""
    H = chain.mass_matrix(P.robot, q)
    h = chain.nonlinear_effects(P.robot, q, qd)
    if contact == IN_CONTACT:
        phi, _, J_phi, phidot, jdqd = surface_terms(P.robot, P.surface, q, qd)
        return contact_solve(H, h, tau, J_phi, jdqd, phi, phidot, P.alpha, P.beta)
    return solve(H, tau - h), 0.0


@njit(cache=True)
def _rk4(P, q, qd, tau, contact, dt):
    a1, _ = accelerations(P, q, qd, tau, contact)
    q2 = q + 0.5 * dt * qd
    v2 = qd + 0.5 * dt * a1
    a2, _ = accelerations(P, q2, v2, tau, contact)
    q3 = q + 0.5 * dt * v2
    v3 = qd + 0.5 * dt * a2
    a3, _ = accelerations(P, q3, v3, tau, contact)
    q4 = q + dt * v3
    v4 = qd + dt * a3
    a4, _ = accelerations(P, q4, v4, tau, contact)
    q_new = q + dt / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4)
    qd_new = qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return q_new, qd_new


@njit(cache=True)
def project_onto_constraint(P, q, qd):
    """Mass-weighted projection onto ``φ(q) = 0`` (Newton) and ``J_φ q̇ = 0``."""
    for _ in range(3):
        phi, _, J_phi, _, _ = surface_terms(P.robot, P.surface, q, qd)
        H = chain.mass_matrix(P.robot, q)
        Hinv_Jt = solve(H, J_phi)
        q = q - Hinv_Jt * (phi / dot(J_phi, Hinv_Jt))
        if abs(phi) < 1e-14:
            break
    H = chain.mass_matrix(P.robot, q)
    _, _, J_phi, _, _ = surface_terms(P.robot, P.surface, q, qd)
    return q, impact_map(H, J_phi, qd)


@njit(cache=True)
def plant_step(P, state, tau):
    """Advance one substep ``dt`` with the torque ``τ`` held; returns the new state."""
    tau = saturate(tau, P.torque_limit)
    q, qd = _rk4(P, state.q, state.qd, tau, state.contact, P.dt)
    contact = state.contact
    if contact == IN_CONTACT:
        if P.project:
            q, qd = project_onto_constraint(P, q, qd)
    else:
        phi, _, _, _, _ = surface_terms(P.robot, P.surface, q, qd)
        if phi <= 0.0:
            # re-contact: the tool is put back on the surface, the impact is inelastic
            q, qd = project_onto_constraint(P, q, qd)
            contact = IN_CONTACT
    return PlantState(q, qd, contact)


@njit(cache=True)
def contact_force(P, state, tau):
    """True multiplier ``λ`` at the state for the held torque (0 in free motion)."""
    tau = saturate(tau, P.torque_limit)
    _, lam = accelerations(P, state.q, state.qd, tau, state.contact)
    return lam


@njit(cache=True)
def sample_step(P, state, tau, substeps):
    """Advance one control sample (``substeps`` RK4 steps, torque held).

    Returns ``(state, lam, separated)``: the multiplier at the end of the sample and
    whether the tool left the surface during it (λ < 0 in contact).
    """
    separated = False
    for _ in range(substeps):
        if state.contact == IN_CONTACT and contact_force(P, state, tau) < 0.0:
            separated = True
            if P.on_separation == STOP:
                return state, contact_force(P, state, tau), separated
            state = PlantState(state.q, state.qd, FREE_MOTION)
        state = plant_step(P, state, tau)
    return state, contact_force(P, state, tau), separated


def total_energy(robot, state: PlantState) -> float:
    """Kinetic plus gravitational energy of a plant state (for energy-balance checks)."""
    H = chain.mass_matrix(robot, state.q)
    return float(0.5 * state.qd @ H @ state.qd + chain.potential_energy(robot, state.q))
