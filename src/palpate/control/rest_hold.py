"""The normal estimate at rest and while sliding (issue 22), stages of the friction-aware
observer.

**At rest**, or stuck, the static friction is any force inside the cone ``‖f_t‖ ≤ μ λ``:
the direction of ``f̂`` says only that the normal lies within ``atan μ`` of it, and nothing
tells a tangential push (a PID's integral, a planned force's ramp, gravity along a tilted
surface) from a normal error. So the estimate moves on it only as far as that information
goes: toward ``f̂`` while it is more than the cone's angle ``α`` away, not inside. Measured
on the rigid plant with Coulomb friction (``plant.friction = 0.2``, ``model_error.scale =
0``, the run extended by 10 s of rest at the end of the path), the friction-aware observer
without this stage held the sliding error at 0.6° RMS on ur5-polish but drifted by 10.6°
once the tool stopped (10.9° on ur5-tilted-plane), to ``atan μ``.

The stage turns the force the estimator (24)-(26) reads into, blended by the sliding weight
``w`` (0 below the sliding speed ``v_s``, 1 above ``(1 + ramp) v_s``),

    f̂ ← w f̂_n + (1 − w) [(Ĵ_φx f̂) Ĵ_φx + c Q̂x f̂],   c = max(0, 1 − sin α / sin θ_f),

``f̂_n`` the friction-free part that :mod:`palpate.control.friction` made, ``f̂`` the force
as (22) estimated it and ``θ_f`` its angle to ``Ĵ_φx``. At rest the rate of (24) is then
``γ (sin θ_f − sin α)`` toward ``f̂`` outside the cone and zero inside it: a step toward the
centre of a cone that holds the true normal brings the estimate closer to it, never farther
(a set-membership projection), and on a frictionless surface (``α = 0``) it is the paper's
(24). The signed force estimate that the force loop and the contact phases read is, at
rest, ``Ĵ_φx f̂`` of the unsplit force: the static friction is tangent, so its part along
the estimate is ``λ`` to the estimate's error times the friction, whereas the split's
sliding term, which decays over ``friction_rest_s`` once the tool stops, is not the stuck
tool's friction (on ur5-tilted-plane at μ = 0.4 it held λ 3 % under λ_d at rest).
``α = atan(CONE_MARGIN μ̂)`` once ``μ̂`` has been learned while sliding, the bound
``atan μ_max`` before (nothing is known of the cone then).

**While sliding** the tool velocity is tangent to the true surface (``J_φx ẋ = 0`` along
the motion), whatever the estimate: :func:`align_with_motion_into` takes the estimate's
component along the readings' own motion (the low-passed rate of ``x(q1)``, which
:mod:`palpate.control.friction` keeps) out, at a rate that grows with the speed squared up
to ``MOTION_SPEED_FACTOR v_s`` (a velocity error along the normal tilts the estimate by its
ratio to the speed). (24) lags a normal that turns along a curved path by
its rotation rate over ``γ`` (panda-sphere, frictionless: 14° at 78 mm/s, frozen at rest by
the hold above); the velocity gives the normal's component along the motion at once.
"""

from __future__ import annotations

import numpy as np

from palpate._jit import fused
from palpate.small import dot

CONE_MARGIN = 1.2
"""The cone held at rest is ``atan(CONE_MARGIN μ̂)``: a margin over the learned μ̂ (whose
fit reads a little low while the tool turns), so that a static friction at the cone's edge
does not move the estimate."""

MOTION_SPEED_FACTOR = 3.0
"""The motion's weight is ``min(1, (‖v̄‖ / (MOTION_SPEED_FACTOR v_s))²)``: full from
3 mm/s with the default ``v_s`` = 1 mm/s (with 10 mm/s approach-and-slide, sliding at
2-9 mm/s, ended 1.9° off at μ = 0.2: the lag of a slowing slide, frozen at rest)."""

MAX_SINE = 0.3
"""The motion is used only while within asin(0.3) = 17° of the estimated tangent plane: a
velocity farther off is not a slide (the approach's velocity into the surface, still in the
low-pass after the touch, or a bounce), or the estimate is far off and (24) turns it."""

SETTLE_S = 0.2
"""The motion is used from this time [s] in contact on: the approach's velocity has left
the low-pass (30 ms) by then."""


@fused
def sliding_fraction(speed, v_s, ramp):
    """The sliding weight: 0 below ``v_s``, 1 above ``(1 + ramp) v_s``, linear between."""
    return min(1.0, max(0.0, (speed / v_s - 1.0) / ramp))


@fused
def cone_sine(mu, learned, sine_max):
    """``sin α`` of the cone held at rest: ``α = atan(CONE_MARGIN μ̂)`` once ``μ̂`` is
    ``learned``, ``atan μ_max`` (``sine_max = sin(atan μ_max)``) before."""
    if not learned:
        return sine_max
    tan = CONE_MARGIN * mu
    return min(sine_max, tan / np.sqrt(1.0 + tan * tan))


@fused
def hold_at_rest_into(f_hat, raw, J_hat, w, sin_cone, m):
    """``f̂ ← w f̂ + (1 − w)[(Ĵ raw) Ĵ + c Q̂ raw]`` in place, ``c = max(0, 1 − sin α /
    sin θ)``, ``θ`` the angle of ``raw`` to ``Ĵ`` (see the module docstring)."""
    if w >= 1.0:
        return
    raw_along = dot(J_hat, raw, m)
    # the force along the estimate from the unsplit f̂: the static friction is tangent,
    # and the split's sliding friction (its weight decaying over friction_rest_s) is not
    # the stuck tool's (ur5-tilted-plane, μ = 0.4: λ 3 % under λ_d for 10 s at rest)
    along = (1.0 - w) * raw_along
    size2 = dot(raw, raw, m)
    side2 = max(0.0, size2 - raw_along * raw_along)
    c = 0.0
    if side2 > sin_cone * sin_cone * size2:
        c = (1.0 - w) * (1.0 - sin_cone * np.sqrt(size2 / side2))
    for r in range(m):
        f_hat[r] = w * f_hat[r] + along * J_hat[r] + c * (raw[r] - raw_along * J_hat[r])


def held(f_hat: np.ndarray, J_hat: np.ndarray, w: float, raw: np.ndarray | None = None,
         sin_cone: float = 1.0) -> np.ndarray:
    """:func:`hold_at_rest_into` on a copy of ``f_hat`` (``raw`` ``f_hat`` by default)."""
    out = np.array(f_hat, dtype=float)
    raw = out.copy() if raw is None else np.asarray(raw, dtype=float)
    hold_at_rest_into(out, raw, np.asarray(J_hat, dtype=float), float(w), float(sin_cone),
                      out.shape[0])
    return out


@fused
def motion_weight(speed, v_s):
    """The weight of the motion: ``min(1, (‖v̄‖ / (MOTION_SPEED_FACTOR v_s))²)``."""
    r = speed / (MOTION_SPEED_FACTOR * v_s)
    return min(1.0, r * r)


@fused
def align_with_motion_into(J_hat, v, gain, m):
    """``Ĵ ← normalize(Ĵ − g (Ĵ·t̂) t̂)``, ``t̂ = v/‖v‖``: the estimate's component along
    the motion taken out by the fraction ``g`` (nothing while ``v`` lies more than
    ``asin MAX_SINE`` off the estimated tangent plane)."""
    speed2 = dot(v, v, m)
    if gain <= 0.0 or speed2 <= 0.0:
        return
    along = dot(J_hat, v, m)
    if along * along > MAX_SINE * MAX_SINE * speed2:
        return
    g = gain * along / speed2
    for r in range(m):
        J_hat[r] = J_hat[r] - g * v[r]
    norm = np.sqrt(dot(J_hat, J_hat, m))
    for r in range(m):
        J_hat[r] = J_hat[r] / norm
