"""The chain kernels of a planar arm: every joint turns about the base z axis.

A chain is *planar* when every joint frame keeps the parent's orientation at ``q_i = 0``
(``joint_rot[i]`` the identity) and turns about its own ``+z`` (``joint_axis[i] = e_z``),
as the paper's CRS A465 (joints 2, 3 and 5) does. Link ``i`` is then rotated by
``Rz(θ_i)`` with ``θ_i = q_0 + … + q_i``, every joint axis is ``e_z``, and eq. (1) is the
planar rigid-body model: ``H_jk = Σ_{i ≥ j,k} m_i (c_i − o_j)·(c_i − o_k) + I_zz,i`` (the
in-plane components), armature on the diagonal, and the joint torques of Newton-Euler are
the z moments of in-plane forces. A body's products of inertia and a gravity or offset
along z produce moments about x and y only, which the joints' bearings take: none of them
enters ``τ``, so these kernels are exact for any link inertia.

They fill the same :class:`~palpate.robots.chain.ChainWork` fields as the general kernels
of :mod:`palpate.robots.chain` (``origins``, ``axes``, ``rots``, ``tip``, ``coms``), so every
other kernel (Jacobians, task coordinates, contact terms) reads them unchanged, except the
world inertias ``W.inertias``: only the general inertia matrix and Newton-Euler read them,
and a planar chain never reaches those. :func:`palpate.robots.chain.specialized` marks a
chain planar (``ChainParams.planar``), and the chain's dispatch picks these kernels when
numba types the call, so a planar arm's compiled code holds no general kernel.

Why: one position evaluation (frames, bodies, ``H(q)``, tool Jacobian) of the CRS arm
takes 53 ns here against 155 ns in general form, Newton-Euler 11 ns against 47 ns
(``docs/design.md``), and the plant and the controller run them 6 and 5 times a sample.
Both forms agree to round-off (``tests/test_planar.py``).
"""

from __future__ import annotations

import numpy as np

from palpate._jit import linked


def is_planar(joint_rot: np.ndarray, joint_axis: np.ndarray) -> bool:
    """True when every joint frame is unrotated at ``q = 0`` and turns about its ``+z``
    (exactly: a chain within round-off of it keeps the general kernels)."""
    n = joint_axis.shape[0]
    return bool(np.array_equal(joint_rot, np.broadcast_to(np.eye(3), (n, 3, 3)))
                and np.array_equal(joint_axis, np.broadcast_to([0.0, 0.0, 1.0], (n, 3))))


@linked
def frames(P, q, W):
    """World placement of every joint frame and of the tool point at ``q`` into ``W``:
    ``o_i = o_{i−1} + Rz(θ_{i−1}) p_i``, ``z_i = e_z``, ``R_i = Rz(θ_i)`` and the tool point
    ``o_{n−1} + Rz(θ_{n−1}) t``."""
    xyz, tip_xyz = P.joint_xyz, P.tip_xyz
    origins, axes, rots, tip = W.origins, W.axes, W.rots, W.tip
    c, s, theta = 1.0, 0.0, 0.0
    p0 = p1 = p2 = 0.0
    for i in range(len(P.joint_ids)):
        x0, x1 = xyz[i, 0], xyz[i, 1]
        p0 += c * x0 - s * x1
        p1 += s * x0 + c * x1
        p2 += xyz[i, 2]
        origins[i, 0], origins[i, 1], origins[i, 2] = p0, p1, p2
        axes[i, 0], axes[i, 1], axes[i, 2] = 0.0, 0.0, 1.0
        theta += q[i]
        c = np.cos(theta)
        s = np.sin(theta)
        rots[i, 0, 0], rots[i, 0, 1], rots[i, 0, 2] = c, -s, 0.0
        rots[i, 1, 0], rots[i, 1, 1], rots[i, 1, 2] = s, c, 0.0
        rots[i, 2, 0], rots[i, 2, 1], rots[i, 2, 2] = 0.0, 0.0, 1.0
    t0, t1 = tip_xyz[0], tip_xyz[1]
    tip[0] = p0 + (c * t0 - s * t1)
    tip[1] = p1 + (s * t0 + c * t1)
    tip[2] = p2 + tip_xyz[2]


@linked
def bodies(P, W):
    """World centres of mass ``c_i = o_i + Rz(θ_i) c_i^l`` into ``W.coms`` (the world
    inertias are not needed: see the module docstring)."""
    com = P.com
    o, rots, coms = W.origins, W.rots, W.coms
    for i in range(len(P.joint_ids)):
        c, s = rots[i, 0, 0], rots[i, 1, 0]
        c0, c1 = com[i, 0], com[i, 1]
        coms[i, 0] = o[i, 0] + (c * c0 - s * c1)
        coms[i, 1] = o[i, 1] + (s * c0 + c * c1)
        coms[i, 2] = o[i, 2] + com[i, 2]


@linked
def mass_matrix(P, W, H):
    """Inertia matrix ``H(q)`` of eq. (1) into ``H`` from the frames and bodies in ``W``:
    ``H_jk = Σ_{i ≥ j,k} m_i (c_i − o_j)·(c_i − o_k) + I_zz,i`` over the in-plane
    components, armature on the diagonal."""
    n = len(P.joint_ids)
    o, coms = W.origins, W.coms
    for j in range(n):
        for k in range(n):
            H[j, k] = P.armature[j] if j == k else 0.0
    for i in range(n):
        m, izz = P.mass[i], P.inertia[i, 2, 2]
        c0, c1 = coms[i, 0], coms[i, 1]
        for j in range(i + 1):
            d0, d1 = c0 - o[j, 0], c1 - o[j, 1]
            for k in range(j, i + 1):
                H[j, k] += m * (d0 * (c0 - o[k, 0]) + d1 * (c1 - o[k, 1])) + izz
    for j in range(n):
        for k in range(j + 1, n):
            H[k, j] = H[j, k]


@linked
def newton_euler(P, W, qd, qdd, damped, tau):
    """Recursive Newton-Euler ``H q̈ + C q̇ + g`` (``+ D q̇`` when ``damped``) into ``tau``,
    from the frames and bodies in ``W``, in the plane.

    Link ``i`` turns at ``ω_i = Σ_{k≤i} q̇_k`` with ``ω̇_i = Σ_{k≤i} q̈_k`` (scalars about z);
    gravity enters as the base acceleration ``−g``, and an origin or COM at the lever ``d``
    from a point of known acceleration ``a`` accelerates at ``a + ω̇ e_z × d − ω² d``. The
    backward pass sums the z moments about each joint origin.
    """
    mass, armature, gravity, damping = P.mass, P.armature, P.gravity, P.damping
    o, com, F, Mo = W.origins, W.coms, W.forces, W.moments
    n = len(P.joint_ids)
    w = e = 0.0
    a0, a1 = -gravity[0], -gravity[1]
    for i in range(n):
        prev = max(i - 1, 0)  # the base link sees no lever from the previous origin
        d0, d1 = o[i, 0] - o[prev, 0], o[i, 1] - o[prev, 1]
        a0, a1 = a0 - e * d1 - w * w * d0, a1 + e * d0 - w * w * d1
        e = e + qdd[i]
        w = w + qd[i]
        r0, r1 = com[i, 0] - o[i, 0], com[i, 1] - o[i, 1]
        m = mass[i]
        f0 = m * (a0 - e * r1 - w * w * r0)
        f1 = m * (a1 + e * r0 - w * w * r1)
        F[i, 0], F[i, 1] = f0, f1
        Mo[i, 2] = P.inertia[i, 2, 2] * e + (r0 * f1 - r1 * f0)  # about o_i
    last = n - 1
    f0, f1 = F[last, 0], F[last, 1]
    mz = Mo[last, 2]
    tau[last] = mz + armature[last] * qdd[last]
    for i in range(n - 2, -1, -1):
        d0, d1 = o[i + 1, 0] - o[i, 0], o[i + 1, 1] - o[i, 1]
        mz = mz + (d0 * f1 - d1 * f0) + Mo[i, 2]
        f0, f1 = f0 + F[i, 0], f1 + F[i, 1]
        tau[i] = mz + armature[i] * qdd[i]
    if damped:
        for i in range(n):
            tau[i] = tau[i] + damping[i] * qd[i]
