"""The controllers: one step kernel each, one registry entry each, one dispatch.

A controller is a parameter type (a NamedTuple), its in-place step
``step_into(P, W, B, t, y)`` in the form of :func:`palpate.control.controller.
controller_step_into` (or ``step_into(P, W, B, t, y, r)`` for one that also reads the
extra sensors' :class:`~palpate.sim.ftsensor.Readings` ``r``, the baselines of
:mod:`palpate.control.baselines`), and a work allocator ``work(n, p)``. Its buffers are
:class:`~palpate.control.controller.ControllerBuffers`, which the supervisor, the loop's
log and the real-time class read. :func:`step_into` dispatches on the parameters' type
from Python and from compiled code alike (like :func:`palpate.sim.advance` for the plants),
so the supervisor, the closed loop and :class:`palpate.control.realtime.Controller` run
every controller; each is compiled only when used. The dispatch passes ``r`` on only to a
controller that reads it: the paper's step keeps its signature ``(P, W, B, t, y)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from numba.core.extending import overload

from palpate.control.baselines import (
    AdmittanceParams,
    MomentumParams,
    OracleParams,
    admittance_step_into,
    admittance_work,
    momentum_step_into,
    oracle_step_into,
)
from palpate.control.controller import (
    ControllerParams,
    controller_buffers,
    controller_step_into,
    controller_work,
)
from palpate.control.friction import (
    FrictionParams,
    SpatialFrictionParams,
    friction_step_into,
    friction_work,
    spatial_friction_step_into,
)
from palpate.control.spatial import SpatialParams, spatial_step_into, spatial_work
from palpate.pair import Pair


class Entry(NamedTuple):
    """A registered controller."""

    step: Callable  # the compiled in-place step
    work: Callable[[int, int], tuple]  # (n joints, observer order p) -> its work
    readings: bool = False  # the step takes the extra sensors' readings r (a baseline)


CONTROLLERS: dict[type, Entry] = {
    ControllerParams: Entry(controller_step_into, controller_work),
    SpatialParams: Entry(spatial_step_into, spatial_work),
    FrictionParams: Entry(friction_step_into, friction_work),
    SpatialFrictionParams: Entry(spatial_friction_step_into, spatial_work),
    OracleParams: Entry(oracle_step_into, controller_work, readings=True),
    MomentumParams: Entry(momentum_step_into, controller_work),
    AdmittanceParams: Entry(admittance_step_into, admittance_work, readings=True),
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
    return CONTROLLERS[type(P)].work(n, p)


@overload(step_into, inline="always")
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
    """The paper's controller parameters or work inside ``X`` (``X.core`` for a controller
    built around them, such as the spatial one), or ``X`` itself."""
    return getattr(X, "core", X)


@overload(core, inline="always")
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
