"""Rigid-body dynamics and kinematics of serial revolute chains, as compiled kernels.

Every built-in robot (and every serial revolute URDF) is a :class:`ChainParams`, a
NamedTuple of arrays, so that one set of numba kernels serves all of them and runs
unchanged inside a compiled closed loop. The kernels are plain NumPy-style scalar code:
``palpate.reference.pure(kernel)`` runs the very same arithmetic uncompiled, which is the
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

Speed: every kernel that needs the placement of the links at ``q`` reads it from a
:class:`ChainWork`, filled once per configuration by :func:`frames_into` (kinematics) and
:func:`_bodies` (world COMs and, for a general chain, inertias), so ``H``, ``N``, ``J``,
``J̇q̇`` and the contact terms of one plant evaluation share a single forward pass. The
``*_into`` kernels write into caller-owned buffers and allocate nothing (a numba
allocation costs about as much as a 3x3 product); the allocating functions
(:func:`mass_matrix`, :func:`jacobian`, ...) are plain Python that allocates a workspace
and calls the kernels, so they compile nothing of their own and give the kernels' results
bit for bit.

The ``*_into`` kernels keep 3-vectors and 3x3 products in scalar locals. The frames,
bodies, inertia matrix and tool Jacobian of one configuration are one kernel,
:func:`position_into`, and its pieces and :func:`newton_euler_into` are ``linked``
kernels, which LLVM inlines into their callers (called with their arguments spelled out,
each passing the 25 arrays of ``ChainParams`` and ``ChainWork``, Newton-Euler measured
280 ns against 53 ns inlined); see :mod:`palpate._jit` and ``docs/design.md`` for the
compile-time rules.

A planar chain (every joint turning about the base z axis, :func:`specialized`) runs the
kernels of :mod:`palpate.robots.planar` instead: :func:`_frames`, :func:`_bodies`,
:func:`_mass_matrix` and :func:`newton_euler_into` dispatch on ``ChainParams.planar``
when numba types the call, so each chain compiles one form.

The joint count of the hot kernels is ``n = len(P.joint_ids)``, the length of a tuple,
which is part of its numba type: every loop over the joints then has a trip count fixed
at compile time, which LLVM unrolls, and kernels without ``P`` receive that ``n`` as an
argument. Reading ``n`` from an array's shape instead leaves LLVM generic loops with
run-time guards: the paper-simulation closed loop was about 1.8x slower that way, and
compiled no faster (measured, 3-joint arm). A chain of another length compiles its own
copy, about 30 s once, cached from then on.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS, fused, inplace, linked
from palpate.robots import planar
from palpate.small import copy_vector, dot, matmul, matvec, solve_inplace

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
    # (0, 1, .., n − 1): a tuple, so that n = len(joint_ids) is known when numba compiles
    # (see "Speed" in the module docstring); build it with joint_ids_of(n)
    joint_ids: tuple
    # (True,) for a planar chain (robots/planar.py), () otherwise; a tuple for the same
    # reason as joint_ids. Set by specialized(), never by hand: a chain whose joint_rot or
    # joint_axis is replaced passes through specialized() again (() is always correct)
    planar: tuple = ()


class ChainWork(NamedTuple):
    """One chain at one configuration (allocate once with :func:`chain_work`).

    ``origins`` .. ``tip`` are filled by :func:`frames_into`, ``coms`` and ``inertias`` by
    :func:`_bodies`, ``Jv`` by :func:`tip_jacobian_into`; the rest is scratch. For a planar
    chain ``inertias`` stays unfilled: only the general kernels read it.
    """

    origins: np.ndarray  # (n, 3) joint origins o_i
    axes: np.ndarray  # (n, 3) joint axes z_i in the world frame
    rots: np.ndarray  # (n, 3, 3) link rotations R_i (after the joint rotation)
    tip: np.ndarray  # (3,) tool point
    coms: np.ndarray  # (n, 3) link centres of mass in the world frame
    inertias: np.ndarray  # (n, 3, 3) link inertias R_i I_i R_iᵀ about the COM, world frame
    Jv: np.ndarray  # (3, n) linear Jacobian of the tool point
    Jc: np.ndarray  # (3, n) linear Jacobian of one link's COM (mass matrix scratch)
    forces: np.ndarray  # (n, 3) Newton-Euler link forces
    moments: np.ndarray  # (n, 3) Newton-Euler link moments about the joint origin o_i
    zero: np.ndarray  # (n,) zeros (the q̈ = 0 of the bias forces); never written


def joint_ids_of(n: int) -> tuple:
    """The :attr:`ChainParams.joint_ids` of an ``n``-joint chain."""
    return tuple(range(n))


def specialized(P: ChainParams) -> ChainParams:
    """``P`` marked for the kernels its structure allows: planar (:mod:`palpate.robots.planar`)
    when every joint turns about the base z axis, general otherwise. Every robot model's
    chain passes through here (:class:`palpate.robots.model.RobotModel`)."""
    return P._replace(planar=(True,) if planar.is_planar(P.joint_rot, P.joint_axis) else ())


def _planar_type(P) -> bool:
    """True when the numba type of a :class:`ChainParams` is a planar chain's."""
    return len(P.types[P.fields.index("planar")]) > 0


def chain_work(n):
    """A zeroed :class:`ChainWork` for an ``n``-joint chain."""
    return ChainWork(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros(3),
                     np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((3, n)), np.zeros((3, n)),
                     np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n))


def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@inplace
def _cross3(a0, a1, a2, b0, b1, b2):
    """``a × b`` on scalar components (no array)."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@inplace
def _mul33(a00, a01, a02, a10, a11, a12, a20, a21, a22,
           b00, b01, b02, b10, b11, b12, b20, b21, b22):
    """The 3x3 product ``A B`` on scalar entries (row-major), summed in the order of
    :func:`palpate.small.matmul`."""
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21,
            a00 * b02 + a01 * b12 + a02 * b22, a10 * b00 + a11 * b10 + a12 * b20,
            a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21,
            a20 * b02 + a21 * b12 + a22 * b22)


@linked
def frames_into(P, q, W):
    """World placement of every joint frame and of the tool point at ``q``, into ``W``
    (:func:`_frames`)."""
    _frames(P, q, W)


def _frames(P, q, W):
    """World placement of every joint frame and of the tool point at ``q``, into ``W``:
    :func:`palpate.robots.planar.frames` for a planar chain, :func:`_spatial_frames`
    otherwise (chosen when numba types the call)."""
    (planar.frames if P.planar else _spatial_frames)(P, q, W)


@overload(_frames, inline="always", jit_options=OVERLOAD_OPTIONS)
def _frames_by_structure(P, q, W):
    kernel = planar.frames if _planar_type(P) else _spatial_frames

    def impl(P, q, W):
        kernel(P, q, W)

    return impl


@linked
def _spatial_frames(P, q, W):
    """World placement of every joint frame and of the tool point at ``q``, into ``W``.

    Fills ``W.origins``, ``W.axes``, ``W.rots`` and ``W.tip`` (see :func:`link_frames`):
    ``o_i = o_{i−1} + R_{i−1} p_i``, ``z_i = R_{i−1} R^j_i a_i`` and
    ``R_i = R_{i−1} R^j_i Rot(a_i, q_i)`` (Rodrigues).
    """
    xyz, jrot, jax, tip_xyz = P.joint_xyz, P.joint_rot, P.joint_axis, P.tip_xyz
    origins, axes, rots, tip = W.origins, W.axes, W.rots, W.tip
    # the parent frame (base: identity at the origin)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    p0 = p1 = p2 = 0.0
    for i in range(len(P.joint_ids)):
        x0, x1, x2 = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        p0 += r00 * x0 + r01 * x1 + r02 * x2
        p1 += r10 * x0 + r11 * x1 + r12 * x2
        p2 += r20 * x0 + r21 * x1 + r22 * x2
        origins[i, 0] = p0
        origins[i, 1] = p1
        origins[i, 2] = p2
        # joint frame at q_i = 0 and its world axis
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = _mul33(
            r00, r01, r02, r10, r11, r12, r20, r21, r22,
            jrot[i, 0, 0], jrot[i, 0, 1], jrot[i, 0, 2], jrot[i, 1, 0], jrot[i, 1, 1],
            jrot[i, 1, 2], jrot[i, 2, 0], jrot[i, 2, 1], jrot[i, 2, 2])
        x, y, z = jax[i, 0], jax[i, 1], jax[i, 2]
        axes[i, 0] = j00 * x + j01 * y + j02 * z
        axes[i, 1] = j10 * x + j11 * y + j12 * z
        axes[i, 2] = j20 * x + j21 * y + j22 * z
        # Rodrigues' rotation about the unit axis (x, y, z)
        c = np.cos(q[i])
        s = np.sin(q[i])
        v = 1.0 - c
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _mul33(
            j00, j01, j02, j10, j11, j12, j20, j21, j22,
            c + x * x * v, x * y * v - z * s, x * z * v + y * s,
            y * x * v + z * s, c + y * y * v, y * z * v - x * s,
            z * x * v - y * s, z * y * v + x * s, c + z * z * v)
        rots[i, 0, 0], rots[i, 0, 1], rots[i, 0, 2] = r00, r01, r02
        rots[i, 1, 0], rots[i, 1, 1], rots[i, 1, 2] = r10, r11, r12
        rots[i, 2, 0], rots[i, 2, 1], rots[i, 2, 2] = r20, r21, r22
    t0, t1, t2 = tip_xyz[0], tip_xyz[1], tip_xyz[2]
    tip[0] = p0 + (r00 * t0 + r01 * t1 + r02 * t2)
    tip[1] = p1 + (r10 * t0 + r11 * t1 + r12 * t2)
    tip[2] = p2 + (r20 * t0 + r21 * t1 + r22 * t2)


def _bodies(P, W):
    """World COMs (and, for a general chain, inertias) from the frames in ``W``:
    :func:`palpate.robots.planar.bodies` or :func:`_spatial_bodies`."""
    (planar.bodies if P.planar else _spatial_bodies)(P, W)


@overload(_bodies, inline="always", jit_options=OVERLOAD_OPTIONS)
def _bodies_by_structure(P, W):
    kernel = planar.bodies if _planar_type(P) else _spatial_bodies

    def impl(P, W):
        kernel(P, W)

    return impl


@linked
def _spatial_bodies(P, W):
    """World COMs ``c_i = o_i + R_i c_i^l`` and inertias ``R_i I_i R_iᵀ`` (products in the
    order of :func:`palpate.small.matmul`) from the frames in ``W``."""
    com, inertia = P.com, P.inertia
    origins, rots, coms, inertias = W.origins, W.rots, W.coms, W.inertias
    for i in range(len(P.joint_ids)):
        r00, r01, r02 = rots[i, 0, 0], rots[i, 0, 1], rots[i, 0, 2]
        r10, r11, r12 = rots[i, 1, 0], rots[i, 1, 1], rots[i, 1, 2]
        r20, r21, r22 = rots[i, 2, 0], rots[i, 2, 1], rots[i, 2, 2]
        c0, c1, c2 = com[i, 0], com[i, 1], com[i, 2]
        coms[i, 0] = origins[i, 0] + (r00 * c0 + r01 * c1 + r02 * c2)
        coms[i, 1] = origins[i, 1] + (r10 * c0 + r11 * c1 + r12 * c2)
        coms[i, 2] = origins[i, 2] + (r20 * c0 + r21 * c1 + r22 * c2)
        t00, t01, t02, t10, t11, t12, t20, t21, t22 = _mul33(
            r00, r01, r02, r10, r11, r12, r20, r21, r22,
            inertia[i, 0, 0], inertia[i, 0, 1], inertia[i, 0, 2], inertia[i, 1, 0],
            inertia[i, 1, 1], inertia[i, 1, 2], inertia[i, 2, 0], inertia[i, 2, 1],
            inertia[i, 2, 2])
        (inertias[i, 0, 0], inertias[i, 0, 1], inertias[i, 0, 2], inertias[i, 1, 0],
         inertias[i, 1, 1], inertias[i, 1, 2], inertias[i, 2, 0], inertias[i, 2, 1],
         inertias[i, 2, 2]) = _mul33(t00, t01, t02, t10, t11, t12, t20, t21, t22,
                                     r00, r10, r20, r01, r11, r21, r02, r12, r22)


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
    W = chain_work(n)
    frames_into(P, q, W)
    return W.origins, W.axes, W.rots, W.tip, matmul(W.rots[n - 1], P.tip_rot)


def _com_world(P, origins, rots):
    n = origins.shape[0]
    c = np.empty((n, 3))
    for i in range(n):
        c[i] = origins[i] + matvec(rots[i], P.com[i])
    return c


@linked
def _point_jacobian_into(origins, axes, p0, p1, p2, last, Jv, n):
    """Linear velocity Jacobian of the point ``p`` of link ``last`` into ``Jv`` (3, n):
    column ``j ≤ last`` is ``z_j × (p − o_j)``, the others zero."""
    for j in range(n):
        if j <= last:
            c0, c1, c2 = _cross3(axes[j, 0], axes[j, 1], axes[j, 2],
                                 p0 - origins[j, 0], p1 - origins[j, 1], p2 - origins[j, 2])
        else:
            c0 = c1 = c2 = 0.0
        Jv[0, j] = c0
        Jv[1, j] = c1
        Jv[2, j] = c2


def point_jacobian(origins, axes, point, last):
    """Linear velocity Jacobian (3, n) of a point attached to link ``last``."""
    Jv = np.zeros((3, origins.shape[0]))
    _point_jacobian_into(origins, axes, point[0], point[1], point[2], last, Jv,
                         origins.shape[0])
    return Jv


@linked
def tip_jacobian_into(P, W):
    """The tool point's linear Jacobian ``J_v`` into ``W.Jv`` (frames in ``W``)."""
    _tip_jacobian(P, W)


@fused
def _tip_jacobian(P, W):
    """:func:`tip_jacobian_into`, fused into :func:`position_into`."""
    tip, n = W.tip, len(P.joint_ids)
    _point_jacobian_into(W.origins, W.axes, tip[0], tip[1], tip[2], n - 1, W.Jv, n)


@linked
def position_into(P, q, W, H):
    """The position evaluation shared by the plant and the controller: the frames, bodies
    and tool Jacobian at ``q`` into ``W`` and the inertia matrix ``H(q)`` into ``H``.

    One kernel for four: the chain's parameters and workspace hold 25 arrays, whose
    passing cost as much as the arithmetic of a 3-joint arm when each step was a call (the
    pieces are inlined into it).
    """
    _frames(P, q, W)
    _bodies(P, W)
    _mass_matrix(P, W, H)
    _tip_jacobian(P, W)


COMPOSITE_FROM = 6  # joints from which H(q) is built by composite rigid bodies


def _mass_matrix(P, W, H):
    """Inertia matrix ``H(q)`` of eq. (1) into ``H`` from the frames and bodies in ``W``.

    A planar chain uses :func:`palpate.robots.planar.mass_matrix`. Chains of
    ``COMPOSITE_FROM`` joints or more (the spatial arms) use composite rigid bodies, O(n²)
    (:func:`_mass_matrix_composite`): for the Panda it took the position evaluation from
    503 ns to 381 ns. The other short chains (the Touch) keep the O(n³) sum over links
    (:func:`_mass_matrix_sum`), whose round-off paper-experiment's golden metrics were
    recorded with. All agree with Pinocchio to round-off. The form is chosen when numba
    types the call, so a chain compiles one.
    """
    _mass_matrix_kernel(P.planar, len(P.joint_ids))(P, W, H)


def _mass_matrix_kernel(planar_chain, n):
    if planar_chain:
        return planar.mass_matrix
    return _mass_matrix_composite if n >= COMPOSITE_FROM else _mass_matrix_sum


@overload(_mass_matrix, inline="always", jit_options=OVERLOAD_OPTIONS)
def _mass_matrix_by_structure(P, W, H):
    kernel = _mass_matrix_kernel(_planar_type(P), len(P.types[P.fields.index("joint_ids")]))

    def impl(P, W, H):
        kernel(P, W, H)

    return impl


@linked
def _mass_matrix_sum(P, W, H):
    """Inertia matrix ``H(q)`` of eq. (1) into ``H`` from the frames and bodies in ``W``, as
    the O(n³) sum over links (the short chains' form, see :func:`_mass_matrix`).

    ``H_jk = Σ_{i ≥ j,k} m_i Jv_i[:, j]·Jv_i[:, k] + z_j · (I_i^w z_k)``, armature on the
    diagonal.
    """
    # fields are read in place (W.axes[j, 0], ...): binding them to locals here makes numba
    # keep reference counts it otherwise prunes
    n = len(P.joint_ids)
    for j in range(n):
        for k in range(n):
            H[j, k] = P.armature[j] if j == k else 0.0
    for i in range(n):
        # columns j ≤ i of link i's COM Jacobian (the others are zero and never read)
        c0, c1, c2 = W.coms[i, 0], W.coms[i, 1], W.coms[i, 2]
        for j in range(i + 1):
            W.Jc[0, j], W.Jc[1, j], W.Jc[2, j] = _cross3(
                W.axes[j, 0], W.axes[j, 1], W.axes[j, 2],
                c0 - W.origins[j, 0], c1 - W.origins[j, 1], c2 - W.origins[j, 2])
        for j in range(i + 1):
            z0, z1, z2 = W.axes[j, 0], W.axes[j, 1], W.axes[j, 2]
            Iz0 = W.inertias[i, 0, 0] * z0 + W.inertias[i, 0, 1] * z1 + W.inertias[i, 0, 2] * z2
            Iz1 = W.inertias[i, 1, 0] * z0 + W.inertias[i, 1, 1] * z1 + W.inertias[i, 1, 2] * z2
            Iz2 = W.inertias[i, 2, 0] * z0 + W.inertias[i, 2, 1] * z1 + W.inertias[i, 2, 2] * z2
            for k in range(j, i + 1):
                H[j, k] += (P.mass[i] * (W.Jc[0, j] * W.Jc[0, k] + W.Jc[1, j] * W.Jc[1, k]
                                         + W.Jc[2, j] * W.Jc[2, k])
                            + (W.axes[k, 0] * Iz0 + W.axes[k, 1] * Iz1 + W.axes[k, 2] * Iz2))
    # the lower triangle received the same sums in the same order: mirror it
    for j in range(n):
        for k in range(j + 1, n):
            H[k, j] = H[j, k]


@linked
def _mass_matrix_composite(P, W, H):
    """Inertia matrix ``H(q)`` of eq. (1) into ``H`` from the frames and bodies in ``W``, by
    composite rigid bodies in the world frame (O(n²)).

    For ``j ≤ k`` the links ``i ≥ k`` move with both joints, and
    ``H_jk = Σ_{i≥k} m_i (z_j × (c_i − o_j))·(z_k × (c_i − o_k)) + z_j·I_i^w z_k``
    ``= z_j · (I^c_k z_k) + z_j · ((o_k − o_j) × (z_k × (S_k − M_k o_k)))``, with, over
    ``i ≥ k``, ``M_k = Σ m_i``, ``S_k = Σ m_i c_i`` and ``I^c_k = Σ I_i^w + m_i (|c_i − o_k|²
    1 − (c_i − o_k)(c_i − o_k)ᵀ)`` the subtree's inertia about ``o_k`` (from the suffix sums
    of ``m_i c_i c_iᵀ``); armature on the diagonal. ``W.forces`` holds ``I^c_k z_k`` and
    ``W.Jc`` the column ``z_k × (S_k − M_k o_k)`` (scratch that Newton-Euler overwrites).
    """
    n = len(P.joint_ids)
    o, z, c, Iw = W.origins, W.axes, W.coms, W.inertias
    v, w = W.forces, W.Jc
    M = s0 = s1 = s2 = 0.0
    q00 = q01 = q02 = q11 = q12 = q22 = 0.0  # Σ m c cᵀ + Σ I^w: the two share their sums
    i00 = i01 = i02 = i11 = i12 = i22 = 0.0
    for k in range(n - 1, -1, -1):
        m = P.mass[k]
        c0, c1, c2 = c[k, 0], c[k, 1], c[k, 2]
        M += m
        s0 += m * c0
        s1 += m * c1
        s2 += m * c2
        q00 += m * c0 * c0
        q01 += m * c0 * c1
        q02 += m * c0 * c2
        q11 += m * c1 * c1
        q12 += m * c1 * c2
        q22 += m * c2 * c2
        i00 += Iw[k, 0, 0]
        i01 += Iw[k, 0, 1]
        i02 += Iw[k, 0, 2]
        i11 += Iw[k, 1, 1]
        i12 += Iw[k, 1, 2]
        i22 += Iw[k, 2, 2]
        o0, o1, o2 = o[k, 0], o[k, 1], o[k, 2]
        r0, r1, r2 = s0 - M * o0, s1 - M * o1, s2 - M * o2  # Σ m_i (c_i − o_k)
        # Σ m_i (c_i − o_k)(c_i − o_k)ᵀ = Σ m c cᵀ − r oᵀ − o rᵀ − M o oᵀ
        d00 = q00 - 2.0 * r0 * o0 - M * o0 * o0
        d01 = q01 - r0 * o1 - o0 * r1 - M * o0 * o1
        d02 = q02 - r0 * o2 - o0 * r2 - M * o0 * o2
        d11 = q11 - 2.0 * r1 * o1 - M * o1 * o1
        d12 = q12 - r1 * o2 - o1 * r2 - M * o1 * o2
        d22 = q22 - 2.0 * r2 * o2 - M * o2 * o2
        tr = d00 + d11 + d22
        z0, z1, z2 = z[k, 0], z[k, 1], z[k, 2]
        v[k, 0] = (i00 + tr - d00) * z0 + (i01 - d01) * z1 + (i02 - d02) * z2
        v[k, 1] = (i01 - d01) * z0 + (i11 + tr - d11) * z1 + (i12 - d12) * z2
        v[k, 2] = (i02 - d02) * z0 + (i12 - d12) * z1 + (i22 + tr - d22) * z2
        w[0, k], w[1, k], w[2, k] = _cross3(z0, z1, z2, r0, r1, r2)
    for k in range(n):
        for j in range(k + 1):
            e0, e1, e2 = o[k, 0] - o[j, 0], o[k, 1] - o[j, 1], o[k, 2] - o[j, 2]
            t0, t1, t2 = _cross3(e0, e1, e2, w[0, k], w[1, k], w[2, k])
            h = (z[j, 0] * (v[k, 0] + t0) + z[j, 1] * (v[k, 1] + t1)
                 + z[j, 2] * (v[k, 2] + t2))
            H[j, k] = h
            H[k, j] = h
        H[k, k] += P.armature[k]


def mass_matrix(P, q):
    """Inertia matrix ``H(q)`` of eq. (1), armature included (see :func:`_mass_matrix`)."""
    n = q.shape[0]
    W = chain_work(n)
    H = np.empty((n, n))
    position_into(P, q, W, H)
    return H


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


def coriolis_matrix(P, q, qd):
    """Coriolis/centripetal matrix ``C(q, q̇)`` in Christoffel form."""
    return coriolis_from_derivatives(mass_matrix_derivatives(P, q), qd)


def newton_euler_into(P, W, qd, qdd, damped, tau):
    """Recursive Newton-Euler ``H q̈ + C q̇ + g`` (``+ D q̇`` when ``damped``) into ``tau``,
    from the frames and bodies in ``W``: :func:`palpate.robots.planar.newton_euler` for a
    planar chain, :func:`_spatial_newton_euler` otherwise (chosen when numba types the
    call)."""
    (planar.newton_euler if P.planar else _spatial_newton_euler)(P, W, qd, qdd, damped, tau)


@overload(newton_euler_into, inline="always", jit_options=OVERLOAD_OPTIONS)
def _newton_euler_by_structure(P, W, qd, qdd, damped, tau):
    kernel = planar.newton_euler if _planar_type(P) else _spatial_newton_euler

    def impl(P, W, qd, qdd, damped, tau):
        kernel(P, W, qd, qdd, damped, tau)

    return impl


@linked
def _spatial_newton_euler(P, W, qd, qdd, damped, tau):
    """Recursive Newton-Euler ``H q̈ + C q̇ + g`` (``+ D q̇`` when ``damped``) into ``tau``,
    from the frames and bodies in ``W``, for a general chain.

    Inlined into its callers: called, it measured 280 ns against 53 ns inlined (a 3-joint
    arm, in a compiled loop), and the plant and the controller evaluate it five times a
    sample.

    Gravity enters as a base acceleration ``−g``; the forward pass propagates angular and
    origin accelerations, the backward pass the link wrenches about each joint origin.
    """
    mass, armature, gravity, damping = P.mass, P.armature, P.gravity, P.damping
    o, z, com, Iw, F, Mo = W.origins, W.axes, W.coms, W.inertias, W.forces, W.moments
    n = len(P.joint_ids)
    w0 = w1 = w2 = 0.0  # ω
    e0 = e1 = e2 = 0.0  # ω̇
    a0, a1, a2 = -gravity[0], -gravity[1], -gravity[2]  # origin acceleration
    for i in range(n):
        prev = max(i - 1, 0)  # the base link sees no lever from the previous origin
        d0, d1, d2 = o[i, 0] - o[prev, 0], o[i, 1] - o[prev, 1], o[i, 2] - o[prev, 2]
        x0, x1, x2 = _cross3(e0, e1, e2, d0, d1, d2)
        y0, y1, y2 = _cross3(w0, w1, w2, d0, d1, d2)
        y0, y1, y2 = _cross3(w0, w1, w2, y0, y1, y2)
        a0, a1, a2 = a0 + x0 + y0, a1 + x1 + y1, a2 + x2 + y2
        # ω̇ ← ω̇ + z q̈ + (ω × z) q̇ with the ω of the parent, then ω ← ω + z q̇
        x0, x1, x2 = _cross3(w0, w1, w2, z[i, 0], z[i, 1], z[i, 2])
        e0 = e0 + z[i, 0] * qdd[i] + x0 * qd[i]
        e1 = e1 + z[i, 1] * qdd[i] + x1 * qd[i]
        e2 = e2 + z[i, 2] * qdd[i] + x2 * qd[i]
        w0 = w0 + z[i, 0] * qd[i]
        w1 = w1 + z[i, 1] * qd[i]
        w2 = w2 + z[i, 2] * qd[i]
        # COM acceleration and the link wrench
        r0, r1, r2 = com[i, 0] - o[i, 0], com[i, 1] - o[i, 1], com[i, 2] - o[i, 2]
        x0, x1, x2 = _cross3(e0, e1, e2, r0, r1, r2)
        y0, y1, y2 = _cross3(w0, w1, w2, r0, r1, r2)
        y0, y1, y2 = _cross3(w0, w1, w2, y0, y1, y2)
        m = mass[i]
        f0, f1, f2 = m * (a0 + x0 + y0), m * (a1 + x1 + y1), m * (a2 + x2 + y2)
        F[i, 0] = f0
        F[i, 1] = f1
        F[i, 2] = f2
        u0 = Iw[i, 0, 0] * w0 + Iw[i, 0, 1] * w1 + Iw[i, 0, 2] * w2
        u1 = Iw[i, 1, 0] * w0 + Iw[i, 1, 1] * w1 + Iw[i, 1, 2] * w2
        u2 = Iw[i, 2, 0] * w0 + Iw[i, 2, 1] * w1 + Iw[i, 2, 2] * w2
        x0, x1, x2 = _cross3(w0, w1, w2, u0, u1, u2)
        y0, y1, y2 = _cross3(r0, r1, r2, f0, f1, f2)
        Mo[i, 0] = (Iw[i, 0, 0] * e0 + Iw[i, 0, 1] * e1 + Iw[i, 0, 2] * e2) + x0 + y0
        Mo[i, 1] = (Iw[i, 1, 0] * e0 + Iw[i, 1, 1] * e1 + Iw[i, 1, 2] * e2) + x1 + y1
        Mo[i, 2] = (Iw[i, 2, 0] * e0 + Iw[i, 2, 1] * e1 + Iw[i, 2, 2] * e2) + x2 + y2
    # backward pass; the last link (peeled off) carries no child wrench
    last = n - 1
    f0, f1, f2 = 0.0 + F[last, 0], 0.0 + F[last, 1], 0.0 + F[last, 2]
    m0, m1, m2 = 0.0 + Mo[last, 0], 0.0 + Mo[last, 1], 0.0 + Mo[last, 2]
    tau[last] = (m0 * z[last, 0] + m1 * z[last, 1] + m2 * z[last, 2]) + armature[last] * qdd[last]
    for i in range(n - 2, -1, -1):
        x0, x1, x2 = _cross3(o[i + 1, 0] - o[i, 0], o[i + 1, 1] - o[i, 1],
                             o[i + 1, 2] - o[i, 2], f0, f1, f2)
        m0, m1, m2 = m0 + x0, m1 + x1, m2 + x2
        f0, f1, f2 = f0 + F[i, 0], f1 + F[i, 1], f2 + F[i, 2]
        m0, m1, m2 = m0 + Mo[i, 0], m1 + Mo[i, 1], m2 + Mo[i, 2]
        tau[i] = (m0 * z[i, 0] + m1 * z[i, 1] + m2 * z[i, 2]) + armature[i] * qdd[i]
    if damped:
        for i in range(n):
            tau[i] = tau[i] + damping[i] * qd[i]


def _dynamics_work(P, q):
    """A fresh workspace with the frames and bodies at ``q``."""
    n = q.shape[0]
    W = chain_work(n)
    position_into(P, q, W, np.empty((n, n)))
    return W


def inverse_dynamics(P, q, qd, qdd):
    """Recursive Newton-Euler: ``H q̈ + C q̇ + g`` (no friction), in the base frame."""
    tau = np.empty(q.shape[0])
    newton_euler_into(P, _dynamics_work(P, q), qd, qdd, False, tau)
    return tau


@linked
def gravity_into(P, q, W, out):
    """Gravity vector ``g(q)`` of eq. (1) into ``out`` in O(n), the frames and COMs at ``q``
    into ``W`` (for the drives that add it every sample; no inertia matrix).

    ``g_j = ∂V/∂q_j`` with ``V = −Σ_i m_i g·c_i`` and ``∂c_i/∂q_j = z_j × (c_i − o_j)`` for
    ``i ≥ j``: ``g_j = −z_j · ((S_j − M_j o_j) × g)``, with the suffix sums
    ``M_j = Σ_{i≥j} m_i`` and ``S_j = Σ_{i≥j} m_i c_i``.
    """
    _frames(P, q, W)
    _bodies(P, W)
    n = len(P.joint_ids)
    g0, g1, g2 = P.gravity[0], P.gravity[1], P.gravity[2]
    M = 0.0
    s0 = s1 = s2 = 0.0
    for j in range(n - 1, -1, -1):
        m = P.mass[j]
        M += m
        s0 += m * W.coms[j, 0]
        s1 += m * W.coms[j, 1]
        s2 += m * W.coms[j, 2]
        r0 = s0 - M * W.origins[j, 0]
        r1 = s1 - M * W.origins[j, 1]
        r2 = s2 - M * W.origins[j, 2]
        t0, t1, t2 = _cross3(r0, r1, r2, g0, g1, g2)
        out[j] = -(W.axes[j, 0] * t0 + W.axes[j, 1] * t1 + W.axes[j, 2] * t2)


def gravity_torque(P, q):
    """Gravity vector ``g(q)`` of eq. (1) (the torque that gravity must be balanced by)."""
    zero = np.zeros(q.shape[0])
    return inverse_dynamics(P, q, zero, zero)


def nonlinear_effects(P, q, qd):
    """``N(q, q̇) = C(q, q̇) q̇ + D q̇ + g(q)`` of eq. (9), by Newton-Euler."""
    W = _dynamics_work(P, q)
    out = np.empty(q.shape[0])
    newton_euler_into(P, W, qd, W.zero, True, out)
    return out


def potential_energy(P, q):
    """Gravitational potential energy ``−Σ m_i g·c_i``."""
    W = _dynamics_work(P, q)
    u = 0.0
    for i in range(q.shape[0]):
        u -= P.mass[i] * (P.gravity[0] * W.coms[i, 0] + P.gravity[1] * W.coms[i, 1]
                          + P.gravity[2] * W.coms[i, 2])
    return u


@linked
def task_coordinates_from(P, W, q, x):
    """Task coordinates ``x(q)`` (eq. (3)) into ``x`` from the frames in ``W``."""
    rows, offset, sign, tip = P.task_rows, P.angle_offset, P.angle_sign, W.tip
    n = len(P.joint_ids)
    for r in range(rows.shape[0]):
        code = rows[r]
        if code < 3:
            x[r] = tip[code]
        else:
            s = 0.0
            for j in range(n):
                s += sign[r, j] * q[j]
            x[r] = offset[r] + s


def forward_kinematics(P, q):
    """Task coordinates ``x(q)`` (eq. (3)): tip position rows and planar angle rows."""
    W = chain_work(q.shape[0])
    frames_into(P, q, W)
    x = np.empty(P.task_rows.shape[0])
    task_coordinates_from(P, W, q, x)
    return x


def tip_position(P, q):
    """World position (3,) of the tool point."""
    W = chain_work(q.shape[0])
    frames_into(P, q, W)
    return W.tip


@linked
def task_jacobian_from(P, W, J):
    """Analytic Jacobian ``J(q)`` of eq. (4) into ``J`` from ``W.Jv`` (the tip Jacobian)."""
    rows, sign, Jv = P.task_rows, P.angle_sign, W.Jv
    n = len(P.joint_ids)
    for r in range(rows.shape[0]):
        code = rows[r]
        for j in range(n):
            J[r, j] = Jv[code, j] if code < 3 else sign[r, j]


def jacobian(P, q):
    """Analytic Jacobian ``J(q) = ∂x/∂q`` of eq. (4) (m, n): square for a task of one
    coordinate per joint, the tool point's ``J_v`` (3, n) for a spatial arm's task."""
    n = q.shape[0]
    W = chain_work(n)
    frames_into(P, q, W)
    tip_jacobian_into(P, W)
    J = np.empty((P.task_rows.shape[0], n))
    task_jacobian_from(P, W, J)
    return J


@linked
def _acceleration_bias(origins, axes, p0, p1, p2, v0, v1, v2, qd, n):
    """World acceleration of the point ``p`` (velocity ``v``) of the last link at ``q̈ = 0``.

    Uses ``d/dt (z_j × (p − o_j)) = ż_j × (p − o_j) + z_j × (ṗ − ȯ_j)`` with
    ``ż_j = ω_{j−1} × z_j``. Returns the three components.
    """
    w0 = w1 = w2 = 0.0
    acc0 = acc1 = acc2 = 0.0
    for j in range(n):
        # ȯ_j, the velocity of joint j's origin
        od0 = od1 = od2 = 0.0
        for k in range(j):
            c0, c1, c2 = _cross3(axes[k, 0], axes[k, 1], axes[k, 2], origins[j, 0] - origins[k, 0],
                                 origins[j, 1] - origins[k, 1], origins[j, 2] - origins[k, 2])
            od0 += c0 * qd[k]
            od1 += c1 * qd[k]
            od2 += c2 * qd[k]
        zd0, zd1, zd2 = _cross3(w0, w1, w2, axes[j, 0], axes[j, 1], axes[j, 2])
        c0, c1, c2 = _cross3(zd0, zd1, zd2, p0 - origins[j, 0], p1 - origins[j, 1],
                             p2 - origins[j, 2])
        d0, d1, d2 = _cross3(axes[j, 0], axes[j, 1], axes[j, 2], v0 - od0, v1 - od1, v2 - od2)
        acc0 += (c0 + d0) * qd[j]
        acc1 += (c1 + d1) * qd[j]
        acc2 += (c2 + d2) * qd[j]
        w0 = w0 + axes[j, 0] * qd[j]
        w1 = w1 + axes[j, 1] * qd[j]
        w2 = w2 + axes[j, 2] * qd[j]
    return acc0, acc1, acc2


def tip_velocity(P, W, qd):
    """The tool point velocity ``ṗ = J_v q̇`` (three components) from ``W.Jv``."""
    Jv = W.Jv
    v0 = v1 = v2 = 0.0
    for k in range(len(P.joint_ids)):
        v0 += Jv[0, k] * qd[k]
        v1 += Jv[1, k] * qd[k]
        v2 += Jv[2, k] * qd[k]
    return v0, v1, v2


def tip_acceleration_bias(P, W, v0, v1, v2, qd):
    """``J̇_v q̇`` of the tool point (three components), its velocity ``v`` given."""
    tip = W.tip
    return _acceleration_bias(W.origins, W.axes, tip[0], tip[1], tip[2], v0, v1, v2, qd,
                              len(P.joint_ids))


def point_acceleration_bias(origins, axes, point, qd):
    """World acceleration (3,) of a point of the last link at ``q̈ = 0`` (``J̇_v q̇``).

    Uses ``d/dt (z_j × (p − o_j)) = ż_j × (p − o_j) + z_j × (ṗ − ȯ_j)`` with
    ``ż_j = ω_{j−1} × z_j``.
    """
    v0 = v1 = v2 = 0.0
    for k in range(qd.shape[0]):
        c0, c1, c2 = _cross3(axes[k, 0], axes[k, 1], axes[k, 2], point[0] - origins[k, 0],
                             point[1] - origins[k, 1], point[2] - origins[k, 2])
        v0 += c0 * qd[k]
        v1 += c1 * qd[k]
        v2 += c2 * qd[k]
    acc = np.empty(3)
    acc[0], acc[1], acc[2] = _acceleration_bias(origins, axes, point[0], point[1], point[2],
                                                v0, v1, v2, qd, qd.shape[0])
    return acc


def jacobian_dot_qd(P, q, qd):
    """``J̇(q, q̇) q̇``: the task acceleration at ``q̈ = 0``.

    Angle rows are linear in ``q``, so their term is zero.
    """
    n = q.shape[0]
    W = chain_work(n)
    frames_into(P, q, W)
    tip_jacobian_into(P, W)
    v0, v1, v2 = tip_velocity(P, W, qd)
    acc = tip_acceleration_bias(P, W, v0, v1, v2, qd)
    out = np.zeros(P.task_rows.shape[0])
    for r in range(out.shape[0]):
        code = P.task_rows[r]
        if code < 3:
            out[r] = acc[code]
    return out


def manipulability(P, q):
    """Yoshikawa manipulability: ``|det J(q)|`` of a square analytic Jacobian, else
    ``√det(J Jᵀ)`` of the 6×n :func:`geometric_jacobian` (``√det(Jᵀ J)`` for ``n < 6``)."""
    if P.task_rows.shape[0] == q.shape[0]:
        return abs(np.linalg.det(jacobian(P, q)))
    J = geometric_jacobian(P, q)
    G = J @ J.T if J.shape[1] >= 6 else J.T @ J
    return float(np.sqrt(max(np.linalg.det(G), 0.0)))


@linked
def inverse_kinematics_into(P, W, x, q, tol, max_iter, J, err, dq):
    """:func:`inverse_kinematics_newton` in place: ``q`` holds the start on entry and the
    result on return; ``W`` holds the frames at the returned ``q``. ``J`` (n, n), ``err``
    and ``dq`` (n,) are scratch.

    Returns ``(residual_norm, iterations)``.
    """
    n = len(P.joint_ids)
    res = np.inf
    it = 0
    for it in range(max_iter):
        frames_into(P, q, W)
        task_coordinates_from(P, W, q, err)
        for r in range(n):
            err[r] = x[r] - err[r]
        res = np.sqrt(dot(err, err, n))
        if res < tol:
            return res, it
        tip_jacobian_into(P, W)
        task_jacobian_from(P, W, J)
        copy_vector(err, dq, n)
        solve_inplace(J, dq, n)
        # a bounded step keeps far-away targets from jumping to another branch
        step = np.sqrt(dot(dq, dq, n))
        if step > 0.5:
            for i in range(n):
                dq[i] *= 0.5 / step
        for i in range(n):
            q[i] = q[i] + dq[i]
    frames_into(P, q, W)
    task_coordinates_from(P, W, q, err)
    for r in range(n):
        err[r] = x[r] - err[r]
    return np.sqrt(dot(err, err, n)), it + 1


def inverse_kinematics_newton(P, x, q0, tol, max_iter):
    """Task-space Newton iteration from ``q0`` (the branch of ``q0`` is kept).

    Returns ``(q, residual_norm, iterations)``; the caller decides what a failure means.
    """
    n = q0.shape[0]
    q = q0.copy()
    res, it = inverse_kinematics_into(P, chain_work(n), x, q, tol, max_iter, np.empty((n, n)),
                                      np.empty(n), np.empty(n))
    return q, res, it


# --- the tool frame of a spatial arm (any n; plain Python over the kernels above) ---------
def tip_rotation(P, q):
    """World rotation (3, 3) of the tool frame ``R_{n−1} tip_rot``."""
    return link_frames(P, q)[4]


def geometric_jacobian(P, q):
    """The 6×n geometric Jacobian of the tool point in world-aligned axes.

    Rows 0-2 are the linear velocity ``ṗ`` of the tool point, rows 3-5 the angular
    velocity ``ω`` of the last link, both in the base frame (Pinocchio's
    ``LOCAL_WORLD_ALIGNED`` at the tool frame): column ``j`` is ``(z_j × (p − o_j), z_j)``.

    Parameters
    ----------
    P : ChainParams
        The chain.
    q : ndarray (n,)
        Joint positions [rad].

    Returns
    -------
    ndarray (6, n)
    """
    n = q.shape[0]
    W = chain_work(n)
    frames_into(P, q, W)
    tip_jacobian_into(P, W)
    J = np.empty((6, n))
    J[:3] = W.Jv
    J[3:] = W.axes.T
    return J


def geometric_jacobian_dot_qd(P, q, qd):
    """``J̇(q, q̇) q̇`` of the 6×n :func:`geometric_jacobian`: the classical acceleration
    of the tool frame at ``q̈ = 0``.

    Rows 0-2 are the classical (not spatial) linear acceleration ``p̈`` of the tool point,
    rows 3-5 the angular acceleration ``ω̇ = Σ_j (ω_{j−1} × z_j) q̇_j``, in the base frame
    (Pinocchio's ``getFrameClassicalAcceleration`` in ``LOCAL_WORLD_ALIGNED`` with
    ``a = 0``).

    Parameters
    ----------
    P : ChainParams
        The chain.
    q, qd : ndarray (n,)
        Joint positions [rad] and velocities [rad/s].

    Returns
    -------
    ndarray (6,)
    """
    n = q.shape[0]
    W = chain_work(n)
    frames_into(P, q, W)
    tip_jacobian_into(P, W)
    v0, v1, v2 = tip_velocity(P, W, qd)
    out = np.empty(6)
    out[0], out[1], out[2] = tip_acceleration_bias(P, W, v0, v1, v2, qd)
    w = np.zeros(3)
    wd = np.zeros(3)
    for j in range(n):
        wd += _cross(w, W.axes[j]) * qd[j]
        w += W.axes[j] * qd[j]
    out[3:] = wd
    return out
