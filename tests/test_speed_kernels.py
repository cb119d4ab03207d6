"""The allocation-free fast paths against the public kernels and straightforward references.

The hot path runs ``*_into`` kernels on preallocated workspaces (one frames evaluation per
configuration shared by ``H``, ``N``, ``J``, ``J̇q̇`` and the contact terms; one plant
evaluation per state shared by the multiplier, the first RK4 stage and the log). These tests
check that it computes exactly what the plain composition of the public kernels computes,
sample by sample, and that the leaves satisfy their defining identities. Speed itself is
measured by benchmarks, not here.
"""

from __future__ import annotations

import os
import subprocess
import sys
from typing import NamedTuple

import numpy as np
import pytest

import palpate
from palpate import functional, loop, sim, surfaces
from palpate.control import controller as ctl
from palpate.control import estimators, law, observer, phases, planner, supervisor
from palpate.errors import InputError
from palpate.robots import chain, load
from palpate.robots.chain import ChainParams
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import contact, rigid, sensor
from palpate.sim.ftsensor import allocate_readings
from palpate.sim.inputs import allocate_input
from palpate.sim.truth import Truth, allocate_truth
from palpate.small import (
    copy_vector,
    ldl_factor_into,
    ldl_solve_inplace,
    solve,
    solve_inplace,
    spd_solve,
)
from palpate.status import Status

RNG = np.random.default_rng(11)


def _rotation(rng):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Q * np.sign(np.linalg.det(Q))


def _generic_chain(n: int, seed: int) -> ChainParams:
    """A random spatial chain (random frames, axes and inertias) to exercise every term."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    inertia = []
    for _ in range(n):
        A = 0.05 * rng.normal(size=(3, 3))
        inertia.append(A @ A.T + 0.01 * np.eye(3))
    return ChainParams(
        0.2 * rng.normal(size=(n, 3)), np.array([_rotation(rng) for _ in range(n)]), axes,
        rng.uniform(0.5, 2.0, n), 0.1 * rng.normal(size=(n, 3)), np.array(inertia),
        rng.uniform(0.0, 0.1, n), rng.uniform(0.0, 0.5, n), np.array([0.0, 0.0, -9.81]),
        np.array([0.1, 0.02, 0.03]), _rotation(rng), np.array([0, 1, 2, 0, 1, 2][:n]),
        np.zeros(n), np.zeros((n, n)), chain.joint_ids_of(n))


ROBOTS = {
    "crs-a465-planar": load("crs-a465-planar").params,  # the planar kernels
    "crs-a465-general": load("crs-a465-planar").params._replace(planar=()),
    "geomagic-touch": load("geomagic-touch").params,
    "generic-5": _generic_chain(5, 3),
}


def _work_at(P, q):
    """The chain workspace at ``q`` from one position evaluation (frames, bodies, ``J_v``)."""
    n = q.shape[0]
    W = chain.chain_work(n)
    chain.position_into(P, q, W, np.empty((n, n)))
    return W


def _random_work(name, draws):
    """A built-in robot, ``draws`` random joint vectors (rows) and the work at the first."""
    P = ROBOTS[name]
    v = RNG.normal(size=(draws, P.mass.shape[0]))
    return P, v, _work_at(P, v[0])


# --- small linear algebra ------------------------------------------------------------------
def test_inplace_solve_is_bit_identical_to_solve():
    for n in (1, 3, 6):
        A = RNG.normal(size=(n, n)) + n * np.eye(n)
        b = RNG.normal(size=n)
        M, x = A.copy(), b.copy()
        solve_inplace(M, x, n)
        np.testing.assert_array_equal(x, solve(A, b))
        np.testing.assert_allclose(A @ x, b, atol=1e-12)


def test_ldl_solve_of_spd_matrices():
    for n in (1, 3, 6):
        G = RNG.normal(size=(n, n))
        A = G @ G.T + 0.1 * np.eye(n)
        b = RNG.normal(size=n)
        L = np.full((n, n), np.nan)  # the upper triangle is neither read nor written
        ldl_factor_into(A, L, n)
        unit = np.tril(L, -1) + np.eye(n)
        np.testing.assert_allclose(unit @ np.diag(np.diag(L)) @ unit.T, A, rtol=1e-13,
                                   atol=1e-13)
        x = b.copy()
        ldl_solve_inplace(L, x, n)
        np.testing.assert_array_equal(x, spd_solve(A, b))
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    # not positive definite: a zero pivot gives non-finite results, never a silent answer
    assert not np.all(np.isfinite(spd_solve(np.zeros((3, 3)), np.ones(3))))


def test_copy_vector_copies_n_entries():
    src = RNG.normal(size=(3, 4))
    v = np.zeros(4)
    copy_vector(src[1], v, 3)
    np.testing.assert_array_equal(v, np.append(src[1, :3], 0.0))


# --- chain leaves ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ROBOTS)
def test_frames_match_an_independent_composition(name):
    P, (q,), W = _random_work(name, 1)
    n = q.shape[0]
    R, p = np.eye(3), np.zeros(3)
    for i in range(n):
        p = p + R @ P.joint_xyz[i]
        Rj = R @ P.joint_rot[i]
        a = P.joint_axis[i]
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R = Rj @ (np.eye(3) + np.sin(q[i]) * K + (1 - np.cos(q[i])) * K @ K)
        np.testing.assert_allclose(W.origins[i], p, atol=1e-14)
        np.testing.assert_allclose(W.axes[i], Rj @ a, atol=1e-14)
        np.testing.assert_allclose(W.rots[i], R, atol=1e-14)
        np.testing.assert_allclose(W.coms[i], p + R @ P.com[i], atol=1e-14)
        if not P.planar:  # (the planar kernels need no world inertias)
            np.testing.assert_allclose(W.inertias[i], R @ P.inertia[i] @ R.T, atol=1e-14)
    np.testing.assert_allclose(W.tip, p + R @ P.tip_xyz, atol=1e-14)


@pytest.mark.parametrize("name", ROBOTS)
def test_position_into_mass_matrix_is_the_composite_of_link_jacobians(name):
    P, (q,), W = _random_work(name, 1)
    n = q.shape[0]
    H = np.empty((n, n))
    chain.position_into(P, q, W, H)
    ref = np.diag(P.armature).astype(float)
    for i in range(n):
        Jv = chain.point_jacobian(W.origins, W.axes, W.coms[i], i)
        Jw = np.zeros((3, n))
        Jw[:, : i + 1] = W.axes[: i + 1].T
        inertia = W.rots[i] @ P.inertia[i] @ W.rots[i].T
        ref += P.mass[i] * Jv.T @ Jv + Jw.T @ inertia @ Jw
    np.testing.assert_allclose(H, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(H, H.T)
    np.testing.assert_array_equal(H, chain.mass_matrix(P, q))
    # the same evaluation as the separate frames and tool-Jacobian kernels
    F = chain.chain_work(n)
    chain.frames_into(P, q, F)
    chain.tip_jacobian_into(P, F)
    for field in ("origins", "axes", "rots", "tip", "Jv"):
        np.testing.assert_array_equal(getattr(W, field), getattr(F, field), err_msg=field)


@pytest.mark.parametrize("name", ROBOTS)
def test_newton_euler_into_is_h_qdd_plus_c_qd_plus_g(name):
    P, (q, qd, qdd), W = _random_work(name, 3)
    n = q.shape[0]
    tau = np.empty(n)
    chain.newton_euler_into(P, W, qd, qdd, False, tau)
    H = chain.mass_matrix(P, q)
    C = chain.coriolis_matrix(P, q, qd)
    g = chain.gravity_torque(P, q)
    np.testing.assert_allclose(tau, H @ qdd + C @ qd + g, rtol=1e-10, atol=1e-10)
    damped = np.empty(n)
    chain.newton_euler_into(P, W, qd, W.zero, True, damped)
    np.testing.assert_array_equal(damped, chain.nonlinear_effects(P, q, qd))
    np.testing.assert_allclose(damped, C @ qd + g + P.damping * qd, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(W.zero, 0.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_task_terms_from_one_frames_evaluation(name):
    P, (q, qd), W = _random_work(name, 2)
    n = q.shape[0]
    x, J = np.empty(n), np.empty((n, n))
    chain.task_coordinates_from(P, W, q, x)
    chain.task_jacobian_from(P, W, J)
    np.testing.assert_array_equal(x, chain.forward_kinematics(P, q))
    np.testing.assert_array_equal(J, chain.jacobian(P, q))
    v = np.array(chain.tip_velocity(P, W, qd))
    np.testing.assert_allclose(v, W.Jv @ qd, rtol=1e-14, atol=1e-15)
    bias = np.array(chain.tip_acceleration_bias(P, W, *v, qd))
    np.testing.assert_array_equal(bias, chain.point_acceleration_bias(W.origins, W.axes, W.tip,
                                                                      qd))
    # J̇ q̇ by central differences of J(q(t)) q̇ along q(t) = q + t q̇
    h = 1e-6
    fd = (chain.point_jacobian(*chain.link_frames(P, q + h * qd)[:2],
                               chain.tip_position(P, q + h * qd), n - 1)
          - chain.point_jacobian(*chain.link_frames(P, q - h * qd)[:2],
                                 chain.tip_position(P, q - h * qd), n - 1)) @ qd / (2 * h)
    np.testing.assert_allclose(bias, fd, rtol=1e-6, atol=1e-8)


def test_inverse_kinematics_into_in_place():
    P = ROBOTS["crs-a465-planar"]
    q0 = np.array([1.6, -2.3, -0.85])
    x = chain.forward_kinematics(P, q0 + 0.05)
    q_ref, res_ref, it_ref = chain.inverse_kinematics_newton(P, x, q0, 1e-12, 20)
    q = q0.copy()
    W = chain.chain_work(3)
    res, it = chain.inverse_kinematics_into(P, W, x, q, 1e-12, 20, np.empty((3, 3)),
                                            np.empty(3), np.empty(3))
    np.testing.assert_array_equal(q, q_ref)
    assert (res, it) == (res_ref, it_ref) and res < 1e-12
    # the workspace is left at the frames of the solution
    np.testing.assert_array_equal(W.tip, chain.tip_position(P, q))


# --- contact --------------------------------------------------------------------------------
@pytest.mark.parametrize("surface", [
    surfaces.Circle(center=(0.15, 0.0), radius=0.1),
    surfaces.Plane(normal=(0, 1, 0), point=(0, 0.09, 0)),
    surfaces.Sphere(center=(0.1, 0.05, 0.0), radius=0.2),
])
def test_surface_terms_split_into_position_and_velocity(surface):
    P = ROBOTS["crs-a465-planar"]
    q, qd = np.array([1.6, -2.3, -0.85]), RNG.normal(size=3)
    W = _work_at(P, q)
    normal, hess, J_phi = np.empty(3), np.empty((3, 3)), np.empty(3)
    phi = contact.surface_position_into(surface.params, W.tip, W.Jv, normal, hess, J_phi, 3)
    phidot, jdqd = contact.surface_velocity(W.origins, W.axes, W.tip, W.Jv, normal, hess, J_phi,
                                            qd, 3)
    ref = contact.surface_terms(P, surface.params, q, qd)
    assert phi == ref[0] and phidot == ref[3] and jdqd == ref[4]
    np.testing.assert_array_equal(normal, ref[1])
    np.testing.assert_array_equal(J_phi, ref[2])
    # φ̇ and φ̈ along q(t) = q + t q̇ + t² q̈/2 with q̈ = 0: φ̈ = J̇_φ q̇
    h = 1e-5
    values = [surface.value(chain.tip_position(P, q + s * h * qd)) for s in (-1, 0, 1)]
    assert phidot == pytest.approx((values[2] - values[0]) / (2 * h), rel=1e-6, abs=1e-9)
    assert jdqd == pytest.approx((values[2] - 2 * values[1] + values[0]) / h**2, rel=1e-4,
                                 abs=1e-4)


def test_contact_solve_and_impact_into():
    for _ in range(10):
        A = RNG.normal(size=(3, 3))
        H = A @ A.T + 3 * np.eye(3)
        h, tau, J_phi, qd = RNG.normal(size=(4, 3))
        qdd = np.empty(3)
        lam = contact.contact_solve_into(H, h, tau, J_phi, 0.3, 1e-4, 0.2, 20.0, 20.0,
                                         np.empty((3, 3)), np.empty(3), qdd, 3)
        ref_qdd, ref_lam = contact.contact_solve(H, h, tau, J_phi, 0.3, 1e-4, 0.2, 20.0, 20.0)
        np.testing.assert_array_equal(qdd, ref_qdd)
        assert lam == ref_lam
        out = qd.copy()
        contact.impact_map_into(H, J_phi, out, np.empty((3, 3)), np.empty(3), out, 3)  # aliased
        np.testing.assert_array_equal(out, contact.impact_map(H, J_phi, qd))
        assert J_phi @ out == pytest.approx(0.0, abs=1e-12)


# --- rigid plant: advance against the plain composition --------------------------------------
class _Evaluation(NamedTuple):
    """The τ-independent terms of eq. (1)-(2) at one state, from the public kernels."""

    phi: float
    J_phi: np.ndarray
    M: np.ndarray  # LDLᵀ factor of H
    g: np.ndarray  # H⁻¹ J_φᵀ
    inertia: float  # J_φ H⁻¹ J_φᵀ
    h: np.ndarray  # N(q, q̇)
    phidot: float
    jdqd: float


def _evaluate(P, q, qd, mode):
    """Frames, bodies, ``H`` and ``J_v`` at ``q`` (one position evaluation), the surface's
    position terms, the shared factor, ``N(q, q̇)`` and, in contact, the velocity terms."""
    n = q.shape[0]
    W = chain.chain_work(n)
    H = np.empty((n, n))
    chain.position_into(P.robot, q, W, H)
    normal, hess, J_phi = np.empty(3), np.empty((3, 3)), np.empty(n)
    phi = contact.surface_position_into(P.surface, W.tip, W.Jv, normal, hess, J_phi, n)
    M, g = np.empty((n, n)), np.empty(n)
    inertia = contact.constraint_inertia_into(H, J_phi, M, g, n)
    h = np.empty(n)
    chain.newton_euler_into(P.robot, W, qd, W.zero, True, h)
    phidot = jdqd = 0.0
    if mode == rigid.IN_CONTACT:
        phidot, jdqd = contact.surface_velocity(W.origins, W.axes, W.tip, W.Jv, normal, hess,
                                                J_phi, qd, n)
    return _Evaluation(phi, J_phi, M, g, inertia, h, phidot, jdqd)


def _accelerations(P, q, qd, tau, mode):
    """``(q̈, λ)`` of eq. (1) at ``(q, q̇)`` with ``τ`` (already saturated): the multiplier of
    :func:`contact.constrained_acceleration` in contact, ``H⁻¹(τ − N)`` and 0 in free motion."""
    E = _evaluate(P, q, qd, mode)
    n = q.shape[0]
    qdd = np.empty(n)
    if mode == rigid.IN_CONTACT:
        lam = contact.constrained_acceleration(E.M, E.g, E.inertia, E.h, tau, E.J_phi, E.jdqd,
                                               E.phi, E.phidot, P.alpha, P.beta, qdd, n)
        return qdd, lam
    qdd[:] = tau - E.h
    ldl_solve_inplace(E.M, qdd, n)
    return qdd, 0.0


def _project(P, q, qd):
    """Mass-weighted projection onto ``φ(q) = 0`` (at most three Newton steps along
    ``H⁻¹J_φᵀ``) and the inelastic impact map onto ``J_φ q̇ = 0``."""
    E = _evaluate(P, q, qd, rigid.FREE_MOTION)
    for _ in range(3):
        q_new = q - E.g * (E.phi / E.inertia)
        if np.array_equal(q_new, q) and not (q_new == 0.0).any():
            break  # a step below round-off
        q = q_new
        E = _evaluate(P, q, qd, rigid.FREE_MOTION)
        if abs(E.phi) < rigid.PROJECTION_TOL:
            break
    return q, contact.impact_map(chain.mass_matrix(P.robot, q), E.J_phi, qd)


def _reference_advance(P, state, tau):
    """One control sample written as a plain composition of the public kernels: RK4 with the
    torque held, separation check, projection, re-contact with impact.

    ``state`` is ``(q, q̇, mode)``; returns ``(state, λ, separated)`` with λ at the end of
    the sample (0 in free motion), or, on a separation with STOP, the unchanged state and
    the negative multiplier.
    """
    n = tau.shape[0]
    held = np.empty(n)
    rigid.saturate_into(tau, P.torque_limit, held, n)
    tau = held
    separated = False
    dt = P.dt
    for _ in range(P.substeps):
        q, qd, c = state
        a1, lam = _accelerations(P, q, qd, tau, c)
        if c == rigid.IN_CONTACT and lam < 0.0:
            separated = True
            if P.on_separation == rigid.STOP:
                return state, lam, separated
            c = rigid.FREE_MOTION
            a1, _ = _accelerations(P, q, qd, tau, c)
        q2, v2 = q + 0.5 * dt * qd, qd + 0.5 * dt * a1
        a2, _ = _accelerations(P, q2, v2, tau, c)
        q3, v3 = q + 0.5 * dt * v2, qd + 0.5 * dt * a2
        a3, _ = _accelerations(P, q3, v3, tau, c)
        q4, v4 = q + dt * v3, qd + dt * a3
        a4, _ = _accelerations(P, q4, v4, tau, c)
        q = q + dt / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4)
        qd = qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        if c == rigid.IN_CONTACT:
            if P.project:
                q, qd = _project(P, q, qd)
        elif _evaluate(P, q, qd, c).phi <= 0.0:
            q, qd = _project(P, q, qd)
            c = rigid.IN_CONTACT
        state = (q, qd, c)
    lam = _accelerations(P, *state[:2], tau, state[2])[1]
    return state, lam, separated


def _input(tau):
    """The plant input of a sample: ``tau``, brakes released, no external force."""
    u = allocate_input(len(tau))
    u.tau[:] = tau
    return u


def _on_circle():
    robot = load("crs-a465-planar")
    surface = surfaces.Circle(center=(0.15, 0.0), radius=0.1)
    hint = np.array([1.6, -2.3, -0.85])
    x = robot.forward_kinematics(hint)
    x[:2] = surface.project(robot.tip_position(hint))[:2]
    return robot, surface, robot.inverse_kinematics(x, hint)


def _assert_same_data(a, b):
    for name, x, y in zip(rigid.Data._fields, a, b, strict=True):
        if name == "chain":
            for sub, u, v in zip(chain.ChainWork._fields, x, y, strict=True):
                np.testing.assert_array_equal(u, v, err_msg=f"chain.{sub}")
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.parametrize(("on_separation", "project", "substeps"), [
    (rigid.STOP, True, 1), (rigid.FREE, True, 3), (rigid.STOP, False, 2)])
def test_advance_equals_the_plain_composition(on_separation, project, substeps):
    robot, surface, q0 = _on_circle()
    P = rigid.Model(robot.params, surface.params, 1e-3, substeps, 20.0, 20.0, project,
                    on_separation, np.full(3, 40.0))
    gravity = chain.gravity_torque(robot.params, q0)
    _, _, J_phi, _, _ = contact.surface_terms(robot.params, surface.params, q0, np.zeros(3))
    D = rigid.init(P, q0, np.zeros(3), rigid.IN_CONTACT, gravity)
    # the start's evaluation (uncompiled, in rigid.init) is that of the kernels
    qdd, lam = rigid.accelerations(P, D)
    ref_qdd, ref_lam = _accelerations(P, q0, np.zeros(3), D.tau, rigid.IN_CONTACT)
    np.testing.assert_array_equal(qdd, ref_qdd)
    assert lam == ref_lam == D.lam[0]
    truth = allocate_truth(3)
    state = (q0, np.zeros(3), rigid.IN_CONTACT)
    modes = []
    for k in range(60):
        # push, then pull off the surface (separation), then push back (re-contact)
        force = 5.0 if k < 20 else (-5.0 if k < 26 else 10.0)
        tau = gravity - J_phi * force + 0.3 * np.sin(0.3 * k)
        ref_state, ref_lam, ref_sep = _reference_advance(P, state, tau)
        # the pure twin through the plant dispatch: the same kernel, its inputs untouched
        before = functional.copy_tree(D)
        u = _input(tau)
        pub_status, (pub_D, _, _) = functional.pure(sim.advance)(P, D, u, truth)
        _assert_same_data(D, before)
        status = rigid.advance(P, D, u, truth)
        stopped = ref_sep and on_separation == rigid.STOP
        assert status == pub_status == (Status.LOST_CONTACT if stopped else Status.OK)
        np.testing.assert_array_equal(D.q, ref_state[0])
        np.testing.assert_array_equal(D.qd, ref_state[1])
        assert D.contact[0] == ref_state[2]
        # λ at the end of the sample; on a STOP, the multiplier of the held torque at the
        # state left as it was
        lam = rigid.accelerations(P, D)[1] if stopped else D.lam[0]
        assert lam == ref_lam
        _assert_same_data(pub_D, D)
        modes.append(int(D.contact[0]))
        if stopped:
            break
        state = ref_state
    assert ref_sep or on_separation == rigid.FREE  # the pull separated the tool
    if on_separation == rigid.FREE:  # ... which flew free and came back (impact map)
        assert rigid.FREE_MOTION in modes and modes[-1] == rigid.IN_CONTACT


def test_one_substep_and_settle_into():
    robot, surface, q0 = _on_circle()
    P = rigid.Model(robot.params, surface.params, 1e-3, 1, 20.0, 20.0, True, rigid.FREE,
                    np.full(3, np.inf))
    qd = np.array([0.2, -0.1, 0.3])
    for c in (rigid.IN_CONTACT, rigid.FREE_MOTION):
        tau = RNG.normal(size=3)
        D = rigid.init(P, q0, qd, c)
        assert rigid.advance(P, D, _input(tau), allocate_truth(3)) == Status.OK
        ref, ref_lam, _ = _reference_advance(P, (q0, qd, c), tau)
        np.testing.assert_array_equal(D.q, ref[0])
        np.testing.assert_array_equal(D.qd, ref[1])
        assert D.contact[0] == ref[2] and D.lam[0] == ref_lam
    # the end of a substep in contact: back onto φ = 0 and J_φ q̇ = 0
    D = rigid.init(P, q0 + 1e-4, qd, rigid.IN_CONTACT)
    assert rigid.settle_into(P, D, rigid.IN_CONTACT, True) == rigid.IN_CONTACT
    assert abs(surface.value(chain.tip_position(robot.params, D.q))) < 1e-14
    _, _, J_phi, _, _ = contact.surface_terms(robot.params, surface.params, D.q, D.qd)
    assert J_phi @ D.qd == pytest.approx(0.0, abs=1e-12)
    ref_q, ref_qd = _project(P, q0 + 1e-4, qd)
    np.testing.assert_array_equal(D.q, ref_q)
    np.testing.assert_array_equal(D.qd, ref_qd)
    assert D.phi[0] == _evaluate(P, D.q, D.qd, rigid.IN_CONTACT).phi
    # the start of a run (project False) keeps the state as given
    D = rigid.init(P, q0 + 1e-4, qd, rigid.IN_CONTACT)
    assert rigid.settle_into(P, D, rigid.IN_CONTACT, False) == rigid.IN_CONTACT
    np.testing.assert_array_equal(D.q, q0 + 1e-4)
    np.testing.assert_array_equal(D.qd, qd)
    # free motion: above the surface it stays free, at or below it re-contacts (impact)
    _, _, J_phi, _, _ = contact.surface_terms(robot.params, surface.params, q0, qd)
    along = 1e-4 * J_phi / np.linalg.norm(J_phi)  # φ grows along J_φᵀ
    above = rigid.init(P, q0 + along, qd, rigid.FREE_MOTION)
    assert rigid.settle_into(P, above, rigid.FREE_MOTION, True) == rigid.FREE_MOTION
    np.testing.assert_array_equal(above.q, q0 + along)
    assert above.phi[0] > 0 and above.lam[0] == 0.0 and above.contact[0] == rigid.FREE_MOTION
    below = rigid.init(P, q0 - along, qd, rigid.FREE_MOTION)
    assert rigid.settle_into(P, below, rigid.FREE_MOTION, True) == rigid.IN_CONTACT
    assert below.contact[0] == rigid.IN_CONTACT
    assert abs(surface.value(chain.tip_position(robot.params, below.q))) < 1e-14
    _, _, J_phi, phidot, _ = contact.surface_terms(robot.params, surface.params, below.q,
                                                   below.qd)
    assert phidot == pytest.approx(0.0, abs=1e-12)
    ref_q, ref_qd = _project(P, q0 - along, qd)
    np.testing.assert_array_equal(below.q, ref_q)
    np.testing.assert_array_equal(below.qd, ref_qd)


# --- sensor and controller ------------------------------------------------------------------
@pytest.mark.parametrize("adapter", [sensor.IDENTITY, sensor.OPENHAPTICS])
@pytest.mark.parametrize("delay", [0, 1])
def test_sense_into(adapter, delay):
    P = sensor.SensorParams(np.full(3, 1e-3), delay, adapter)
    q, noise, held0 = RNG.normal(size=(3, 3))
    held, y = held0.copy(), np.empty(3)
    sensor.sense_into(P, held, q, noise, y, 3)
    raw = sensor.quantize(sensor.to_driver(adapter, q) + noise, P.resolution)
    reading = sensor.from_driver(adapter, raw)
    np.testing.assert_array_equal(y, held0 if delay else reading)
    np.testing.assert_array_equal(held, reading if delay else held0)


def _reference_controller_step(P, state, t, y):
    """controller_step as the plain composition of the public blocks."""
    xhat = observer.observer_step(P.robot, P.obs_gains, P.T, state.xhat, y, state.tau)
    f_hat = estimators.force_vector(P.robot, y, xhat[2])
    lam_hat = estimators.force_estimate(f_hat, state.J_hat, P.signed_force, 3)
    rate = estimators.normal_rate(f_hat, lam_hat, state.J_hat, P.gamma, P.eps,
                                  P.estimator_variant)
    J_hat = estimators.normal_step(state.J_hat, rate, P.T)
    x = chain.forward_kinematics(P.robot, y)
    ref, xa_rate = planner.plan(P.planner, P.robot, t, x, state.x_a, J_hat, rate,
                                state.q_d + P.T * state.qd_d)
    e1 = y - ref.q_d
    lam_d, kFi = (0.0, 0.0) if P.free_motion else (ref.lam_d, P.kFi)
    tau = law.hybrid_torque(chain.jacobian(P.robot, y), J_hat, e1, xhat[1], ref.qd_d,
                            state.int_e1, lam_d, state.dF[0], P.Kp, P.Kv, P.Ki, kFi, P.free_motion)
    # the paper's start-up: one contact phase, whose state does not change
    new = state._replace(xhat=xhat, J_hat=J_hat, x_a=state.x_a + P.T * xa_rate,
                         int_e1=state.int_e1 + P.T * e1, dF=state.dF + P.T * (lam_hat - lam_d),
                         tau=tau, q_d=ref.q_d, qd_d=ref.qd_d, x=x, x_d=ref.x_d, xd_d=ref.xd_d,
                         lam_hat=np.array([lam_hat]), lam_d=np.array([ref.lam_d]),
                         ik_residual=np.array([ref.ik_residual]))
    return new, tau, ctl.Estimates(lam_hat, J_hat, x, ref, phases.CONTACT)


def _assert_states_equal(a, b):
    """Field by field, into the nested phase state."""
    for u, v in zip(a, b, strict=True):
        if isinstance(u, tuple):
            _assert_states_equal(u, v)
        else:
            np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize("overrides", [
    [], ["controller.free_motion=true"],
    ["controller.estimator='lowpass'", "controller.signed_force=true", "observer.p=3"]])
def test_controller_step_into_equals_the_plain_composition(overrides):
    built = build(load_scenario("paper-simulation", overrides))
    P, state = built.controller, built.controller_state
    W = ctl.controller_work(3, state.xhat.shape[0] - 2)
    B = ctl.controller_buffers(state)
    for k in range(25):
        t = k * P.T
        y = built.q0 + 1e-4 * np.sin(np.arange(3) + k)
        state, _, est = _reference_controller_step(P, state, t, y)
        ctl.controller_step_into(P, W, B, t, y)
        _assert_states_equal(B, state)
        got = ctl.estimates_of(B)
        assert got.lam_hat == est.lam_hat
        for a, b in zip(got.reference, est.reference, strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(got.x, est.x)


def _pure_controller_step(P, state, t, y):
    """One controller step by the pure twin of :func:`controller_step_into` on buffers
    holding ``state``; returns ``(state, tau, estimates)``."""
    n = state.tau.shape[0]
    _, (_, B, _, _) = functional.pure(ctl.controller_step_into)(
        P, ctl.controller_work(n, state.xhat.shape[0] - 2), ctl.controller_buffers(state), t, y)
    return B, B.tau.copy(), ctl.estimates_of(B)


def test_realtime_controller_state_estimates_and_input_check():
    built = build(load_scenario("paper-simulation"))
    ctrl = palpate.Controller.from_params(built.controller, built.controller_state,
                                          built.supervisor)
    assert ctrl.estimates is None
    state = built.controller_state
    for k in range(5):
        y = built.q0 + 1e-4 * k
        tau = ctrl.step(k * 1e-3, list(y))  # any sequence is accepted
        state, ref_tau, est = _pure_controller_step(built.controller, state, k * 1e-3, y)
        np.testing.assert_array_equal(tau, ref_tau)
    _assert_states_equal(ctrl.state, state)
    assert ctrl.estimates.lam_hat == est.lam_hat
    np.testing.assert_array_equal(ctrl.estimates.reference.q_d, est.reference.q_d)
    # copies: changing them does not touch the controller
    ctrl.state.xhat[:] = 0.0
    np.testing.assert_array_equal(ctrl.state.xhat, state.xhat)
    # the state can be set (e.g. to restart from a saved one)
    ctrl.state = built.controller_state
    np.testing.assert_array_equal(ctrl.step(0.0, built.q0),
                                  _pure_controller_step(built.controller, built.controller_state,
                                                        0.0, built.q0)[1])
    with pytest.raises(InputError, match="shape"):
        ctrl.step(0.0, np.zeros(2))


# --- the closed loop ------------------------------------------------------------------------
def _plain_loop(built):
    """The closed loop as a plain Python composition of the public pieces: the ground truth
    computed from its definitions, the sensor's ``sense``, the pure supervised controller
    step, the pure plant sample. Returns the log, the plant data and the controller buffers
    at the end.
    """
    model, data = rigid.make(built)
    R, n, K = model.robot, built.robot.n, built.n_samples
    P = built.controller
    log = loop.allocate_log(K, n)
    ss = built.sensor_state
    W = ctl.controller_work(n, built.controller_state.xhat.shape[0] - 2)
    B = ctl.controller_buffers(built.controller_state)
    S = built.supervisor
    SB = supervisor.supervisor_buffers(S, built.controller_state)
    u = allocate_input(n)
    r = allocate_readings(n, built.robot.m)  # a baseline's extra sensors: not read here
    supervised_step = functional.pure(supervisor.supervised_step_into)
    advance = functional.pure(rigid.advance)
    for k in range(K):
        t = k * P.T
        # the truth at t_k: λ(t_k⁻) is the multiplier with the previous command held
        phi, normal3, _, _, _ = contact.surface_terms(R, model.surface, data.q, data.qd)
        lam = rigid.accelerations(model, data)[1]
        truth = Truth(data.q.copy(), data.qd.copy(), np.array([lam]), np.array([phi]),
                      np.array([normal3[c] if c < 3 else 0.0 for c in R.task_rows]),
                      chain.forward_kinematics(R, data.q), np.zeros(1))
        ss, y = sensor.sense(built.sensor, ss, truth.q, built.noise[k])
        code, (W, B, _, SB, _, _, u, _) = supervised_step(P, W, B, S, SB, t, y, u, r)
        status, (data, _, truth) = advance(model, data, u, truth)
        assert status == code == Status.OK
        loop.record(log, k, t, truth, y, B, SB, u, n)
    return log, data, B


@pytest.mark.parametrize("overrides", [
    ["task.duration=0.08", "settle_time_s=0.0"],
    ["task.duration=0.06", "settle_time_s=0.0", "sensor.noise_std=1e-6", "seed=3",
     "plant.substeps=2", "sensor.delay=1", "sensor.resolution=1e-6", "model_error.scale=0.05"]])
def test_the_compiled_loop_equals_the_plain_loop(overrides):
    built = build(load_scenario("paper-simulation", overrides))
    K, n = built.n_samples, built.robot.n
    assert rigid.make(built)[0].substeps == built.scenario.plant.substeps
    ref, ref_data, ref_B = _plain_loop(built)
    status, log = loop.simulate(built, "rigid")
    assert (status, len(log.t)) == (Status.OK, K)
    py_status, py_log = loop.simulate(built, "rigid", loop.run_samples.py_func)
    assert (py_status, len(py_log.t)) == (Status.OK, K)
    for name, a, b, c in zip(loop.Log._fields, log, ref, py_log, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
        np.testing.assert_array_equal(c, b, err_msg=f"py_func {name}")
    # the states the loop ends with (run_samples itself, as simulate calls it)
    model, data = rigid.make(built)
    direct = loop.allocate_log(K, n)
    args = loop.loop_arguments(built, model, data, direct)
    B = args.ctrl.data.buffers
    assert isinstance(B, ctl.ControllerBuffers)
    out = loop.run_samples(*args)
    assert out == (Status.OK, K)
    np.testing.assert_array_equal(direct.q, ref.q)
    np.testing.assert_array_equal(data.q, ref_data.q)
    np.testing.assert_array_equal(data.qd, ref_data.qd)
    _assert_states_equal(B, ref_B)


_ALLOCATIONS = """
import numpy as np
from numba.core.runtime import rtsys
from palpate import loop
from palpate.control import controller as ctl
from palpate.control.supervisor import supervisor_buffers
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import rigid
from palpate.status import Status


def allocations(duration):
    built = build(load_scenario("paper-simulation", [f"task.duration={duration}",
                                                      "settle_time_s=0.0"]))
    model, data = rigid.make(built)
    log = loop.allocate_log(built.n_samples, built.robot.n)
    args = loop.loop_arguments(built, model, data, log)
    before = rtsys.get_allocation_stats()
    out = loop.run_samples(*args)
    after = rtsys.get_allocation_stats()
    assert out == (Status.OK, built.n_samples), out
    assert np.isfinite(log.q[-1, 0])
    # the whole run as palpate run does it (its set-up is Python)
    start = rtsys.get_allocation_stats()
    status, whole = loop.simulate(built, "rigid")
    end = rtsys.get_allocation_stats()
    assert status == Status.OK and len(whole.t) == built.n_samples
    np.testing.assert_array_equal(whole.q, log.q)
    loop_counts = tuple(a - b for a, b in zip(after, before))
    run_counts = tuple(a - b for a, b in zip(end, start))
    return loop_counts, run_counts


allocations(0.01)  # compile
short, long = allocations(0.02), allocations(0.2)
print(short, long)
assert short[0] == long[0] == (0, 0, 0, 0), "the compiled loop allocates"
assert short[1] == long[1], "loop.simulate allocates per sample"
assert long[1][0] == long[1][1] and long[1][2] == long[1][3], "loop.simulate leaks"
"""


def test_the_compiled_loop_allocates_nothing():
    """The closed loop runs without numba's reference counting (``_nrt=False``): it must
    allocate nothing at all (identical NRT allocation and free counts before and after,
    whatever the number of samples), and a whole run must allocate as much for 20 as for
    200 samples and free all of it."""
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    proc = subprocess.run([sys.executable, "-c", _ALLOCATIONS], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
