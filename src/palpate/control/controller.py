"""The output-feedback controller: one pure step composing the paper's blocks.

::

    y_k (sampled, quantized joint positions) ──┐      τ_{k−1} (own past command)
                                               v          v
                           ┌─────────── observer (16)-(21) ───────────┐
                           │ q̂2 (velocity)          ẑ1 (contact term) │
                           │                           v              │
                           │              force estimate (23) -> λ̂    │
                           │                           v              │
                           │        normal estimator (24)-(26) -> Ĵ_φx│
                           v                           v              │
                  control law (29)-(34) <── planner (27), (28), IK ───┘
                           │                 (x_d, q_d, q̇_d, λ_d)
                           v
                          τ_k

The step's inputs are the sample time and the joint reading ``y`` produced by
:func:`palpate.sim.sensor.sense`, plus its own state, which holds its past command: no
plant state type (true q̇, λ, normal) reaches it.

In place, in the form of MuJoCo's ``mj_step(m, d)``: :func:`controller_step_into`
``(params, work, buffers, t, y)`` advances the state held in :class:`ControllerBuffers` and
evaluates the frames at the reading once for ``H``, ``N``, ``J`` and ``x`` (the IK reuses
the workspace for its own iterates). A pure version for tests is
``palpate.functional.pure(controller_step_into)``; the real-time class for a user's own
servo loop is :class:`palpate.control.realtime.Controller`.

The variants are this one step with optional stages (:mod:`palpate.control.stages`): the
parameters' slots ``pose`` (a spatial arm's tool pose, :mod:`palpate.control.spatial`),
``friction`` (the friction-aware observer, :mod:`palpate.control.friction`) and
``stiffness`` ((34) scheduled on a stiffness estimate, :mod:`palpate.control.stiffness`)
hold a stage's own parameters or :data:`~palpate.control.stages.NO_STAGE`, and the
step's hooks compile, by their type, to the stage's blocks or to the paper's (an absent
stage is no code). Each stage's state is its own slot of the buffers.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from palpate._jit import fused, linked
from palpate.control import estimators, law, observer, phases, planner, stages
from palpate.control.phases import PhaseBuffers, PhaseParams
from palpate.control.planner import PlannerParams
from palpate.control.stages import NO_STAGE
from palpate.functional import copy_tree
from palpate.robots import chain
from palpate.robots.chain import ChainParams, ChainWork


class ControllerParams(NamedTuple):
    """Frozen controller parameters (validated once by the scenario layer)."""

    robot: ChainParams  # the controller's model (may differ from the plant's)
    T: float  # sample period [s]
    obs_gains: np.ndarray  # (p + 2,) λ_0 .. λ_{p+1}
    Kp: np.ndarray  # (n,)
    Kv: np.ndarray  # (n,)
    Ki: np.ndarray  # (n,)
    kFi: float
    gamma: float
    eps: float
    estimator_variant: int  # estimators.PROJECTED or LOWPASS
    signed_force: bool
    free_motion: bool
    planner: PlannerParams
    phases: PhaseParams  # contact phases (disabled: the paper's start-up)
    gravity_comp: bool  # add the model's ĝ(q1) (W.g, filled by the pose stage)
    # the optional stages (palpate.control.stages): a stage's parameters or NO_STAGE
    pose: Any = NO_STAGE  # a spatial arm's tool pose (spatial.PoseParams; m = 3)
    friction: Any = NO_STAGE  # the friction-aware observer (friction.FrictionModel)
    stiffness: Any = NO_STAGE  # (34) scheduled on k̂ (stiffness.StiffnessParams)


class Estimates(NamedTuple):
    """The controller's internal signals at one sample (for logging)."""

    lam_hat: float
    J_hat: np.ndarray
    x: np.ndarray
    reference: planner.Reference
    phase: int  # the contact phase (palpate.control.phases)
    mu_hat: float = float("nan")  # μ̂ of the friction-aware observer (NaN without it)


class ControllerWork(NamedTuple):
    """Scratch of one controller step (allocate once with :func:`controller_work`)."""

    chain: ChainWork  # frames at the reading, then at the IK iterates
    H: np.ndarray  # (n, n) H(q1) at the reading
    N: np.ndarray  # (n,) N(q1, q̂2)
    J: np.ndarray  # (m, n) the task Jacobian J(q1) (m = n, or 3 for a spatial arm)
    d: np.ndarray  # (p + 2, n) observer right-hand side
    M: np.ndarray  # (n, n) elimination scratch
    v: np.ndarray  # (n,) solve scratch
    f_hat: np.ndarray  # (m,) task force vector f̂
    rate: np.ndarray  # (m,) d/dt Ĵ_φx
    xa_rate: np.ndarray  # (m,) rate of filter (27)
    e1: np.ndarray  # (n,) joint error q1 − q_d
    J_phi: np.ndarray  # (n,) Ĵ_φᵀ of (30)
    err: np.ndarray  # (m,) IK task error
    dq: np.ndarray  # (n,) IK Newton step
    x_ref: np.ndarray  # (m,) the last reference, where a phase switch restarts the path
    tau_before: np.ndarray  # (n,) the last command, at a switch into contact
    g: np.ndarray  # (n,) the model's gravity torque ĝ(q1) at the reading (gravity_comp)
    pose: Any = NO_STAGE  # the pose stage's own work (spatial.PoseWork)


class ControllerBuffers(NamedTuple):
    """The controller's state, everything it carries from one sample to the next, and the
    latest :class:`Estimates`, held in arrays that :func:`controller_step_into` updates in
    place (scalars as arrays of shape (1,)). Made by :func:`initial_state`."""

    xhat: np.ndarray  # (p + 2, n) observer state
    J_hat: np.ndarray  # (m,) unit normal estimate Ĵ_φxᵀ
    x_a: np.ndarray  # (m,) filter (27)
    int_e1: np.ndarray  # (n,) ∫ e1
    tau: np.ndarray  # (n,) last command
    q_d: np.ndarray  # (n,) last joint reference
    x: np.ndarray  # (m,) task coordinates at the reading
    x_d: np.ndarray  # (m,)
    xd_d: np.ndarray  # (m,)
    qd_d: np.ndarray  # (n,) the rate of q_d (with q_d, the IK's starting guess)
    dF: np.ndarray  # (1,) ΔF̄ of (34)
    lam_hat: np.ndarray  # (1,) λ̂ of (23)
    lam_d: np.ndarray  # (1,) λ_d
    ik_residual: np.ndarray  # (1,) of the reference's inverse kinematics
    phase: PhaseBuffers  # the contact phase machine
    pose: Any = NO_STAGE  # the pose stage's state (spatial.PoseBuffers)
    friction: Any = NO_STAGE  # the friction-aware observer's state (friction.FrictionBuffers)
    stiffness: Any = NO_STAGE  # the stiffness stage's state (stiffness.StiffnessBuffers)


def controller_work(n: int, p: int, m: int | None = None, pose: Any = NO_STAGE
                    ) -> ControllerWork:
    """A zeroed :class:`ControllerWork` for ``n`` joints, observer order ``p`` and ``m``
    task coordinates (``n`` by default), with the pose stage's work ``pose``."""
    m = n if m is None else m
    joints = lambda: np.zeros(n)  # noqa: E731
    task = lambda: np.zeros(m)  # noqa: E731
    return ControllerWork(chain.chain_work(n), np.zeros((n, n)), joints(), np.zeros((m, n)),
                          np.zeros((p + 2, n)), np.zeros((n, n)), joints(), task(), task(),
                          task(), joints(), joints(), task(), joints(), task(), joints(),
                          joints(), pose)


def work_for(P: ControllerParams, n: int, p: int) -> ControllerWork:
    """A zeroed :class:`ControllerWork` of the controller ``P`` (its stages' work
    included) for ``n`` joints and observer order ``p``."""
    return controller_work(n, p, P.robot.task_rows.shape[0], stages.work(P.pose, n))


def controller_buffers(B: ControllerBuffers) -> ControllerBuffers:
    """An independent copy of the buffers ``B`` (the controller's state and estimates)."""
    return copy_tree(B)


def copy_state_into(target: ControllerBuffers, source: ControllerBuffers) -> None:
    """Copy every array of ``source`` into the same array of ``target`` in place."""
    for a, b in zip(target, source, strict=True):
        if isinstance(a, np.ndarray):
            a[...] = b
        else:
            copy_state_into(a, b)


def estimates_of(B: ControllerBuffers) -> Estimates:
    """A copy of the :class:`Estimates` held in ``B``."""
    ref = planner.Reference(B.x_d.copy(), B.xd_d.copy(), B.q_d.copy(), B.qd_d.copy(),
                            float(B.lam_d[0]), float(B.ik_residual[0]))
    mu = getattr(B.friction, "mu", None)
    return Estimates(float(B.lam_hat[0]), B.J_hat.copy(), B.x.copy(), ref,
                     int(B.phase.phase[0]), float("nan") if mu is None else float(mu[0]))


# --- the hooks of the optional stages (palpate.control.stages) --------------------------
@fused
def same_size(S, P, W, B, t, y, m, n):
    """``m`` as given: the paper's task coordinates, one per joint."""
    return m


@stages.hook(default=same_size)
def task_size(S, P, W, B, t, y, m, n):
    """The number of task coordinates, ``m`` given as ``n`` (a spatial arm's pose: 3)."""


@stages.hook()
def model_terms_into(S, P, W, B, t, y, m, n):
    """Terms a stage adds to the observer's model ``W.N = N(q1, q̂2)`` of (17) (the
    friction-aware observer: the joints' Coulomb friction)."""


@stages.hook()
def stage_frames_into(S, P, W, B, t, y, m, n):
    """What a stage evaluates from the frames at the reading (a spatial arm's pose: the
    geometric Jacobian and the model's gravity torque)."""


@fused
def paper_force_into(S, P, W, B, t, y, m, n):
    """(22): ``f̂ = J⁻ᵀ H ẑ1`` into ``W.f_hat``."""
    estimators.force_vector_into(W.H, W.J, B.xhat[2], W.M, W.f_hat, n)


@stages.hook(default=paper_force_into)
def task_force_into(S, P, W, B, t, y, m, n):
    """The task force vector ``f̂`` (22) from the observer's ``ẑ1`` into ``W.f_hat`` (a
    spatial arm's pose: the force part of the wrench)."""


@stages.hook()
def force_correction_into(S, P, W, B, t, y, m, n):
    """A stage's correction of ``W.f_hat`` before (23)-(26) (the friction-aware observer:
    the contact friction taken out)."""


@fused
def planar_reference_into(S, P, W, B, t, y, m, n):
    """The joint reference ``q_d``, ``q̇_d`` of ``x_d``, ``ẋ_d`` by the planner's inverse
    kinematics; returns its residual."""
    return planner.joint_reference_into(P.robot, W.chain, B.x_d, B.xd_d, B.q_d, B.qd_d, W.M,
                                        W.err, W.dq)


@stages.hook(default=planar_reference_into)
def joint_reference_into(S, P, W, B, t, y, m, n):
    """The joint reference ``q_d``, ``q̇_d`` from the task reference; returns the inverse
    kinematics' residual (a spatial arm's pose: of the tool pose)."""


@fused
def paper_rate(S, P, W, B, t, y, m, n):
    """1: the paper's ΔF̄ integrates the force error at the rate of (34), and ``∫e1`` of
    (29) the joint error at its own."""
    return 1.0


@stages.hook(default=paper_rate)
def force_rate_factor(S, P, W, B, t, y, m, n):
    """The factor on the rate of ΔF̄ in (34), read once ``B.lam_hat`` holds this sample's
    λ̂ (the stiffness stage: scheduled on its k̂)."""


@stages.hook(default=paper_rate)
def position_integral_factor(S, P, W, B, t, y, m, n):
    """The factor on the rate of ``∫e1`` in (29) (the friction-aware observer: 0 while
    the tool sticks, where the integral would wind up against the static friction)."""


# --- the step ----------------------------------------------------------------------------
@linked
def controller_step_into(P, W, B, t, y):
    """One control sample at time ``t`` from the reading ``y``, in place: the state in ``B``
    advances one sample and ``B`` receives the new command ``B.tau`` and the estimates;
    ``W`` is scratch. The pure version is ``palpate.functional.pure(controller_step_into)``.

    With the contact phases enabled (:mod:`palpate.control.phases`) the phase machine
    runs on the estimates first; outside ``CONTACT`` the law is the free-motion PID on a
    line or on the lifted tangent plane, and the normal estimate, filter (27) and ΔF̄ of
    (34) are held. The optional stages (module docstring) enter through the hooks.
    """
    n = len(P.robot.joint_ids)
    m = task_size(P.pose, P, W, B, t, y, n, n)
    frames_into(P, W, B, y)
    observe_into(P, W, B, y, n)
    task_force_into(P.pose, P, W, B, t, y, m, n)
    force_correction_into(P.friction, P, W, B, t, y, m, n)
    law_stages_into(P, W, B, t, y, m, n)


@fused
def frames_into(P, W, B, y):
    """Everything at the reading ``q1 = y`` from one evaluation of the frames: ``W.H``,
    ``W.N = N(y, xhat[1])`` (with the stages' model terms), ``W.J``, ``B.x`` and what the
    stages read from the frames (the chain's kernels it calls are linked: compiled once
    for the paper's step and the baselines)."""
    robot = P.robot
    C = W.chain
    n = len(robot.joint_ids)
    chain.position_into(robot, y, C, W.H)
    chain.newton_euler_into(robot, C, B.xhat[1], C.zero, True, W.N)
    chain.task_jacobian_from(robot, C, W.J)
    chain.task_coordinates_from(robot, C, y, B.x)
    model_terms_into(P.friction, P, W, B, 0.0, y, n, n)
    stage_frames_into(P.pose, P, W, B, 0.0, y, n, n)


@fused
def law_stages_into(P, W, B, t, y, m, n):
    """The paper's blocks after the force vector ``W.f_hat``: the estimate (23), the
    contact phases and the normal estimator (24)-(26), the planner (27)-(28) and the joint
    reference, the law (29)-(34)."""
    phase, event, lam_hat, lam_planned, t_task = estimate_into(P, W, B, t, m, n)
    task_reference_into(P, W, B, phase, event, t_task, m)
    ik_res = joint_reference_into(P.pose, P, W, B, t, y, m, n)
    command_into(P, W, B, y, phase, event, lam_hat, lam_planned, ik_res, m, n)

@fused
def observe_into(P, W, B, y, n):
    """The observer (16)-(21) one sample on, with the torque held over the last sample
    (``W.H``, ``W.N`` at the reading)."""
    observer.observer_derivative_into(P.obs_gains, B.xhat, y, B.tau, W.H, W.N, W.M, W.v, W.d,
                                      n)
    observer.observer_step_into(P.T, B.xhat, W.d, n)


@linked
def estimate_into(P, W, B, t, m, n):
    """The force estimate (23) of ``W.f_hat``, the contact phase machine and the normal
    estimator (24)-(26) (``m`` task coordinates, ``W.J`` the (m, n) task Jacobian at the
    reading); both estimates read the previous ``Ĵ_φx``.

    Returns ``(phase, event, λ̂, planned λ_d, task time)``.
    """
    T = P.T
    Q, S = P.phases, B.phase
    lam_hat = estimators.force_estimate(W.f_hat, B.J_hat, P.signed_force, m)
    t_task = S.task_k[0] * T if Q.enabled else t
    lam_planned, _ = planner.profile_value(P.planner.profiles, P.planner.n_segments,
                                           P.planner.force_profile, t_task)
    phase = phases.CONTACT
    event = 0
    if Q.enabled:
        lam_signed = lam_hat if P.signed_force else estimators.force_estimate(
            W.f_hat, B.J_hat, True, m)
        event = phases.next_phase(Q, S, T, B.J_hat, B.x, B.x_d, W.f_hat, lam_signed,
                                  lam_planned, m)
        phase = S.phase[0]
        if event == phases.ENTERED_CONTACT:  # (27) restarts here; (34) below
            for i in range(m):
                B.x_a[i] = B.x[i]
            B.dF[0] = 0.0
        elif event == phases.LEFT_CONTACT and phase == phases.RETREAT:
            # bumpless: (34)'s push goes to ∫e1 (after a lift-off it is wound up: dropped)
            law.constraint_row_into(W.J, B.J_hat, W.J_phi, m, n)
            law.bumpless_position_integral_into(W.J_phi, P.Ki, B.int_e1, B.lam_d[0], P.kFi,
                                                B.dF[0], n)
        elif event == phases.ENTERED_FREE:  # the tangent plane lifted to the retreat's end
            for i in range(m):
                B.x_a[i] = S.line0[i] + Q.retreat_distance * S.line_dir[i]
    if phase == phases.CONTACT and (not Q.enabled or lam_hat >= Q.release):
        estimators.normal_rate_into(W.f_hat, lam_hat, B.J_hat, P.gamma, P.eps,
                                    P.estimator_variant, W.rate, m)
        estimators.normal_step_into(B.J_hat, W.rate, T, B.J_hat, m)
    else:  # (24) gated: its gain γ/(λ̂ + ε) would turn Ĵ_φx toward noise
        for i in range(m):
            W.rate[i] = 0.0
    return phase, event, lam_hat, lam_planned, t_task


@linked
def task_reference_into(P, W, B, phase, event, t_task, m):
    """The task reference ``x_d``, ``ẋ_d``: filter (27) and the tangent plane (28) in
    ``CONTACT`` and ``FREE``, the phase's line otherwise. Also advances the joint
    reference ``q_d`` by one sample (``q_d + T q̇_d``), the inverse kinematics' start,
    which leaves Newton one step from convergence."""
    T = P.T
    Q, S = P.phases, B.phase
    q_d, qd_d = B.q_d, B.qd_d
    for i in range(q_d.shape[0]):
        q_d[i] = q_d[i] + T * qd_d[i]
    x_a, xa_rate = B.x_a, W.xa_rate
    if phase == phases.CONTACT or phase == phases.FREE:
        planner.filter_rate_into(P.planner.eta if phase == phases.CONTACT else 0.0, B.x, x_a,
                                 xa_rate, m)
        for i in range(m):  # a switch goes on from the last reference: no jump in q_d
            W.x_ref[i] = B.x_d[i]
        planner.task_reference_into(P.planner, t_task, x_a, xa_rate, B.J_hat, W.rate, S.offset,
                                    event in (phases.ENTERED_CONTACT, phases.ENTERED_FREE),
                                    W.x_ref, B.x_d, B.xd_d, m)
    else:
        length = Q.retreat_distance if phase == phases.RETREAT else Q.max_distance
        speed, accel_time = phases.line_motion(Q, phase)
        phases.line_reference_into(S, speed, accel_time, length, B.x_d, B.xd_d, m)
        for i in range(m):
            xa_rate[i] = 0.0


@linked
def command_into(P, W, B, y, phase, event, lam_hat, lam_planned, ik_res, m, n):
    """The law (29)-(34) into ``B.tau`` with ``Ĵ_φ = Jᵀ Ĵ_φxᵀ`` (30) from the (m, n) task
    Jacobian ``W.J`` at the reading, the bumpless switch into contact, and the integrators
    (27), ``∫e1`` and (34) one sample on."""
    T = P.T
    Q, S = P.phases, B.phase
    lam_d_ref = lam_planned
    if Q.enabled:
        lam_d_ref = phases.ramped_force(S, Q.ramp_time, lam_planned) \
            if phase == phases.CONTACT else 0.0
    e1 = W.e1
    for i in range(n):
        e1[i] = y[i] - B.q_d[i]
    lam_d = lam_d_ref
    kFi = P.kFi
    free_motion = P.free_motion or phase != phases.CONTACT
    if free_motion:
        lam_d = 0.0
        kFi = 0.0
    dF = B.dF[0]
    int_e1 = B.int_e1
    if event == phases.ENTERED_CONTACT:
        for i in range(n):
            W.tau_before[i] = B.tau[i]  # the last command, of the free-motion law
    if not free_motion:
        law.constraint_row_into(W.J, B.J_hat, W.J_phi, m, n)
    law.hybrid_torque_into(W.J_phi, e1, B.xhat[1], B.qd_d, int_e1, lam_d, dF, P.Kp, P.Kv,
                           P.Ki, kFi, free_motion, B.tau, n)
    if P.gravity_comp:
        for i in range(n):
            B.tau[i] += W.g[i]
    if Q.ramp_from >= phases.RAMP_HOLD and not free_motion and phases.hold_ends(S, T):
        # the ramp restarts at the force the touch left (the torque is unchanged)
        start = lam_hat if Q.ramp_from == phases.RAMP_HOLD else law.command_push(
            W.J_phi, W.H, W.M, W.v, B.tau, W.N, n)
        lam_d, dF = phases.rebase_ramp(S, Q.ramp_time, lam_planned, start, W.J_phi, kFi, dF,
                                       n)
        lam_d_ref = lam_d
    if event == phases.ENTERED_CONTACT:
        # bumpless: (34) starts at the ΔF̄ that keeps the contact force of the command
        dF = law.bumpless_force_integral_into(W.J_phi, W.H, W.M, W.v, W.tau_before, kFi,
                                              Q.bumpless_dynamic, B.tau, n)
        if Q.ramp_from == phases.RAMP_PUSH:
            dF = phases.ramp_from_push(S, W.J_phi, kFi, dF, n)
        elif phases.rebounded(Q, S):  # pressed back at once: docs/soft.md
            dF = phases.catch_rebound(S, W.J_phi, kFi, dF, Q.rebound_push * lam_planned, n)
        B.dF[0] = dF
    # the integrators advance after the law, which reads their previous values
    x_a, xa_rate = B.x_a, W.xa_rate
    for i in range(m):
        x_a[i] = x_a[i] + T * xa_rate[i]
    T_e1 = T * position_integral_factor(P.friction, P, W, B, 0.0, y, m, n)
    for i in range(n):
        int_e1[i] = int_e1[i] + T_e1 * e1[i]
    B.lam_hat[0] = lam_hat  # (read by the stages' hook below)
    rate = force_rate_factor(P.stiffness, P, W, B, 0.0, y, m, n)
    # (34) integrates in contact; with the phases not while held after an impact
    if phase == phases.CONTACT and (not Q.enabled or S.since[0] >= S.hold[0]):
        B.dF[0] = dF + T * rate * phases.force_error(Q, lam_hat, lam_d)
    B.lam_d[0] = lam_d_ref
    B.ik_residual[0] = ik_res
    if Q.enabled:
        S.since[0] += T
        if phase == phases.CONTACT or phase == phases.FREE:
            S.task_k[0] += 1


def initial_state(P: ControllerParams, q0: np.ndarray, J_hat0: np.ndarray,
                  phase: int = phases.CONTACT,
                  direction: np.ndarray | None = None,
                  start: np.ndarray | None = None) -> ControllerBuffers:
    """The buffers of a cold start at rest at the reading ``q0`` with the initial normal
    guess ``J_hat0``, in the contact ``phase`` (an approach along the unit ``direction``);
    the optional stages' states at the start pose ``start`` (``q0`` by default)."""
    p = P.obs_gains.shape[0] - 2
    n = q0.shape[0]
    x0 = chain.forward_kinematics(P.robot, q0)
    m = x0.shape[0]
    start = q0 if start is None else start
    return ControllerBuffers(
        xhat=observer.initial_observer_state(q0, p),
        J_hat=np.asarray(J_hat0, dtype=float) / np.linalg.norm(J_hat0),
        x_a=x0.copy(), int_e1=np.zeros(n), tau=np.zeros(n), q_d=q0.copy(),
        x=np.zeros(m), x_d=np.zeros(m), xd_d=np.zeros(m), qd_d=np.zeros(n), dF=np.zeros(1),
        lam_hat=np.zeros(1), lam_d=np.zeros(1), ik_residual=np.zeros(1),
        phase=phases.initial_buffers(phase, x0, np.zeros(m) if direction is None
                                     else direction),
        pose=stages.state(P.pose, P.robot, start),
        friction=stages.state(P.friction, P.robot, start),
        stiffness=stages.state(P.stiffness, P.robot, start),
    )
