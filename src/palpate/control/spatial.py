"""The controller of a spatial arm (6 or 7 joints): the paper's law in joint space, a tool
pose planned from the estimated normal (``docs/spatial.md``).

The step is :func:`palpate.control.controller.controller_step_into`'s stages with three
blocks replaced:

* **Force (22)-(23).** The observer's ``H ẑ1`` estimates the joint torque of the contact
  wrench, ``Jᵀ w`` with the 6×n geometric Jacobian ``J``. The wrench is recovered by the
  exact left inverse ``(J Jᵀ)⁻¹ J`` of ``Jᵀ`` (undamped: in the ideal case every left
  inverse is exact, and damping would bias λ̂); its force part ``f̂`` feeds (23)-(26) in
  3-D. A 7-joint arm has a one-dimensional null space of ``Jᵀ``'s left inverses; this one
  is the least-squares wrench.
* **Orientation.** Held at the start's (``HOLD``), or aligned with the estimated normal
  (``NORMAL``: tool axis ``a = −Ĵ_φx``, the polishing and scanning pose), turned
  smoothly by a critically damped second-order turn of natural frequency ``ω_n = 1/τ``:
  ``ω̇_d = ω_n² a × (−Ĵ_φx) − 2 ω_n ω_d``, ``Ṙ_d = [ω_d]× R_d`` (semi-implicit Euler, the
  rotation exact), ``a = R_d a_tool``. A first-order turn would make ``ω_d``, hence
  ``q̇_d`` and the ``K_v`` term, jump with the estimate (measured: 40 N m on a UR5's
  shoulder when the normal guess is replaced at the touch).
* **Inverse kinematics.** Of the pose ``(x_d, R_d)``, by damped least squares
  (:mod:`palpate.robots.pose`); ``q̇_d = J⁺ (ẋ_d, ω_d) + (I − J⁺ J) k (q_post − q_d)``,
  the second term a posture objective in the null space for 7 joints.

The law (29)-(34) is unchanged, with ``Ĵ_φ = J_p(q)ᵀ Ĵ_φxᵀ`` (30) from the 3×n position
Jacobian ``J_p`` of the tool point, plus (``controller.gravity_compensation``, the default
for these arms) the model's gravity torque ``ĝ(q1)``: an arm whose weight is tens of N m
at the shoulder would otherwise sag until ``∫e1`` caught up (``Kp/Ki`` = 40 s here).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import fused, linked
from palpate.control.controller import (
    ControllerParams,
    ControllerWork,
    PoseBuffers,
    command_into,
    controller_work,
    estimate_into,
    observe_into,
    task_reference_into,
)
from palpate.control.planner import IK_MAX_ITER, IK_TOL
from palpate.robots import chain, pose
from palpate.robots.pose import POSE
from palpate.small import ldl_solve_inplace

HOLD = 0
NORMAL = 1
ORIENTATIONS = {"hold": HOLD, "normal": NORMAL}


class PoseParams(NamedTuple):
    """Frozen parameters of the tool pose's reference and inverse kinematics."""

    orientation: int  # HOLD or NORMAL
    tool_axis: np.ndarray  # (3,) the tool axis in the tool frame (unit)
    turn_rate: float  # ω_n = 1/τ of the axis's turn toward −Ĵ_φx [1/s]
    posture: np.ndarray  # (n,) null-space posture q_post
    posture_gain: float  # k [1/s] (0: none; no effect for 6 joints)
    ik_damping: float  # μ₀ of the damped least squares
    ik_manipulability: float  # w₀: damping only below this √det(J Jᵀ)


class SpatialParams(NamedTuple):
    """The controller of a spatial arm: the paper's blocks and the pose's."""

    core: ControllerParams  # task coordinates: the tool point (m = 3)
    pose: PoseParams


class SpatialWork(NamedTuple):
    """Scratch of one spatial step (allocate once with :func:`spatial_work`)."""

    core: ControllerWork  # task vectors of length 3
    J6: np.ndarray  # (6, n) geometric Jacobian (at the reading, then at the IK iterates)
    R: np.ndarray  # (3, 3) tool rotation at the IK iterates
    G: np.ndarray  # (6, 6) J Jᵀ (+ μ² I)
    L: np.ndarray  # (6, 6) its LDLᵀ factor
    e6: np.ndarray  # (6,) pose error, wrench
    v6: np.ndarray  # (6,) solve scratch
    twist: np.ndarray  # (6,) (ẋ_d, ω_d)
    posture: np.ndarray  # (n,) posture rate k (q_post − q_d)


def spatial_work(n: int, p: int) -> SpatialWork:
    """A zeroed :class:`SpatialWork` for ``n`` joints and observer order ``p``."""
    return SpatialWork(controller_work(n, p, 3), np.zeros((POSE, n)), np.zeros((3, 3)),
                       np.zeros((POSE, POSE)), np.zeros((POSE, POSE)), np.zeros(POSE),
                       np.zeros(POSE), np.zeros(POSE), np.zeros(n))


def initial_pose(R0: np.ndarray, tool_axis: np.ndarray) -> PoseBuffers:
    """The pose reference at ``t₀``: the tool rotation ``R0`` of the start."""
    R0 = np.array(R0, dtype=float)
    return PoseBuffers(R0, R0 @ np.asarray(tool_axis, dtype=float), np.zeros(3))


@linked
def spatial_step_into(P, W, B, t, y):
    """One control sample of a spatial arm at time ``t`` from the reading ``y``, in place
    (as :func:`palpate.control.controller.controller_step_into`; the module docstring
    says what differs)."""
    K, Wc = P.core, W.core
    robot = K.robot
    C = Wc.chain
    n = len(robot.joint_ids)
    chain.position_into(robot, y, C, Wc.H)
    chain.newton_euler_into(robot, C, B.xhat[1], C.zero, True, Wc.N)
    if K.gravity_comp:
        chain.newton_euler_into(robot, C, C.zero, C.zero, False, Wc.g)
    chain.task_jacobian_from(robot, C, Wc.J)  # J_p (3, n) of (30)
    chain.task_coordinates_from(robot, C, y, B.x)
    pose.geometric_jacobian_from(robot, C, W.J6)
    observe_into(K, Wc, B, y, n)
    wrench_force_into(Wc.H, W.J6, B.xhat[2], W.G, W.L, W.e6, Wc.f_hat, n)
    phase, event, lam_hat, lam_planned, t_task = estimate_into(K, Wc, B, t, 3, n)
    task_reference_into(K, Wc, B, phase, event, t_task, 3)
    orientation_reference_into(P.pose, B.pose, B.J_hat, K.T)
    ik_res = pose_reference_into(P.pose, robot, W, B, n)
    command_into(K, Wc, B, y, phase, event, lam_hat, lam_planned, ik_res, 3, n)


@fused
def wrench_force_into(H, J, zhat1, G, L, w, f_hat, n):
    """The force part ``f̂`` (3,) of the wrench ``ŵ = (J Jᵀ)⁻¹ J H ẑ1``: the exact left
    inverse of ``Jᵀ`` applied to the estimated contact torque (eq. (22) for a spatial arm).
    ``G``, ``L`` (6, 6) and ``w`` (6,) are scratch."""
    for i in range(POSE):
        s = 0.0
        for k in range(n):
            tau_k = 0.0
            for c in range(n):
                tau_k += H[k, c] * zhat1[c]
            s += J[i, k] * tau_k
        w[i] = s
    pose.damped_gram_into(J, 0.0, 0.0, G, L, n)
    ldl_solve_inplace(L, w, POSE)
    for i in range(3):
        f_hat[i] = w[i]


@fused
def orientation_reference_into(Q, O, J_hat, T):
    """The desired tool rotation one sample on: held, or its axis turned toward
    ``−Ĵ_φx`` by the critically damped turn of the module docstring (``O.w_d`` its
    angular velocity, continuous: a jump of the estimate does not jump ``q̇_d``)."""
    a, R_d, w = O.axis, O.R_d, O.w_d
    if Q.orientation == HOLD:
        return
    wn = Q.turn_rate
    # a × (−Ĵ): sin of the angle to go, about the axis of the smallest turn
    c0 = -(a[1] * J_hat[2] - a[2] * J_hat[1])
    c1 = -(a[2] * J_hat[0] - a[0] * J_hat[2])
    c2 = -(a[0] * J_hat[1] - a[1] * J_hat[0])
    w[0] += T * (wn * wn * c0 - 2.0 * wn * w[0])
    w[1] += T * (wn * wn * c1 - 2.0 * wn * w[1])
    w[2] += T * (wn * wn * c2 - 2.0 * wn * w[2])
    pose.rotate_by(T * w[0], T * w[1], T * w[2], R_d)
    u = Q.tool_axis
    for i in range(3):
        a[i] = R_d[i, 0] * u[0] + R_d[i, 1] * u[1] + R_d[i, 2] * u[2]


@fused
def pose_reference_into(Q, robot, W, B, n):
    """``q_d`` by inverse kinematics of the pose ``(x_d, R_d)`` from the hint in ``B.q_d``
    and ``q̇_d = J⁺ (ẋ_d, ω_d) + (I − J⁺ J) k (q_post − q_d)``; returns the IK residual."""
    Wc = W.core
    res, _ = pose.pose_ik_into(robot, Wc.chain, B.x_d, B.pose.R_d, B.q_d, IK_TOL, IK_MAX_ITER,
                               Q.ik_damping, Q.ik_manipulability, W.J6, W.R, W.G, W.L, W.e6,
                               Wc.dq)
    for i in range(3):
        W.twist[i] = B.xd_d[i]
        W.twist[3 + i] = B.pose.w_d[i]
    for k in range(n):
        W.posture[k] = Q.posture_gain * (Q.posture[k] - B.q_d[k])
    pose.dls_rate_into(W.J6, W.L, W.twist, W.v6, W.posture, B.qd_d, n)
    return res
