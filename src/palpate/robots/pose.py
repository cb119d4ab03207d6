"""The tool pose of a spatial arm: its rotation, the 6×n geometric Jacobian, pose errors and
the damped-least-squares inverse kinematics, as compiled kernels (see ``docs/spatial.md``).

A spatial arm (n ≥ 6 joints, task coordinates ``(x, y, z)``: the tool point) has a tool
pose ``(p, R)``. The geometric Jacobian ``J = [J_v; J_ω]`` (6×n) maps ``q̇`` to the tool
point's velocity and the tool's angular velocity, both in the base frame.

Inverse kinematics (:func:`pose_ik_into`) is a Newton iteration on the pose error
``e = (p_d − p, log(R_d Rᵀ))`` with the damped least-squares step
``Δq = Jᵀ (J Jᵀ + μ² I)⁻¹ e`` (Nakamura and Hanafusa): ``μ² = μ₀² (1 − w/w₀)²`` below the
manipulability ``w₀`` (``w = √det(J Jᵀ)``) and 0 above it, so that away from singularities
the step is the exact minimum-norm one and the iteration converges to the pose itself.
For n > 6 the minimum-norm steps leave the null space of ``J`` alone; the posture there
is set by the reference's rate (:func:`dls_rate_into`).

Sizes: ``n = len(P.joint_ids)`` (a compile-time constant, see
:mod:`palpate.robots.chain`); the pose quantities are 3- and 6-vectors.
"""

from __future__ import annotations

import numpy as np

from palpate._jit import inplace, linked
from palpate.robots import chain
from palpate.small import ldl_factor_into, ldl_solve_inplace, transpose_matvec_into

POSE = 6  # rows of the geometric Jacobian


@linked
def tip_rotation_into(P, W, R):
    """The tool frame's world rotation ``R_{n−1} tip_rot`` into ``R`` (3, 3), from the
    frames in ``W``."""
    n = len(P.joint_ids)
    last, tip = W.rots[n - 1], P.tip_rot
    for i in range(3):
        for j in range(3):
            R[i, j] = last[i, 0] * tip[0, j] + last[i, 1] * tip[1, j] + last[i, 2] * tip[2, j]


@linked
def geometric_jacobian_from(P, W, J):
    """The 6×n geometric Jacobian into ``J``: rows 0-2 ``W.Jv`` (filled by
    :func:`palpate.robots.chain.tip_jacobian_into`), rows 3-5 the world joint axes."""
    for j in range(len(P.joint_ids)):
        for i in range(3):
            J[i, j] = W.Jv[i, j]
            J[3 + i, j] = W.axes[j, i]


@inplace
def rotation_error(Rd, R):
    """``log(R_d Rᵀ)``: the world rotation vector that turns ``R`` into ``R_d``.

    From ``E = R_d Rᵀ``: ``cos θ = (tr E − 1)/2`` and ``sin θ u = vee(E − Eᵀ)/2``, so the
    vector is ``θ/sin θ · vee(E − Eᵀ)/2`` (the limit 1 at θ → 0). Exact below θ = π − 1e-6
    (beyond it the axis is ill-defined; a reference moves far less in a sample).
    """
    e00 = e11 = e22 = 0.0
    a0 = a1 = a2 = 0.0  # vee(E − Eᵀ)/2
    for k in range(3):
        e00 += Rd[0, k] * R[0, k]
        e11 += Rd[1, k] * R[1, k]
        e22 += Rd[2, k] * R[2, k]
        a0 += 0.5 * (Rd[2, k] * R[1, k] - Rd[1, k] * R[2, k])
        a1 += 0.5 * (Rd[0, k] * R[2, k] - Rd[2, k] * R[0, k])
        a2 += 0.5 * (Rd[1, k] * R[0, k] - Rd[0, k] * R[1, k])
    c = min(1.0, max(-1.0, 0.5 * (e00 + e11 + e22 - 1.0)))
    s = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    theta = np.arctan2(s, c)
    scale = 1.0 if s < 1e-12 else theta / s
    return scale * a0, scale * a1, scale * a2


@inplace
def rotate_by(v0, v1, v2, R):
    """``R ← exp([v]×) R``: the rotation by the vector ``v`` (angle ``|v|`` about ``v``)
    applied to ``R`` from the left (Rodrigues)."""
    theta = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if theta < 1e-300:
        return
    k0, k1, k2 = v0 / theta, v1 / theta, v2 / theta
    s = np.sin(theta)
    c = 1.0 - np.cos(theta)
    # exp([k]× θ) = I + sin θ [k]× + (1 − cos θ) [k]×²
    r00 = 1.0 - c * (k1 * k1 + k2 * k2)
    r11 = 1.0 - c * (k0 * k0 + k2 * k2)
    r22 = 1.0 - c * (k0 * k0 + k1 * k1)
    r01 = -s * k2 + c * k0 * k1
    r10 = s * k2 + c * k0 * k1
    r02 = s * k1 + c * k0 * k2
    r20 = -s * k1 + c * k0 * k2
    r12 = -s * k0 + c * k1 * k2
    r21 = s * k0 + c * k1 * k2
    for j in range(3):
        x0, x1, x2 = R[0, j], R[1, j], R[2, j]
        R[0, j] = r00 * x0 + r01 * x1 + r02 * x2
        R[1, j] = r10 * x0 + r11 * x1 + r12 * x2
        R[2, j] = r20 * x0 + r21 * x1 + r22 * x2


@inplace
def pose_error_into(W, R, p_d, R_d, e):
    """The pose error ``(p_d − p, log(R_d Rᵀ))`` into ``e`` (6,) with the tool point ``W.tip``
    and its rotation ``R``; returns its norm."""
    for i in range(3):
        e[i] = p_d[i] - W.tip[i]
    e[3], e[4], e[5] = rotation_error(R_d, R)
    s = 0.0
    for i in range(POSE):
        s += e[i] * e[i]
    return np.sqrt(s)


@inplace
def damped_gram_into(J, mu0, w0, G, L, n):
    """``G = J Jᵀ + μ² I`` (6×6) and its LDLᵀ factor ``L``; returns ``w = √det(J Jᵀ)``.

    ``μ² = μ₀² (1 − w/w₀)²`` below ``w₀``, else 0: the step is damped only near a
    singularity. ``w`` is the product of the undamped factor's pivots.
    """
    for i in range(POSE):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += J[i, k] * J[j, k]
            G[i, j] = s
            G[j, i] = s
    ldl_factor_into(G, L, POSE)
    det = 1.0
    for i in range(POSE):
        det *= L[i, i]
    w = np.sqrt(max(det, 0.0))
    if w < w0:
        mu2 = mu0 * mu0 * (1.0 - w / w0) * (1.0 - w / w0)
        for i in range(POSE):
            G[i, i] += mu2
        ldl_factor_into(G, L, POSE)
    return w


@inplace
def dls_solve_into(J, L, v, out, n):
    """``out = Jᵀ G⁻¹ v`` with the factor ``L`` of :func:`damped_gram_into` (``v`` (6,) is
    overwritten with ``G⁻¹ v``)."""
    ldl_solve_inplace(L, v, POSE)
    transpose_matvec_into(J, v, out, POSE, n)


@linked
def pose_ik_into(P, W, p_d, R_d, q, tol, max_iter, mu0, w0, J, R, G, L, e, dq):
    """Damped least-squares Newton iteration to the pose ``(p_d, R_d)`` from ``q`` (in place;
    the branch of ``q`` is kept). ``W`` is left at the frames of the returned ``q``, and
    ``J``, ``R`` at its Jacobian and rotation; ``G``, ``L`` (6, 6), ``e`` (6,) and ``dq``
    (n,) are scratch.

    Returns ``(residual, manipulability)``: the pose error norm at the returned ``q``
    and ``√det(J Jᵀ)`` there.
    """
    n = len(P.joint_ids)
    w = 0.0
    res = np.inf
    for it in range(max_iter + 1):
        chain.frames_into(P, q, W)
        chain.tip_jacobian_into(P, W)
        geometric_jacobian_from(P, W, J)
        tip_rotation_into(P, W, R)
        res = pose_error_into(W, R, p_d, R_d, e)
        w = damped_gram_into(J, mu0, w0, G, L, n)
        if res < tol or it == max_iter:
            break
        dls_solve_into(J, L, e, dq, n)
        # a bounded step keeps far-away targets from jumping to another branch
        step = 0.0
        for i in range(n):
            step += dq[i] * dq[i]
        scale = min(1.0, 0.5 / np.sqrt(step)) if step > 0.0 else 1.0
        for i in range(n):
            q[i] = q[i] + scale * dq[i]
    return res, w


@inplace
def dls_rate_into(J, L, twist, v, posture, qd, n):
    """``q̇ = J⁺ twist + (I − J⁺ J) posture`` with ``J⁺ = Jᵀ (J Jᵀ + μ² I)⁻¹`` (the factor
    ``L`` of :func:`damped_gram_into`): the reference rate of the pose and, for n > 6, the
    posture rate projected onto the null space of ``J``. ``v`` (6,) is scratch."""
    for i in range(POSE):
        s = twist[i]
        for k in range(n):
            s -= J[i, k] * posture[k]
        v[i] = s
    dls_solve_into(J, L, v, qd, n)
    for k in range(n):
        qd[k] += posture[k]


def pose_ik(P, p_d, R_d, q0, tol=1e-12, max_iter=100, mu0=0.0, w0=0.0):
    """:func:`pose_ik_into` from ``q0`` with fresh buffers; returns ``(q, residual, w)``."""
    n = q0.shape[0]
    q = np.array(q0, dtype=float)
    res, w = pose_ik_into(P, chain.chain_work(n), np.asarray(p_d, dtype=float),
                          np.asarray(R_d, dtype=float), q, tol, max_iter, mu0, w0,
                          np.empty((POSE, n)), np.empty((3, 3)), np.empty((POSE, POSE)),
                          np.empty((POSE, POSE)), np.empty(POSE), np.empty(n))
    return q, res, w
