"""The controller in a user's own servo loop: ``tau = Controller(...).step(t, q_measured)``.

The same kernel as the closed loop, the supervised step
(:func:`palpate.control.supervisor.supervised_step_into`, which runs
:func:`palpate.control.controller.controller_step_into`), with parameters, workspace and
buffers held in one numba StructRef: numba unboxes every array argument of a call from
Python separately (about 0.1 µs each, some 60 arrays here), a StructRef once. (Views rebuilt
from flat buffers inside the compiled call were measured at about 1 µs more per call,
mostly ``reshape``.)
"""

from __future__ import annotations

import numpy as np
from numba import typeof, types
from numba.core.extending import overload
from numba.experimental import structref

from palpate._jit import OVERLOAD_OPTIONS, allocating, linked
from palpate.control import phases, registry
from palpate.control.controller import (
    ControllerBuffers,
    ControllerParams,
    Estimates,
    controller_buffers,
    copy_state_into,
    estimates_of,
)
from palpate.control.registry import reads_sensors, work_for
from palpate.control.start import FROM_READING
from palpate.control.supervisor import (
    SupervisorBuffers,
    SupervisorParams,
    reset_buffers,
    supervised_step_into,
    supervisor_buffers,
)
from palpate.errors import InputError
from palpate.robots.chain import gravity_into
from palpate.scenarios import Scenario, load_scenario
from palpate.scenarios.build import build
from palpate.sim.drive import DirectDrive, DriveParams, drive_work
from palpate.sim.ftsensor import Readings, allocate_readings
from palpate.sim.inputs import PlantInput, allocate_input
from palpate.small import copy_vector
from palpate.status import Status

IK_FAIL_RESIDUAL = 1e-6
"""The reference's inverse kinematics residual [m] from which a step is ``IK_FAILED`` (the
closed loop's limit, :data:`palpate.loop.IK_FAIL_RESIDUAL`)."""

_OK = int(Status.OK)
_IK_FAILED = int(Status.IK_FAILED)
_LOST_CONTACT = int(Status.LOST_CONTACT)
_STATUSES = tuple(Status(code) for code in range(max(Status) + 1))
_contiguous, _FLOAT64 = np.ascontiguousarray, np.float64  # step's per-call lookups, bound once
_PHASE_SHIFT = 32  # the step's code: status + _PHASE_SHIFT x phase (max(Status) < 32)


@structref.register
class _HandleType(types.StructRef):
    """numba type of :class:`_Handle`."""


class _Handle(structref.StructRefProxy):
    """Parameters, workspace and buffers of one :class:`Controller`, held by numba.

    A call from Python then passes one object: numba unboxes every array argument of a
    call separately (about 0.1 µs each, some 60 arrays here), a StructRef once. The
    arrays are shared with the Python side (no copies).
    """


_FIELDS = ["params", "work", "buffers", "supervisor", "sup_buffers", "input", "readings",
           "drive", "drive_work", "force"]
structref.define_proxy(_Handle, _HandleType, _FIELDS)


@allocating
def _new_handle(params, work, buffers, supervisor, sup_buffers, plant_input, readings, drive,
                drive_work, force):
    return _Handle(params, work, buffers, supervisor, sup_buffers, plant_input, readings,
                   drive, drive_work, force)


@allocating
def _handle_step(handle, t, y, tau_out):
    """:func:`_supervised_step` on the fields of a :class:`_Handle` (the call path of
    :meth:`Controller.step`); returns the step's status code (:func:`_step_status`)."""
    return _supervised_step(handle.params, handle.work, handle.buffers, handle.supervisor,
                            handle.sup_buffers, handle.input, handle.readings, handle.drive,
                            handle.drive_work, handle.force, t, y, tau_out)


@linked
def _supervised_step(P, W, B, S, SB, u, r, D, DW, force, t, y, tau_out):
    """:func:`supervised_step_into`, the command copied to ``tau_out`` in the robot's torque
    interface ``D`` (:func:`_to_interface`) and the force vector ``λ̂ Ĵ_φx`` to ``force``;
    returns the step's status code (:func:`_step_status`).

    A kernel without reference counting, inlined by LLVM into :func:`_handle_step`: fused
    there instead, inside a function that counts references, the step counted every array
    it read in and out, and ``Controller.step`` took 4.1 µs against 3.1 µs (median, the
    readings of paper-simulation; perf showed a third of the time in ``NRT_incref`` and
    ``NRT_decref``).
    """
    supervised_step_into(P, W, B, S, SB, t, y, u, r)
    n = len(registry.core(P).robot.joint_ids)
    copy_vector(u.tau, tau_out, n)
    _to_interface(D, DW, SB.y_valid, u, tau_out, n)
    lam = B.lam_hat[0]
    for i in range(force.shape[0]):
        force[i] = lam * B.J_hat[i]
    return _step_status(B, SB)


@linked
def _step_status(B, SB):
    """How the step ended, and the contact phase: ``status + PHASE_SHIFT x phase``.

    The status is the safe stop's reason from its first sample on, else ``IK_FAILED`` when
    the reference's inverse kinematics did not converge, else ``LOST_CONTACT`` while the
    contact phases seek the surface again after an unplanned lift-off (``REAPPROACH``),
    else ``OK``. One integer for both: the Python side compares it with the last one and
    updates :class:`Readout` only when it changed."""
    phase = B.phase.phase[0]
    code = _OK
    if SB.reason[0] != _OK:
        code = SB.reason[0]
    elif not B.ik_residual[0] < IK_FAIL_RESIDUAL:
        code = _IK_FAILED
    elif phase == phases.REAPPROACH:
        code = _LOST_CONTACT
    return code + _PHASE_SHIFT * phase


def _to_interface(D, DW, y, u, tau_out, n):
    """The command ``tau_out`` in the robot's torque interface, in place: as it is for a
    direct drive; ``τ − ĝ(y)`` for Franka's (the controller's model ``D.driver`` at the
    reading ``y`` it used: the robot adds its own gravity), nothing while braked (zero).
    In compiled code the overload below picks by the drive's type: a direct drive compiles
    to nothing."""


@overload(_to_interface, inline="always", jit_options=OVERLOAD_OPTIONS)
def _to_interface_compiled(D, DW, y, u, tau_out, n):
    if getattr(D, "instance_class", None) is DirectDrive:
        return lambda D, DW, y, u, tau_out, n: None

    def franka(D, DW, y, u, tau_out, n):
        if u.brake[0] == 1:
            return
        gravity_into(D.driver, y, DW.chain, DW.gravity)
        for i in range(n):
            tau_out[i] -= DW.gravity[i]

    return franka


class Readout:
    """What a servo loop reads after a step, as views on the controller's buffers: reading
    it copies nothing and calls no compiled code (plain attributes, tens of ns each).

    The arrays are the buffers themselves (read-only views), updated in place by every
    :meth:`Controller.step`: copy one to keep it. ``phase`` and ``status`` are set by the
    step when they change (the compiled step returns both in its status code).

    Attributes
    ----------
    force : ndarray (m,)
        The estimated contact force on the tool, ``λ̂ Ĵ_φx`` in task coordinates (the
        surface pushes along its outward normal; on a spatial arm the world frame) [N].
    lam_hat : ndarray ()
        The force estimate ``λ̂`` [N] as a 0-d view (``float(readout.lam_hat)``): the
        signed ``Ĵ_φx f̂`` with the robust start-up, (23) with the paper's.
    normal : ndarray (m,)
        The unit normal estimate ``Ĵ_φx`` (24)-(26).
    velocity : ndarray (n,)
        The observer's joint velocity estimate ``q̂2`` [rad/s].
    phase : str
        The contact phase's name (``"warmup"``, ``"approach"``, ``"contact"``, ...;
        :data:`palpate.control.phases.PHASE_NAMES`).
    status : Status
        The last step's :attr:`Controller.status`.
    """

    __slots__ = ("force", "lam_hat", "normal", "phase", "status", "velocity")

    def __init__(self, B: ControllerBuffers, force: np.ndarray) -> None:
        self.force = _read_only(force)
        self.lam_hat = _read_only(B.lam_hat.reshape(()))
        self.normal = _read_only(B.J_hat)
        self.velocity = _read_only(B.xhat[1])
        self.phase = phases.PHASE_NAMES[int(B.phase.phase[0])]
        self.status = Status.OK


def _read_only(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


class Controller:
    """Real-time API for a user's own servo loop: ``tau = controller.step(t, q_measured)``.

    The same kernel as the closed loop, the safety supervisor's step
    (:func:`supervised_step_into`, which runs
    :func:`~palpate.control.controller.controller_step_into`), with the state
    kept between calls in preallocated :class:`ControllerBuffers` and
    :class:`~palpate.control.supervisor.SupervisorBuffers` updated in place (through a
    numba-held handle, see :class:`_Handle`) and the torque written into a preallocated
    buffer (the returned array is that buffer). ``state`` and ``estimates`` return copies,
    :attr:`readout` views; the parameters are used as given at construction.

    **Start.** The controller plans from :attr:`start_pose`. With
    ``controller.start_from = "reading"`` (:attr:`start_from`, the robust start-up's
    default) the first valid reading re-bases its state, so the arm may start anywhere
    near it (:mod:`palpate.control.start`); with ``"plan"`` (the paper's start-up) the arm
    must start at :attr:`start_pose`.

    **Compiled before the loop.** The step is compiled (or loaded from palpate's cache)
    at construction, and one step is run on copies of the buffers (:meth:`warmup`), so
    the first :meth:`step` of the loop runs at its usual speed.

    **Torque interface.** :meth:`step` returns what the robot's torque interface takes
    (:attr:`drive`, the scenario's ``plant.drive``): the joint torque ``τ`` for
    ``"direct"``; ``τ − ĝ(q)`` for ``"franka"`` (Franka's FCI adds gravity itself), ``ĝ``
    of the controller's model at the reading it used. :attr:`plant_input` holds ``τ``.

    How a servo loop must react, every sample: send ``tau`` to the drives, and when
    :attr:`brake` is True engage the robot's brakes (and cut the drives' power, as the
    robot's stop procedure says). :attr:`brake` turns True once the supervisor's safe stop
    has slowed the arm down (:attr:`stop_reason` tells why, from the first violation on);
    from then on ``step`` returns zero torque and :attr:`brake` stays True: a stop is
    latched, and a new ``Controller`` is the restart, after someone found the cause. A
    reading that did not arrive is passed as ``None`` (or with NaN entries): a single one is
    bridged with the last valid reading, a run of them longer than
    ``supervisor.watchdog_s`` stops. :attr:`status` says how each step ended (a safe stop,
    an inverse kinematics failure, a lost contact) and :attr:`message` why, with the
    joint and the value.

    A baseline that reads extra sensors (``controller.kind`` ``"oracle"`` or
    ``"admittance"``, :mod:`palpate.control.baselines`) needs their
    :class:`~palpate.sim.ftsensor.Readings` at every step (``readings=``: the F/T force in
    task coordinates, the measured joint velocity, and the known normal for the oracle);
    every other controller ignores them.

    Parameters
    ----------
    config : Scenario or str
        A scenario (or a built-in name / TOML path) whose controller, supervisor, robot
        model, task, initial normal guess and torque interface (``plant.drive``) are used;
        the state starts at the scenario's start pose.
    warmup : bool
        Compile and run one step on copies at construction (:meth:`warmup`).
    """

    def __init__(self, config, warmup: bool = True):
        scenario = config if isinstance(config, Scenario) else load_scenario(str(config))
        built = build(scenario)
        self._init(built.controller, built.controller_state, built.supervisor, built.drive,
                   built.q0, built.robot.joint_names, scenario.plant.drive, warmup)

    @classmethod
    def from_params(cls, params: ControllerParams, state: ControllerBuffers,
                    supervisor: SupervisorParams, drive: DriveParams | None = None,
                    warmup: bool = True) -> Controller:
        """A controller from already-built parameters, state, supervisor parameters and
        torque interface (:mod:`palpate.sim.drive`; None: direct)."""
        self = cls.__new__(cls)
        n = state.tau.shape[0]
        name = "direct" if drive is None or isinstance(drive, DirectDrive) else "franka"
        self._init(params, state, supervisor, DirectDrive(0) if drive is None else drive,
                   state.xhat[0], tuple(f"{i}" for i in range(n)), name, warmup)
        return self

    def _init(self, params: ControllerParams, state: ControllerBuffers,
              supervisor: SupervisorParams, drive: DriveParams, start_pose: np.ndarray,
              joint_names: tuple[str, ...], drive_name: str, warmup: bool) -> None:
        self.params = params
        self.supervisor = supervisor
        n = state.tau.shape[0]
        m = state.J_hat.shape[0]
        self._T = float(registry.core(params).T)
        self._start_pose = np.array(start_pose, dtype=float)
        self.joint_names = tuple(joint_names)
        self.drive = drive_name
        self._drive = drive
        self._state0 = state
        self._buffers: ControllerBuffers = controller_buffers(state)
        self._sup_buffers: SupervisorBuffers = supervisor_buffers(supervisor, state)
        self._input: PlantInput = allocate_input(n)
        self._readings: Readings = allocate_readings(n, m)
        self._needs_readings = reads_sensors(params)
        self._force = np.zeros(m)
        self._handle = self._new_handle(self._buffers, self._sup_buffers, self._input,
                                        self._readings, self._force)
        self._stepped = False
        self._missing = np.full(n, np.nan)
        self.tau = np.zeros(n)
        self._shape = self.tau.shape
        self.readout = Readout(self._buffers, self._force)
        self._call = _handle_step
        self._code = _PHASE_SHIFT * int(self._buffers.phase.phase[0])
        self._message = Status.OK.message
        if warmup:
            self.warmup()

    def _new_handle(self, buffers, sup_buffers, plant_input, readings, force) -> _Handle:
        n = plant_input.tau.shape[0]
        work = work_for(self.params, n, buffers.xhat.shape[0] - 2)
        return _new_handle(self.params, work, buffers, self.supervisor, sup_buffers,
                           plant_input, readings, self._drive, drive_work(n), force)

    def warmup(self) -> float:
        """Compile the step (or load it from palpate's cache) and run it once on copies of
        the buffers: the controller's own state is untouched, and the loop's first
        :meth:`step` runs at its usual speed.

        Returns
        -------
        float
            The seconds it took (the compilation's, on a cold cache).
        """
        import time

        start = time.perf_counter()
        B = controller_buffers(self._buffers)
        SB = SupervisorBuffers(*(a.copy() for a in self._sup_buffers))
        u = PlantInput(*(a.copy() for a in self._input))
        r = Readings(*(a.copy() for a in self._readings))
        handle = self._new_handle(B, SB, u, r, self._force.copy())
        tau = np.zeros_like(self.tau)
        y = np.ascontiguousarray(self._buffers.xhat[0], dtype=np.float64).copy()
        for k in range(2):
            _handle_step(handle, k * self._T, y, tau)
        _handle_step(handle, 2 * self._T, self._missing, tau)
        self._call = _entry_point(_handle_step, self._handle, 0.0, y, self.tau)
        return time.perf_counter() - start

    @property
    def start_pose(self) -> np.ndarray:
        """The joint positions the controller plans from (``q0`` of the scenario; a copy).
        With :attr:`start_from` ``"plan"`` the arm must start there."""
        return self._start_pose.copy()

    @property
    def start_from(self) -> str:
        """``"reading"``: the first valid reading re-bases the plan and the warm-up
        (``controller.start_from``, :mod:`palpate.control.start`); ``"plan"``: the state
        is the one built at :attr:`start_pose`."""
        return "reading" if self.supervisor.start.kind == FROM_READING else "plan"

    @property
    def state(self) -> ControllerBuffers:
        """A copy of the current state (:class:`ControllerBuffers`)."""
        return controller_buffers(self._buffers)

    @state.setter
    def state(self, state: ControllerBuffers) -> None:
        copy_state_into(self._buffers, state)
        # the reading checks restart at the new state, which is not re-based on the next
        # reading; a safe stop stays latched
        reset_buffers(self._sup_buffers, self.supervisor, state)
        self._sup_buffers.started[0] = 1

    @property
    def plant_input(self) -> PlantInput:
        """The last step's :class:`~palpate.sim.inputs.PlantInput` (``tau``, the joint
        torque whatever :attr:`drive`, and ``brake``; the buffers themselves), the form a
        palpate plant's ``advance`` takes."""
        return self._input

    @property
    def brake(self) -> bool:
        """True once the safe stop engaged the brakes (latched; see the class docstring)."""
        return bool(self._input.brake[0])

    @property
    def stop_reason(self) -> Status | None:
        """The safe stop's ``Status.SAFE_STOP_*`` from its first sample on, None without one
        (the arm may still be slowing down: :attr:`brake` says when it is held)."""
        code = int(self._sup_buffers.reason[0])
        return Status(code) if code else None

    @property
    def status(self) -> Status:
        """How the last step ended: the safe stop's ``SAFE_STOP_*`` from its first sample
        on (latched), else ``IK_FAILED`` (the reference's inverse kinematics did not
        converge: the target is out of reach or singular), else ``LOST_CONTACT`` (the
        contact phases lost the surface and seek it again; not detected with the paper's
        start-up, which has no phases), else ``OK``. :attr:`message` says why."""
        return self.readout.status

    @property
    def message(self) -> str:
        """What made the last change of :attr:`status`, with the time, the joint and the
        value (``"ok"`` while it has been OK throughout)."""
        return self._message

    @property
    def estimates(self) -> Estimates | None:
        """A copy of the :class:`Estimates` of the last step (None before the first)."""
        if not self._stepped:
            return None
        return estimates_of(self._buffers)

    def step(self, t: float, q_measured: np.ndarray | None,
             readings: Readings | None = None) -> np.ndarray:
        """Advance one sample with the joint positions read at ``t`` (None: no reading
        arrived) and, for a baseline that reads them, the extra sensors' ``readings``;
        returns the command in the robot's torque interface (:attr:`drive`; see the class
        docstring for :attr:`brake`)."""
        if readings is not None:
            self._set_readings(readings)
        elif self._needs_readings:
            raise InputError("readings: this controller (a baseline with extra sensors) "
                             "needs the F/T force, the measured velocity and the normal at "
                             "every step; allowed: a palpate.sim.ftsensor.Readings")
        if q_measured is None:
            q = self._missing
        else:
            q = _contiguous(q_measured, dtype=_FLOAT64)
            if q.shape != self._shape:
                # the compiled step does not check bounds
                raise InputError(f"q_measured must have shape {self.tau.shape}, got {q.shape}")
        code = self._call(self._handle, float(t), q, self.tau)
        self._stepped = True
        if code != self._code:
            self._changed(code, t, q)
        return self.tau

    def _changed(self, code: int, t: float, q: np.ndarray) -> None:
        """Record a change of :attr:`status` or of the phase, and the status's message (off
        the common path)."""
        self._code = code
        phase, status = divmod(code, _PHASE_SHIFT)
        self.readout.phase = phases.PHASE_NAMES[phase]
        if _STATUSES[status] != self.readout.status:
            self.readout.status = _STATUSES[status]
            self._message = _describe(self, _STATUSES[status], float(t), q)

    def _set_readings(self, readings: Readings) -> None:
        """Copy ``readings`` into the handle's buffers, checking their shapes."""
        for name, target in zip(Readings._fields, self._readings, strict=True):
            value = np.asarray(getattr(readings, name), dtype=np.float64)
            if value.shape != target.shape:
                raise InputError(f"readings.{name} must have shape {target.shape}, got "
                                 f"{value.shape}")
            target[...] = value


def _entry_point(dispatcher, *args):
    """The compiled ``dispatcher`` for the types of ``args``, called without numba's
    dispatch: :meth:`Controller.step` always passes the same types (the handle, a float and
    two contiguous float64 vectors of the arm's size, which it checks), and resolving them at
    every call cost 1.1 of the step's 5.2 µs (``dispatcher(...)`` against the entry point,
    paper-simulation's readings, medians of 4000 calls). The dispatcher itself when that
    signature was not compiled."""
    key = tuple(typeof(a) for a in args)
    result = dispatcher.overloads.get(key)
    return dispatcher if result is None else result.entry_point


def _describe(ctrl: Controller, status: Status, t: float, q: np.ndarray) -> str:
    """:attr:`Controller.message` for ``status`` reached at ``t`` with the reading ``q``:
    the status's message, and the joint and the value that made it."""
    if status == Status.OK:
        return f"t = {t:.4f} s: ok again"
    S, SB, B = ctrl.supervisor, ctrl._sup_buffers, ctrl._buffers
    j = int(SB.culprit[0])
    joint = f"joint {ctrl.joint_names[j]}" if 0 <= j < len(ctrl.joint_names) else "a joint"
    v = float(SB.value[0])
    detail = {
        Status.SAFE_STOP_VELOCITY: lambda: (
            f"{joint}: estimated velocity {v:.4g} rad/s, limit "
            f"{S.velocity_limit[j]:.4g} rad/s"),
        Status.SAFE_STOP_TORQUE: lambda: (
            f"{joint}: command {v:.4g} N m, limit {S.torque_limit[j]:.4g} N m"),
        Status.SAFE_STOP_FORCE: lambda: f"λ̂ = {v:.4g} N, limit {S.max_force:.4g} N",
        Status.SAFE_STOP_JOINT_LIMIT: lambda: (
            f"{joint}: reading {v:.4f} rad, supervised limits "
            f"[{S.position_low[j]:.4f}, {S.position_high[j]:.4f}] rad"),
        Status.SAFE_STOP_SENSOR: lambda: (
            f"{int(SB.invalid[0])} invalid readings in a row (last: {_reading(q)}); the "
            f"largest jump, {joint}, {v:.3g} x the gate's per-sample motion"),
        Status.SAFE_STOP_RUNAWAY: lambda: (
            f"{joint} read {v:.3g} x the gate's per-sample motion (supervisor "
            f"jump_speed_factor x velocity limit x T) away from its last valid reading, "
            f"farther at each of the last {int(SB.diverging[0])} samples"),
        Status.SAFE_STOP_STUCK_ENCODER: lambda: (
            f"{joint}: encoder count unchanged for {int(v)} samples"),
        Status.IK_FAILED: lambda: (
            f"residual {float(B.ik_residual[0]):.3g} m (limit {IK_FAIL_RESIDUAL:g} m) for "
            f"the task reference x_d = {np.round(B.x_d, 5).tolist()}"),
        Status.LOST_CONTACT: lambda: (
            f"λ̂ = {float(B.lam_hat[0]):.3g} N; re-approaching along "
            f"{np.round(B.phase.line_dir, 4).tolist()}"),
    }.get(status)
    text = f"t = {t:.4f} s: {status.message}"
    return f"{text} ({detail()})" if detail is not None else text


def _reading(q: np.ndarray) -> str:
    return "missing" if not np.all(np.isfinite(q)) else str(np.round(q, 5).tolist())
