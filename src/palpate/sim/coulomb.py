"""Coulomb friction with stick and slip at the rigid plant's point contact (issue 22).

The surface pushes the tool with ``λ n + f_t`` (``f_t`` tangent to the surface), whose
generalized force is ``J_vᵀ(λ n + f_t)`` (eq. (1) with the friction added to ``J_φᵀ λ``).
Coulomb's law with friction coefficient ``μ``:

* **slip** (the tool point slides with tangential velocity ``v_t ≠ 0``):
  ``f_t = −μ λ v̂_t``. With the friction direction ``e`` held, the normal multiplier of
  (63) becomes ``λ = −(J_φ H⁻¹(τ − h) + J̇_φ q̇ + 2α φ̇ + β² φ) / (J_φ H⁻¹ (J_φ + μ eᵀJ_v)ᵀ)``
  (:func:`slip_solve`): the friction's generalized force ``μ λ J_vᵀ e`` scales with λ.
* **stick** (``v_t = 0``): the constrained dynamics with the tangential velocity
  constraint added, ``J_c = [J_φ; Tᵀ J_v]`` (``T`` an orthonormal basis of the tangent
  plane, one vector for a planar arm, whose point moves in the plane ``z = const``, two for
  a spatial one), ``J_c q̈ = −[J̇_φ q̇ + 2α φ̇ + β² φ; Tᵀ(J̇_v q̇ + α ṗ)]``: the multipliers
  ``(λ, f_t)`` that hold the point (:func:`stick_solve`). The contact sticks while
  ``‖f_t‖ ≤ μ λ``.

Mode switches, at the ends of the plant's substeps (:func:`settle_velocity`,
:func:`settle_decide`, called by :func:`palpate.sim.rigid.settle_into`):

* slip → stick when the tangential velocity at the end of a substep no longer opposes the
  friction direction that was applied over it (``v_t · e ≥ 0``: the sliding velocity
  reached zero or reversed within the substep). The velocity is then projected onto
  ``J_c q̇ = 0`` (mass-weighted, the impact map of all the contact rows): the friction
  impulse that stops the point, which only removes kinetic energy. Without this test the
  direction ``−v̂_t`` would flip every substep around ``v ≈ 0`` (chatter);
* stick → slip when the stick multipliers leave the cone, ``‖f_t‖ > μ λ``; the substep
  that follows slides with the friction at the cone's edge in the direction of the force
  that the stick needed, ``e = f̂_t``; from then on ``e = −v̂_t``. A stick whose tangential
  speed exceeds :data:`STICK_SPEED` (after an impact from free motion, say) slides too;
* in stick the tangential velocity is projected back to zero after every substep (its
  drift, like the normal one's in :func:`palpate.sim.rigid._project`).

No energy is created: sliding friction opposes the velocity, a stuck point does no work,
and the projections are mass-weighted (they remove kinetic energy only).

``μ = 0`` is not this module: the rigid plant's :class:`palpate.sim.rigid.Data` then holds a
:class:`NoFriction`, and every hook below compiles to today's code (an overload chosen by
the type, as :func:`palpate.sim.ftsensor.measure_into`), so the frictionless plant runs the
same arithmetic at the same speed.

Limitation: in slip, ``J_φ H⁻¹(J_φ + μ eᵀJ_v)ᵀ`` may turn non-positive for a large ``μ``
and an unfavourable inertia (Painlevé's paradox); the multiplier then is not defined, and
the run's health check stops it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS, fused, inplace
from palpate.robots import chain
from palpate.sim.contact import constrained_acceleration
from palpate.small import dot, ldl_solve_inplace, solve_inplace

STICK = 0
SLIP = 1
STICK_SPEED = 1e-6  # [m/s] a tangential speed above this in stick is a slide (an impact's)


class NoFriction(NamedTuple):
    """A frictionless contact (``μ = 0``): today's kernels."""

    mu: float = 0.0


class CoulombWork(NamedTuple):
    """Coulomb friction ``μ`` at the tool point: its stick/slip state and the solver's
    scratch (the first ``1 + m`` rows of the (3, ·) buffers are used)."""

    mu: float
    plane: np.ndarray  # (3,) a planar arm's plane normal (world z); zeros for a spatial arm
    mode: np.ndarray  # (1,) int64: STICK or SLIP
    direction: np.ndarray  # (3,) unit direction of the friction force in slip
    force: np.ndarray  # (3,) the tangential force of the last solve (world frame) [N]
    v: np.ndarray  # (3,) tool-point velocity ṗ = J_v q̇ at the evaluated velocity
    bias: np.ndarray  # (3,) J̇_v q̇ at the evaluated velocity
    T: np.ndarray  # (2, 3) tangent basis (rows)
    rows: np.ndarray  # (3, n) J_c = [J_φ; Tᵀ J_v]
    G: np.ndarray  # (3, n) rows of (H⁻¹ J_cᵀ)ᵀ
    A: np.ndarray  # (3, 3) J_c H⁻¹ J_cᵀ (destroyed by the solve)
    x: np.ndarray  # (3,) right-hand side, then multipliers (λ, f_1, f_2)
    base: np.ndarray  # (n,) H⁻¹(τ − h)


def friction_work(mu: float, planar: bool, n: int) -> NoFriction | CoulombWork:
    """The friction state of a rigid plant with coefficient ``mu`` (``NoFriction`` at 0)."""
    if mu == 0.0:
        return NoFriction()
    return CoulombWork(
        mu=float(mu), plane=np.array([0.0, 0.0, 1.0]) if planar else np.zeros(3),
        mode=np.array([STICK], dtype=np.int64), direction=np.zeros(3), force=np.zeros(3),
        v=np.zeros(3), bias=np.zeros(3), T=np.zeros((2, 3)), rows=np.zeros((3, n)),
        G=np.zeros((3, n)), A=np.zeros((3, 3)), x=np.zeros(3), base=np.zeros(n))


# ---- the friction kernels (compiled only for a plant with friction) -----------------------


@inplace
def tangent_basis_into(normal, plane, T):
    """An orthonormal basis of the tangent plane at ``normal`` into the rows of ``T``;
    returns its size: 1 for a planar arm (``plane × n``), 2 otherwise."""
    if plane[0] != 0.0 or plane[1] != 0.0 or plane[2] != 0.0:
        t0 = plane[1] * normal[2] - plane[2] * normal[1]
        t1 = plane[2] * normal[0] - plane[0] * normal[2]
        t2 = plane[0] * normal[1] - plane[1] * normal[0]
        s = 1.0 / math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        T[0, 0], T[0, 1], T[0, 2] = t0 * s, t1 * s, t2 * s
        return 1
    # the world axis least aligned with n, crossed with n
    a0 = a1 = a2 = 0.0
    if abs(normal[0]) <= abs(normal[1]) and abs(normal[0]) <= abs(normal[2]):
        a0 = 1.0
    elif abs(normal[1]) <= abs(normal[2]):
        a1 = 1.0
    else:
        a2 = 1.0
    t0 = normal[1] * a2 - normal[2] * a1
    t1 = normal[2] * a0 - normal[0] * a2
    t2 = normal[0] * a1 - normal[1] * a0
    s = 1.0 / math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    t0, t1, t2 = t0 * s, t1 * s, t2 * s
    T[0, 0], T[0, 1], T[0, 2] = t0, t1, t2
    T[1, 0] = normal[1] * t2 - normal[2] * t1
    T[1, 1] = normal[2] * t0 - normal[0] * t2
    T[1, 2] = normal[0] * t1 - normal[1] * t0
    return 2


@inplace
def stick_rows_into(F, M, g, J_phi, Jv, normal, n):
    """``J_c = [J_φ; Tᵀ J_v]`` into ``F.rows``, ``(H⁻¹ J_cᵀ)ᵀ`` into ``F.G`` (``M`` the
    LDLᵀ factor of ``H``, ``g = H⁻¹J_φᵀ``) and ``J_c H⁻¹ J_cᵀ`` into ``F.A``; returns the
    row count ``1 + m``."""
    m = tangent_basis_into(normal, F.plane, F.T)
    rows, G, T = F.rows, F.G, F.T
    for j in range(n):
        rows[0, j] = J_phi[j]
        G[0, j] = g[j]
    for i in range(m):
        for j in range(n):
            r = T[i, 0] * Jv[0, j] + T[i, 1] * Jv[1, j] + T[i, 2] * Jv[2, j]
            rows[1 + i, j] = r
            G[1 + i, j] = r
        ldl_solve_inplace(M, G[1 + i], n)
    k = 1 + m
    for a in range(k):
        for b in range(k):
            F.A[a, b] = dot(rows[a], G[b], n)
    return k


@inplace
def stick_solve(F, M, g, h, tau, J_phi, Jv, normal, jdqd, phi, phidot, alpha, beta, qdd, n):
    """Stick: ``q̈`` into ``qdd`` and λ with the point held (tangential force into
    ``F.force``); see the module docstring."""
    k = stick_rows_into(F, M, g, J_phi, Jv, normal, n)
    base, x, T = F.base, F.x, F.T
    for i in range(n):
        base[i] = tau[i] - h[i]
    ldl_solve_inplace(M, base, n)
    x[0] = -(dot(J_phi, base, n) + jdqd + 2.0 * alpha * phidot + beta * beta * phi)
    for i in range(k - 1):
        x[1 + i] = -(dot(F.rows[1 + i], base, n)
                     + T[i, 0] * (F.bias[0] + alpha * F.v[0])
                     + T[i, 1] * (F.bias[1] + alpha * F.v[1])
                     + T[i, 2] * (F.bias[2] + alpha * F.v[2]))
    solve_inplace(F.A, x, k)
    for i in range(n):
        s = base[i]
        for a in range(k):
            s += F.G[a, i] * x[a]
        qdd[i] = s
    for c in range(3):
        s = 0.0
        for i in range(k - 1):
            s += x[1 + i] * T[i, c]
        F.force[c] = s
    return x[0]


@inplace
def slip_solve(F, M, g, h, tau, J_phi, Jv, jdqd, phi, phidot, alpha, beta, qdd, n):
    """Slip: ``q̈`` into ``qdd`` and λ with the friction ``μ λ e`` (``e = F.direction``)."""
    e, mu, base, ge = F.direction, F.mu, F.base, F.G[1]
    for i in range(n):
        base[i] = tau[i] - h[i]
        ge[i] = Jv[0, i] * e[0] + Jv[1, i] * e[1] + Jv[2, i] * e[2]
    ldl_solve_inplace(M, base, n)
    ldl_solve_inplace(M, ge, n)
    for i in range(n):
        ge[i] = g[i] + mu * ge[i]  # H⁻¹ (J_φ + μ eᵀ J_v)ᵀ
    lam = -(dot(J_phi, base, n) + jdqd + 2.0 * alpha * phidot + beta * beta * phi) / dot(
        J_phi, ge, n)
    for i in range(n):
        qdd[i] = base[i] + ge[i] * lam
    for c in range(3):
        F.force[c] = mu * lam * e[c]
    return lam


@inplace
def project_stuck(F, M, g, J_phi, Jv, normal, qd, n):
    """``q̇ ← q̇ − H⁻¹J_cᵀ (J_c H⁻¹ J_cᵀ)⁻¹ J_c q̇``: the contact point's velocity set to
    zero by the mass-weighted projection (removes kinetic energy only)."""
    k = stick_rows_into(F, M, g, J_phi, Jv, normal, n)
    x = F.x
    for a in range(k):
        x[a] = dot(F.rows[a], qd, n)
    solve_inplace(F.A, x, k)
    for i in range(n):
        s = qd[i]
        for a in range(k):
            s -= F.G[a, i] * x[a]
        qd[i] = s


@inplace
def velocity_into(F, C, qd, n):
    """``ṗ = J_v q̇`` and ``J̇_v q̇`` of the tool point at ``q̇`` into ``F.v``, ``F.bias``."""
    Jv = C.Jv
    v0 = v1 = v2 = 0.0
    for k in range(n):
        v0 += Jv[0, k] * qd[k]
        v1 += Jv[1, k] * qd[k]
        v2 += Jv[2, k] * qd[k]
    F.v[0], F.v[1], F.v[2] = v0, v1, v2
    F.bias[0], F.bias[1], F.bias[2] = chain._acceleration_bias(
        C.origins, C.axes, C.tip[0], C.tip[1], C.tip[2], v0, v1, v2, qd, n)


@inplace
def settle_velocity_kernel(F, M, g, J_phi, Jv, normal, qd, in_contact, n):
    """The end of a substep, velocity level: slip → stick when ``v_t`` no longer opposes
    the friction applied; stick → slip above :data:`STICK_SPEED`; a stuck point's velocity
    projected to zero (see the module docstring)."""
    if not in_contact:
        F.mode[0] = STICK  # a re-contact starts from the stick test
        return
    vt0 = vt1 = vt2 = 0.0
    for k in range(n):
        vt0 += Jv[0, k] * qd[k]
        vt1 += Jv[1, k] * qd[k]
        vt2 += Jv[2, k] * qd[k]
    vn = vt0 * normal[0] + vt1 * normal[1] + vt2 * normal[2]
    vt0, vt1, vt2 = vt0 - vn * normal[0], vt1 - vn * normal[1], vt2 - vn * normal[2]
    speed = math.sqrt(vt0 * vt0 + vt1 * vt1 + vt2 * vt2)
    e = F.direction
    if F.mode[0] == SLIP:
        if vt0 * e[0] + vt1 * e[1] + vt2 * e[2] < 0.0:
            e[0], e[1], e[2] = -vt0 / speed, -vt1 / speed, -vt2 / speed
            return
        F.mode[0] = STICK  # the sliding velocity reached zero within the substep
    elif speed > STICK_SPEED:
        F.mode[0] = SLIP
        e[0], e[1], e[2] = -vt0 / speed, -vt1 / speed, -vt2 / speed
        return
    project_stuck(F, M, g, J_phi, Jv, normal, qd, n)


@inplace
def settle_decide_kernel(F, M, g, h, tau, J_phi, Jv, normal, jdqd, phi, phidot, alpha, beta,
                         qdd, n):
    """The end of a substep, force level: stick → slip when the force that holds the point
    leaves the cone ``‖f_t‖ ≤ μ λ``; the slide starts along that force."""
    if F.mode[0] != STICK:
        return
    lam = stick_solve(F, M, g, h, tau, J_phi, Jv, normal, jdqd, phi, phidot, alpha, beta,
                      qdd, n)
    f = F.force
    ft = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    if lam > 0.0 and ft > F.mu * lam:
        F.mode[0] = SLIP
        for c in range(3):
            F.direction[c] = f[c] / ft


# ---- hooks for rigid.py: today's code for NoFriction, the kernels above for CoulombWork ----
# Each hook is (F, P or R, D, a, n); compiled, the overload picks its kernel by the type of
# F, so a frictionless plant holds exactly the code it held before friction existed.


@inplace
def _coulomb_acceleration(F, P, D, qdd, n):
    if F.mode[0] == STICK:
        return stick_solve(F, D.M, D.g, D.h, D.tau, D.J_phi, D.chain.Jv, D.normal,
                           D.jdot_phi_qd[0], D.phi[0], D.phidot[0], P.alpha, P.beta, qdd, n)
    return slip_solve(F, D.M, D.g, D.h, D.tau, D.J_phi, D.chain.Jv, D.jdot_phi_qd[0],
                      D.phi[0], D.phidot[0], P.alpha, P.beta, qdd, n)


@fused
def _frictionless_acceleration(F, P, D, qdd, n):
    return constrained_acceleration(D.M, D.g, D.inertia[0], D.h, D.tau, D.J_phi,
                                    D.jdot_phi_qd[0], D.phi[0], D.phidot[0], P.alpha, P.beta,
                                    qdd, n)


@inplace
def _coulomb_velocity(F, R, D, qd, n):
    velocity_into(F, D.chain, qd, n)


@inplace
def _coulomb_settle_velocity(F, P, D, in_contact, n):
    settle_velocity_kernel(F, D.M, D.g, D.J_phi, D.chain.Jv, D.normal, D.qd, in_contact, n)


@inplace
def _coulomb_settle_decide(F, P, D, in_contact, n):
    if in_contact:
        settle_decide_kernel(F, D.M, D.g, D.h, D.tau, D.J_phi, D.chain.Jv, D.normal,
                             D.jdot_phi_qd[0], D.phi[0], D.phidot[0], P.alpha, P.beta, D.acc,
                             n)


@fused
def _nothing(F, P, D, a, n):
    pass


def _compiled_by_type(hook, on, off):
    """Compiled, ``hook`` runs ``on`` for :class:`CoulombWork` and ``off`` otherwise (an
    overload inlined into the caller: only the chosen kernel is typed there)."""

    @overload(hook, inline="always", jit_options=OVERLOAD_OPTIONS)
    def _compiled(F, P, D, a, n):
        kernel = on if getattr(F, "instance_class", None) is CoulombWork else off

        def impl(F, P, D, a, n):
            return kernel(F, P, D, a, n)

        return impl


# The hooks' Python bodies name their kernels as globals, so that
# palpate.reference.pure runs them uncompiled too.


def contact_acceleration(F, P, D, a, n):
    """``q̈`` into ``a`` and λ in contact: eq. (63) as today, or stick/slip with friction."""
    if isinstance(F, CoulombWork):
        return _coulomb_acceleration(F, P, D, a, n)
    return _frictionless_acceleration(F, P, D, a, n)


def velocity_hook(F, R, D, a, n):
    """At a velocity evaluation ``a = q̇`` in contact: the tool point's ṗ and J̇_v q̇."""
    if isinstance(F, CoulombWork):
        _coulomb_velocity(F, R, D, a, n)


def settle_velocity(F, P, D, a, n):
    """End of a substep, before the velocity terms (``a``: in contact): slip/stick by the
    tangential velocity, a stuck point's velocity projected."""
    if isinstance(F, CoulombWork):
        _coulomb_settle_velocity(F, P, D, a, n)


def settle_decide(F, P, D, a, n):
    """End of a substep, after the velocity terms (``a``: in contact): stick → slip by
    the friction cone."""
    if isinstance(F, CoulombWork):
        _coulomb_settle_decide(F, P, D, a, n)


_compiled_by_type(contact_acceleration, _coulomb_acceleration, _frictionless_acceleration)
_compiled_by_type(velocity_hook, _coulomb_velocity, _nothing)
_compiled_by_type(settle_velocity, _coulomb_settle_velocity, _nothing)
_compiled_by_type(settle_decide, _coulomb_settle_decide, _nothing)
