"""What reaches a plant at each sample: the command after the supervisor, and the world's pushes.

:class:`PlantInput` is the one argument a plant's ``advance`` receives besides its model,
data and truth. The controller writes ``tau``, the safety supervisor may replace it and
sets ``brake``, and the fault layer (:mod:`palpate.sim.faults`) writes ``f_ext``, a force
on the tool that no controller commands (the ``external_pull`` fault).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class PlantInput(NamedTuple):
    """One sample's input to a plant (arrays, updated in place by the loop)."""

    tau: np.ndarray  # (n,) joint torques [N m], held over the sample
    brake: np.ndarray  # (1,) int64: 1 locks every joint (the brakes), 0 releases them
    f_ext: np.ndarray  # (3,) external force on the tool point, world frame [N]


def allocate_input(n: int) -> PlantInput:
    """A zero :class:`PlantInput` (brakes released, no external force) for ``n`` joints."""
    return PlantInput(np.zeros(n), np.zeros(1, dtype=np.int64), np.zeros(3))


def torque_limits(robot, saturate: bool) -> np.ndarray:
    """The motors' saturation ``±τ_max`` of ``robot`` (a :class:`palpate.robots.RobotModel`)
    with ``plant.saturate``, none (inf) without."""
    limits = robot.torque_limits if saturate else np.full(robot.n, np.inf)
    return np.asarray(limits, dtype=float)
