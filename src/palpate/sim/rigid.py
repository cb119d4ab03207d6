"""The rigid-contact plant: eq. (1)-(2) integrated by RK4 with an exact multiplier.

The plant API (every plant module has it, see :mod:`palpate.sim`):

* :class:`Model` — frozen parameters; :func:`make` builds them from a built scenario's
  robot, surface, start pose, sample period and this plant's knobs (:class:`Knobs`, the
  rigid plant's keys of ``[plant]``);
* :class:`Data` — the state and every buffer, updated in place (MuJoCo's ``mjData``);
  :func:`init` allocates and evaluates it at a start state;
* :func:`advance` ``(model, data, u, truth) -> status`` — one control sample with the
  input ``u`` (:class:`palpate.sim.inputs.PlantInput`) held (zero-order hold), in an
  integer number of RK4 substeps (``t_k = k · dt``);
* :func:`truth_into` ``(model, data, truth)`` — the ground truth at the current state for
  the log and the metrics (never for the controller); its force is the multiplier at
  ``t_k`` with the previous input held, λ(t_k⁻): the estimate at ``t_k`` can only know
  the past torques.

The generalized force of a sample is ``τ_sat + J_v(q_k)ᵀ f_ext``: the motors' command
saturated at ``±torque_limit``, plus the external force on the tool point
(``u.f_ext``, world frame, not saturated: it is not the motors'), with the Jacobian at the
sample's start state and both held over the sample. ``u.brake[0] == 1`` locks every joint
(the brakes): ``q`` is held (up to the round-off of the projection onto φ = 0),
``q̇ = 0``, nothing is integrated.

In contact the constraint acceleration is that of :func:`palpate.sim.contact.contact_solve`
(computed from the shared factor by :func:`palpate.sim.contact.constrained_acceleration`)
with Baumgarte terms, and after every substep the state is projected back onto ``φ = 0`` and
``J_φ q̇ = 0`` (mass-weighted), which keeps ``|φ|`` at round-off level.

Unilateral contact: when the multiplier turns negative the tool leaves the surface. With
``on_separation = STOP`` :func:`advance` leaves the state as it was and reports
``Status.LOST_CONTACT``; with ``FREE`` the plant continues in free motion, detects re-contact
(``φ ≤ 0`` at the end of a substep), projects onto the surface and applies the inelastic
impact map ``q̇⁺ = q̇⁻ − H⁻¹J_φᵀ Λ`` with the impulse ``Λ = J_φ q̇⁻ / (J_φ H⁻¹ J_φᵀ)``
(the momentum jump is ``−J_φᵀ Λ``; :func:`palpate.sim.contact.impact_map`), whose
magnitude :func:`advance` reports in ``truth.impulse``. A run starts in free motion when
the start pose is more than :data:`START_CONTACT_M` off the surface (:func:`make`).

The contact law is the type of ``Model.contact`` (:mod:`palpate.sim.soft_contact`, chosen
at compile time): :class:`~palpate.sim.soft_contact.RigidContact`, all of the above, with
Newton's restitution ``e`` at the impact map (``e > 0``: the tool rebounds at ``−e`` times
its normal velocity, ``Λ`` is ``(1 + e)`` times the inelastic one); or
:class:`~palpate.sim.soft_contact.SoftContact`, a compliant surface: the mode stays
``IN_CONTACT``, ``q̈`` is eq. (1) with the penalty force ``J_φᵀ λ(δ, δ̇)`` and nothing is
projected (``Model.project`` False), the same RK4 at the substeps the stiffness needs.

Speed: everything of eq. (1)-(2) that does not depend on τ (``H`` and its LDLᵀ factor, ``h``,
the contact terms, ``H⁻¹J_φᵀ`` and ``J_φH⁻¹J_φᵀ``) is evaluated once per state and kept in
:class:`Data`: the first RK4 stage of a substep, the separation check before it, the
multiplier after it, the projection's Newton step and the impact map all reuse that
evaluation, so each acceleration costs one triangular solve. The evaluation and the
accelerations are fused (:data:`palpate._jit.fused`) into :func:`advance` at one call site
each for the RK4 stages, and into :func:`settle_into` for the end point of a substep (which
the start of a run shares, and so does a locked sample).
"""

from __future__ import annotations

from typing import Annotated, NamedTuple

import numpy as np
from pydantic import Field

from palpate import reference
from palpate._jit import fused, inplace, linked
from palpate.errors import InputError
from palpate.robots import chain
from palpate.robots.chain import ChainParams, ChainWork
from palpate.sim import coulomb, soft_contact
from palpate.sim.contact import (
    constraint_inertia_into,
    impact_from,
    surface_position_into,
    surface_terms,
    surface_velocity,
)
from palpate.sim.inputs import torque_limits
from palpate.small import copy_vector, dot, ldl_solve_inplace
from palpate.specs import MAX_SUBSTEPS, Strict
from palpate.status import Status
from palpate.surfaces import SurfaceParams

STOP = 0
FREE = 1

FREE_MOTION = 0
IN_CONTACT = 1

PROJECTION_TOL = 1e-14  # |φ| [m] at which the position projection stops
START_CONTACT_M = 1e-6  # φ(q0) [m] above which a run starts in free motion


class Model(NamedTuple):
    """Frozen parameters of the rigid plant."""

    robot: ChainParams
    surface: SurfaceParams
    dt: float  # substep [s]
    substeps: int  # RK4 substeps per control sample
    alpha: float  # Baumgarte velocity gain [1/s]
    beta: float  # Baumgarte position gain [1/s]
    project: bool  # project onto the constraint after each substep
    on_separation: int  # STOP or FREE
    torque_limit: np.ndarray  # (n,) saturation [N m] (inf: none)
    # Coulomb friction μ at the tool point (plant.friction; :mod:`palpate.sim.coulomb`);
    # 0: frictionless, the kernels as they were
    friction: float = 0.0
    # the contact law, chosen at compile time by its type (palpate.sim.soft_contact)
    contact: soft_contact.RigidContact | soft_contact.SoftContact = soft_contact.RIGID


class Data(NamedTuple):
    """The plant state, updated in place, with its evaluation and the integrator's scratch.

    ``chain`` .. ``inertia`` hold the τ-independent terms of eq. (1)-(2) at the state (see
    :func:`evaluate_into`); ``phidot`` and ``jdot_phi_qd`` are valid only in contact.
    Scalars are arrays of shape (1,) so that the tuple stays immutable and its fields
    writable.
    """

    q: np.ndarray  # (n,) joint positions
    qd: np.ndarray  # (n,) joint velocities
    contact: np.ndarray  # (1,) int64: IN_CONTACT or FREE_MOTION
    tau: np.ndarray  # (n,) held generalized force: saturated torque + J_vᵀ f_ext
    lam: np.ndarray  # (1,) multiplier at the state for the held torque (0 in free motion)
    chain: ChainWork  # frames and bodies at the state
    H: np.ndarray  # (n, n) inertia matrix
    h: np.ndarray  # (n,) N(q, q̇)
    normal: np.ndarray  # (3,) outward unit normal at the tool point
    hess: np.ndarray  # (3, 3) distance Hessian at the tool point
    J_phi: np.ndarray  # (n,) constraint Jacobian nᵀ J_v
    phi: np.ndarray  # (1,) φ
    phidot: np.ndarray  # (1,) φ̇
    jdot_phi_qd: np.ndarray  # (1,) J̇_φ q̇
    inertia: np.ndarray  # (1,) J_φ H⁻¹ J_φᵀ
    M: np.ndarray  # (n, n) LDLᵀ factor of H
    g: np.ndarray  # (n,) H⁻¹ J_φᵀ
    a1: np.ndarray  # (n,) RK4: acceleration at the state
    qs: np.ndarray  # (n,) RK4: stage positions
    vs: np.ndarray  # (n,) RK4: stage velocities
    acc: np.ndarray  # (n,) RK4: stage acceleration
    sum_v: np.ndarray  # (n,) RK4: q̇ + 2 v2 + 2 v3 + v4 so far
    sum_a: np.ndarray  # (n,) RK4: a1 + 2 a2 + 2 a3 + a4 so far
    # stick/slip state and scratch (Model.friction > 0), else coulomb.NoFriction: its type
    # chooses the compiled contact solve (frictionless: today's code)
    friction: coulomb.NoFriction | coulomb.CoulombWork = coulomb.NoFriction()


class Knobs(Strict):
    """The rigid plant's own keys: they sit in ``[plant]`` itself (:data:`KNOBS_TABLE`)."""

    substeps: Annotated[int, Field(ge=1, le=MAX_SUBSTEPS)] = 1
    baumgarte: tuple[float, float] = (20.0, 20.0)
    project: bool = True


KNOBS_TABLE = None  # the knobs' table under [plant]; None: [plant] itself
IMPULSIVE = True  # an impact is the impact map's impulse (truth.impulse), not a force peak


def model_of(built) -> Model:
    """The rigid plant's :class:`Model` for a built scenario: its true robot and surface
    with the surface's contact law (rigid, or soft with the substeps its stiffness needs:
    :func:`palpate.sim.soft_contact.contact_law`), the sample period and the knobs of
    ``[plant]``.

    Raises
    ------
    InputError
        ``plant.friction`` on a soft surface (its contact is frictionless for now).
    """
    sc = built.scenario
    spec, T = sc.plant, float(sc.controller.T)
    alpha, beta = spec.baumgarte
    contact, substeps = soft_contact.contact_law(
        sc.surface, built.robot.params, built.surface.params, built.q0, T, spec.substeps,
        max(max(seg[2], seg[3]) for seg in sc.task.force))
    soft = soft_contact.is_soft(contact)
    if soft and contact_friction(spec) > 0.0:
        raise InputError("plant.friction: not on a soft surface (surface.stiffness) of the "
                         "rigid plant, whose soft contact is frictionless; allowed: 0 or unset")
    return Model(robot=built.robot.params, surface=built.surface.params,
                 dt=T / substeps, substeps=int(substeps), alpha=float(alpha),
                 beta=float(beta), project=spec.project and not soft,
                 on_separation=STOP if spec.on_separation == "stop" else FREE,
                 torque_limit=torque_limits(built.robot, spec.saturate),
                 friction=contact_friction(spec), contact=contact)


def contact_friction(spec) -> float:
    """The tool's Coulomb μ (``plant.friction``; unset: frictionless, as the paper)."""
    return 0.0 if spec.friction is None else float(spec.friction)


def make(built) -> tuple[Model, Data]:
    """The plant of a built scenario (:class:`palpate.scenarios.build.Built`), at rest at
    its start pose, holding the controller's first command.

    The start mode follows the start pose: free motion when ``φ(q0) > START_CONTACT_M``
    (a start off the surface, ``task.start_distance``), in contact otherwise.
    """
    model = model_of(built)
    n = len(built.q_start)
    phi = surface_terms(model.robot, model.surface, built.q_start, np.zeros(n))[0]
    mode = FREE_MOTION if phi > START_CONTACT_M else IN_CONTACT
    if soft_contact.is_soft(model.contact):
        mode = IN_CONTACT  # soft: always, the force is 0 off the surface (soft_contact)
    return model, init(model, built.q_start, np.zeros(n), mode, built.controller_state.tau)


def true_dynamics(built) -> tuple[ChainParams, np.ndarray]:
    """The robot this plant integrates (ground truth, for reports only) and its joints'
    Coulomb friction [N m] (none)."""
    return built.robot.params, np.zeros(built.robot.n)


def init(model: Model, q: np.ndarray, qd: np.ndarray, contact: int,
         tau: np.ndarray | None = None) -> Data:
    """A :class:`Data` at ``(q, q̇)`` in the given contact mode, evaluated, with the torque
    ``tau`` (default zero) held and saturated."""
    n = len(q)
    vec = lambda: np.zeros(n)  # noqa: E731
    data = Data(
        q=np.array(q, dtype=float), qd=np.array(qd, dtype=float),
        contact=np.array([contact], dtype=np.int64), tau=vec(), lam=np.zeros(1),
        chain=chain.chain_work(n), H=np.zeros((n, n)), h=vec(), normal=np.zeros(3),
        hess=np.zeros((3, 3)), J_phi=vec(), phi=np.zeros(1), phidot=np.zeros(1),
        jdot_phi_qd=np.zeros(1), inertia=np.zeros(1), M=np.zeros((n, n)), g=vec(), a1=vec(),
        qs=vec(), vs=vec(), acc=vec(), sum_v=vec(), sum_a=vec(),
        friction=coulomb.friction_work(model.friction, bool(model.robot.planar), n))
    load_torque(model, data, np.zeros(n) if tau is None else np.asarray(tau, dtype=float))
    evaluate_into(model, data)
    return data


@inplace
def saturate_into(tau, limit, out, n):
    """Clip each torque to ``±limit`` into ``out`` (NaN stays NaN, as in NumPy)."""
    for i in range(n):
        v = tau[i]
        if v < -limit[i]:
            v = -limit[i]
        elif v > limit[i]:
            v = limit[i]
        out[i] = v


@linked
def load_torque(P, D, tau):
    """Hold the saturated ``tau`` in ``D`` (the multiplier follows at the next evaluation)."""
    saturate_into(tau, P.torque_limit, D.tau, len(P.robot.joint_ids))


@fused
def _position_terms(R, S, D, q):
    """The *position evaluation* at ``q``: frames and bodies, ``H`` and its LDLᵀ factor,
    ``J_v``, ``φ``, ``n``, ``∇²φ``, ``J_φ``, ``g = H⁻¹J_φᵀ`` and ``J_φ g`` into ``D``;
    returns ``φ``."""
    n = len(R.joint_ids)
    C = D.chain
    chain.position_into(R, q, C, D.H)
    phi = surface_position_into(S, C.tip, C.Jv, D.normal, D.hess, D.J_phi, n)
    D.inertia[0] = constraint_inertia_into(D.H, D.J_phi, D.M, D.g, n)
    D.phi[0] = phi
    return phi


@fused
def _velocity_terms(R, D, qd, contact):
    """The *velocity evaluation* at ``q̇`` (position terms in ``D``): ``h = N(q, q̇)`` and,
    in contact, ``φ̇`` and ``J̇_φ q̇``."""
    C = D.chain
    chain.newton_euler_into(R, C, qd, C.zero, True, D.h)
    if contact == IN_CONTACT:
        D.phidot[0], D.jdot_phi_qd[0] = surface_velocity(C.origins, C.axes, C.tip, C.Jv,
                                                         D.normal, D.hess, D.J_phi, qd,
                                                         len(R.joint_ids))
        coulomb.velocity_hook(D.friction, R, D, qd, len(R.joint_ids))


@fused
def _accelerations(P, D, contact, qdd):
    """``q̈`` of eq. (1) into ``qdd`` and λ (0 in free motion) from the terms in ``D``."""
    n = len(P.robot.joint_ids)
    if contact == IN_CONTACT:  # constrained (with its friction) or soft: their types decide
        return soft_contact.contact_acceleration(P.contact, P, D, qdd, n)
    for i in range(n):
        qdd[i] = D.tau[i] - D.h[i]
    ldl_solve_inplace(D.M, qdd, n)
    return 0.0


@fused
def settle_into(P, D, contact, project):
    """Evaluate the state of ``D`` and settle its contact mode; returns the mode.

    The end of every substep, and the start of a run (with ``project`` False, so that the
    start state is kept as given): the position terms; with ``project``, in contact, the
    projection back onto φ = 0, and in free motion, at φ ≤ 0, the re-contact (projection
    and inelastic impact); the velocity terms; the multiplier for the held torque into
    ``D.lam`` (0 in free motion).

    With Newton's restitution ``e > 0`` (``P.contact``) a re-contact rebounds from the
    pre-impact velocity in ``D.vs`` (:func:`palpate.sim.soft_contact.bounce_into`, with the
    free acceleration of the substep in ``D.a1``): the mode
    is then free motion and the return value :data:`palpate.sim.soft_contact.BOUNCED`.
    """
    R, S = P.robot, P.surface
    phi = _position_terms(R, S, D, D.q)
    bounced = False
    if project and ((contact == IN_CONTACT and P.project)
                    or (contact == FREE_MOTION and phi <= 0.0)):
        arriving = contact == FREE_MOTION
        _project(R, S, D)
        contact = IN_CONTACT
        e = soft_contact.restitution(P.contact)
        if arriving and e > 0.0:
            bounced = soft_contact.bounce_into(e, D.g, D.inertia[0], D.J_phi, D.vs, D.a1,
                                               P.dt, D.qd, len(R.joint_ids))
            if bounced:
                contact = FREE_MOTION
    n = len(R.joint_ids)
    coulomb.settle_velocity(D.friction, P, D, contact == IN_CONTACT, n)  # stick or slip
    _velocity_terms(R, D, D.qd, contact)
    coulomb.settle_decide(D.friction, P, D, contact == IN_CONTACT, n)  # the cone
    D.contact[0] = contact
    D.lam[0] = _accelerations(P, D, contact, D.acc) if contact == IN_CONTACT else 0.0
    return soft_contact.BOUNCED if bounced else contact


def evaluate_into(P: Model, D: Data) -> None:
    """Everything of eq. (1)-(2) at the state of ``D`` that does not depend on τ, and the
    multiplier for the held torque (the state and its contact mode kept as they are).

    Runs :func:`settle_into` uncompiled (:func:`palpate.reference.pure`): once per run, it
    is not worth a compiled copy of the evaluation, and the arithmetic is the same.
    """
    reference.pure(settle_into)(P, D, int(D.contact[0]), False)


@fused
def _project(R, S, D):
    """Mass-weighted projection of ``(q, q̇)`` onto ``φ = 0`` and ``J_φ q̇ = 0`` in place,
    position-evaluated at ``q`` on entry and at the projected ``q`` on return.

    Newton steps ``Δq = −H⁻¹J_φᵀ φ / (J_φH⁻¹J_φᵀ)`` on ``φ(q) = 0`` (from the drift of one
    substep, about 1e-12 m, one step lands at round-off), then the impact map on ``q̇``.
    """
    q, g = D.q, D.g
    phi = D.phi[0]
    n = len(R.joint_ids)
    for _ in range(3):
        scale = phi / D.inertia[0]
        moved = False
        for i in range(n):
            q_new = q[i] - g[i] * scale
            # (an exact zero may have flipped its sign, which == does not see)
            moved = moved or q_new != q[i] or q_new == 0.0
            q[i] = q_new
        # a step below round-off leaves q, and so the evaluation, unchanged
        if not moved:
            break
        phi = _position_terms(R, S, D, q)
        if abs(phi) < PROJECTION_TOL:
            break
    impact_from(g, D.inertia[0], D.J_phi, D.qd, D.qd, n)  # J_φ q̇ = 0


@linked
def advance(P, D, u, truth):
    """One control sample: ``P.substeps`` RK4 substeps of the state in ``D`` with the
    input ``u`` held; returns a :class:`palpate.status.Status` code.

    The held generalized force is ``D.tau = sat(u.tau) + J_v(q_k)ᵀ u.f_ext`` (the
    external force on the tool point, world frame, is not saturated; with ``f_ext = 0``
    nothing is added, so the arithmetic is that of the torque alone).

    Brakes (``u.brake[0] == 1``): every joint is locked, ``q`` held and ``q̇`` set to 0,
    nothing integrated (one substep of zero length), no separation declared; ``D`` is
    evaluated at ``(q, 0)`` so that a release resumes from rest (in contact, after the
    usual projection onto φ = 0, which moves ``q`` by round-off at most), and ``D.lam``
    keeps the multiplier it held when the sample began (the brakes take the load, the
    contact keeps its preload: the force of a locked arm on a rigid surface is not
    determined by the rigid model, and this is the value the log shows). A released
    brake resumes normally.

    A negative multiplier at the start of a substep is a separation: with ``STOP`` the
    state and its evaluation are left as they were (``D.tau`` holds the new force, ``D.lam``
    the multiplier of the previous one) and ``LOST_CONTACT`` returned, with ``FREE`` the
    substep goes on in free motion. Otherwise ``D`` ends evaluated at the new state,
    ``D.lam`` at the multiplier there (0 in free motion).

    ``truth.impulse`` receives the sum over the substeps of the impacts' impulse
    magnitudes ``|J_φ q̇⁻| / (J_φ H⁻¹ J_φᵀ)`` [N s] at a re-contact from free motion (0
    without one). The projection of ``q̇`` onto ``J_φ q̇ = 0`` after a substep in contact
    removes round-off drift and is not counted. The rest of ``truth`` is left alone (this
    plant's force of the sample, λ(t_k⁻), is known before the sample: :func:`truth_into`).
    """
    R, S = P.robot, P.surface
    q, qd, qs, vs, acc, sum_v, sum_a = D.q, D.qd, D.qs, D.vs, D.acc, D.sum_v, D.sum_a
    n = len(R.joint_ids)
    saturate_into(u.tau, P.torque_limit, D.tau, n)
    f = u.f_ext
    if f[0] != 0.0 or f[1] != 0.0 or f[2] != 0.0:
        Jv = D.chain.Jv  # at the state: the evaluation D holds
        for i in range(n):
            D.tau[i] = D.tau[i] + (Jv[0, i] * f[0] + Jv[1, i] * f[1] + Jv[2, i] * f[2])
    truth.impulse[0] = 0.0
    # locked: one substep of zero length from (q, 0), through the same code as a substep
    # (the end point's evaluation is what a release resumes from; one call site each of
    # the fused evaluations, which is what the compile time pays for)
    locked = u.brake[0] == 1
    held_lam = D.lam[0]
    dt = P.dt
    substeps = P.substeps
    if locked:
        dt = 0.0
        substeps = 1
        for i in range(n):
            qd[i] = 0.0
    contact = D.contact[0]
    # a stick that the new force breaks slides from this sample on (not one sample late)
    coulomb.settle_decide(D.friction, P, D, contact == IN_CONTACT and not locked, n)
    impulse = 0.0
    for _ in range(substeps):
        lam = _accelerations(P, D, contact, D.a1)
        if contact == IN_CONTACT and lam < 0.0 and not locked:
            if P.on_separation == STOP:
                return Status.LOST_CONTACT
            contact = FREE_MOTION
            _accelerations(P, D, contact, D.a1)
        # classical RK4: stages 2-4 at (q + c dt v, q̇ + c dt a) of the stage before, the
        # sums accumulated in the order of q̇ + 2 v2 + 2 v3 + v4; the end point evaluated
        # (and projected) by settle_into, which the start of a run shares
        for stage in range(3):
            step = dt if stage == 2 else 0.5 * dt
            for i in range(n):
                if stage == 0:
                    qs[i] = q[i] + step * qd[i]
                    vs[i] = qd[i] + step * D.a1[i]
                else:
                    qs[i] = q[i] + step * vs[i]
                    vs[i] = qd[i] + step * acc[i]
            _position_terms(R, S, D, qs)
            _velocity_terms(R, D, vs, contact)
            _accelerations(P, D, contact, acc)
            for i in range(n):
                if stage == 0:
                    sum_v[i] = qd[i] + 2.0 * vs[i]
                    sum_a[i] = D.a1[i] + 2.0 * acc[i]
                elif stage == 1:
                    sum_v[i] = sum_v[i] + 2.0 * vs[i]
                    sum_a[i] = sum_a[i] + 2.0 * acc[i]
        sixth = dt / 6.0
        for i in range(n):
            q[i] = q[i] + sixth * (sum_v[i] + vs[i])
            qd[i] = qd[i] + sixth * (sum_a[i] + acc[i])
        before = contact
        if before == FREE_MOTION:
            copy_vector(qd, vs, n)  # q̇⁻, for the impulse of a re-contact
        contact = settle_into(P, D, contact, True)
        if before == FREE_MOTION and contact != FREE_MOTION:
            # the impact map's Λ = J_φ q̇⁻ / (J_φ H⁻¹ J_φᵀ), at the projected state that
            # settle_into left evaluated in D (the numbers the map itself used), times
            # 1 + e for a rebound by Newton's restitution (which leaves it in free motion)
            rebound = contact == soft_contact.BOUNCED
            impulse += abs(dot(D.J_phi, vs, n)) / D.inertia[0] * (
                1.0 + soft_contact.restitution(P.contact) if rebound else 1.0)
            if rebound:
                contact = FREE_MOTION
    if locked:
        D.lam[0] = held_lam
    truth.impulse[0] = impulse
    return Status.OK


@linked
def truth_into(P, D, truth):
    """The ground truth at the state of ``D`` (evaluated there) into ``truth``."""
    R = P.robot
    n = len(R.joint_ids)
    for i in range(n):
        truth.q[i] = D.q[i]
        truth.qd[i] = D.qd[i]
    for i in range(R.task_rows.shape[0]):
        code = R.task_rows[i]
        truth.normal[i] = D.normal[code] if code < 3 else 0.0
    truth.phi[0] = D.phi[0]
    truth.lam[0] = D.lam[0]
    truth.impulse[0] = 0.0  # nothing applied yet at t_k: advance writes the sample's
    chain.task_coordinates_from(R, D.chain, D.q, truth.x)


def accelerations(P: Model, D: Data) -> tuple[np.ndarray, float]:
    """``(q̈, λ)`` of eq. (1) at the state of ``D`` with its held torque: constrained when
    in contact, free (λ = 0) otherwise."""
    qdd = np.empty(len(D.q))
    return qdd, _accelerations_of(P, D, qdd)


@inplace
def _accelerations_of(P, D, qdd):
    return _accelerations(P, D, D.contact[0], qdd)


def total_energy(robot: ChainParams, D: Data) -> float:
    """Kinetic plus gravitational energy of the state in ``D`` (energy-balance checks)."""
    H = chain.mass_matrix(robot, D.q)
    return float(0.5 * D.qd @ H @ D.qd + chain.potential_energy(robot, D.q))
