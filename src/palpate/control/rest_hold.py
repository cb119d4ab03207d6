"""The normal estimate held at rest (issue 22), a stage of the friction-aware observer.

At rest, or stuck, the static friction is any force inside the cone ``‖f_t‖ ≤ μ λ``: the
direction of ``f̂`` says only that the normal lies within ``atan μ`` of it, and nothing
tells a tangential push (a PID's integral, a planned force's ramp, gravity along a tilted
surface) from a normal error. So the estimate must not move on it. Measured on the rigid
plant with Coulomb friction (``plant.friction = 0.2``, ``model_error.scale = 0``, the run
extended by 10 s of rest at the end of the path), the friction-aware observer without this
stage held the sliding error at 0.6° RMS on ur5-polish but drifted by 10.6° once the tool
stopped (10.9° on ur5-tilted-plane), to ``atan μ``.

The stage turns the force the estimator (24)-(26) reads into its component along the
current estimate, blended by the sliding weight ``w`` (0 below the sliding speed ``v_s``,
1 above ``(1 + ramp) v_s``):

    f̂ ← w f̂ + (1 − w) (Ĵ_φx f̂) Ĵ_φx.

At rest ``Q̂x f̂ = 0``: the rate of (24) is zero and ``Ĵ_φx`` holds; the signed force
estimate ``Ĵ_φx f̂`` (the robust start-up's λ̂, the force along the estimated normal) is
unchanged, and so are the contact phases' detection and lift-off tests, which read it.
While sliding, ``f̂`` is the friction-free part that :mod:`palpate.control.friction` made.
"""

from __future__ import annotations

import numpy as np

from palpate._jit import fused
from palpate.small import dot


@fused
def sliding_fraction(speed, v_s, ramp):
    """The sliding weight: 0 below ``v_s``, 1 above ``(1 + ramp) v_s``, linear between."""
    return min(1.0, max(0.0, (speed / v_s - 1.0) / ramp))


@fused
def hold_at_rest_into(f_hat, J_hat, w, m):
    """``f̂ ← w f̂ + (1 − w)(Ĵ f̂) Ĵ`` in place (see the module docstring)."""
    if w >= 1.0:
        return
    along = (1.0 - w) * dot(J_hat, f_hat, m)
    for r in range(m):
        f_hat[r] = w * f_hat[r] + along * J_hat[r]


def held(f_hat: np.ndarray, J_hat: np.ndarray, w: float) -> np.ndarray:
    """:func:`hold_at_rest_into` on a copy of ``f_hat``."""
    out = np.array(f_hat, dtype=float)
    hold_at_rest_into(out, np.asarray(J_hat, dtype=float), float(w), out.shape[0])
    return out
