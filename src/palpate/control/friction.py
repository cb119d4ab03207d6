"""The friction-aware observer (``observer.friction = true``): the paper's Remark 3.3 and
future work, contact and joint friction in the estimates (``docs/friction.md``).

The paper's controller reads the whole contact force from the observer: by (22),
``f̂ = J⁻ᵀ H ẑ1`` estimates the force of the surface on the tool, which while sliding is the
normal push *and* the Coulomb friction against the motion,

    f = λ n − μ λ t,        t = v / ‖v‖,  v the tool velocity (tangent to the surface),

so (23) reads ``‖f̂‖ = λ √(1 + μ²)`` and (24), which turns ``Ĵ_φx`` toward ``f̂``, settles
``atan μ`` behind the motion. This controller is the paper's (the same stages,
:func:`palpate.control.controller.controller_step_into`) with two blocks added:

* **Contact friction, in the estimates.** The sliding direction is the observer's tool
  velocity ``ẋ̂ = J(q1) q̂2`` on the position rows, low-passed (``friction_filter_s``):
  ``t̂ = v̄/‖v̄‖`` while faster than the sliding speed ``v_s`` (``friction_speed``). The
  true velocity is tangent to the true surface, and ``f``, ``n`` and ``t`` lie in one plane
  in which ``f`` is ``n`` turned by ``atan μ`` away from the motion. So, with ``ê_t`` the
  unit part of ``t̂`` perpendicular to ``f̂``, (23), (24), the contact phases and the
  supervisor read the friction-free part

      f̂_n = (f̂ + μ̂_σ ‖f̂‖ ê_t) / (1 + μ̂_σ²) = λ n,        μ̂_σ = σ μ̂,

  which needs no normal estimate, and which an error of ``t̂`` along the normal does not
  change (it leaves ``ê_t`` as it is). ``μ̂`` is the exponentially weighted least-squares
  fit of ``−f̂·v̄ = sin(atan μ) ‖f̂‖ ‖v̄‖`` over the sliding samples in contact (memory
  ``friction_memory_s``, bounded by ``μ_max``). ``σ`` is the sliding weight (0 below
  ``v_s``, 1 above ``2 v_s``), held at its last sliding value when the tool stops and then
  decaying with ``friction_rest_s``: at rest the static friction can be any force inside
  the cone, and is not observable. Taking the friction out after the observer is the same
  as putting it into its model (16)-(21) as a known input: the observer is linear in one,
  so ``ẑ1`` would shift by the same term seen through the observer's own error dynamics
  (poles at −120 s⁻¹ on paper-experiment, against the estimator's 1/γ = 50 s), without the
  algebraic loop of ``λ̂`` feeding its own model.
* **Joint friction, in the observer's model.** ``N(q1, q̂2)`` of (17) gains the joints'
  Coulomb friction ``F_c tanh(q̂2 / v_c)`` (``observer.joint_coulomb``, smoothed over
  ``joint_coulomb_speed``); viscous friction ``observer.joint_viscous`` is added to the
  model's ``D`` of (1) when the scenario is built, so the supervisor's ``N̂`` holds it too.

With the option off the paper's kernel runs, untouched: this is a separate controller in
:mod:`palpate.control.registry`, compiled only when a scenario turns it on.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import fused, linked
from palpate.control import phases, planner
from palpate.control.controller import (
    ControllerParams,
    ControllerWork,
    command_into,
    controller_work,
    estimate_into,
    observe_into,
    task_reference_into,
)
from palpate.control.estimators import force_vector_into
from palpate.control.rest_hold import hold_at_rest_into, sliding_fraction
from palpate.control.spatial import (
    PoseParams,
    SpatialParams,
    orientation_reference_into,
    pose_reference_into,
    wrench_force_into,
)
from palpate.robots import chain, pose
from palpate.small import dot

RAMP = 1.0
"""The sliding weight ``σ`` goes from 0 at ``v_s`` to 1 at ``(1 + RAMP) v_s``: a smooth
switch, so that a speed hovering at the threshold does not toggle the friction term."""


MIN_SLIDING_S = 0.25
"""``μ̂`` is updated once its least squares hold this much sliding time [s]: the first few
samples of a slide (the start's jolt, a slow creep) set any ratio, up to the bound,
before they are averaged."""


class FrictionModel(NamedTuple):
    """Frozen parameters of the friction-aware observer (see the module docstring)."""

    position_rows: np.ndarray  # (m,) 1.0 on the tool-position rows, 0.0 on angle rows
    speed: float  # v_s: the sliding speed [m/s]
    velocity_rate: float  # 1/τ_v of the tool velocity's low-pass [1/s]
    memory_rate: float  # forgetting rate of μ̂'s least squares [1/s]
    sine_max: float  # μ_max / √(1 + μ_max²), the bound of μ̂'s sin(atan μ̂)
    rest_rate: float  # decay rate of the friction term once the tool stops [1/s]
    learn_after: float  # μ̂ learns from this time on (the observer's start transient) [s]
    joint_coulomb: np.ndarray  # (n,) F_c: joint Coulomb friction [N m]
    coulomb_speed: float  # v_c of tanh(q̂2 / v_c) [rad/s]


class FrictionParams(NamedTuple):
    """The paper's controller with the friction-aware observer."""

    core: ControllerParams
    friction: FrictionModel


class SpatialFrictionParams(NamedTuple):
    """A spatial arm's controller (:mod:`palpate.control.spatial`) with the friction-aware
    observer."""

    core: ControllerParams  # task coordinates: the tool point (m = 3)
    pose: PoseParams
    friction: FrictionModel


class FrictionWork(NamedTuple):
    """Scratch of one step (allocate once with :func:`friction_work`)."""

    core: ControllerWork


def friction_work(n: int, p: int) -> FrictionWork:
    """A zeroed :class:`FrictionWork` for ``n`` joints (and task coordinates) and observer
    order ``p``."""
    return FrictionWork(controller_work(n, p))


def with_friction(P: ControllerParams | SpatialParams, F: FrictionModel
                  ) -> FrictionParams | SpatialFrictionParams:
    """The controller ``P`` (the paper's or a spatial arm's) with the friction-aware
    observer ``F``."""
    if isinstance(P, SpatialParams):
        return SpatialFrictionParams(core=P.core, pose=P.pose, friction=F)
    return FrictionParams(core=P, friction=F)


@linked
def friction_step_into(P, W, B, t, y):
    """One control sample at time ``t`` from the reading ``y``, in place (as
    :func:`palpate.control.controller.controller_step_into`), with joint friction in the
    observer's ``N`` and the contact friction taken out of ``f̂`` before (23)-(26)."""
    K, Wc, F = P.core, W.core, P.friction
    robot = K.robot
    C = Wc.chain
    n = len(robot.joint_ids)
    chain.position_into(robot, y, C, Wc.H)
    chain.newton_euler_into(robot, C, B.xhat[1], C.zero, True, Wc.N)
    joint_friction_into(F, B.xhat[1], Wc.N, n)
    chain.task_jacobian_from(robot, C, Wc.J)
    chain.task_coordinates_from(robot, C, y, B.x)
    observe_into(K, Wc, B, y, n)
    force_vector_into(Wc.H, Wc.J, B.xhat[2], Wc.M, Wc.f_hat, n)
    friction_stage_into(K, F, Wc, B, t, n, n)
    phase, event, lam_hat, lam_planned, t_task = estimate_into(K, Wc, B, t, n, n)
    task_reference_into(K, Wc, B, phase, event, t_task, n)
    ik_res = planner.joint_reference_into(robot, C, B.x_d, B.xd_d, B.q_d, B.qd_d, Wc.M,
                                          Wc.err, Wc.dq)
    command_into(K, Wc, B, y, phase, event, lam_hat, lam_planned, ik_res, n, n)


@linked
def spatial_friction_step_into(P, W, B, t, y):
    """:func:`palpate.control.spatial.spatial_step_into` with the friction-aware observer:
    joint friction in ``N``, the contact friction taken out of the wrench's force ``f̂``."""
    K, Wc = P.core, W.core
    robot = K.robot
    C = Wc.chain
    n = len(robot.joint_ids)
    chain.position_into(robot, y, C, Wc.H)
    chain.newton_euler_into(robot, C, B.xhat[1], C.zero, True, Wc.N)
    joint_friction_into(P.friction, B.xhat[1], Wc.N, n)
    if K.gravity_comp:
        chain.newton_euler_into(robot, C, C.zero, C.zero, False, Wc.g)
    chain.task_jacobian_from(robot, C, Wc.J)  # J_p (3, n) of (30)
    chain.task_coordinates_from(robot, C, y, B.x)
    pose.geometric_jacobian_from(robot, C, W.J6)
    observe_into(K, Wc, B, y, n)
    wrench_force_into(Wc.H, W.J6, B.xhat[2], W.G, W.L, W.e6, Wc.f_hat, n)
    friction_stage_into(K, P.friction, Wc, B, t, 3, n)
    phase, event, lam_hat, lam_planned, t_task = estimate_into(K, Wc, B, t, 3, n)
    task_reference_into(K, Wc, B, phase, event, t_task, 3)
    orientation_reference_into(P.pose, B.pose, B.J_hat, K.T)
    ik_res = pose_reference_into(P.pose, robot, W, B, n)
    command_into(K, Wc, B, y, phase, event, lam_hat, lam_planned, ik_res, 3, n)


@fused
def friction_stage_into(K, F, Wc, B, t, m, n):
    """The contact friction out of ``Wc.f_hat`` (:func:`contact_friction_into`); ``μ̂``
    learns in contact, after the observer's cold-start transient (``ẑ1`` is not the
    contact force yet then, while the start's jolt slides the tool fast: a heavy weight in
    the least squares)."""
    learning = t >= F.learn_after and (not K.phases.enabled
                                       or B.phase.phase[0] == phases.CONTACT)
    contact_friction_into(F, B.friction, Wc.J, B.xhat[1], K.T, learning, Wc.f_hat, m, n)
    # in contact at rest the static friction hides the normal: the estimate holds
    # (rest_hold.py); free-space detection reads f̂ as it is
    if not K.phases.enabled or B.phase.phase[0] == phases.CONTACT:
        hold_at_rest_into(Wc.f_hat, B.J_hat, sliding_fraction(
            np.sqrt(dot(B.friction.v, B.friction.v, m)), F.speed, RAMP), m)


@fused
def joint_friction_into(F, qd_hat, N, n):
    """``N += F_c tanh(q̂2 / v_c)``: the joints' Coulomb friction in the observer's model
    ``N(q1, q̂2)`` of (17), smoothed at rest (``sign`` has no value there)."""
    for i in range(n):
        N[i] += F.joint_coulomb[i] * np.tanh(qd_hat[i] / F.coulomb_speed)


@fused
def sliding_weight(F, S, J, qd_hat, T, m, n):
    """Low-pass the tool velocity ``ẋ̂ = J q̂2`` (position rows) into ``S.v`` and, while
    sliding, its direction into ``S.t_hat``.

    Returns
    -------
    (float, float)
        The sliding weight ``σ_k`` in [0, 1] (0 below ``v_s``, 1 above ``(1 + RAMP) v_s``)
        and the speed ``‖v̄‖``.
    """
    a = min(1.0, T * F.velocity_rate)
    for r in range(m):
        v = 0.0
        for j in range(n):
            v += J[r, j] * qd_hat[j]
        S.v[r] += a * (F.position_rows[r] * v - S.v[r])
    speed = np.sqrt(dot(S.v, S.v, m))
    w = sliding_fraction(speed, F.speed, RAMP)
    if w > 0.0:
        for r in range(m):
            S.t_hat[r] = S.v[r] / speed
    return w, speed


@fused
def contact_friction_into(F, S, J, qd_hat, T, learning, f_hat, m, n):
    """Take the contact friction out of ``f̂`` in place (the module docstring's ``f̂_n``)
    and advance ``μ̂``'s least squares (only while ``learning``: in contact).

    Parameters
    ----------
    F : FrictionModel
    S : FrictionBuffers
        The state: filtered velocity, sliding direction, ``μ̂`` and its sums, weight ``σ``.
    J : ndarray (m, n)
        The task Jacobian at the reading.
    qd_hat : ndarray (n,)
        The observer's velocity ``q̂2``.
    T : float
        The sample period [s].
    learning : bool
        Whether this sample may update ``μ̂`` (in contact).
    f_hat : ndarray (m,)
        ``f̂`` of (22) on entry, its friction-free part ``f̂_n`` on return.
    """
    w, speed = sliding_weight(F, S, J, qd_hat, T, m, n)
    size = np.sqrt(dot(f_hat, f_hat, m))
    if learning:
        # −f̂·v̄ = sin(atan μ) ‖f̂‖ ‖v̄‖: v̄ is tangent to the true surface whatever Ĵ_φx;
        # least squares in this form weigh the samples by speed²
        forget = 1.0 - T * F.memory_rate
        regressor = size * speed
        S.num[0] = forget * S.num[0] - T * w * regressor * dot(f_hat, S.v, m)
        S.den[0] = forget * S.den[0] + T * w * regressor * regressor
        S.seen[0] = forget * S.seen[0] + T * w
        if S.seen[0] >= MIN_SLIDING_S and S.den[0] > 0.0:
            sine = min(F.sine_max, max(0.0, S.num[0] / S.den[0]))
            S.mu[0] = sine / np.sqrt(1.0 - sine * sine)
    S.hold[0] = max(w, (1.0 - T * F.rest_rate) * S.hold[0])
    unfrictioned_into(f_hat, S.t_hat, S.hold[0] * S.mu[0], size, m)


@fused
def unfrictioned_into(f_hat, t_hat, mu, size, m):
    """``f̂ ← (f̂ + μ ‖f̂‖ ê_t) / (1 + μ²)``: ``f̂`` turned back by ``atan μ`` toward the
    sliding direction ``t̂`` and shortened to ``‖f̂‖/√(1 + μ²)``, ``ê_t`` the unit part of
    ``t̂`` perpendicular to ``f̂`` (nothing when ``f̂`` is zero or along ``t̂``)."""
    if size <= 0.0:
        return
    along = dot(t_hat, f_hat, m) / size
    side2 = dot(t_hat, t_hat, m) - along * along
    if side2 <= 1e-12:
        return
    scale = mu * size / np.sqrt(side2)
    inv = 1.0 / (1.0 + mu * mu)
    for r in range(m):
        f_hat[r] = inv * (f_hat[r] + scale * (t_hat[r] - along * f_hat[r] / size))


def decompose(f_hat: np.ndarray, t_hat: np.ndarray) -> tuple[float, np.ndarray, float]:
    """The exact split of one contact force ``f̂ = λ n − μ λ t̂`` with ``n ⊥ t̂``.

    Parameters
    ----------
    f_hat : ndarray (m,)
        The estimated force of the surface on the tool, eq. (22).
    t_hat : ndarray (m,)
        The unit sliding direction (the tool velocity's, tangent to the surface).

    Returns
    -------
    (float, ndarray, float)
        ``λ = ‖f̂ − (f̂·t̂) t̂‖``, the unit normal ``n`` and ``μ = −f̂·t̂ / λ``; what
        :func:`contact_friction_into` computes one sample at a time, ``μ`` there averaged by
        least squares.
    """
    f = np.asarray(f_hat, dtype=float)
    t = np.asarray(t_hat, dtype=float)
    along = float(f @ t)
    normal_part = f - along * t
    lam = float(np.linalg.norm(normal_part))
    return lam, normal_part / lam, -along / lam
