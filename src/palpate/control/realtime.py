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
from numba import types
from numba.experimental import structref

from palpate._jit import allocating, linked
from palpate.control import registry
from palpate.control.controller import (
    ControllerBuffers,
    ControllerParams,
    Estimates,
    controller_buffers,
    copy_state_into,
    estimates_of,
)
from palpate.control.registry import reads_sensors, work_for
from palpate.control.supervisor import (
    SupervisorBuffers,
    SupervisorParams,
    reset_buffers,
    supervised_step_into,
    supervisor_buffers,
)
from palpate.errors import InputError
from palpate.scenarios import Scenario, load_scenario
from palpate.scenarios.build import build
from palpate.sim.ftsensor import Readings, allocate_readings
from palpate.sim.inputs import PlantInput, allocate_input
from palpate.small import copy_vector
from palpate.status import Status


@structref.register
class _HandleType(types.StructRef):
    """numba type of :class:`_Handle`."""


class _Handle(structref.StructRefProxy):
    """Parameters, workspace and buffers of one :class:`Controller`, held by numba.

    A call from Python then passes one object: numba unboxes every array argument of a
    call separately (about 0.1 µs each, some 60 arrays here), a StructRef once. The
    arrays are shared with the Python side (no copies).
    """


structref.define_proxy(_Handle, _HandleType,
                       ["params", "work", "buffers", "supervisor", "sup_buffers", "input",
                        "readings"])


@allocating
def _new_handle(params, work, buffers, supervisor, sup_buffers, plant_input, readings):
    return _Handle(params, work, buffers, supervisor, sup_buffers, plant_input, readings)


@allocating
def _handle_step(handle, t, y, tau_out):
    """:func:`_supervised_step` on the fields of a :class:`_Handle` (the call path of
    :meth:`Controller.step`); returns the supervised step's status code."""
    return _supervised_step(handle.params, handle.work, handle.buffers, handle.supervisor,
                            handle.sup_buffers, handle.input, handle.readings, t, y, tau_out)


@linked
def _supervised_step(P, W, B, S, SB, u, r, t, y, tau_out):
    """:func:`supervised_step_into`, the command copied to ``tau_out``; returns the
    supervised step's status code.

    A kernel without reference counting, inlined by LLVM into :func:`_handle_step`: fused
    there instead, inside a function that counts references, the step counted every array
    it read in and out, and ``Controller.step`` took 4.1 µs against 3.1 µs (median, the
    readings of paper-simulation; perf showed a third of the time in ``NRT_incref`` and
    ``NRT_decref``).
    """
    code = supervised_step_into(P, W, B, S, SB, t, y, u, r)
    copy_vector(u.tau, tau_out, len(registry.core(P).robot.joint_ids))
    return code


class Controller:
    """Real-time API for a user's own servo loop: ``tau = controller.step(t, q_measured)``.

    The same kernel as the closed loop, the safety supervisor's step
    (:func:`supervised_step_into`, which runs
    :func:`~palpate.control.controller.controller_step_into`), with the state
    kept between calls in preallocated :class:`ControllerBuffers` and
    :class:`~palpate.control.supervisor.SupervisorBuffers` updated in place (through a
    numba-held handle, see :class:`_Handle`) and the torque written into a preallocated
    buffer (the returned array is that buffer). ``state`` and ``estimates`` return copies; the
    parameters are used as given at construction.

    How a servo loop must react, every sample: send ``tau`` to the drives, and when
    :attr:`brake` is True engage the robot's brakes (and cut the drives' power, as the
    robot's stop procedure says). :attr:`brake` turns True once the supervisor's safe stop
    has slowed the arm down (:attr:`stop_reason` tells why, from the first violation on);
    from then on ``step`` returns zero torque and :attr:`brake` stays True: a stop is
    latched, and a new ``Controller`` is the restart, after someone found the cause. A
    reading that did not arrive is passed as ``None`` (or with NaN entries): a single one is
    bridged with the last valid reading, a run of them longer than
    ``supervisor.watchdog_s`` stops.

    A baseline that reads extra sensors (``controller.kind`` ``"oracle"`` or
    ``"admittance"``, :mod:`palpate.control.baselines`) needs their
    :class:`~palpate.sim.ftsensor.Readings` at every step (``readings=``: the F/T force in
    task coordinates, the measured joint velocity, and the known normal for the oracle);
    every other controller ignores them.

    Parameters
    ----------
    config : Scenario or str
        A scenario (or a built-in name / TOML path) whose controller, supervisor, robot
        model, task and initial normal guess are used; the state starts at the scenario's
        start pose.
    """

    def __init__(self, config):
        scenario = config if isinstance(config, Scenario) else load_scenario(str(config))
        built = build(scenario)
        self._init(built.controller, built.controller_state, built.supervisor)

    @classmethod
    def from_params(cls, params: ControllerParams, state: ControllerBuffers,
                    supervisor: SupervisorParams) -> Controller:
        """A controller from already-built parameters, state and supervisor parameters."""
        self = cls.__new__(cls)
        self._init(params, state, supervisor)
        return self

    def _init(self, params: ControllerParams, state: ControllerBuffers,
              supervisor: SupervisorParams) -> None:
        self.params = params
        self.supervisor = supervisor
        n = state.tau.shape[0]
        self._buffers: ControllerBuffers = controller_buffers(state)
        self._sup_buffers: SupervisorBuffers = supervisor_buffers(supervisor, state)
        self._input: PlantInput = allocate_input(n)
        self._readings: Readings = allocate_readings(n, state.J_hat.shape[0])
        self._needs_readings = reads_sensors(params)
        work = work_for(params, n, state.xhat.shape[0] - 2)
        self._handle = _new_handle(params, work, self._buffers, supervisor, self._sup_buffers,
                                   self._input, self._readings)
        self._stepped = False
        self._missing = np.full(n, np.nan)
        self.tau = np.zeros(n)

    @property
    def state(self) -> ControllerBuffers:
        """A copy of the current state (:class:`ControllerBuffers`)."""
        return controller_buffers(self._buffers)

    @state.setter
    def state(self, state: ControllerBuffers) -> None:
        copy_state_into(self._buffers, state)
        # the reading checks restart at the new state; a safe stop stays latched
        reset_buffers(self._sup_buffers, self.supervisor, state)

    @property
    def plant_input(self) -> PlantInput:
        """The last step's :class:`~palpate.sim.inputs.PlantInput` (``tau`` and ``brake``;
        the buffers themselves), the form a palpate plant's ``advance`` takes."""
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
    def estimates(self) -> Estimates | None:
        """A copy of the :class:`Estimates` of the last step (None before the first)."""
        if not self._stepped:
            return None
        return estimates_of(self._buffers)

    def step(self, t: float, q_measured: np.ndarray | None,
             readings: Readings | None = None) -> np.ndarray:
        """Advance one sample with the joint positions read at ``t`` (None: no reading
        arrived) and, for a baseline that reads them, the extra sensors' ``readings``;
        returns ``τ`` (see the class docstring for :attr:`brake`)."""
        if readings is not None:
            self._set_readings(readings)
        elif self._needs_readings:
            raise InputError("readings: this controller (a baseline with extra sensors) "
                             "needs the F/T force, the measured velocity and the normal at "
                             "every step; allowed: a palpate.sim.ftsensor.Readings")
        if q_measured is None:
            q = self._missing
        else:
            q = np.ascontiguousarray(q_measured, dtype=np.float64)
            if q.shape != self.tau.shape:
                # the compiled step does not check bounds
                raise InputError(f"q_measured must have shape {self.tau.shape}, got {q.shape}")
        _handle_step(self._handle, float(t), q, self.tau)
        self._stepped = True
        return self.tau

    def _set_readings(self, readings: Readings) -> None:
        """Copy ``readings`` into the handle's buffers, checking their shapes."""
        for name, target in zip(Readings._fields, self._readings, strict=True):
            value = np.asarray(getattr(readings, name), dtype=np.float64)
            if value.shape != target.shape:
                raise InputError(f"readings.{name} must have shape {target.shape}, got "
                                 f"{value.shape}")
            target[...] = value
