"""Where the controller starts: at the planned start pose, or at the first reading.

The scenario plans from a start pose ``q0`` (:attr:`palpate.scenarios.build.Built.q0`,
:attr:`palpate.Controller.start_pose`), and the controller's state is built there: the
observer's ``ẑ`` (16) at rest at ``q0``, the joint reference ``q_d = q0``, the warm-up's
hold and the first approach line from ``x(q0)``. A real arm is never exactly there. Started
0.2 rad off on one wrist joint, that state reads a jump of 0.2 rad in one sample (a spike
to the supervisor's gate, a huge velocity to the observer) and its PID pulls the arm back
to ``q0`` at once: a safe stop after 34 ms.

``controller.start_from = "reading"`` (the robust start-up's default): the first valid
reading ``y₀`` re-bases the state before the first step, as if it had been built there
(:func:`palpate.control.controller.initial_state` at ``y₀``): ``ẑ = (y₀, 0, …, 0)``,
``q_d = y₀``, ``q̇_d = 0``, ``∫e1 = 0``, the task reference, filter (27) and the warm-up's
line at ``x(y₀)``, and a spatial arm's tool rotation reference ``R_d`` at the tool's
rotation at ``y₀``. The warm-up then holds where the arm is, and the approach starts
there along the planned direction; the planned path is translated to where the tool
touches (:mod:`palpate.control.phases`), so nothing of the plan's start pose remains but
the normal guess and the direction. The supervisor restarts its reading checks there.

``"plan"`` (the paper's start-up: its golden metrics are the state built at ``q0``) keeps
today's state; its dispatch compiles to nothing.
"""

from __future__ import annotations

from typing import NamedTuple

from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS, fused, linked
from palpate.control import registry
from palpate.control.spatial import PoseParams
from palpate.robots import chain, pose

FROM_PLAN = 0
"""The state built at the planned start pose is used as it is."""
FROM_READING = 1
"""The first valid reading re-bases the state (see the module docstring)."""


class StartParams(NamedTuple):
    """Where the controller starts: :data:`FROM_PLAN` or :data:`FROM_READING`.

    A run-time field, not a type per start: a type each made every arm compile its
    closed loop and its Controller twice (the paper's start and the robust one), which
    took CI past its budget; the branch it costs per sample is never taken after the
    first.
    """

    kind: int


def start_from(reading: bool) -> StartParams:
    """The start's parameters."""
    return StartParams(FROM_READING if reading else FROM_PLAN)


@linked
def rebase_into(P, W, B, y, n):
    """Re-base the controller state ``B`` on the reading ``y`` in place: the state
    :func:`~palpate.control.controller.initial_state` builds at ``y`` (see the module
    docstring); ``W`` is scratch."""
    K, C = registry.core(P), registry.core(W).chain
    chain.frames_into(K.robot, y, C)
    chain.task_coordinates_from(K.robot, C, y, B.x)
    for i in range(n):
        B.xhat[0, i] = y[i]
        for k in range(1, B.xhat.shape[0]):
            B.xhat[k, i] = 0.0
        B.q_d[i] = y[i]
        B.qd_d[i] = 0.0
        B.int_e1[i] = 0.0
    for i in range(B.x.shape[0]):
        B.x_a[i] = B.x[i]
        B.x_d[i] = B.x[i]
        B.xd_d[i] = 0.0
        B.phase.line0[i] = B.x[i]
    _rebase_pose(K.pose, K.robot, C, B)


def _rebase_pose(S, robot, C, B):
    """A spatial arm's tool rotation reference at the frames ``C``: for the pose stage
    ``S`` (:class:`~palpate.control.spatial.PoseParams`; an absent stage has none)."""
    if isinstance(S, PoseParams):
        _rebase_spatial_pose(S, robot, C, B.pose)


@overload(_rebase_pose, inline="always", jit_options=OVERLOAD_OPTIONS)
def _rebase_pose_compiled(S, robot, C, B):
    if getattr(S, "instance_class", None) is not PoseParams:
        return lambda S, robot, C, B: None
    return lambda S, robot, C, B: _rebase_spatial_pose(S, robot, C, B.pose)


@fused
def _rebase_spatial_pose(S, robot, C, O):
    pose.tip_rotation_into(robot, C, O.R_d)
    u = S.tool_axis
    for i in range(3):
        O.axis[i] = O.R_d[i, 0] * u[0] + O.R_d[i, 1] * u[1] + O.R_d[i, 2] * u[2]
        O.w_d[i] = 0.0
