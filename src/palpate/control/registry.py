"""The controllers and their optional stages: one registry entry each, one dispatch.

A controller is a parameter type (a NamedTuple), its in-place step
``step_into(P, W, B, t, y)`` in the form of :func:`palpate.control.controller.
controller_step_into` (or ``step_into(P, W, B, t, y, r)`` for one that also reads the
extra sensors' :class:`~palpate.sim.ftsensor.Readings` ``r``, the baselines of
:mod:`palpate.control.baselines`), and a work allocator ``work(P, n, p)``. Its buffers are
:class:`~palpate.control.controller.ControllerBuffers`, which the supervisor, the loop's
log and the real-time class read. :func:`step_into` dispatches on the parameters' type
from Python and from compiled code alike (like :func:`palpate.sim.advance` for the plants),
so the supervisor, the closed loop and :class:`palpate.control.realtime.Controller` run
every controller; each is compiled only when used. The dispatch passes ``r`` on only to a
controller that reads it: the paper's step keeps its signature ``(P, W, B, t, y)``.

The paper's controller, a spatial arm's and the friction-aware observer are one step with
optional stages (:mod:`palpate.control.stages`): a stage type is registered in
:data:`STAGES` with the hooks it fills and the allocators of its work and state. A
controller variant is thus a stage type in its module and one entry here (or, for a
baseline with a step of its own, one entry of :data:`CONTROLLERS`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS
from palpate.control import controller, friction, spatial, stiffness
from palpate.control.baselines import (
    AdmittanceParams,
    MomentumParams,
    OracleParams,
    admittance_step_into,
    admittance_work,
    baseline_work,
    momentum_step_into,
    oracle_step_into,
)
from palpate.control.controller import ControllerParams, controller_buffers, controller_step_into
from palpate.pair import Pair


class Entry(NamedTuple):
    """A registered controller."""

    step: Callable  # the compiled in-place step
    work: Callable[[Any, int, int], tuple]  # (params, n joints, observer order p) -> work
    readings: bool = False  # the step takes the extra sensors' readings r (a baseline)


class Stage(NamedTuple):
    """A registered optional stage of :func:`~palpate.control.controller.
    controller_step_into` (:mod:`palpate.control.stages`)."""

    hooks: dict[str, Callable]  # hook name -> the stage's kernel of it
    state: Callable[[Any, Any, Any], tuple] | None = None  # (S, robot, q0) -> its state
    work: Callable[[Any, int], tuple] | None = None  # (S, n joints) -> its work


CONTROLLERS: dict[type, Entry] = {
    ControllerParams: Entry(controller_step_into, controller.work_for),
    OracleParams: Entry(oracle_step_into, baseline_work, readings=True),
    MomentumParams: Entry(momentum_step_into, baseline_work),
    AdmittanceParams: Entry(admittance_step_into, admittance_work, readings=True),
}

STAGES: dict[type, Stage] = {
    spatial.PoseParams: Stage(spatial.HOOKS, spatial.pose_state, spatial.pose_work),
    friction.FrictionModel: Stage(friction.HOOKS, friction.friction_state),
    stiffness.StiffnessParams: Stage(stiffness.HOOKS, stiffness.stiffness_state),
}


def step_into(P, W, B, t, y, r):
    """One sample of the controller that ``P`` belongs to, from the reading ``y`` and the
    extra sensors' readings ``r`` (read by the baselines only; see the module docstring)."""
    entry = CONTROLLERS[type(P)]
    if entry.readings:
        entry.step(P, W, B, t, y, r)
    else:
        entry.step(P, W, B, t, y)


def reads_sensors(P) -> bool:
    """True when the controller that ``P`` belongs to reads the extra sensors' readings."""
    return CONTROLLERS[type(P)].readings


def work_for(P, n: int, p: int):
    """A fresh work of the controller that ``P`` belongs to, ``n`` joints, observer order
    ``p``."""
    return CONTROLLERS[type(P)].work(P, n, p)


@overload(step_into, inline="always", jit_options=OVERLOAD_OPTIONS)
def _step_into_compiled(P, W, B, t, y, r):
    entry = CONTROLLERS.get(getattr(P, "instance_class", None))
    if entry is None:
        return None
    kernel = entry.step
    if entry.readings:
        def impl(P, W, B, t, y, r):
            kernel(P, W, B, t, y, r)
    else:
        def impl(P, W, B, t, y, r):
            kernel(P, W, B, t, y)

    return impl


def core(X):
    """The paper's controller parameters or work inside ``X`` (``X.core`` for a baseline
    built around them), or ``X`` itself."""
    return getattr(X, "core", X)


@overload(core, inline="always", jit_options=OVERLOAD_OPTIONS)
def _core_compiled(X):
    if "core" in getattr(X, "fields", ()):
        return lambda X: X.core
    return lambda X: X


class ControllerData(NamedTuple):
    """The controller's data in the closed loop: its work and its buffers (its state)."""

    work: tuple  # the registered controller's work (scratch)
    buffers: tuple  # ControllerBuffers, the state it updates


def make(built) -> Pair:
    """The controller of a built scenario, ``(its registered params, ControllerData)``,
    its buffers at the built start state."""
    P, state = built.controller, built.controller_state
    return Pair(P, ControllerData(work_for(P, built.robot.n, state.xhat.shape[0] - 2),
                                  controller_buffers(state)))
