"""Ground truth: what the log and the metrics see of a plant, and the controller never.

The controller's step takes a time and a joint reading (``y``, from
:mod:`palpate.sim.sensor`); :class:`Truth` is a different type that only the plants fill
and only the closed loop's log reads.

``impulse`` is what each plant's ``advance`` says it is: on the rigid plant the magnitude
of the inelastic impact map's impulse at a re-contact during the sample (zero in every
sample without an impact), on MuJoCo ``∫ λ dt`` over the sample (its soft contact has no
impulsive force). A plant's ``truth_into`` sets it to 0 (nothing applied yet at ``t_k``).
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
    normal: np.ndarray  # (m,) true J_φx in task coordinates (0 on angle rows)
    x: np.ndarray  # (m,) true task coordinates
    impulse: np.ndarray  # (1,) contact impulse the plant applied during the sample [N s]


def allocate_truth(n: int, m: int | None = None) -> Truth:
    """A NaN-filled :class:`Truth` for ``n`` joints and ``m`` task coordinates (``n`` by
    default)."""
    m = n if m is None else m
    return Truth(*(np.full(size, np.nan) for size in (n, n, 1, 1, m, m, 1)))
