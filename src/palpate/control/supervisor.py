"""The safety supervisor: one block between the controller and the robot.

::

    y_k ──> accept ──y_used──> controller step ──B.tau──> checks ──> u.tau, u.brake
            (finite,                                           (torque, force, joint
             jump gate)                                         limits, velocity, watchdog,
                                                                stuck encoder)

As in Franka's FCI or a ros2_control safety layer, every limit is checked in this one place
and a violation ends in a defined stop with its reason, never in silence. The supervisor
sees what the controller sees (the sampled, quantized readings and the controller's own
buffers), never the plant's ground truth.

:func:`supervised_step_into` ``(P, W, B, S, SB, t, y, u, r)``, one sample (``r``: the
extra sensors' readings, :class:`palpate.sim.ftsensor.Readings`, passed on to a baseline
controller that reads them; not read here):

1. **Accept the reading.** A reading with a NaN/inf entry (a missing reading is passed as
   NaN), or one that jumped from the last valid reading by more than the velocity limit and
   the encoder resolution allow over the samples in between (a spike: ``|y − y_valid| >
   (m + 1) jump_per_sample + jump_quantization`` after ``m`` invalid readings), is replaced
   by the last valid reading, whole: the observer never sees a NaN, and a single bad sample
   is survived. The gate reads the sensor's readings only, not the observer's estimate: a
   diverging observer must not turn good readings into a sensor fault.
2. the controller's step (:func:`palpate.control.registry.step_into`) on the accepted reading,
   unchanged.
3. **Checks**, in this order of precedence (the first that holds is the reason):
   ``SAFE_STOP_SENSOR`` (invalid readings for longer than ``watchdog_s``),
   ``SAFE_STOP_STUCK_ENCODER`` (below), ``SAFE_STOP_TORQUE`` (a non-finite command, or a
   command at a torque limit of the robot for longer than ``max_saturation_s``),
   ``SAFE_STOP_VELOCITY`` (the observer's ``|q̂2|`` above the velocity limit),
   ``SAFE_STOP_FORCE`` (``|λ̂|`` above its limit) and ``SAFE_STOP_JOINT_LIMIT`` (the accepted
   reading outside the robot's position limits shrunk by a margin).
4. **The command.** Without a violation ``u.tau`` is ``B.tau``, bit for bit, and the
   brakes are released. From the first violation on, a latched **safe stop**:

   * while the reading is valid and the speed estimate above ``standstill_speed_rad_s``,
     for at most ``max_stop_s``: ``τ = N̂(y, q̂2) − K_d q̂2``, damping on the observer's
     velocity estimate of this valid reading plus the controller model's gravity, Coriolis
     and friction torques at the reading (``ControllerWork.N``, already evaluated by the
     step), clipped to the torque limits. Holding gravity lets the arm come to rest instead
     of sagging: paper-simulation's CRS arm, stopped in contact at 7.1 s by a velocity
     limit, is below 0.01 rad/s after 37 ms (0.1 mm of tool travel), while with a
     damping-only ``−K_d q̂2`` it still moves at 0.04 rad/s when ``max_stop_s`` runs out
     (0.5 mm);
   * then the brakes: ``u.brake[0] = 1`` and ``τ = 0``. They engage at once for a sensor
     or a stuck-encoder stop, on an invalid reading during the stop, or when the stop
     torque is not finite: the damping needs a valid velocity estimate, and after a
     sensor stop the last one is ``watchdog_s`` old, while a stuck encoder makes its
     joint's estimate zero whatever the joint does (Franka, too, engages its brakes at
     once on a lost connection).

   During the stop ``B.tau`` receives the command sent, so that the observer, which reads
   ``B.tau`` as the torque held over the last sample, keeps estimating the true motion.

The kernel returns ``Status.OK`` (0), or the safe stop's status once the brakes are
engaged; :attr:`SupervisorBuffers.reason` holds the reason from the first violation on.

**Stuck encoder.** Per encoder ``j``, in the driver's coordinates ``e = M q`` where the
quantization happens (:attr:`SupervisorParams.encoder_map`): the reading has stayed at the
same encoder count (changes below half a step) for at least ``stuck_window_s``, *and*
since the count last changed the controller's own reference ``(M q_d)_j`` has moved by more
than ``max(stuck_steps x resolution_j, stuck_min_travel_rad)``. So:

* a robot at rest (a constant count, a constant reference) never stops, nor does a joint
  that moves slowly or turns round: its count changes before its reference has run the
  threshold away from it;
* a stuck encoder on a joint whose reference moves on stops once the reference has moved
  the threshold away, after ``stuck_window_s`` at the earliest;
* during an approach of the contact phases (:mod:`palpate.control.phases`) a held joint
  is the contact the approach looks for: the check restarts at every sample there;
* readings cannot tell a stuck encoder from a joint that is really held while its reference
  moves on (a collision, friction): both stop, for the same reason. The threshold is the
  reference's lead a legitimately held joint may build up: measured on paper-experiment
  (friction holds the Touch's waist for 4.3 s at the start of the circles, the soft gains
  ``Kp = 2 N m/rad`` need a lead of many steps to break it free) the reference moved 33
  steps away from an unchanged count, 30 steps on the same scenario on the rigid plant (no
  friction, but a tracking lag of about 0.15 s at the turning points), against the default
  of 60. Unquantized readings (paper-simulation) never repeat exactly while a joint moves;
  for them ``stuck_min_travel_rad`` is the threshold;
* not detected: a stuck encoder on a joint whose reference follows the reading. In
  paper-simulation the elbow is such a joint (the solved row of (28) is planned from the
  measured position: with the elbow's count frozen its reference stands still as well, and
  the arm slides on with force and contact kept while the true elbow drifts at about
  10 mrad/s); the shoulder and the wrist stop 50 ms after the fault, the tool 0.8 mm from
  where it was. On paper-experiment (MuJoCo, an encoder frozen at 10 s) the waist stops
  after 0.57 s (9.7 mm: the soft gains let the reference run 60 steps ahead only slowly),
  the shoulder and the elbow, which carry the solved row z, are not detected (the frozen
  elbow runs the tool 94 mm off until the plant reports the lost contact at 0.72 s).

Counters run in samples (``SupervisorParams.*_samples``), so that the limits hold exactly
at any sample period.
"""

from __future__ import annotations

from typing import Annotated, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from palpate._jit import fused, linked
from palpate.control import phases, registry
from palpate.control.controller import ControllerBuffers
from palpate.control.start import FROM_PLAN, FROM_READING, StartParams, rebase_into, start_from
from palpate.pair import Pair
from palpate.status import Status

__all__ = ["SupervisorBuffers", "SupervisorParams", "SupervisorSpec", "reset_buffers",
           "start_from", "stop_status", "supervised_step_into", "supervisor_buffers"]

FORCE_LIMIT_FACTOR = 5.0
"""The default force limit, as a multiple of the task's largest desired force (the cold
observer's start transient reaches 2.8 λ_d on paper-simulation, 2.7 on paper-experiment)."""

# the codes as plain integers: the kernels return int64 whatever the branch
_OK = int(Status.OK)
_TORQUE = int(Status.SAFE_STOP_TORQUE)
_FORCE = int(Status.SAFE_STOP_FORCE)
_JOINT_LIMIT = int(Status.SAFE_STOP_JOINT_LIMIT)
_VELOCITY = int(Status.SAFE_STOP_VELOCITY)
_SENSOR = int(Status.SAFE_STOP_SENSOR)
_STUCK = int(Status.SAFE_STOP_STUCK_ENCODER)
_RUNAWAY = int(Status.SAFE_STOP_RUNAWAY)

_Positive = Annotated[float, Field(gt=0)]
_NonNegative = Annotated[float, Field(ge=0)]


class SupervisorSpec(BaseModel):
    """The ``[supervisor]`` table of a scenario: the limits and the safe stop.

    The limits that are robot data (torque, velocity and position limits) come from the
    robot model; these fields scale them or add what the robot data does not hold.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    max_saturation_s: _Positive = 0.1
    """Longest time a command may stay at a torque limit of the robot [s]."""
    max_force_N: _Positive | None = None
    """Limit on ``|λ̂|`` [N]; None: :data:`FORCE_LIMIT_FACTOR` x (the task's largest λ_d
    plus the task force of the robot's weight at the start, ``‖J⁻ᵀ g‖``)."""
    velocity_factor: _Positive = 1.0
    """Limit on ``|q̂2|`` as a multiple of the robot's velocity limits."""
    joint_limits: bool = True
    """Check the readings against the robot's position limits."""
    joint_limit_margin_rad: _NonNegative = 0.02
    """How far inside the robot's position limits the stop begins [rad]."""
    watchdog_s: _Positive = 0.05
    """Longest run of invalid readings (missing, NaN/inf, spikes) [s]."""
    jump_speed_factor: _Positive = 2.0
    """A valid reading moves at most this multiple of the velocity limit per sample..."""
    jump_steps: _NonNegative = 4.0
    """... plus this many encoder steps (:attr:`SupervisorParams.jump_quantization`)."""
    stuck_window_s: _Positive = 0.05
    """How long an encoder count must stay unchanged at least to be stuck [s]."""
    stuck_steps: _Positive = 60.0
    """The reference's travel since the count last changed that makes it stuck, in steps..."""
    stuck_min_travel_rad: _Positive = 2e-4
    """... and at least this much [rad] (for unquantized or very fine encoders)."""
    stop_damping: tuple[_Positive, ...] | None = None
    """``K_d`` of the safe stop per joint [N m s/rad]; None: the controller's ``Kv``."""
    standstill_speed_rad_s: _Positive = 0.01
    """The brakes engage once every ``|q̂2|`` is at most this [rad/s]..."""
    max_stop_s: _Positive = 0.1
    """... or after this long in the damped stop [s]."""


class SupervisorParams(NamedTuple):
    """Frozen supervisor parameters (built once by :mod:`palpate.scenarios.build`)."""

    encoder_map: np.ndarray  # (n, n) M: the driver's encoder coordinates e = M q
    jump_per_sample: np.ndarray  # (n,) a valid reading's largest motion per sample [rad]
    jump_quantization: np.ndarray  # (n,) plus its encoders' steps [rad]
    watchdog_samples: int  # more invalid readings in a row: SAFE_STOP_SENSOR
    stuck_samples: int  # least samples of an unchanged count that can be stuck
    stuck_tolerance: np.ndarray  # (n,) a change of e below it is the same count
    stuck_travel: np.ndarray  # (n,) reference travel of e since the count's change that stops
    torque_limit: np.ndarray  # (n,) the robot's [N m]
    saturation_samples: int  # more samples at a torque limit: SAFE_STOP_TORQUE
    max_force: float  # limit on |λ̂| [N]
    velocity_limit: np.ndarray  # (n,) limit on |q̂2| [rad/s]
    joint_limits: bool  # check the readings against position_low/high
    position_low: np.ndarray  # (n,) [rad], margin included
    position_high: np.ndarray  # (n,) [rad]
    stop_damping: np.ndarray  # (n,) K_d [N m s/rad]
    standstill_speed: float  # [rad/s]
    stop_samples: int  # longest damped stop before the brakes [samples]
    start: StartParams = StartParams(FROM_PLAN)  # the state at the plan's q0 or the reading


class SupervisorBuffers(NamedTuple):
    """The supervisor's state, updated in place (scalars as arrays of shape (1,))."""

    y_valid: np.ndarray  # (n,) the last valid reading: what the controller receives
    held: np.ndarray  # (1,) int64: 1 when this sample's reading was replaced
    invalid: np.ndarray  # (1,) int64: invalid readings in a row
    encoder: np.ndarray  # (n,) each encoder's count (M y) at its last change
    reference: np.ndarray  # (n,) the reference M q_d at that change
    frozen: np.ndarray  # (n,) int64: samples since that change
    saturated: np.ndarray  # (1,) int64: samples at a torque limit in a row
    reason: np.ndarray  # (1,) int64: 0, or the SAFE_STOP_* code from the first violation on
    stopping: np.ndarray  # (1,) int64: samples of the damped stop so far
    braked: np.ndarray  # (1,) int64: 1 once the brakes are engaged (latched)
    started: np.ndarray  # (1,) int64: 1 once the first valid reading was accepted
    deviation: np.ndarray  # (1,) the held reading's largest jump, in jump_per_sample units
    diverging: np.ndarray  # (1,) int64: held readings in a row, each farther than the last
    jumped: np.ndarray  # (1,) int64: the joint of that largest jump
    culprit: np.ndarray  # (1,) int64: the joint that made the stop (-1: none, or all)
    value: np.ndarray  # (1,) the value that made it (the unit of the check)


def supervisor_buffers(S: SupervisorParams, state: ControllerBuffers) -> SupervisorBuffers:
    """Fresh :class:`SupervisorBuffers` for a controller starting from ``state``.

    The controller's start reading ``q̂1`` is the first valid reading, and each encoder's
    count starts there with the start reference.
    """
    n = state.tau.shape[0]
    one = lambda: np.zeros(1, dtype=np.int64)  # noqa: E731
    SB = SupervisorBuffers(np.zeros(n), one(), one(), np.zeros(n), np.zeros(n),
                           np.zeros(n, dtype=np.int64), one(), one(), one(), one(), one(),
                           np.zeros(1), one(), one(), np.full(1, -1, dtype=np.int64),
                           np.zeros(1))
    reset_buffers(SB, S, state)
    return SB


def make(built) -> Pair:
    """The supervisor of a built scenario, ``(SupervisorParams, SupervisorBuffers)``,
    around the controller's start state."""
    return Pair(built.supervisor, supervisor_buffers(built.supervisor, built.controller_state))


def reset_buffers(SB: SupervisorBuffers, S: SupervisorParams, state: ControllerBuffers) -> None:
    """Restart the reading checks of ``SB`` at ``state`` in place; a stop stays latched."""
    SB.y_valid[:] = state.xhat[0]
    SB.encoder[:] = S.encoder_map @ state.xhat[0]
    SB.reference[:] = S.encoder_map @ state.q_d
    for counter in (SB.held, SB.invalid, SB.frozen, SB.saturated, SB.diverging):
        counter[:] = 0
    SB.deviation[:] = 0.0


@linked
def _accept_into(S, SB, y, n):
    """True, and ``y`` copied into ``SB.y_valid``, when every entry of ``y`` is finite and
    within the jump gate of the last valid reading; else False, ``SB.y_valid`` kept. The
    counters of invalid readings advance."""
    valid = True
    samples = SB.invalid[0] + 1  # since the last valid reading
    for i in range(n):
        gate = samples * S.jump_per_sample[i] + S.jump_quantization[i]
        # written so that a NaN reading fails the test
        if not abs(y[i] - SB.y_valid[i]) <= gate:
            valid = False
    if valid:
        for i in range(n):
            SB.y_valid[i] = y[i]
        SB.held[0] = 0
        SB.invalid[0] = 0
        SB.diverging[0] = 0
        SB.deviation[0] = 0.0
    else:
        SB.held[0] = 1
        SB.invalid[0] += 1
        _diverge(S, SB, y, n)
    return valid


@fused
def _diverge(S, SB, y, n):
    """After a held reading: whether it jumped farther from the last valid reading than the
    held reading before it (``SB.diverging`` counts such readings in a row).

    A spike, a noisy or a frozen encoder and a missing reading (NaN) come and go or stand
    still; readings that move farther away sample after sample, beyond the speed the gate
    allows, are a motion: the arm runs away, faster than the controller's model lets it
    (a model mismatch: the plant's rotor inertia missing from the model makes the arm
    several times lighter than the controller believes), and the watchdog reports
    ``SAFE_STOP_RUNAWAY`` instead of a sensor fault."""
    worst = 0.0
    joint = -1
    for i in range(n):
        jump = abs(y[i] - SB.y_valid[i]) / S.jump_per_sample[i]
        if jump > worst:  # False for a NaN: a missing reading is no motion
            worst = jump
            joint = i
    if joint >= 0 and worst > SB.deviation[0] and (SB.diverging[0] == 0
                                                   or joint == SB.jumped[0]):
        SB.diverging[0] += 1
    else:
        SB.diverging[0] = 0
    SB.deviation[0] = worst
    SB.jumped[0] = joint


@fused
def _stuck(S, SB, q_d, valid, approaching, n):
    """Advance the stuck-encoder check by one sample; the stuck encoder's index, else -1 (see
    the module docstring). While the controller approaches the surface a held joint is the
    contact it looks for: the check restarts at every sample."""
    M = S.encoder_map
    stuck = -1
    for j in range(n):
        e = 0.0
        d = 0.0
        for i in range(n):
            e += M[j, i] * SB.y_valid[i]
            d += M[j, i] * q_d[i]
        if valid:  # a held reading is the watchdog's business, not a count that stands
            if abs(e - SB.encoder[j]) < S.stuck_tolerance[j] and not approaching:
                SB.frozen[j] += 1
            else:
                SB.frozen[j] = 0
                SB.encoder[j] = e
                SB.reference[j] = d
        if SB.frozen[j] >= S.stuck_samples and abs(d - SB.reference[j]) > S.stuck_travel[j]:
            stuck = j
    return stuck


@fused
def _violation(S, B, SB, valid, n):
    """The reason of this sample's first violation in the order of precedence, or 0; the
    joint and the value that made it go to ``SB.culprit`` and ``SB.value``. Every counter
    advances first, whichever check holds."""
    sensor = SB.invalid[0] > S.watchdog_samples
    phase = B.phase.phase[0]
    stuck = _stuck(S, SB, B.q_d, valid, phase == phases.APPROACH or phase == phases.REAPPROACH,
                   n)
    not_finite = -1
    at_limit = -1
    fast = -1
    outside = -1
    for i in range(n):
        tau = B.tau[i]
        if not np.isfinite(tau):
            not_finite = i
        elif abs(tau) >= S.torque_limit[i]:
            at_limit = i
        if not abs(B.xhat[1, i]) <= S.velocity_limit[i]:
            fast = i
        if S.joint_limits and not (S.position_low[i] <= SB.y_valid[i] <= S.position_high[i]):
            outside = i
    SB.saturated[0] = SB.saturated[0] + 1 if at_limit >= 0 else 0
    if sensor:
        SB.culprit[0] = SB.jumped[0]
        SB.value[0] = SB.deviation[0]
        # every held reading of the run farther away than the last: a motion, not a fault
        return _RUNAWAY if SB.diverging[0] == SB.invalid[0] else _SENSOR
    if stuck >= 0:
        SB.culprit[0] = stuck
        SB.value[0] = SB.frozen[stuck]
        return _STUCK
    if not_finite >= 0 or SB.saturated[0] > S.saturation_samples:
        joint = not_finite if not_finite >= 0 else at_limit
        SB.culprit[0] = joint
        SB.value[0] = B.tau[joint]
        return _TORQUE
    if fast >= 0:
        SB.culprit[0] = fast
        SB.value[0] = B.xhat[1, fast]
        return _VELOCITY
    if not abs(B.lam_hat[0]) <= S.max_force:
        SB.value[0] = B.lam_hat[0]
        return _FORCE
    if outside >= 0:
        SB.culprit[0] = outside
        SB.value[0] = SB.y_valid[outside]
        return _JOINT_LIMIT
    return _OK


@fused
def _safe_stop_into(S, N, B, SB, valid, u, n):
    """One sample of the latched safe stop (see the module docstring); returns 0 while the
    arm is being slowed down, the reason once the brakes are engaged."""
    if SB.braked[0] == 0:
        slow = True
        for i in range(n):
            if not abs(B.xhat[1, i]) <= S.standstill_speed:
                slow = False
        # no damping without a valid velocity estimate: not after a sensor or a stuck
        # encoder stop, nor on an invalid reading
        reason = SB.reason[0]
        damp = (valid and reason != _SENSOR and reason != _STUCK and reason != _RUNAWAY
                and not slow and SB.stopping[0] < S.stop_samples)
        if damp:
            for i in range(n):
                tau = N[i] - S.stop_damping[i] * B.xhat[1, i]
                if not np.isfinite(tau):
                    damp = False
                u.tau[i] = min(max(tau, -S.torque_limit[i]), S.torque_limit[i])
        if damp:
            SB.stopping[0] += 1
            u.brake[0] = 0
            for i in range(n):
                B.tau[i] = u.tau[i]
            return _OK
        SB.braked[0] = 1
    u.brake[0] = 1
    for i in range(n):
        u.tau[i] = 0.0
        B.tau[i] = 0.0
    return SB.reason[0]


def kernels(S, SB, B, N, y, u) -> list[tuple]:
    """The supervisor's compiled kernels, each with arguments of the types the closed loop
    passes it (``N`` the controller's bias torques ``W.N``), for compiling them ahead of
    the loop (:mod:`palpate._compile_split`)."""
    n = y.shape[0]
    return [(_accept_into, (S, SB, y, n)), (_command_into, (S, SB, B, N, True, u, n))]


@linked
def _command_into(S, SB, B, N, valid, u, n):
    """After the controller's step: the checks, then the command into ``u`` (the
    controller's, or the safe stop's from ``N``, the model's bias torques at the reading)."""
    if SB.reason[0] == _OK:
        SB.reason[0] = _violation(S, B, SB, valid, n)
    if SB.reason[0] == _OK:
        for i in range(n):
            u.tau[i] = B.tau[i]
        u.brake[0] = 0
        return _OK
    return _safe_stop_into(S, N, B, SB, valid, u, n)


@fused
def supervised_step_into(P, W, B, S, SB, t, y, u, r):
    """One supervised control sample at time ``t`` from the reading ``y`` (NaN entries for a
    missing reading), in place: the controller's step on the accepted reading (and, for a
    baseline, the extra sensors' readings ``r``), the checks, and the command into
    ``u.tau`` and ``u.brake`` (see the module docstring).

    Returns 0 (``Status.OK``), or the ``SAFE_STOP_*`` code once the brakes are engaged.

    Fused into its two callers (the closed loop and the real-time handle's kernel,
    :func:`palpate.control.realtime._supervised_step`): called, it passes
    the controller's parameters, workspace and buffers (some 70 arrays) through one more
    call level, and a sample took 2.2 µs instead of 1.2 µs (a compiled loop over
    paper-simulation's readings). Its two halves are called kernels without reference
    counting: fused into a kernel that counts references, they took 0.7 µs more per
    ``Controller.step`` (and that kernel no longer counts them either).
    """
    n = len(registry.core(P).robot.joint_ids)
    start_into(S.start, P, W, B, S, SB, y, n)
    valid = _accept_into(S, SB, y, n)
    registry.step_into(P, W, B, t, SB.y_valid, r)
    return _command_into(S, SB, B, registry.core(W).N, valid, u, n)


@fused
def start_into(St, P, W, B, S, SB, y, n):
    """Before the first valid reading's step with ``controller.start_from = "reading"``:
    the controller's state re-based on it (:func:`palpate.control.start.rebase_into`) and
    the reading checks restarted there; nothing with a start from the plan."""
    if St.kind == FROM_READING and SB.started[0] == 0:
        _started_into(P, W, B, S, SB, y, n)


@linked
def _started_into(P, W, B, S, SB, y, n):
    """:func:`start_into`'s re-base, on the first reading whose entries are all finite (a
    missing one waits for the next)."""
    for i in range(n):
        if not np.isfinite(y[i]):
            return
    rebase_into(P, W, B, y, n)
    M = S.encoder_map
    for j in range(n):
        SB.y_valid[j] = y[j]
        e = 0.0
        for i in range(n):
            e += M[j, i] * y[i]
        SB.encoder[j] = e
        SB.reference[j] = e  # q_d = y
        SB.frozen[j] = 0
    for counter in (SB.held, SB.invalid, SB.saturated, SB.diverging):
        counter[0] = 0
    SB.deviation[0] = 0.0
    SB.started[0] = 1


@fused
def stop_status(SB, status):
    """The status a run ends with: the safe stop's reason once the supervisor began one
    (what happens during the stop, such as the tool lifting off once the push is withdrawn,
    follows from it), else ``status``."""
    if SB.reason[0] != _OK:
        return SB.reason[0]
    return status
