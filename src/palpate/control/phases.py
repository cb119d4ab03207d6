"""Contact phases: from free space to contact and back (Remark 3.2, made a mode machine).

The paper assumes contact at ``t₀`` and a cold observer (``controller.startup = "paper"``:
one phase, ``CONTACT``, from the first sample). palpate's default start-up, ``"robust"``,
runs the same law (29)-(34) inside explicit phases, switched on the controller's own
estimates only:

``WARMUP``
    (every robust start, on the surface or off it) the observer (16)-(21) converges while a
    joint PID holds the start pose (free-motion law, Remark 3.4 step 2: ``Q̂x ≡ I``,
    ``λ_d = k_Fi = 0``): a cold observer's transient would read as a contact. After
    ``warmup_s``: ``CONTACT`` if the signed estimate ``Ĵ_φx f̂`` is above the detection
    threshold, else ``APPROACH`` along ``approach_direction``. With ``warmup_exit =
    "probe"`` always ``APPROACH``: at rest, the bias a model error puts into ``f̂`` reads
    as a push (5 % reads 0.57 N 3 cm off the surface), and only a motion into the surface
    tells the two apart.
``APPROACH`` / ``REAPPROACH``
    free motion along a line at ``approach_speed``, rest to rest with speed ramps of
    ``accel_time_s`` (the first one along ``approach_direction``, a re-approach after an
    unplanned lift-off along ``−Ĵ_φx`` and at speed from its start),
    until contact is *detected*: the estimated force ``f̂`` of eq. (22) pushing back against
    the motion by more than ``detect_threshold_N``, and by as much above its free-motion
    bias (a model error's, followed by a low-pass of ``bias_time_s``), for
    ``detect_persistence_s``
    (Remark 3.2; a line starts at the last reference, so the command stays continuous).
``CONTACT``
    the paper's law. Entering it is *bumpless*: the filter state ``x_a`` of (27) restarts at
    the measured tip, ``ΔF̄`` of (34) at 0, the planned path is translated so that it goes on
    from where the tool is, and ``λ_d`` is ramped from the current estimate to the planned
    one by a rest-to-rest quintic over ``ramp_time_s`` (with ``rebound_push`` > 0, from at
    least that times the planned one when the readings show the touch already rebounded:
    :func:`rebounded`, :func:`catch_rebound`). With ``normal_guess = "force"`` the
    first acquisition sets ``Ĵ_φx`` to the direction of the touch's push, ``f̂`` less its
    bias on the line. An *unplanned lift-off*, the signed estimate below
    ``liftoff_threshold_N`` while the planned force is above the detection threshold (the
    ramp over, no planned decrease), with the tool moved out along ``Ĵ_φx`` by
    ``liftoff_distance`` from where the push went or the push gone for
    ``liftoff_timeout_s``, for ``liftoff_persistence_s``, leads to ``REAPPROACH``. A
    *planned release*, the planned ``λ_d`` falling to 0, leads to ``RETREAT``. In
    ``CONTACT`` the integrand of (34) is clipped (``force_error_clip``).
``RETREAT``
    free motion ``retreat_distance`` along ``+Ĵ_φx``, then ``FREE``.
``FREE``
    free motion along the planned path on the estimated tangent plane lifted by
    ``retreat_distance`` (eq. (28) with ``x_a`` held there), until the planned ``λ_d``
    turns positive again: ``APPROACH`` along ``−Ĵ_φx``.

The normal estimator (24) runs only in ``CONTACT`` with the estimate above the lift-off
threshold: its gain ``γ/(λ̂ + ε)`` would otherwise turn ``Ĵ_φx`` toward noise, the very
normal a re-approach needs. The task clock, which times the planned path and ``λ_d``,
runs in ``CONTACT`` and ``FREE`` only: an approach takes as long as the surface is far.
"""

from __future__ import annotations

from enum import IntEnum, unique
from typing import Annotated, Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from palpate._jit import fused, inplace, linked
from palpate.control.planner import quintic
from palpate.small import dot


@unique
class Phase(IntEnum):
    """The contact phases (see the module docstring), by the codes of the log's ``phase``
    series. Members are integers: the kernels compare the buffers' ``int64`` phase with
    them as compile-time constants (the compiled code is that of plain integers), and
    ``Phase(code).label`` names a logged code."""

    CONTACT = 0
    WARMUP = 1
    APPROACH = 2
    REAPPROACH = 3
    RETREAT = 4
    FREE = 5
    RETURN = 6

    @property
    def label(self) -> str:
        """The phase's name in lower case, as logs and metrics write it (``"contact"``)."""
        return self.name.lower()


@unique
class Event(IntEnum):
    """What :func:`next_phase` returns: the switch the caller must act on at this sample."""

    NONE = 0
    ENTERED_CONTACT = 1
    ENTERED_FREE = 2
    LEFT_CONTACT = 3


# the members under their short names, as the kernels and callers use them
CONTACT, WARMUP, APPROACH, REAPPROACH, RETREAT, FREE, RETURN = Phase
NO_EVENT, ENTERED_CONTACT, ENTERED_FREE, LEFT_CONTACT = Event

PHASE_NAMES = tuple(p.label for p in Phase)
"""Names of the phases, indexed by their codes (the log's ``phase`` series)."""


class ContactSpec(BaseModel):
    """The ``[contact]`` table: how the robust start-up finds, keeps and leaves the surface.

    Used when ``controller.startup = "robust"`` (see :mod:`palpate.control.phases`).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    approach_direction: tuple[float, ...] | None = None  # task coordinates; None: −Ĵ_φx(t₀)
    approach_speed: Annotated[float, Field(gt=0, le=1.0)] = 0.02  # [m/s]
    # time a line takes to reach its speed, and to stop at its end (smoothsteps; 0: steps)
    accel_time_s: Annotated[float, Field(ge=0)] = 0.3  # [s]
    approach_max_distance: Annotated[float, Field(gt=0)] = 0.1  # [m], then the line ends
    detect_threshold_N: Annotated[float, Field(gt=0)] = 0.5
    liftoff_threshold_N: Annotated[float, Field(gt=0)] | None = None  # None: half the above
    detect_persistence_s: Annotated[float, Field(ge=0)] = 0.003
    # how long the signed estimate must stay below the lift-off threshold; None: as above
    liftoff_persistence_s: Annotated[float, Field(ge=0)] | None = None
    # 0.75 s: on 1e3-3e3 N/m the CRS arm's force overshot a 0.5 s ramp by 0.10-0.12
    # (docs/soft.md)
    ramp_time_s: Annotated[float, Field(gt=0)] = 0.75
    retreat_distance: Annotated[float, Field(ge=0)] = 0.01  # [m]
    # how far the tool must move out along Ĵ_φx, from where the push vanished, for a lift-off
    liftoff_distance: Annotated[float, Field(ge=0)] = 0.0005  # [m]
    # ... or how long the push must be gone wherever the tool is [s]
    liftoff_timeout_s: Annotated[float, Field(gt=0)] = 0.1
    warmup_s: Annotated[float, Field(ge=0)] = 0.2
    bias_time_s: Annotated[float, Field(gt=0)] = 0.2  # f̂'s free-motion bias, low-passed
    # ΔF̄ held after a touch (an approach's impact); None: palpate.scenarios.build's
    # default_impact_hold_s
    impact_hold_s: Annotated[float, Field(ge=0)] | None = None
    normal_guess: Literal["task", "force"] = "task"
    # how the warm-up ends: "estimate" reads contact off the signed estimate at rest (a
    # model error's bias in f̂ reads as a push there), "probe" always approaches, so that a
    # start in contact is found by the push against the motion, like one off the surface
    warmup_exit: Literal["estimate", "probe"] = "estimate"
    # the integrand λ̂ − λ_d of (34) clipped to ± this times max(λ_d, detect_threshold_N)
    force_error_clip: Annotated[float, Field(gt=0)] | None = 1.0  # None: not clipped
    # when the first approach line ends without a touch: back to its start, then again
    # along its direction turned by each of these angles in turn (planar arms) [deg]
    search_angles_deg: tuple[float, ...] = ()
    # the speed of the search's return to the start [m/s]; None: three times approach_speed
    search_return_speed: Annotated[float, Field(gt=0, le=1.0)] | None = None
    # the push that the switch into contact keeps: "dynamic" J_φ H⁻¹ τ (the rigid contact's
    # force), "row" J_φ τ; None: "dynamic" for a spatial arm, "row" otherwise (measured:
    # docs/contact.md)
    bumpless: Literal["dynamic", "row"] | None = None
    # where the ramp of λ_d starts at a touch: "estimate", λ̂ at the switch, or "push", the
    # push the command keeps there (the bumpless switch's, in λ_d instead of ΔF̄; with a
    # short impact_hold_s it lowered the overshoot on soft surfaces: docs/soft.md), or
    # "hold": as "estimate", and at the end of impact_hold_s the ramp restarts at λ̂ of
    # then, the torque unchanged (the touch's transient is the ramp's start, not an excess
    # on it); "hold_push": restarts at the command's push then (phases.rebase_ramp);
    # None: palpate.scenarios.build.DEFAULT_RAMP_FROM
    ramp_from: Literal["estimate", "push", "hold", "hold_push"] | None = None
    # a touch whose detection finds the tool this far [m] back out along the normal above
    # the lowest of its last readings on the line is a rebound: the ramp then starts at
    # the planned λ_d, which presses the tool back at once (phases.catch_rebound;
    # docs/soft.md). Above the readings' noise: a coarse encoder's count can move the
    # tool's reading by more
    rebound_height: Annotated[float, Field(gt=0)] = 5e-6
    # the ramp's start after a rebound, in the planned λ_d; 0 (the default): no catch (TOML
    # has no None). Off by default: on MuJoCo, touch-tapping's taps read as rebounds and
    # the catch lost contact 3 times, up to 0.12 s (docs/soft.md)
    rebound_push: Annotated[float, Field(ge=0, le=1.0)] = 0.0


class PhaseParams(NamedTuple):
    """Frozen phase parameters (``enabled`` False: the paper's single ``CONTACT`` phase)."""

    enabled: bool
    direction: np.ndarray  # (n,) unit approach direction (0 on angle rows)
    position_rows: np.ndarray  # (n,) 1.0 on position rows, 0.0 on angle rows
    speed: float  # [m/s]
    return_speed: float  # [m/s] of a search's return
    accel_time: float  # [s] to reach it on a line
    max_distance: float  # [m]
    detect: float  # [N]
    release: float  # [N]
    persistence: float  # [s] of a detection
    liftoff_persistence: float  # [s] of a lift-off
    liftoff_distance: float  # [m] out along Ĵ_φx from where the push vanished
    liftoff_timeout: float  # [s] with the push gone, a lift-off wherever the tool is
    ramp_time: float  # [s]
    retreat_distance: float  # [m]
    warmup: float  # [s]
    normal_from_force: bool
    impact_hold: float  # [s] after a touch during which ΔF̄ of (34) is held
    bias_rate: float  # [1/s] of the low-pass that follows f̂'s bias on a line
    bumpless_dynamic: bool  # the switch into contact keeps J_φ H⁻¹ τ (else J_φ τ)
    probe: bool  # the warm-up always ends in an approach (warmup_exit = "probe")
    error_clip: float  # the integrand of (34) within ± error_clip · max(λ_d, detect)
    search: np.ndarray  # (k, n) the directions of the search's approaches, in turn
    ramp_from: int = 0  # RAMP_*: where the ramp of λ_d starts (contact.ramp_from)
    # the height [m] the tool must be back out along Ĵ_φx at the switch, above the lowest of
    # its last readings on the line, for the touch to be a rebound (inf: never, no catch)
    rebound_height: float = np.inf
    rebound_push: float = 1.0  # the ramp's start after a rebound, in planned λ_d


RAMP_ESTIMATE, RAMP_PUSH, RAMP_HOLD, RAMP_HOLD_PUSH = 0, 1, 2, 3
"""``PhaseParams.ramp_from``, the codes of ``contact.ramp_from``: the ramp starts at λ̂ at
the switch ("estimate"), or at the switch's push (``RAMP_PUSH``, :func:`ramp_from_push`),
or at λ̂ and restarts when the impact hold ends at λ̂ (``RAMP_HOLD``) or at the command's
push (``RAMP_HOLD_PUSH``), :func:`rebase_ramp`; the codes from ``RAMP_HOLD`` on restart."""

RAMP_FROM_CODES = {"estimate": RAMP_ESTIMATE, "push": RAMP_PUSH, "hold": RAMP_HOLD,
                   "hold_push": RAMP_HOLD_PUSH}
"""``contact.ramp_from`` to its code."""


class PhaseBuffers(NamedTuple):
    """The phase machine's state (scalars as arrays of shape (1,), updated in place)."""

    phase: np.ndarray  # (1,) int64 phase code
    task_k: np.ndarray  # (1,) int64 samples of task clock
    since: np.ndarray  # (1,) time in the phase [s]
    persist: np.ndarray  # (1,) time the switching condition has held [s]
    lam0: np.ndarray  # (1,) estimate at the switch into CONTACT (start of the ramp)
    lam_prev: np.ndarray  # (1,) planned λ_d of the previous sample
    acquisitions: np.ndarray  # (1,) int64 switches into CONTACT so far
    line0: np.ndarray  # (n,) start of the approach / retreat line
    line_dir: np.ndarray  # (n,) its unit direction
    offset: np.ndarray  # (n,) translation of the planned path
    f0: np.ndarray  # (n,) f̂'s bias in free motion on a line (low-passed)
    hold: np.ndarray  # (1,) time after the switch into CONTACT with ΔF̄ of (34) held [s]
    low: np.ndarray  # (1,) the tool's height along Ĵ_φx where the push went (NaN: it has not)
    low_for: np.ndarray  # (1,) how long the push has been gone [s]
    attempt: np.ndarray  # (1,) int64: the search's approaches started so far
    trail: np.ndarray  # (TRAIL, n) the tool at the last readings on a line (NaN: none)
    trail_k: np.ndarray  # (1,) int64 readings kept so far (the next row: modulo TRAIL)
    rise: np.ndarray  # (1,) at the switch, the height above their lowest (NaN: not kept)


def disabled(n: int) -> PhaseParams:
    """The paper's start-up: no phases."""
    rows = np.zeros(n)
    return PhaseParams(False, rows, rows, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                       0.0, 0.0, False, 0.0, 0.0, False, False, np.inf, np.zeros((0, n)))


def initial_buffers(phase: int, x0: np.ndarray, direction: np.ndarray) -> PhaseBuffers:
    """Phase state at ``t₀`` in ``phase``, a line (if any) starting at the tip ``x0``."""
    n = x0.shape[0]
    return PhaseBuffers(np.array([phase], dtype=np.int64), np.zeros(1, dtype=np.int64),
                        np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1),
                        np.zeros(1, dtype=np.int64), np.array(x0, dtype=float),
                        np.array(direction, dtype=float), np.zeros(n), np.zeros(n),
                        np.zeros(1), np.full(1, np.nan), np.zeros(1),
                        np.zeros(1, dtype=np.int64), np.full((TRAIL, n), np.nan),
                        np.zeros(1, dtype=np.int64), np.full(1, np.nan))


def copy_buffers(S: PhaseBuffers) -> PhaseBuffers:
    """An independent copy of ``S``."""
    return PhaseBuffers(*(a.copy() for a in S))


@linked
def start_line(S, x, direction, sign, phase, f_hat, n):
    """Enter a line phase at ``x`` (the last reference: the command stays continuous) along
    ``sign · direction`` (position rows, normalized); ``f̂`` of now starts the bias."""
    norm2 = 0.0
    for i in range(n):
        norm2 += direction[i] * direction[i]
    scale = sign / np.sqrt(norm2)
    for i in range(n):
        S.line0[i] = x[i]
        S.line_dir[i] = scale * direction[i]
        S.f0[i] = f_hat[i]
    S.phase[0] = phase
    S.since[0] = 0.0
    S.persist[0] = 0.0
    S.trail_k[0] = 0  # the trail starts with the line's next reading


@fused
def _speed_ramp(speed, accel_time, t):
    """Distance and speed ``t`` into a smoothstep from rest to ``speed`` over
    ``accel_time``."""
    u = t / accel_time
    return (speed * accel_time * u * u * u * (1.0 - 0.5 * u),
            speed * u * u * (3.0 - 2.0 * u))


@fused
def line_progress(speed, accel_time, t, length):
    """Distance and speed along a line of ``length`` at time ``t`` from its start, rest to
    rest: the speed rises to ``speed`` by a smoothstep over ``accel_time``, and falls by
    its mirror image to stop at ``length`` (a shorter line never reaches ``speed``). A
    step in the reference's speed would shake ``f̂`` by more than a touch does (1.3 N at
    2 cm/s on the CRS arm), and the estimate would read a contact. ``accel_time`` 0: at
    ``speed`` from the start."""
    if accel_time <= 0.0:  # at speed from the start (a re-approach), a stop at the end
        s = speed * t
        return (length, 0.0) if s >= length else (s, speed)
    v = min(speed, length / accel_time)
    if v <= 0.0:  # no line (the warm-up holds its start)
        return 0.0, 0.0
    total = length / v + accel_time
    if t >= total:
        return length, 0.0
    if t > total - accel_time:
        s, sd = _speed_ramp(v, accel_time, total - t)
        return length - s, sd
    if t < accel_time:
        return _speed_ramp(v, accel_time, t)
    return v * (t - 0.5 * accel_time), v


@fused
def line_motion(P, phase):
    """``(speed, accel_time)`` of the line of ``phase``: the warm-up holds its start; a
    re-approach chases a tool that has left the surface, at speed from its start; a
    search's return runs back along a line the tool has just found free, at
    ``return_speed``; every other line at ``approach_speed``, rest to rest."""
    if phase == WARMUP:
        return 0.0, P.accel_time
    if phase == REAPPROACH:
        return P.speed, 0.0
    if phase == RETURN:
        return P.return_speed, P.accel_time
    return P.speed, P.accel_time


@linked
def line_ended(P, S, length):
    """True once the current line has run its ``length``."""
    speed, accel_time = line_motion(P, S.phase[0])
    s, v = line_progress(speed, accel_time, S.since[0], length)
    return s >= length and v == 0.0


@inplace
def line_reference_into(S, speed, accel_time, length, x_d, xd_d, n):
    """The line phases' reference: ``x_d = line0 + dir · s``, ``ẋ_d = dir · ṡ`` with ``s``
    of :func:`line_progress`."""
    s, v = line_progress(speed, accel_time, S.since[0], length)
    for i in range(n):
        x_d[i] = S.line0[i] + s * S.line_dir[i]
        xd_d[i] = v * S.line_dir[i]


@fused
def moved_out(S, P, T, J_hat, x, pushless, n):
    """True while the push is gone (``pushless``) and the tool has moved out along
    ``Ĵ_φx`` by ``liftoff_distance`` from where it went, or it has been gone for
    ``liftoff_timeout`` (a pull that the estimate read as a push has moved the tool out
    before); ``S.low`` keeps that height, ``S.low_for`` how long."""
    height = _height(J_hat, P.position_rows, x, n)
    if not pushless:
        S.low[0] = np.nan
        S.low_for[0] = 0.0
        return False
    if np.isnan(S.low[0]):
        S.low[0] = height
    S.low_for[0] += T
    return (height - S.low[0] >= P.liftoff_distance
            or S.low_for[0] >= P.liftoff_timeout - 0.5 * T)


@fused
def force_error(P, lam_hat, lam_d):
    """The integrand ``Δλ̄ = λ̂ − λ_d`` of (34), clipped to ``± error_clip · max(λ_d,
    detect)``: a force far off the demand (the weight that lands on the surface at a touch,
    an impact) is corrected at a bounded rate, where the full error would drive the
    force through zero before the estimate, which lags it, shows the overshoot."""
    cap = P.error_clip * max(lam_d, P.detect)
    return min(max(lam_hat - lam_d, -cap), cap)


@fused
def persisted(S, condition, T, persistence):
    """Accumulate how long ``condition`` has held; True once for ``persistence``."""
    if condition:
        S.persist[0] += T
    else:
        S.persist[0] = 0.0
    return condition and S.persist[0] >= persistence - 0.5 * T


@fused
def ramp_fraction(S, ramp_time):
    """How far the ramp of ``λ_d`` has gone at the phase's time ``S.since``: its
    rest-to-rest quintic, from 0 at the switch to 1 at ``ramp_time``."""
    s, _ = quintic(S.since[0], 0.0, ramp_time, 0.0, 1.0)
    return s


@fused
def ramped_force(S, ramp_time, lam_planned):
    """``λ_d`` of a ``CONTACT`` phase: from the estimate at the switch to the plan by a
    rest-to-rest quintic over ``ramp_time`` (:func:`ramp_fraction`)."""
    return S.lam0[0] + (lam_planned - S.lam0[0]) * ramp_fraction(S, ramp_time)


@fused
def ramp_from_push(S, J_phi, kFi, dF, n):
    """Move the push that the bumpless switch put into ``ΔF̄`` (``dF``) into the start of
    the ramp of ``λ_d``, ``S.lam0``; returns the ``ΔF̄`` left (0 unless the push is a pull).

    Along ``Ĵ_φᵀ`` (29) applies ``Ĵ_φ⁺ (−‖Ĵ_φ‖² λ_d + k_Fi ΔF̄)``: the command's push is
    ``λ_d − k_Fi ΔF̄ / ‖Ĵ_φ‖²`` either way, and the torque does not change. But ΔF̄ is held
    after an approach's touch, so that a push above ``λ̂`` at the switch (λ̂ lags the
    impact's force by tens of milliseconds) stays on top of the whole ramp: measured, the
    force's overshoot after the touch (``docs/soft.md``). Ramped from the push, the force
    follows the ramp to the planned ``λ_d``."""
    if kFi <= 0.0:
        return dF
    norm2 = dot(J_phi, J_phi, n)
    push = S.lam0[0] - kFi * dF / norm2
    S.lam0[0] = max(push, 0.0)
    return (S.lam0[0] - push) * norm2 / kFi


REBOUND_SPEED = 0.25
"""The speed in and out, in the approach speed, of the turn of a rebounding impact
(measured at 1 cm/s: a rebound turns from 8-10 mm/s in to 3.2-3.8 mm/s out within two
readings, the UR5 on 1e5 N/m from 3.5 in to 0.3 out over four)."""

TRAIL = 32
"""Readings of the tool kept on a line (``PhaseBuffers.trail``): 32 ms at T = 1 ms, longer
than the 7-11 ms from an impact to its detection (measured: ``docs/soft.md``)."""


@fused
def keep_reading(S, x, n):
    """Keep the reading ``x`` of the tool in the line's trail (its oldest row replaced)."""
    row = S.trail_k[0] % TRAIL
    for i in range(n):
        S.trail[row, i] = x[i]
    S.trail_k[0] += 1


@fused
def _height(J_hat, rows, x, n):
    """``x`` along ``Ĵ_φx`` on the position rows."""
    h = 0.0
    for i in range(n):
        h += J_hat[i] * rows[i] * x[i]
    return h


@fused
def rise_above_trail(S, J_hat, x, rows, v_min, T, n):
    """The height of ``x`` out along ``Ĵ_φx`` (position rows) above the lowest reading of
    the trail when the trail shows an impact that rebounded: the tool's speed along
    ``Ĵ_φx`` turned from in to out, each faster than ``v_min``, within two readings (an
    impact falls inside a sample); 0 without one. A compliant surface also turns the tool
    back while it presses on it, but over half its period, tens of milliseconds at
    1e5 N/m (measured: with the rise alone as the test, the UR5 at 1e5 N/m read a rebound
    and the catch overshot λ_d by 0.13)."""
    kept = min(S.trail_k[0], TRAIL)
    start = S.trail_k[0] - kept
    low = np.inf
    h1 = h2 = h3 = np.nan  # the last three heights before the current one, newest first
    turned = False
    for k in range(kept + 1):
        h = _height(J_hat, rows, x, n) if k == kept else _height(
            J_hat, rows, S.trail[(start + k) % TRAIL], n)
        low = min(low, h)
        if (h - h1) / T > v_min and (h2 - h3) / T < -v_min:
            turned = True
        h1, h2, h3 = h, h1, h2
    return h1 - low if turned else 0.0


@fused
def rebounded(P, S):
    """True at the switch into ``CONTACT`` of an approach's touch (``S.hold`` > 0) when the
    tool is back out along ``Ĵ_φx`` by more than ``rebound_height`` above the lowest of its
    last readings on the line after an impact that turned it back within two readings
    (``S.rise``, :func:`rise_above_trail`): it touched and bounced off, and the estimate's
    detection, which lags the impact's impulse by 7-11 ms, came in its flight (measured:
    ``docs/soft.md``). Along the normal, not the line: the tool in flight can still advance
    along the line, sliding along the surface it left, and a detection at the top of the
    flight sees no speed."""
    return S.hold[0] > 0.0 and S.rise[0] > P.rebound_height


@fused
def catch_rebound(S, J_phi, kFi, dF, lam_planned, n):
    """The switch after a rebound: the push that the bumpless switch put into ``ΔF̄`` moves
    into the ramp's start (:func:`ramp_from_push`), which then rises to at least
    ``lam_planned`` (the planned ``λ_d`` times ``rebound_push``); returns the ``ΔF̄`` left.

    The tool in flight is pressed back at once (the bumpless push, a few newtons, lets a
    bounce of 3 mm/s fly 25 ms or longer), and the surface it lands on is a rigid one (a
    soft one does not rebound before the detection): the force there is the push, at most
    ``λ_d``."""
    dF = ramp_from_push(S, J_phi, kFi, dF, n)
    S.lam0[0] = max(S.lam0[0], lam_planned)
    return dF


@fused
def hold_ends(S, T):
    """True at the one sample of ``CONTACT`` where the impact hold of ΔF̄ ends (never after
    a hold of 0, a start in contact, whose estimate is settled, nor at the switch)."""
    return (S.hold[0] > 0.0 and S.since[0] > 0.0
            and S.hold[0] - 0.5 * T <= S.since[0] < S.hold[0] + 0.5 * T)


@inplace
def rebase_ramp(S, ramp_time, lam_planned, start, J_phi, kFi, dF, n):
    """Restart the ramp of ``λ_d`` at ``start`` (the estimate λ̂, ``ramp_from = "hold"``, or
    the command's push, ``"hold_push"``) at the end of the impact hold, the torque
    unchanged; returns ``(λ_d, ΔF̄)`` of now.

    Along ``Ĵ_φᵀ`` (29) pushes ``λ_d − k_Fi ΔF̄ / ‖Ĵ_φ‖²`` plus what the position loop
    adds there: after an approach's touch the latter holds the tool against its slide
    along the surface, a push that builds in tens of milliseconds after the switch, rides
    on top of the whole ramp, and the integral of (34), which the hold keeps off, removes
    only at its own rate (measured: ``docs/soft.md``). Here ``λ_d`` jumps to ``start`` and
    ``ΔF̄`` by as much (in push), so the torque of (29) is the same, the force error of (34)
    is that of ``start``, and the ramp's remaining part (its quintic's shape, rescaled so
    that it reaches ``lam_planned`` at ``ramp_time`` as before) starts at the force the
    touch left."""
    s = ramp_fraction(S, ramp_time)
    before = S.lam0[0] + (lam_planned - S.lam0[0]) * s
    if kFi <= 0.0 or s >= 1.0:
        return before, dF
    target = max(start, 0.0)
    S.lam0[0] = (target - lam_planned * s) / (1.0 - s)
    norm2 = dot(J_phi, J_phi, n)
    return target, dF + (target - before) * norm2 / kFi


@fused
def set_direction_from(J_hat, f_hat, f0, rows, n):
    """``Ĵ_φx`` to the unit direction of the touch's push ``f̂ − f0`` on the position rows
    (first acquisition with ``normal_guess = "force"``). ``f0`` is ``f̂``'s free-motion bias
    on the approach line (zero from the warm-up), a model error's share of ``f̂``, which
    at a touch of a few newtons can turn the direction by tens of degrees."""
    norm2 = 0.0
    for i in range(n):
        norm2 += (rows[i] * (f_hat[i] - f0[i])) ** 2
    if norm2 > 0.0:
        scale = 1.0 / np.sqrt(norm2)
        for i in range(n):
            J_hat[i] = rows[i] * (f_hat[i] - f0[i]) * scale


@inplace
def next_phase(P, S, T, J_hat, x, x_ref, f_hat, lam_signed, lam_planned, n):
    """Advance the phase machine by one sample; returns :data:`ENTERED_CONTACT` or
    :data:`ENTERED_FREE` when that phase was just entered (the caller then restarts the
    path there, see the module docstring), :data:`LEFT_CONTACT` when ``CONTACT`` was just
    left (the caller hands the force loop's push to the position loop), else
    :data:`NO_EVENT` (members of :class:`Event`, returned as ``int64``).

    ``lam_signed = Ĵ_φx f̂`` is the estimate at this sample, ``lam_planned`` the planned
    ``λ_d`` at the task clock, ``x`` the tool at the reading, ``x_ref`` the last reference,
    where a new line starts. On a line, contact is the surface pushing back against the
    motion: ``−dir · f̂``. In contact, a lift-off is the push gone and the tool moved out:
    an estimate's undershoot in a force transient, with the tool still on the surface, is
    none.
    """
    phase = S.phase[0]
    entered = False
    event = NO_EVENT
    if phase == WARMUP:
        if S.since[0] >= P.warmup - 0.5 * T:
            if lam_signed >= P.detect and not P.probe:
                entered = True
            else:
                start_line(S, x_ref, P.direction, 1.0, APPROACH, f_hat, n)
    elif phase == APPROACH or phase == REAPPROACH:
        # the push, and the push above f̂'s free-motion bias (a model error's, which drifts
        # slowly with the pose while a touch builds up in milliseconds): both must show
        against = 0.0
        above_bias = 0.0
        for i in range(n):
            against -= S.line_dir[i] * f_hat[i]
            above_bias -= S.line_dir[i] * (f_hat[i] - S.f0[i])
            S.f0[i] += T * P.bias_rate * (f_hat[i] - S.f0[i])
        if persisted(S, min(against, above_bias) >= P.detect, T, P.persistence):
            entered = True
        elif (phase == APPROACH and S.acquisitions[0] == 0
              and S.attempt[0] < P.search.shape[0] and line_ended(P, S, P.max_distance)):
            # the surface is not along this line: back to its start for the next direction
            start_line(S, x_ref, S.line_dir, -1.0, RETURN, f_hat, n)
    elif phase == RETURN:
        if line_ended(P, S, P.max_distance):
            start_line(S, x_ref, P.search[S.attempt[0]], 1.0, APPROACH, f_hat, n)
            S.attempt[0] += 1
    elif phase == CONTACT:
        if lam_planned <= 0.0 < S.lam_prev[0]:
            start_line(S, x_ref, J_hat, 1.0, RETREAT, f_hat, n)
            event = LEFT_CONTACT
        # not during the ramp nor a planned decrease, which the force may lag
        elif persisted(S, moved_out(S, P, T, J_hat, x, lam_signed < P.release
                                    and lam_planned > P.detect
                                    and lam_planned >= S.lam_prev[0]
                                    and S.since[0] >= P.ramp_time, n), T,
                       P.liftoff_persistence):
            start_line(S, x_ref, J_hat, -1.0, REAPPROACH, f_hat, n)
            event = LEFT_CONTACT
    elif phase == RETREAT:
        if line_ended(P, S, P.retreat_distance):
            S.phase[0] = FREE
            S.since[0] = 0.0
            event = ENTERED_FREE
    elif phase == FREE:
        if lam_planned > 0.0:
            start_line(S, x_ref, J_hat, -1.0, APPROACH, f_hat, n)
    if entered:
        # an approach ends in an impact, whose transient in λ̂ must not wind ΔF̄ up; the
        # warm-up's estimate is settled, and ΔF̄ corrects its offset during the ramp
        S.hold[0] = 0.0 if phase == WARMUP else P.impact_hold
        S.phase[0] = CONTACT
        S.since[0] = 0.0
        S.persist[0] = 0.0
        S.lam0[0] = max(lam_signed, 0.0)
        S.low[0] = np.nan
        S.low_for[0] = 0.0
        if P.normal_from_force and S.acquisitions[0] == 0:
            set_direction_from(J_hat, f_hat, S.f0, P.position_rows, n)
        if P.rebound_height < np.inf:  # for rebounded, along the normal just set
            S.rise[0] = rise_above_trail(S, J_hat, x, P.position_rows,
                                         REBOUND_SPEED * P.speed, T, n)
        S.acquisitions[0] += 1
        event = ENTERED_CONTACT
    if P.rebound_height < np.inf and (phase == APPROACH or phase == REAPPROACH):
        keep_reading(S, x, n)
    S.lam_prev[0] = lam_planned
    return event
