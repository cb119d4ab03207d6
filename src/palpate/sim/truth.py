"""Ground truth: what the log and the metrics see of a plant, and the controller never.

The controller's step takes a time and a joint reading (``y``, from
:mod:`palpate.sim.sensor`); :class:`Truth` is a different type that only the plants fill
and only the closed loop's log reads.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Truth(NamedTuple):
    """Ground truth of one sample (arrays, filled in place by a plant)."""

    q: np.ndarray  # (n,) joint positions
    qd: np.ndarray  # (n,) joint velocities
    lam: np.ndarray  # (1,) contact force of the sample (each plant's advance says which)
    phi: np.ndarray  # (1,) constraint value at the tool point
    normal: np.ndarray  # (n,) true J_φx in task coordinates (0 on angle rows)
    x: np.ndarray  # (n,) true task coordinates


def allocate_truth(n: int) -> Truth:
    """A NaN-filled :class:`Truth` for ``n`` joints."""
    return Truth(*(np.full(size, np.nan) for size in (n, n, 1, 1, n, n)))
