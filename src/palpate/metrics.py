"""Metrics of a run (a public contract: the keys below are stable).

Ground truth enters here, never the controller: the true contact force λ, the true normal
``J_φx`` and the true joint velocity are compared with the controller's estimates.
"""

from __future__ import annotations

import numpy as np

import palpate
from palpate.status import Status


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


def _finite_or_none(value: float):
    return value if np.isfinite(value) else None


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
    stops = log.stop[log.stop > 0]
    metrics = {
        "status": "ok" if result.ok else "stopped",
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
    if plant == "mujoco":
        mj = sc.plant.mujoco
        metrics["friction_coefficient"] = mj.friction
        metrics["model_error"] = sc.model_error.scale
        # soft contact: how deep the tool point sits below φ = 0 (after the settling time)
        metrics["mean_penetration_m"] = (float(np.mean(np.maximum(-log.phi[after], 0.0)))
                                         if after.any() else float("nan"))
    return {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in metrics.items()}
