"""The controller in a user's own servo loop: ``tau = Controller(...).step(t, q_measured)``.

The same kernel as the closed loop (:func:`palpate.control.controller.controller_step_into`),
with parameters, workspace and buffers held in one numba StructRef: numba unboxes every
array argument of a call from Python separately (about 0.1 µs each, some 60 arrays here), a
StructRef once. (Views rebuilt from flat buffers inside the compiled call were measured at
about 1 µs more per call, mostly ``reshape``.)
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.experimental import structref

from palpate._jit import allocating
from palpate.control.controller import (
    ControllerBuffers,
    ControllerParams,
    ControllerState,
    Estimates,
    controller_buffers,
    controller_step_into,
    controller_work,
    estimates_of,
    state_of,
)
from palpate.errors import InputError
from palpate.scenarios import Scenario, load_scenario
from palpate.scenarios.build import build
from palpate.small import copy_vector


@structref.register
class _HandleType(types.StructRef):
    """numba type of :class:`_Handle`."""


class _Handle(structref.StructRefProxy):
    """Parameters, workspace and buffers of one :class:`Controller`, held by numba.

    A call from Python then passes one object: numba unboxes every array argument of a
    call separately (about 0.1 µs each, some 60 arrays here), a StructRef once. The
    arrays are shared with the Python side (no copies).
    """


structref.define_proxy(_Handle, _HandleType, ["params", "work", "buffers"])


@allocating
def _new_handle(params, work, buffers):
    return _Handle(params, work, buffers)


@allocating
def _handle_step(handle, t, y, tau_out):
    """:func:`controller_step_into` on a :class:`_Handle`, the command copied to ``tau_out``
    (the call path of :meth:`Controller.step`)."""
    P, W, B = handle.params, handle.work, handle.buffers
    controller_step_into(P, W, B, t, y)
    copy_vector(B.tau, tau_out, len(P.robot.joint_ids))



class Controller:
    """Real-time API for a user's own servo loop: ``tau = controller.step(t, q_measured)``.

    The same kernel as the closed loop (:func:`controller_step_into`), with the state kept
    between calls in preallocated :class:`ControllerBuffers` updated in place (through a
    numba-held handle, see :class:`_Handle`) and the torque written into a preallocated
    buffer (the returned array is that buffer). ``state`` and ``estimates`` return copies; the
    parameters are used as given at construction.

    Parameters
    ----------
    config : Scenario or str
        A scenario (or a built-in name / TOML path) whose controller, robot model, task and
        initial normal guess are used; the state starts at the scenario's start pose.
    """

    def __init__(self, config):
        scenario = config if isinstance(config, Scenario) else load_scenario(str(config))
        built = build(scenario)
        self._init(built.controller, built.controller_state)

    @classmethod
    def from_params(cls, params: ControllerParams, state: ControllerState) -> Controller:
        """A controller from already-built parameters and state."""
        self = cls.__new__(cls)
        self._init(params, state)
        return self

    def _init(self, params: ControllerParams, state: ControllerState) -> None:
        self.params = params
        n = state.tau.shape[0]
        self._buffers: ControllerBuffers = controller_buffers(state)
        work = controller_work(n, state.xhat.shape[0] - 2)
        self._handle = _new_handle(params, work, self._buffers)
        self._stepped = False
        self.tau = np.zeros(n)

    @property
    def state(self) -> ControllerState:
        """A copy of the current :class:`ControllerState`."""
        return state_of(self._buffers)

    @state.setter
    def state(self, state: ControllerState) -> None:
        B = self._buffers
        for name in ("xhat", "J_hat", "x_a", "int_e1", "tau", "q_d", "qd_d"):
            getattr(B, name)[...] = getattr(state, name)
        B.dF[0] = state.dF
        for target, source in zip(B.phase, state.phase, strict=True):
            target[...] = source

    @property
    def estimates(self) -> Estimates | None:
        """A copy of the :class:`Estimates` of the last step (None before the first)."""
        if not self._stepped:
            return None
        return estimates_of(self._buffers)

    def step(self, t: float, q_measured: np.ndarray) -> np.ndarray:
        """Advance one sample with the joint positions read at ``t``; returns ``τ``."""
        q = np.ascontiguousarray(q_measured, dtype=np.float64)
        if q.shape != self.tau.shape:
            # the compiled step does not check bounds
            raise InputError(f"q_measured must have shape {self.tau.shape}, got {q.shape}")
        _handle_step(self._handle, float(t), q, self.tau)
        self._stepped = True
        return self.tau
