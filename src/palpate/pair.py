"""One block of the closed loop as its two halves: frozen parameters and the data it updates.

Every block of :func:`palpate.loop.run_samples` (the loop itself, the plant, the sensor,
the controller, the supervisor, the drive, the faults, the extra sensors) is one
:class:`Pair`, made by its own module's ``make(built)`` from the built scenario's
plant-neutral facts (the robot, the surface, ``q0``, ``T``) and its own spec. The loop
takes them by name; compiled, a pair is a struct of its two halves and costs nothing to
pass or to unpack.
"""

from __future__ import annotations

from typing import Any, NamedTuple


class Pair(NamedTuple):
    """A block's ``(params, data)``: what it is and what it updates in place."""

    params: Any  # frozen (NamedTuples of arrays and scalars)
    data: Any  # state and buffers, written in place
