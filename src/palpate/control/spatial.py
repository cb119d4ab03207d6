"""The controller of a spatial arm (6 or 7 joints): the paper's law in joint space, a tool
pose planned from the estimated normal (``docs/spatial.md``).

This is the pose stage of :func:`palpate.control.controller.controller_step_into`
(:mod:`palpate.control.stages`; ``ControllerParams.pose`` a :class:`PoseParams`, its state
:class:`PoseBuffers`, its work :class:`PoseWork`), which fills three of the step's hooks:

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

from palpate._jit import fused
from palpate.control import phases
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


class PoseBuffers(NamedTuple):
    """The pose stage's state: the tool pose reference, carried from one sample to the next
    (in place)."""

    R_d: np.ndarray  # (3, 3) desired tool rotation
    axis: np.ndarray  # (3,) its tool axis in the world frame
    w_d: np.ndarray  # (3,) its angular velocity [rad/s]


class PoseWork(NamedTuple):
    """The pose stage's scratch (``W.pose``; allocate once with :func:`pose_work`)."""

    J6: np.ndarray  # (6, n) geometric Jacobian (at the reading, then at the IK iterates)
    R: np.ndarray  # (3, 3) tool rotation at the IK iterates
    G: np.ndarray  # (6, 6) J Jᵀ (+ μ² I)
    L: np.ndarray  # (6, 6) its LDLᵀ factor
    e6: np.ndarray  # (6,) pose error, wrench
    v6: np.ndarray  # (6,) solve scratch
    twist: np.ndarray  # (6,) (ẋ_d, ω_d)
    posture: np.ndarray  # (n,) posture rate k (q_post − q_d)


def pose_work(Q: PoseParams, n: int) -> PoseWork:
    """A zeroed :class:`PoseWork` for ``n`` joints."""
    return PoseWork(np.zeros((POSE, n)), np.zeros((3, 3)), np.zeros((POSE, POSE)),
                    np.zeros((POSE, POSE)), np.zeros(POSE), np.zeros(POSE), np.zeros(POSE),
                    np.zeros(n))


def initial_pose(R0: np.ndarray, tool_axis: np.ndarray) -> PoseBuffers:
    """The pose reference at ``t₀``: the tool rotation ``R0`` of the start."""
    R0 = np.array(R0, dtype=float)
    return PoseBuffers(R0, R0 @ np.asarray(tool_axis, dtype=float), np.zeros(3))


def pose_state(Q: PoseParams, robot, q0: np.ndarray) -> PoseBuffers:
    """The pose stage's state at the start pose ``q0`` of the controller's model
    ``robot``: the tool rotation there."""
    return initial_pose(chain.tip_rotation(robot, q0), Q.tool_axis)


# --- the hooks the pose stage fills (palpate.control.controller) ------------------------
@fused
def pose_size(Q, P, W, B, t, y, m, n):
    """Three task coordinates: the tool point."""
    return 3


@fused
def pose_frames_into(Q, P, W, B, t, y, m, n):
    """The geometric Jacobian at the reading into ``W.pose.J6`` and, with
    ``gravity_comp``, the model's gravity torque ``ĝ(q1)`` into ``W.g``."""
    C = W.chain
    if P.gravity_comp:
        chain.newton_euler_into(P.robot, C, C.zero, C.zero, False, W.g)
    pose.geometric_jacobian_from(P.robot, C, W.pose.J6)


@fused
def wrench_stage_into(Q, P, W, B, t, y, m, n):
    """The force part of the wrench, eq. (22) for a spatial arm
    (:func:`wrench_force_into`)."""
    S = W.pose
    wrench_force_into(W.H, S.J6, B.xhat[2], S.G, S.L, S.e6, W.f_hat, n)


@fused
def pose_stage_reference_into(Q, P, W, B, t, y, m, n):
    """The tool rotation one sample on (:func:`orientation_reference_into`), then the joint
    reference of the pose (:func:`pose_reference_into`); returns the IK residual."""
    orientation_reference_into(Q, B.pose, B.J_hat, P.T, turn_rate(Q, P.phases, B.phase))
    return pose_reference_into(Q, P.robot, W, B, n)


HOOKS = {"task_size": pose_size, "stage_frames_into": pose_frames_into,
         "task_force_into": wrench_stage_into, "joint_reference_into": pose_stage_reference_into}
"""The hooks of :mod:`palpate.control.controller` this stage fills, by name."""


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
def turn_rate(Q, K, S):
    """``ω_n`` of the turn at this sample: ``Q.turn_rate``, but ramped in after a touch,
    by the force ramp's quintic (:func:`phases.ramp_fraction`; phase machine ``K``, state ``S``),
    from 0 at the switch into ``CONTACT``.

    While the force is ramped in, the tool must not turn at the full rate: at the touch
    ``normal_guess = "force"`` replaces the guess (10° off on ur5-polish) by the push's
    direction, and a turn of 7.8° at ``ω_n = 10/s`` made the wrist's joint PD lag its
    reference by 3.6 mrad within 35 ms, whose reaction through the arm's dynamics pulled
    the tool off the surface while ``ΔF̄`` was held (a 29 ms contact loss after a touch at
    1.5 N, ur5-polish from a start 0.26 mm above the table: docs/design.md). The turn
    then follows the force: by the ramp's end (before the planned path moves) it runs at
    its rate."""
    if K.enabled and S.phase[0] == phases.CONTACT and S.since[0] < K.ramp_time:
        return Q.turn_rate * phases.ramp_fraction(S, K.ramp_time)
    return Q.turn_rate


@fused
def orientation_reference_into(Q, O, J_hat, T, wn):
    """The desired tool rotation one sample on: held, or its axis turned toward
    ``−Ĵ_φx`` by the critically damped turn of the module docstring at the natural
    frequency ``wn`` (:func:`turn_rate`; ``O.w_d`` its angular velocity, continuous: a
    jump of the estimate does not jump ``q̇_d``)."""
    a, R_d, w = O.axis, O.R_d, O.w_d
    if Q.orientation == HOLD:
        return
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
    S = W.pose
    res, _ = pose.pose_ik_into(robot, W.chain, B.x_d, B.pose.R_d, B.q_d, IK_TOL, IK_MAX_ITER,
                               Q.ik_damping, Q.ik_manipulability, S.J6, S.R, S.G, S.L, S.e6,
                               W.dq)
    for i in range(3):
        S.twist[i] = B.xd_d[i]
        S.twist[3 + i] = B.pose.w_d[i]
    for k in range(n):
        S.posture[k] = Q.posture_gain * (Q.posture[k] - B.q_d[k])
    pose.dls_rate_into(S.J6, S.L, S.twist, S.v6, S.posture, B.qd_d, n)
    return res
