"""Rigid-body dynamics and kinematics of serial revolute chains, as compiled kernels.

Every built-in robot (and every serial revolute URDF) is a :class:`ChainParams`, a
NamedTuple of arrays, so that one set of numba kernels serves all of them and runs
unchanged inside a compiled closed loop. The functions are plain NumPy-style scalar
code: calling ``kernel.py_func`` runs the very same arithmetic uncompiled, which is the
NumPy reference path the compiled path is tested against.

Model (eq. (1) of the paper without the contact term):
``H(q) q̈ + C(q, q̇) q̇ + D q̇ + g(q) = τ``, with

* ``H = Σ_i m_i Jv_iᵀ Jv_i + Jω_iᵀ I_i^w Jω_i + diag(armature)`` (composite of link Jacobians),
* ``C`` in Christoffel form from the analytic ``∂H/∂q_k`` so ``Ḣ − 2C`` is skew (Property 2.2),
* ``g = −Σ_i m_i Jv_iᵀ g_vec``.

Frames: link ``i`` is rigidly attached to joint ``i``'s frame, whose placement in the
parent frame is ``(joint_xyz[i], joint_rot[i])`` evaluated at ``q_i = 0``; the joint
rotates about ``joint_axis[i]`` expressed in its own frame. The tool point ``tip`` is
``(tip_xyz, tip_rot)`` in the last link frame.

Task coordinates (eq. (3)-(4)): ``task_rows[r]`` is 0, 1, 2 for the tip position
component x, y, z in the base frame, and 3, 4, 5 for a planar orientation angle about the
base x, y or z axis, allowed only when every joint axis is parallel to that base axis
(the angle is then ``angle_offset[r] + Σ_i s_i q_i`` and its analytic Jacobian row is
``ω · axis``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from palpate.small import dot, matmul, matvec, solve

POSITION_ROWS = (0, 1, 2)
ANGLE_ROWS = (3, 4, 5)


class ChainParams(NamedTuple):
    """Frozen parameters of a serial revolute chain (all float64 unless noted)."""

    joint_xyz: np.ndarray  # (n, 3) joint origin in the parent frame at q = 0
    joint_rot: np.ndarray  # (n, 3, 3) joint frame rotation in the parent frame
    joint_axis: np.ndarray  # (n, 3) unit rotation axis in the joint frame
    mass: np.ndarray  # (n,) link masses [kg]
    com: np.ndarray  # (n, 3) centre of mass in the link frame [m]
    inertia: np.ndarray  # (n, 3, 3) inertia about the COM in the link frame [kg m^2]
    armature: np.ndarray  # (n,) reflected rotor inertia [kg m^2]
    damping: np.ndarray  # (n,) viscous friction D [N m s/rad]
    gravity: np.ndarray  # (3,) gravity vector in the base frame [m/s^2]
    tip_xyz: np.ndarray  # (3,) tool point in the last link frame
    tip_rot: np.ndarray  # (3, 3) tool frame rotation in the last link frame
    task_rows: np.ndarray  # (n,) int64 task coordinate codes (see module docstring)
    angle_offset: np.ndarray  # (n,) angle at q = 0 for angle rows (0 elsewhere)
    angle_sign: np.ndarray  # (n, n) d(angle row r)/d q_j for angle rows (0 elsewhere)


@njit(cache=True)
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def _axis_rotation(axis, angle):
    """Rodrigues' rotation matrix about a unit axis."""
    c = np.cos(angle)
    s = np.sin(angle)
    x, y, z = axis[0], axis[1], axis[2]
    v = 1.0 - c
    R = np.empty((3, 3))
    R[0, 0] = c + x * x * v
    R[0, 1] = x * y * v - z * s
    R[0, 2] = x * z * v + y * s
    R[1, 0] = y * x * v + z * s
    R[1, 1] = c + y * y * v
    R[1, 2] = y * z * v - x * s
    R[2, 0] = z * x * v - y * s
    R[2, 1] = z * y * v + x * s
    R[2, 2] = c + z * z * v
    return R


@njit(cache=True)
def link_frames(P, q):
    """World placement of every joint frame and of the tool point.

    Returns
    -------
    origins : (n, 3) joint origins ``o_i``
    axes : (n, 3) joint axes ``z_i`` in the world frame
    rots : (n, 3, 3) link rotations ``R_i`` (after the joint rotation)
    tip : (3,) tool point position
    tip_rot : (3, 3) tool frame rotation
    """
    n = q.shape[0]
    origins = np.empty((n, 3))
    axes = np.empty((n, 3))
    rots = np.empty((n, 3, 3))
    R = np.eye(3)
    p = np.zeros(3)
    for i in range(n):
        p = p + matvec(R, P.joint_xyz[i])
        Rj = matmul(R, P.joint_rot[i])
        origins[i] = p
        axes[i] = matvec(Rj, P.joint_axis[i])
        R = matmul(Rj, _axis_rotation(P.joint_axis[i], q[i]))
        rots[i] = R
    tip = p + matvec(R, P.tip_xyz)
    return origins, axes, rots, tip, matmul(R, P.tip_rot)


@njit(cache=True)
def _com_world(P, origins, rots):
    n = origins.shape[0]
    c = np.empty((n, 3))
    for i in range(n):
        c[i] = origins[i] + matvec(rots[i], P.com[i])
    return c


@njit(cache=True)
def point_jacobian(origins, axes, point, last):
    """Linear velocity Jacobian (3, n) of a point attached to link ``last``."""
    n = origins.shape[0]
    Jv = np.zeros((3, n))
    for j in range(last + 1):
        Jv[:, j] = _cross(axes[j], point - origins[j])
    return Jv


@njit(cache=True)
def world_inertia(R, inertia):
    """``R I Rᵀ``: a link inertia expressed in the base frame."""
    return matmul(matmul(R, inertia), R.T.copy())


@njit(cache=True)
def mass_matrix(P, q):
    """Inertia matrix ``H(q)`` of eq. (1), armature included.

    ``H_jk = Σ_{i ≥ j,k} m_i Jv_i[:, j]·Jv_i[:, k] + z_j · (I_i^w z_k)``.
    """
    n = q.shape[0]
    origins, axes, rots, _, _ = link_frames(P, q)
    coms = _com_world(P, origins, rots)
    H = np.zeros((n, n))
    for j in range(n):
        H[j, j] = P.armature[j]
    for i in range(n):
        Jv = point_jacobian(origins, axes, coms[i], i)
        Iw = world_inertia(rots[i], P.inertia[i])
        for j in range(i + 1):
            Iz = matvec(Iw, axes[j])
            for k in range(j, i + 1):
                v = P.mass[i] * dot(Jv[:, j], Jv[:, k]) + dot(axes[k], Iz)
                H[j, k] += v
                if k != j:
                    H[k, j] += v
    return H


@njit(cache=True)
def mass_matrix_derivatives(P, q):
    """Analytic partial derivatives ``dH[k] = ∂H/∂q_k`` (n, n, n).

    A joint ``k`` rotates everything downstream rigidly about ``z_k``, so the derivative
    of any downstream vector ``v`` is ``z_k × v`` and of a world inertia ``I`` it is
    ``[z_k]× I − I [z_k]×``; columns of ``Jv_i`` upstream of ``k`` see only the motion
    of the point ``c_i``.
    """
    n = q.shape[0]
    origins, axes, rots, _, _ = link_frames(P, q)
    coms = _com_world(P, origins, rots)
    dH = np.zeros((n, n, n))
    for i in range(n):
        Jv = point_jacobian(origins, axes, coms[i], i)
        Iw = rots[i] @ P.inertia[i] @ rots[i].T
        Jw = np.zeros((3, n))
        for j in range(i + 1):
            Jw[:, j] = axes[j]
        for k in range(i + 1):
            dJv = np.zeros((3, n))
            dJw = np.zeros((3, n))
            dc = _cross(axes[k], coms[i] - origins[k])
            for j in range(i + 1):
                if k <= j:
                    dJv[:, j] = _cross(axes[k], Jv[:, j])
                    dJw[:, j] = _cross(axes[k], axes[j])
                else:
                    dJv[:, j] = _cross(axes[j], dc)
            S = np.zeros((3, 3))
            S[0, 1] = -axes[k, 2]
            S[0, 2] = axes[k, 1]
            S[1, 0] = axes[k, 2]
            S[1, 2] = -axes[k, 0]
            S[2, 0] = -axes[k, 1]
            S[2, 1] = axes[k, 0]
            dIw = S @ Iw - Iw @ S
            A = Jv.T @ dJv
            B = Jw.T @ Iw @ dJw
            dH[k] += P.mass[i] * (A + A.T) + B + B.T + Jw.T @ dIw @ Jw
    return dH


@njit(cache=True)
def coriolis_from_derivatives(dH, qd):
    """Christoffel-form ``C(q, q̇)`` from ``∂H/∂q`` (Property 2.2 holds by construction).

    ``C_ij = ½ Σ_k (∂_k H_ij + ∂_j H_ik − ∂_i H_jk) q̇_k``.
    """
    n = qd.shape[0]
    C = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += (dH[k, i, j] + dH[j, i, k] - dH[i, j, k]) * qd[k]
            C[i, j] = 0.5 * s
    return C


@njit(cache=True)
def coriolis_matrix(P, q, qd):
    """Coriolis/centripetal matrix ``C(q, q̇)`` in Christoffel form."""
    return coriolis_from_derivatives(mass_matrix_derivatives(P, q), qd)


@njit(cache=True)
def inverse_dynamics(P, q, qd, qdd):
    """Recursive Newton-Euler: ``H q̈ + C q̇ + g`` (no friction), in the base frame.

    Gravity enters as a base acceleration ``−g``; the forward pass propagates angular and
    origin accelerations, the backward pass the link wrenches about each joint origin.
    """
    n = q.shape[0]
    origins, axes, rots, _, _ = link_frames(P, q)
    coms = _com_world(P, origins, rots)
    forces = np.zeros((n, 3))
    moments = np.zeros((n, 3))
    w = np.zeros(3)
    wd = np.zeros(3)
    a = -P.gravity.copy()
    prev = origins[0]
    for i in range(n):
        d = origins[i] - prev
        a = a + _cross(wd, d) + _cross(w, _cross(w, d))
        w_new = w + axes[i] * qd[i]
        wd = wd + axes[i] * qdd[i] + _cross(w, axes[i]) * qd[i]
        w = w_new
        r = coms[i] - origins[i]
        ac = a + _cross(wd, r) + _cross(w, _cross(w, r))
        Iw = world_inertia(rots[i], P.inertia[i])
        forces[i] = P.mass[i] * ac
        moments[i] = matvec(Iw, wd) + _cross(w, matvec(Iw, w)) + _cross(r, forces[i])
        prev = origins[i]
    tau = np.zeros(n)
    f = np.zeros(3)
    m = np.zeros(3)
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            m = m + _cross(origins[i + 1] - origins[i], f)
        f = f + forces[i]
        m = m + moments[i]
        tau[i] = dot(m, axes[i]) + P.armature[i] * qdd[i]
    return tau


@njit(cache=True)
def gravity_torque(P, q):
    """Gravity vector ``g(q)`` of eq. (1) (the torque that gravity must be balanced by)."""
    zero = np.zeros(q.shape[0])
    return inverse_dynamics(P, q, zero, zero)


@njit(cache=True)
def nonlinear_effects(P, q, qd):
    """``N(q, q̇) = C(q, q̇) q̇ + D q̇ + g(q)`` of eq. (9), by Newton-Euler."""
    return inverse_dynamics(P, q, qd, np.zeros(q.shape[0])) + P.damping * qd


@njit(cache=True)
def potential_energy(P, q):
    """Gravitational potential energy ``−Σ m_i g·c_i``."""
    origins, _axes, rots, _, _ = link_frames(P, q)
    coms = _com_world(P, origins, rots)
    u = 0.0
    for i in range(q.shape[0]):
        u -= P.mass[i] * dot(P.gravity, coms[i])
    return u


@njit(cache=True)
def forward_kinematics(P, q):
    """Task coordinates ``x(q)`` (eq. (3)): tip position rows and planar angle rows."""
    n = q.shape[0]
    _, _, _, tip, _ = link_frames(P, q)
    x = np.empty(n)
    for r in range(n):
        code = P.task_rows[r]
        if code < 3:
            x[r] = tip[code]
        else:
            x[r] = P.angle_offset[r] + dot(P.angle_sign[r], q)
    return x


@njit(cache=True)
def tip_position(P, q):
    """World position (3,) of the tool point."""
    _, _, _, tip, _ = link_frames(P, q)
    return tip


@njit(cache=True)
def jacobian(P, q):
    """Analytic Jacobian ``J(q) = ∂x/∂q`` of eq. (4) (n, n)."""
    n = q.shape[0]
    origins, axes, _, tip, _ = link_frames(P, q)
    Jv = point_jacobian(origins, axes, tip, n - 1)
    J = np.empty((n, n))
    for r in range(n):
        code = P.task_rows[r]
        if code < 3:
            J[r] = Jv[code]
        else:
            J[r] = P.angle_sign[r]
    return J


@njit(cache=True)
def point_acceleration_bias(origins, axes, point, qd):
    """World acceleration (3,) of a point of the last link at ``q̈ = 0`` (``J̇_v q̇``).

    Uses ``d/dt (z_j × (p − o_j)) = ż_j × (p − o_j) + z_j × (ṗ − ȯ_j)`` with
    ``ż_j = ω_{j−1} × z_j``.
    """
    n = qd.shape[0]
    point_vel = np.zeros(3)
    for k in range(n):
        point_vel += _cross(axes[k], point - origins[k]) * qd[k]
    w = np.zeros(3)
    acc = np.zeros(3)
    for j in range(n):
        odot = np.zeros(3)
        for k in range(j):
            odot += _cross(axes[k], origins[j] - origins[k]) * qd[k]
        zdot = _cross(w, axes[j])
        acc += (_cross(zdot, point - origins[j]) + _cross(axes[j], point_vel - odot)) * qd[j]
        w = w + axes[j] * qd[j]
    return acc


@njit(cache=True)
def jacobian_dot_qd(P, q, qd):
    """``J̇(q, q̇) q̇``: the task acceleration at ``q̈ = 0``.

    Angle rows are linear in ``q``, so their term is zero.
    """
    n = q.shape[0]
    origins, axes, _, tip, _ = link_frames(P, q)
    acc = point_acceleration_bias(origins, axes, tip, qd)
    out = np.zeros(n)
    for r in range(n):
        code = P.task_rows[r]
        if code < 3:
            out[r] = acc[code]
    return out


@njit(cache=True)
def manipulability(P, q):
    """Yoshikawa manipulability ``|det J(q)|`` of the square analytic Jacobian."""
    return abs(np.linalg.det(jacobian(P, q)))


@njit(cache=True)
def inverse_kinematics_newton(P, x, q0, tol, max_iter):
    """Task-space Newton iteration from ``q0`` (the branch of ``q0`` is kept).

    Returns ``(q, residual_norm, iterations)``; the caller decides what a failure means.
    """
    q = q0.copy()
    res = np.inf
    it = 0
    for it in range(max_iter):
        err = x - forward_kinematics(P, q)
        res = np.sqrt(dot(err, err))
        if res < tol:
            return q, res, it
        J = jacobian(P, q)
        dq = solve(J, err)
        # a bounded step keeps far-away targets from jumping to another branch
        step = np.sqrt(dot(dq, dq))
        if step > 0.5:
            dq *= 0.5 / step
        q = q + dq
    err = x - forward_kinematics(P, q)
    return q, np.sqrt(dot(err, err)), it + 1
