"""Metrics of a run (a public contract: the keys below are stable).

Ground truth enters here, never the controller: the true contact force λ, the true normal
``J_φx`` and the true joint velocity are compared with the controller's estimates.

Impact (a tool that arrives on the surface from free space during the run; a run that
starts in contact and keeps it has none, and both keys are None):

* ``impact_impulse_Ns`` — rigid plant: the impulse of the first impact, the first nonzero
  ``Log.impulse`` (the inelastic impact map's ``|J_φ q̇⁻| / (J_φ H⁻¹ J_φᵀ)``); None on
  MuJoCo, whose soft contact has no impulsive force (its ``Log.impulse`` is ``∫ λ dt``).
* ``impact_peak_force_N`` — the largest logged λ within :data:`IMPACT_WINDOW_S` of the
  first contact sample (rigid: the sample of the first impact; MuJoCo: the first sample
  with λ > 0 after one with λ ≤ 0).

Soft surfaces (``surface.stiffness``, :mod:`palpate.sim.soft_contact`): the rigid plant
family has no impact map there (its force is a spring's), so its first contact is read off
the force and ``impact_impulse_Ns`` is None, as on MuJoCo. ``force_overshoot_rel``
(:func:`force_overshoot`) is dimensionless.
"""

from __future__ import annotations

import numpy as np

import palpate
from palpate import palpation, sim
from palpate.control import phases
from palpate.robots import chain
from palpate.sim import rigid, soft_contact
from palpate.status import Outcome, Status

LOSS_MIN_S = 0.010
"""A separation shorter than this is not counted as a contact loss (``contact_losses``)."""

SETTLE_BAND = 0.05
"""``time_to_force_settle_s``: |λ − λ_d| within this fraction of λ_d for good."""
IMPACT_WINDOW_S = 0.05  # after the first contact sample: where the impact's peak force is


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise angle between two arrays of vectors in degrees: ``2 atan2(‖â − b̂‖, ‖â + b̂‖)``.

    Accurate near 0° and 180°, where ``arccos`` of a dot product is not.
    """
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(a - b, axis=-1),
                                       np.linalg.norm(a + b, axis=-1)))


def joints_outside_limits(robot, q: np.ndarray) -> list[str]:
    """Names of the joints that leave their published position limits anywhere in ``q``
    (a NaN counts as outside: a run that diverged did not stay within its limits)."""
    lo, hi = robot.position_limits[:, 0], robot.position_limits[:, 1]
    inside = (q >= lo) & (q <= hi)
    outside = np.any(~inside, axis=0) if len(q) else np.zeros(robot.n, bool)
    return [name for name, out in zip(robot.joint_names, outside, strict=True) if out]


def _rms(values: np.ndarray) -> float:
    if values.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean(values**2)))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index pairs of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def phase_metrics(log, T: float, detect_N: float, enabled: bool) -> dict:
    """Metrics of the contact phases (:mod:`palpate.control.phases`) from the log.

    * ``phase_transitions``: ``[t, from, to]`` for every switch of the controller's phase;
    * ``phase_time_s``: time spent in each phase;
    * ``acquisitions``: switches into ``contact`` (a start in contact with the paper's
      start-up counts as one at ``t₀``);
    * ``contact_losses``: unplanned separations (true λ = 0) longer than
      :data:`LOSS_MIN_S` after the first true touch (a sample whose impact rebounds,
      an impulse with λ = 0 after it, counts as touching): the bounces between the touch and
      its detection (the first acquisition), and after it those that begin while the
      controller is in ``contact`` and (with the phases) commands more than the detection
      threshold;
    * ``longest_contact_loss_s``: the longest of them (inf when still open at the end);
    * ``detection_latency_s``: from the first true touch of a start off the surface to the
      first acquisition;
    * ``time_to_force_settle_s``: the time after which |λ − λ_d| < 5 % of λ_d for good,
      on the samples in ``contact`` with λ_d > 0, and ``rms_force_error_after_settle_N``
      the RMS of λ − λ_d on those samples after it; ``rms_force_error_after_settle_rel``
      that RMS over the mean λ_d of the same samples (the issue's "% of λ_d", which the
      run's mean λ_d understates when an approach takes part of the run).
    """
    phase = log.phase.astype(np.int64)
    t = log.t
    if not len(t):
        return {}
    switches = np.flatnonzero(np.diff(phase)) + 1
    transitions = [[float(t[i]), phases.PHASE_NAMES[phase[i - 1]], phases.PHASE_NAMES[phase[i]]]
                   for i in switches]
    time_in = {name: float(np.sum(phase == code) * T)
               for code, name in enumerate(phases.PHASE_NAMES) if np.any(phase == code)}
    entries = [i for i in switches if phase[i] == phases.CONTACT]
    if phase[0] == phases.CONTACT:
        entries = [0, *entries]
    first = entries[0] if entries else len(t)
    touching = log.lam > 0.0
    # an impact that rebounds leaves an impulse and λ = 0 after it: the tool touched
    rebounds = np.zeros_like(touching)
    rebounds[:-1] = (log.impulse[:-1] > 0.0) & ~touching[1:]
    touched = touching | rebounds
    touch = int(np.argmax(touched)) if np.any(touched) else len(t)
    losses = 0
    longest = 0.0
    for start, stop in _runs(~touched):
        if start <= touch or (stop - start) * T < LOSS_MIN_S - 0.5 * T:
            continue
        # before the detection a separation is a bounce (nothing planned one yet)
        planned = start > first and (phase[start - 1] != phases.CONTACT or (
            enabled and not log.lam_d[start - 1] > detect_N))
        if not planned:
            losses += 1
            # a separation still open at the end has not been recovered from
            longest = max(longest, float("inf") if stop == len(t) else (stop - start) * T)
    latency = None
    if not touched[0] and touch < len(t) and entries:  # from a rebounding impact too
        latency = float(t[first] - t[touch])
    in_contact = (phase == phases.CONTACT) & (log.lam_d > 0.0)
    err = np.abs(log.lam - log.lam_d)
    bad = np.flatnonzero(in_contact & ~(err < SETTLE_BAND * log.lam_d))
    good_after = np.flatnonzero(in_contact)
    settle = None
    rms_after = float("nan")
    rms_rel = float("nan")
    if good_after.size:
        later = good_after[good_after > bad[-1]] if bad.size else good_after
        if later.size:
            settle = float(t[later[0]])
            rms_after = _rms((log.lam - log.lam_d)[later])
            rms_rel = rms_after / float(np.mean(log.lam_d[later]))
    return {
        "force_overshoot_rel": force_overshoot(log, T, entries),
        "phase_transitions": transitions,
        "phase_time_s": time_in,
        "acquisitions": len(entries),
        "contact_losses": int(losses),
        "longest_contact_loss_s": longest if losses else None,
        "detection_latency_s": latency,
        "time_to_force_settle_s": settle,
        "rms_force_error_after_settle_N": rms_after,
        "rms_force_error_after_settle_rel": rms_rel,
    }


SLIDING_SPEED = 5e-3
"""[m/s] true tool speed above which a sample in contact counts as sliding."""
REST_SPEED = 1e-3
"""[m/s] true tool speed below which a sample in contact counts as at rest ..."""
REST_MIN_S = 0.1
"""[s] ... when it stays so this long (``normal_angle_drift_at_rest_deg``)."""


def tool_speed(x: np.ndarray, position_rows: list[int], T: float) -> np.ndarray:
    """The true tool point's speed [m/s] per sample, from the logged task coordinates'
    position rows (central differences inside, one-sided at the ends)."""
    if len(x) < 2:
        return np.zeros(len(x))
    return np.linalg.norm(np.gradient(x[:, position_rows], T, axis=0), axis=1)


def friction_angle_metrics(angle: np.ndarray, speed: np.ndarray, touching: np.ndarray,
                           after: np.ndarray, T: float) -> dict:
    """The normal estimate's error while sliding and at rest (issue 22; ground truth).

    * ``rms_normal_angle_error_sliding_deg``: RMS of the normal angle error over the
      samples after the settling time in contact with tool speed > :data:`SLIDING_SPEED`;
    * ``max_normal_angle_error_at_rest_deg``: its largest value at rest (after the settling
      time, in contact, speed < :data:`REST_SPEED` for :data:`REST_MIN_S` or longer);
    * ``normal_angle_drift_at_rest_deg``: the largest increase over the error at the moment
      the tool came to rest (the first sample of each such rest), 0 when it only decreased.

    None where no sample qualifies.
    """
    sliding = after & touching & (speed > SLIDING_SPEED)
    resting = after & touching & (speed < REST_SPEED)
    worst = drift = None
    for start, stop in _runs(resting):
        if (stop - start) * T < REST_MIN_S - 0.5 * T:
            continue
        seg = angle[start:stop]
        worst = max(worst or 0.0, float(seg.max()))
        drift = max(drift or 0.0, float(seg.max() - seg[0]))
    return {
        "rms_normal_angle_error_sliding_deg": _rms(angle[sliding]),
        "max_normal_angle_error_at_rest_deg": worst,
        "normal_angle_drift_at_rest_deg": drift,
    }


OVERSHOOT_WINDOW_S = 0.5
"""``force_overshoot_rel``: the window after each detected touch [s]."""


def force_overshoot(log, T: float, entries: list[int]) -> float | None:
    """``force_overshoot_rel``: ``(max λ − λ_d)/λ_d`` in the :data:`OVERSHOOT_WINDOW_S`
    after each detected touch (a switch into ``contact``; the start with the paper's
    start-up), the largest over the run; ``λ_d`` is the largest desired force in the
    window (a ramp's target). None without a touch with λ_d > 0 in its window."""
    worst = None
    span = round(OVERSHOOT_WINDOW_S / T)
    for i in entries:
        window = slice(i, min(i + span + 1, len(log.t)))
        lam_d = float(np.max(log.lam_d[window]))
        if lam_d > 0.0:
            over = (float(np.max(log.lam[window])) - lam_d) / lam_d
            worst = over if worst is None else max(worst, over)
    return worst


STIFFNESS_AFTER_S = 1.0
"""``median_stiffness_error_rel``: from this long after the first detected touch [s]."""


def median_stiffness_error(C, log, T: float, tip_position) -> float | None:
    """``median_stiffness_error_rel``: the median of ``|k̂ − k|/k`` over the contact samples
    (λ > 0, phase ``contact``) from :data:`STIFFNESS_AFTER_S` after the first detected
    touch, k that of the contact law ``C`` (:mod:`palpate.sim.soft_contact`) at the true
    tool point ``tip_position(q)``. None on a rigid surface, without the stiffness stage or
    without such samples."""
    if not soft_contact.is_soft(C) or not np.any(np.isfinite(log.k_hat)):
        return None
    contact = log.phase.astype(np.int64) == phases.CONTACT
    if not np.any(contact):
        return None
    start = int(np.argmax(contact)) + round(STIFFNESS_AFTER_S / T)
    idx = np.flatnonzero(contact & (log.lam > 0.0) & np.isfinite(log.k_hat))
    idx = idx[idx >= start]
    if not idx.size:
        return None
    if C.code.shape[0] == 0:
        k = np.full(idx.size, C.stiffness)
    else:
        k = np.array([soft_contact.stiffness_at(C, tip_position(log.q[i])) for i in idx])
    return float(np.median(np.abs(log.k_hat[idx] - k) / k))


def _finite_or_none(value: float):
    return value if np.isfinite(value) else None


def first_impact(log, impulsive: bool) -> int | None:
    """The sample of the first arrival on the surface from free space, or None.

    Parameters
    ----------
    log : palpate.loop.Log
        The run's log.
    impulsive : bool
        The impact is the impact map's impulse (:func:`palpate.sim.impulsive`, the rigid
        plant on a rigid surface); else it is read off the force (the first ``λ_k > 0``
        with ``λ_{k−1} ≤ 0``).

    Returns
    -------
    int or None
    """
    if impulsive:
        hits = np.flatnonzero(log.impulse > 0.0)
    else:
        lam = log.lam
        hits = np.flatnonzero((lam[1:] > 0.0) & ~(lam[:-1] > 0.0)) + 1
    return int(hits[0]) if hits.size else None


def _impact_metrics(log, impulsive: bool) -> tuple[float | None, float | None]:
    """``(impact_impulse_Ns, impact_peak_force_N)`` (see the module docstring)."""
    k = first_impact(log, impulsive)
    if k is None:
        return None, None
    window = (log.t >= log.t[k]) & (log.t <= log.t[k] + IMPACT_WINDOW_S)
    peak = float(np.max(log.lam[window]))
    return (float(log.impulse[k]) if impulsive else None), peak


def tool_axes(built, q: np.ndarray) -> np.ndarray:
    """World tool axes ``R(q) a_tool`` (K, 3) of a spatial arm at the true joint positions
    ``q`` (K, n) (``spatial.tool_axis`` in the tool frame)."""
    axis = np.asarray(built.scenario.spatial.tool_axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.array([chain.tip_rotation(built.robot.params, qk) @ axis for qk in q])


def tool_axis_angle_deg(built, log) -> np.ndarray:
    """``tool_axis_angle_error_deg`` per sample: the angle between a spatial arm's tool
    axis and the inward true normal ``−n`` (where the tool points when normal to the
    surface)."""
    return angle_between_deg(tool_axes(built, log.q), -log.normal)


def compute_metrics(result, *, wall_time_s: float, plant: str) -> dict:
    """All metrics of a :class:`palpate.run.RunResult`."""
    built = result.built
    sc = built.scenario
    log = result.log
    settle = sc.settle_time_s
    after = log.t >= settle
    position_rows = [r for r, c in enumerate(built.robot.params.task_rows) if c < 3]
    pos_err = np.linalg.norm((log.x - log.x_d)[:, position_rows], axis=1)
    angle = angle_between_deg(log.J_hat, log.normal) if len(log.t) else np.zeros(0)
    lost = bool(result.status == Status.LOST_CONTACT or (len(log.lam) and log.lam.min() < 0))
    after_angle = angle[after]
    # a soft surface has no impact map: its first impact is read off the force, as MuJoCo's
    impulse, peak = _impact_metrics(
        log, sim.impulsive(plant) and sc.surface.stiffness is None)
    stops = log.stop[log.stop > 0]
    metrics = {
        "status": Outcome.of(result.ok).value,  # stored as the plain string
        "message": result.message,
        "settle_time_s": settle,
        "rms_position_error_m": _rms(pos_err[after]),
        "max_position_error_m": float(pos_err[after].max()) if after.any() else float("nan"),
        "rms_force_error_N": _rms((log.lam - log.lam_d)[after]),
        "rms_force_estimation_error_N": _rms((log.lam_hat - log.lam)[after]),
        "mean_desired_force_N": float(np.mean(log.lam_d[after])) if after.any() else float("nan"),
        "initial_normal_angle_error_deg": float(angle[0]) if len(angle) else float("nan"),
        "final_normal_angle_error_deg": float(angle[-1]) if len(angle) else float("nan"),
        "max_normal_angle_error_deg": float(after_angle.max()) if after.any() else float("nan"),
        "rms_velocity_estimation_error": _rms(
            np.linalg.norm(log.qd_hat - log.qd, axis=1)[after]),
        "max_constraint_violation_m": float(np.abs(log.phi).max()) if len(log.t) else 0.0,
        "min_contact_force_N": float(log.lam.min()) if len(log.t) else float("nan"),
        "lost_contact": lost,
        "impact_impulse_Ns": impulse,
        "impact_peak_force_N": peak,
        # the supervisor's safe stop: its reason (None without one), and the readings it
        # replaced by the last valid one (NaN/inf, missing or spikes)
        "stop_reason": Status(int(stops[0])).stop_reason if stops.size else None,
        "held_readings": int(np.sum(log.held)),
        "max_abs_torque_Nm": np.abs(log.tau).max(axis=0).tolist() if len(log.t) else [],
        "max_torque_fraction_of_limit": (np.abs(log.tau).max(axis=0)
                                         / built.robot.torque_limits).tolist()
        if len(log.t) else [],
        "joints_outside_published_limits": joints_outside_limits(built.robot, log.q),
        "steps": len(log.t),
        "sim_time_s": float(len(log.t) * sc.controller.T),
        "wall_time_s": wall_time_s,
        "control_period_s": sc.controller.T,
        "plant": plant,
        "robot": built.robot.name,
        "surface": built.surface.describe(),
        "seed": sc.seed,
        "palpate_version": palpate.__version__,
    }
    metrics.update(friction_angle_metrics(
        angle, tool_speed(log.x, position_rows, sc.controller.T), log.lam > 0.0, after,
        sc.controller.T))
    Q = built.core.phases
    metrics.update(phase_metrics(log, sc.controller.T, Q.detect, bool(Q.enabled)))
    if built.robot.spatial and len(log.t):
        tool = tool_axis_angle_deg(built, log)
        metrics["tool_axis_angle_error_deg"] = float(tool[-1])
        metrics["max_tool_axis_angle_error_deg"] = (float(tool[after].max()) if after.any()
                                                    else float("nan"))
    stiffness_error = None if sc.surface.stiffness is None else median_stiffness_error(
        rigid.model_of(built).contact, log, sc.controller.T, built.robot.tip_position)
    if stiffness_error is not None:
        metrics["median_stiffness_error_rel"] = stiffness_error
    if sc.inclusion is not None:  # the k̂ map's inclusion (palpate.palpation)
        metrics.update(palpation.inclusion_metrics(built, log))
    if sc.friction_observer and len(log.t):  # the friction-aware observer's μ̂ at the end
        metrics["final_friction_estimate"] = float(log.mu_hat[-1])
    metrics.update(sim.extra_metrics(plant, built, log, after))
    return {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in metrics.items()}
