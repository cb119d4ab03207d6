"""The friction-aware observer (``observer.friction = true``): the paper's Remark 3.3 and
future work, contact and joint friction in the estimates (``docs/friction.md``).

The paper's controller reads the whole contact force from the observer: by (22),
``f̂ = J⁻ᵀ H ẑ1`` estimates the force of the surface on the tool, which while sliding is the
normal push *and* the Coulomb friction against the motion,

    f = λ n − μ λ t,        t = v / ‖v‖,  v the tool velocity (tangent to the surface),

so (23) reads ``‖f̂‖ = λ √(1 + μ²)`` and (24), which turns ``Ĵ_φx`` toward ``f̂``, settles
``atan μ`` behind the motion. This controller is the paper's step
(:func:`palpate.control.controller.controller_step_into`) with the friction stage
(:mod:`palpate.control.stages`: ``ControllerParams.friction`` a :class:`FrictionModel`, its
state :class:`FrictionBuffers`), which fills two of the step's hooks, for the paper's arms
and the spatial ones alike:

* **Contact friction, in the estimates.** The sliding direction is the observer's tool
  velocity ``ẋ̂ = J(q1) q̂2`` on the position rows, low-passed (``friction_filter_s``):
  ``t̂ = v̄/‖v̄‖`` while faster than the sliding speed ``v_s`` (``friction_speed``). The
  true velocity is tangent to the true surface, and ``f``, ``n`` and ``t`` lie in one plane
  in which ``f`` is ``n`` turned by ``atan μ`` away from the motion. So, with ``ê_t`` the
  unit part of ``t̂`` perpendicular to ``f̂``, (23), (24), the contact phases and the
  supervisor read the friction-free part

      f̂_n = (f̂ + μ̂_σ ‖f̂‖ ê_t) / (1 + μ̂_σ²) = λ n,        μ̂_σ = σ μ̂,

  which needs no normal estimate, and which an error of ``t̂`` along the normal does not
  change (it leaves ``ê_t`` as it is). ``μ̂`` is the exponentially weighted least-squares
  fit of ``−f̂·v̄ = sin(atan μ) ‖f̂‖ ‖v̄‖`` over the sliding samples in contact (memory
  ``friction_memory_s``, bounded by ``μ_max``). ``σ`` is the sliding weight (0 below
  ``v_s``, 1 above ``2 v_s``), held at its last sliding value when the tool stops and then
  decaying with ``friction_rest_s``: at rest the static friction can be any force inside
  the cone, and is not observable. Taking the friction out after the observer is the same
  as putting it into its model (16)-(21) as a known input: the observer is linear in one,
  so ``ẑ1`` would shift by the same term seen through the observer's own error dynamics
  (poles at −120 s⁻¹ on paper-experiment, against the estimator's 1/γ = 50 s), without the
  algebraic loop of ``λ̂`` feeding its own model.
* **The normal estimate, sliding and at rest** (:mod:`palpate.control.rest_hold`, issue
  22): while the readings and the observer both say the tool slides, the estimate's
  component along the readings' motion (tangent to the true surface) is taken out at
  ``motion_rate``; at rest (24) reads ``f̂`` only outside the cone ``atan(1.2 μ̂)``
  (``atan μ_max`` before μ̂ is learned), where the static friction leaves it no
  information.
* **Joint friction, in the observer's model.** ``N(q1, q̂2)`` of (17) gains the joints'
  Coulomb friction ``F_c tanh(q̂2 / v_c)`` (``observer.joint_coulomb``, smoothed over
  ``joint_coulomb_speed``); viscous friction ``observer.joint_viscous`` is added to the
  model's ``D`` of (1) when the scenario is built, so the supervisor's ``N̂`` holds it too.

With the option off (``friction`` is ``NO_STAGE``) the hooks compile to nothing: the
paper's kernel runs, untouched; the stage is registered in
:data:`palpate.control.registry.STAGES`, compiled only when a scenario turns it on.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import fused
from palpate.control import phases
from palpate.control.rest_hold import (
    SETTLE_S,
    align_with_motion_into,
    cone_sine,
    hold_at_rest_into,
    motion_weight,
    sliding_fraction,
)
from palpate.control.stages import estimate_reader
from palpate.small import dot

RAMP = 1.0
"""The sliding weight ``σ`` goes from 0 at ``v_s`` to 1 at ``(1 + RAMP) v_s``: a smooth
switch, so that a speed hovering at the threshold does not toggle the friction term."""


SPAN_COS = float(np.cos(np.radians(20.0)))
"""An earlier chord is read with the last one while their lines are at least 20° apart."""

RENEW_COS = float(np.cos(np.radians(60.0)))
"""The earlier chord is renewed once the motion has turned 60° past it."""

STICK_MU = 0.05
"""At rest the rate of ``∫e1`` is scaled by ``1 − min(1, μ̂ / STICK_MU)``
(:func:`integral_factor`): frozen once a friction that can hold the tool has been learned,
the paper's on a frictionless surface (μ̂ ≈ 0, where the integral's slow creep at rest is
how the tool reaches its reference)."""


MIN_SLIDING_S = 0.25
"""``μ̂`` is updated once its least squares hold this much sliding time [s]: the first few
samples of a slide (the start's jolt, a slow creep) set any ratio, up to the bound,
before they are averaged."""


class FrictionModel(NamedTuple):
    """Frozen parameters of the friction-aware observer (see the module docstring)."""

    position_rows: np.ndarray  # (m,) 1.0 on the tool-position rows, 0.0 on angle rows
    speed: float  # v_s: the sliding speed [m/s]
    velocity_rate: float  # 1/τ_v of the tool velocity's low-pass [1/s]
    memory_rate: float  # forgetting rate of μ̂'s least squares [1/s]
    sine_max: float  # μ_max / √(1 + μ_max²), the bound of μ̂'s sin(atan μ̂)
    rest_rate: float  # decay rate of the friction term once the tool stops [1/s]
    learn_after: float  # μ̂ learns from this time on (the observer's start transient) [s]
    joint_coulomb: np.ndarray  # (n,) F_c: joint Coulomb friction [N m]
    coulomb_speed: float  # v_c of tanh(q̂2 / v_c) [rad/s]
    motion_rate: float = 10.0  # rate [1/s] of the estimate's alignment with the motion
    chord: float = 0.0  # length [m] of the readings' chord the motion's direction is read on


class FrictionBuffers(NamedTuple):
    """The friction stage's state, carried from one sample to the next (in place)."""

    v: np.ndarray  # (m,) low-passed tool velocity ẋ̂ on the position rows [m/s]
    t_hat: np.ndarray  # (m,) unit sliding direction (the last one while sliding)
    mu: np.ndarray  # (1,) μ̂, the contact friction coefficient estimate
    num: np.ndarray  # (1,) its least squares' exponentially weighted sum of −f̂·v̄ ‖f̂‖ ‖v̄‖
    den: np.ndarray  # (1,) ... and of (‖f̂‖ ‖v̄‖)²
    seen: np.ndarray  # (1,) the sliding time in its memory [s] (exponentially weighted)
    hold: np.ndarray  # (1,) weight of the friction term: 1 while sliding, decaying at rest
    x_prev: np.ndarray  # (m,) the task coordinates at the last reading
    x_rate: np.ndarray  # (m,) their low-passed rate (position rows) [m/s]
    started: np.ndarray  # (1,) 1 once x_prev holds a reading
    integral: np.ndarray  # (1,) the factor on the rate of ∫e1 (integral_factor)
    anchor: np.ndarray  # (m,) the reading where the current chord starts (F.chord > 0)
    chord: np.ndarray  # (m,) the direction of the last chord of length F.chord (unit)
    older: np.ndarray  # (m,) an earlier chord's direction, across the last one (unit)


def initial_friction(m: int, mu0: float = 0.0) -> FrictionBuffers:
    """The friction stage's state at rest for ``m`` task coordinates: no sliding direction
    yet, ``μ̂ = mu0``, no data."""
    return FrictionBuffers(np.zeros(m), np.zeros(m), np.array([mu0]), np.zeros(1),
                           np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(m), np.zeros(m),
                           np.zeros(1), np.ones(1), np.zeros(m), np.zeros(m),
                           np.zeros(m))


def friction_state(F: FrictionModel, robot, q0: np.ndarray) -> FrictionBuffers:
    """The friction stage's state at the start (``robot`` the controller's model)."""
    return initial_friction(robot.task_rows.shape[0])


mu_estimate = estimate_reader(FrictionBuffers, "mu", """``μ̂`` held in the friction
stage's state ``S``; NaN without the stage.""")


# --- the hooks the friction stage fills (palpate.control.controller) --------------------
@fused
def joint_stage_into(F, P, W, B, t, y, m, n):
    """The joints' Coulomb friction in ``W.N`` (:func:`joint_friction_into`)."""
    joint_friction_into(F, B.xhat[1], W.N, n)


@fused
def friction_stage_into(F, P, W, B, t, y, m, n):
    """The contact friction out of ``W.f_hat`` (:func:`contact_friction_into`); ``μ̂``
    learns in contact, after the observer's cold-start transient (``ẑ1`` is not the
    contact force yet then, while the start's jolt slides the tool fast: a heavy weight in
    the least squares)."""
    learning = t >= F.learn_after and (not P.phases.enabled
                                       or B.phase.phase[0] == phases.CONTACT)
    S = B.friction
    reading_rate_into(F, S, B.x, P.T, m)
    raw = W.rate  # scratch here: (24) fills it later in the step
    for r in range(m):
        raw[r] = W.f_hat[r]
    contact_friction_into(F, S, W.J, B.xhat[1], P.T, learning, W.f_hat, m, n)
    # in contact: at rest the static friction hides the normal inside the cone, the
    # estimate moves only outside it; sliding, the motion is tangent (rest_hold.py).
    # Free-space detection reads f̂ as it is
    S.integral[0] = 1.0
    if not P.phases.enabled or B.phase.phase[0] == phases.CONTACT:
        # sliding when both the observer's velocity and the readings' say so: at a
        # breakaway the observer's q̂2 leads the readings (its model accelerates the arm
        # while the stiction still holds it), and f̂_n would be split along a slide that
        # has not begun (ur5-tilted-plane, μ = 0.4: 1.2° in 70 ms)
        reading_speed = np.sqrt(dot(S.x_rate, S.x_rate, m))
        w = min(sliding_fraction(np.sqrt(dot(S.v, S.v, m)), F.speed, RAMP),
                sliding_fraction(reading_speed, F.speed, RAMP))
        learned = S.seen[0] >= MIN_SLIDING_S and S.den[0] > 0.0
        S.integral[0] = integral_factor(w, S.mu[0], learned)
        hold_at_rest_into(W.f_hat, raw, B.J_hat, w, cone_sine(S.mu[0], learned, F.sine_max),
                          m)
        settled = B.phase.since[0] >= SETTLE_S if P.phases.enabled else t >= SETTLE_S
        if settled:
            gain = min(1.0, P.T * F.motion_rate) * w * motion_weight(reading_speed, F.speed)
            align_with_motion_into(B.J_hat, S.chord if F.chord > 0.0 else S.x_rate, gain, m)
            if F.chord > 0.0 and abs(dot(S.older, S.chord, m)) < SPAN_COS:
                # the earlier chord spans the tangent plane with the last one: the
                # estimate's part across the motion goes too (a turning slide alone
                # removes it only at ω²/rate)
                align_with_motion_into(B.J_hat, S.older, gain, m)


@fused
def integral_factor(w, mu, learned):
    """The factor on the rate of the position loop's ``∫e1`` of (29): 1 while sliding
    (``w`` = 1), ``1 − min(1, μ̂ / STICK_MU)`` at rest once ``μ̂`` is ``learned``, blended
    by ``w``.

    At rest in stiction the tangential part of ``∫e1`` winds up against the static friction
    until it breaks the tool free; it then creeps on in micro-slips, and on the rigid plant
    each stick-slip switch moves λ by about 10 % (panda-sphere, μ = 0.2: ±0.5 N at 5 N,
    the tool stuck 0.4 mm short of its reference): the force never settles at rest. Frozen,
    the integral keeps what it learned while sliding (the model's gravity error) and the
    tool stays stuck where it stopped."""
    if not learned:
        return 1.0
    return w + (1.0 - w) * (1.0 - min(1.0, mu / STICK_MU))


@fused
def integral_rate(F, P, W, B, t, y, m, n):
    """The factor :func:`integral_factor` that the stage set this sample."""
    return B.friction.integral[0]


@fused
def reading_rate_into(F, S, x, T, m):
    """Low-pass the rate of the task coordinates ``x`` at the readings into ``S.x_rate``
    (position rows): the motion of the contact point itself, tangent to the true surface
    on a rigid one (its points' chords), whereas ``J(q1) q̂2`` carries the observer's lag
    in joint space, whose image leaves the surface when the arm accelerates (ur5-polish's
    corners: a 10/s alignment on it tilted the estimate by 5° and lost the contact)."""
    if S.started[0] > 0.0:
        a = min(1.0, T * F.velocity_rate)
        for r in range(m):
            S.x_rate[r] += a * (F.position_rows[r] * (x[r] - S.x_prev[r]) / T - S.x_rate[r])
    else:
        for r in range(m):
            S.anchor[r] = x[r]
    S.started[0] = 1.0
    for r in range(m):
        S.x_prev[r] = x[r]
    if F.chord > 0.0:
        chord_into(S.anchor, S.chord, S.older, x, F.position_rows, F.chord, m)


@fused
def chord_into(anchor, chord, older, x, rows, length, m):
    """Once the readings ``x`` (position rows) are ``length`` away from ``anchor``, their
    chord's unit direction into ``chord`` and ``x`` into ``anchor``; ``older`` keeps an
    earlier chord, renewed (to the chord before the new one) once the motion has turned
    60° past it, which the stage reads with the last one while their lines are 20° or more
    apart: together they span the tangent plane. Aligned with the last chord alone, an
    estimate's error across a turning motion (rate ``ω``) decays only at ``ω² / rate``
    (each small turn moves a little of it along the motion, which the alignment takes
    out): paper-experiment's robust start-up, frictionless, ended 1.80° off with the last
    chord alone and 0.96° with both (4.04° and 0.81° at μ = 0.2).

    With quantized encoders the readings' rate over the low-pass's 30 ms is mostly the
    quanta's steps at low speed (the Touch: 0.055 mm at the tip, 0.06 mm travelled in 30 ms
    at 2 mm/s, its direction up to 45° off the surface): the end points of a chord of
    length ``L`` are each within one quantum ``q`` of the path, so its direction is within
    ``2 q / L`` of the path's (and, on a plane, in it)."""
    d2 = 0.0
    for r in range(m):
        d = rows[r] * (x[r] - anchor[r])
        d2 += d * d
    if d2 < length * length:
        return
    size = np.sqrt(d2)
    turned = 0.0  # |cos| of the new chord's line to the older one
    for r in range(m):
        turned += older[r] * rows[r] * (x[r] - anchor[r]) / size
    if dot(older, older, m) == 0.0:  # no chord yet: the first one
        for r in range(m):
            older[r] = rows[r] * (x[r] - anchor[r]) / size
    elif abs(turned) < RENEW_COS:
        # the motion has turned 60° past the older chord: it becomes the chord before the
        # new one, and is read again once the motion has turned 20° from it
        for r in range(m):
            older[r] = chord[r]
    for r in range(m):
        chord[r] = rows[r] * (x[r] - anchor[r]) / size
        anchor[r] = x[r]


HOOKS = {"model_terms_into": joint_stage_into, "force_correction_into": friction_stage_into,
         "position_integral_factor": integral_rate}
"""The hooks of :mod:`palpate.control.controller` this stage fills, by name."""


@fused
def joint_friction_into(F, qd_hat, N, n):
    """``N += F_c tanh(q̂2 / v_c)``: the joints' Coulomb friction in the observer's model
    ``N(q1, q̂2)`` of (17), smoothed at rest (``sign`` has no value there)."""
    for i in range(n):
        N[i] += F.joint_coulomb[i] * np.tanh(qd_hat[i] / F.coulomb_speed)


@fused
def sliding_weight(F, S, J, qd_hat, T, m, n):
    """Low-pass the tool velocity ``ẋ̂ = J q̂2`` (position rows) into ``S.v`` and, while
    sliding, its direction into ``S.t_hat``.

    Returns
    -------
    (float, float)
        The sliding weight ``σ_k`` in [0, 1] (0 below ``v_s``, 1 above ``(1 + RAMP) v_s``)
        and the speed ``‖v̄‖``.
    """
    a = min(1.0, T * F.velocity_rate)
    for r in range(m):
        v = 0.0
        for j in range(n):
            v += J[r, j] * qd_hat[j]
        S.v[r] += a * (F.position_rows[r] * v - S.v[r])
    speed = np.sqrt(dot(S.v, S.v, m))
    w = sliding_fraction(speed, F.speed, RAMP)
    if w > 0.0:
        for r in range(m):
            S.t_hat[r] = S.v[r] / speed
    return w, speed


@fused
def contact_friction_into(F, S, J, qd_hat, T, learning, f_hat, m, n):
    """Take the contact friction out of ``f̂`` in place (the module docstring's ``f̂_n``)
    and advance ``μ̂``'s least squares (only while ``learning``: in contact).

    Parameters
    ----------
    F : FrictionModel
    S : FrictionBuffers
        The state: filtered velocity, sliding direction, ``μ̂`` and its sums, weight ``σ``.
    J : ndarray (m, n)
        The task Jacobian at the reading.
    qd_hat : ndarray (n,)
        The observer's velocity ``q̂2``.
    T : float
        The sample period [s].
    learning : bool
        Whether this sample may update ``μ̂`` (in contact).
    f_hat : ndarray (m,)
        ``f̂`` of (22) on entry, its friction-free part ``f̂_n`` on return.
    """
    w, speed = sliding_weight(F, S, J, qd_hat, T, m, n)
    size = np.sqrt(dot(f_hat, f_hat, m))
    if learning:
        # −f̂·v̄ = sin(atan μ) ‖f̂‖ ‖v̄‖: v̄ is tangent to the true surface whatever Ĵ_φx;
        # least squares in this form weigh the samples by speed²
        forget = 1.0 - T * F.memory_rate
        regressor = size * speed
        S.num[0] = forget * S.num[0] - T * w * regressor * dot(f_hat, S.v, m)
        S.den[0] = forget * S.den[0] + T * w * regressor * regressor
        S.seen[0] = forget * S.seen[0] + T * w
        if S.seen[0] >= MIN_SLIDING_S and S.den[0] > 0.0:
            sine = min(F.sine_max, max(0.0, S.num[0] / S.den[0]))
            S.mu[0] = sine / np.sqrt(1.0 - sine * sine)
    S.hold[0] = max(w, (1.0 - T * F.rest_rate) * S.hold[0])
    unfrictioned_into(f_hat, S.t_hat, S.hold[0] * S.mu[0], size, m)


@fused
def unfrictioned_into(f_hat, t_hat, mu, size, m):
    """``f̂ ← (f̂ + μ ‖f̂‖ ê_t) / (1 + μ²)``: ``f̂`` turned back by ``atan μ`` toward the
    sliding direction ``t̂`` and shortened to ``‖f̂‖/√(1 + μ²)``, ``ê_t`` the unit part of
    ``t̂`` perpendicular to ``f̂`` (nothing when ``f̂`` is zero or along ``t̂``)."""
    if size <= 0.0:
        return
    along = dot(t_hat, f_hat, m) / size
    side2 = dot(t_hat, t_hat, m) - along * along
    if side2 <= 1e-12:
        return
    scale = mu * size / np.sqrt(side2)
    inv = 1.0 / (1.0 + mu * mu)
    for r in range(m):
        f_hat[r] = inv * (f_hat[r] + scale * (t_hat[r] - along * f_hat[r] / size))


def decompose(f_hat: np.ndarray, t_hat: np.ndarray) -> tuple[float, np.ndarray, float]:
    """The exact split of one contact force ``f̂ = λ n − μ λ t̂`` with ``n ⊥ t̂``.

    Parameters
    ----------
    f_hat : ndarray (m,)
        The estimated force of the surface on the tool, eq. (22).
    t_hat : ndarray (m,)
        The unit sliding direction (the tool velocity's, tangent to the surface).

    Returns
    -------
    (float, ndarray, float)
        ``λ = ‖f̂ − (f̂·t̂) t̂‖``, the unit normal ``n`` and ``μ = −f̂·t̂ / λ``; what
        :func:`contact_friction_into` computes one sample at a time, ``μ`` there averaged by
        least squares.
    """
    f = np.asarray(f_hat, dtype=float)
    t = np.asarray(t_hat, dtype=float)
    along = float(f @ t)
    normal_part = f - along * t
    lam = float(np.linalg.norm(normal_part))
    return lam, normal_part / lam, -along / lam
