"""The closed loop: plant -> sensor -> controller -> plant, one integer sample at a time.

::

        ┌────────────── ground truth (q, q̇, λ, n): log and metrics only ─────────────┐
        │                                                                           v
   τ_k ─┴─> [plant: `substeps` RK4 steps, τ held] ─q(t_k+1)─> [sensor] ─y_k+1─> [controller]
    ^                                                                              │
    └──────────────────────────────────────────────────────────────────────────────┘

``t_k = k · T``; the plant covers a sample in an integer number of substeps. The compiled
:func:`rollout` runs the rigid plant entirely in numba; :func:`rollout_external` drives any
other plant (MuJoCo) from Python with the same sensor, controller and log.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from palpate.control.controller import controller_step
from palpate.robots import chain
from palpate.sim import rigid
from palpate.sim.contact import surface_terms
from palpate.sim.sensor import sense

OK = 0
NOT_FINITE = 1
LOST_CONTACT = 2
IK_FAILED = 3
SATURATED = 4
RUNAWAY = 5

STATUS_TEXT = {
    OK: "ok",
    NOT_FINITE: "a state or torque became NaN/inf",
    LOST_CONTACT: "the tool left the surface (contact force < 0)",
    IK_FAILED: "inverse kinematics of the reference failed (target unreachable or singular)",
    SATURATED: "a joint torque stayed at its limit for longer than the allowed time",
    RUNAWAY: "a joint velocity exceeded 10x its limit",
}

IK_FAIL_RESIDUAL = 1e-6


class Log(NamedTuple):
    """Preallocated time series, one row per control sample."""

    t: np.ndarray  # (K,)
    q: np.ndarray  # (K, n) true
    qd: np.ndarray  # (K, n) true
    y: np.ndarray  # (K, n) reading
    tau: np.ndarray  # (K, n) command
    lam: np.ndarray  # (K,) true contact force at t_k⁻ (τ_{k−1} held)
    phi: np.ndarray  # (K,) constraint value
    normal: np.ndarray  # (K, n) true J_φx in task coordinates
    lam_hat: np.ndarray  # (K,)
    lam_d: np.ndarray  # (K,)
    J_hat: np.ndarray  # (K, n)
    qd_hat: np.ndarray  # (K, n)
    x: np.ndarray  # (K, n) true task coordinates
    x_d: np.ndarray  # (K, n)
    q_d: np.ndarray  # (K, n)


def allocate_log(n_samples: int, n: int) -> Log:
    """Zeroed log arrays (NaN-filled so unreached samples stand out)."""
    vec = lambda: np.full(n_samples, np.nan)  # noqa: E731
    mat = lambda: np.full((n_samples, n), np.nan)  # noqa: E731
    return Log(vec(), mat(), mat(), mat(), mat(), vec(), vec(), mat(), vec(), vec(), mat(),
               mat(), mat(), mat(), mat())


@njit(cache=True)
def task_normal(robot, normal3):
    """The true ``J_φx`` in task coordinates (position rows; 0 for angle rows)."""
    n = robot.task_rows.shape[0]
    out = np.zeros(n)
    for r in range(n):
        if robot.task_rows[r] < 3:
            out[r] = normal3[robot.task_rows[r]]
    return out


@njit(cache=True)
def record(log, k, t, q, qd, y, tau, lam, phi, normal, est, qd_hat, x):
    """Write sample ``k`` into the log."""
    log.t[k] = t
    log.q[k] = q
    log.qd[k] = qd
    log.y[k] = y
    log.tau[k] = tau
    log.lam[k] = lam
    log.phi[k] = phi
    log.normal[k] = normal
    log.lam_hat[k] = est.lam_hat
    log.lam_d[k] = est.reference.lam_d
    log.J_hat[k] = est.J_hat
    log.qd_hat[k] = qd_hat
    log.x[k] = x
    log.x_d[k] = est.reference.x_d
    log.q_d[k] = est.reference.q_d


@njit(cache=True)
def health(tau, qd, torque_limit, velocity_limit, est, saturated_for, T, max_saturation_s):
    """Status of one sample and the updated time spent at the torque limit."""
    if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(qd))):
        return NOT_FINITE, saturated_for
    if np.any(np.abs(qd) > 10.0 * velocity_limit):
        return RUNAWAY, saturated_for
    if not est.reference.ik_residual < IK_FAIL_RESIDUAL:
        return IK_FAILED, saturated_for
    if np.any(np.abs(tau) >= torque_limit):
        saturated_for += T
        if saturated_for > max_saturation_s:
            return SATURATED, saturated_for
    else:
        saturated_for = 0.0
    return OK, saturated_for


@njit(cache=True)
def rollout(plant, sensor, ctrl, plant_state, sensor_state, ctrl_state, noise, substeps,
            velocity_limit, max_saturation_s, log):
    """Run the rigid-plant closed loop for ``len(log.t)`` samples, filling ``log``.

    Returns ``(status, samples_done, plant_state, ctrl_state)``.
    """
    n_samples = log.t.shape[0]
    saturated_for = 0.0
    # λ logged at t_k is the force just before τ_k takes over (λ(t_k⁻), with τ_{k−1}):
    # the estimate at t_k can only know the past torques
    lam = rigid.contact_force(plant, plant_state, ctrl_state.tau)
    for k in range(n_samples):
        t = k * ctrl.T
        sensor_state, y = sense(sensor, sensor_state, plant_state.q, noise[k])
        ctrl_state, tau, est = controller_step(ctrl, ctrl_state, t, y)
        phi, normal3, _, _, _ = surface_terms(plant.robot, plant.surface, plant_state.q,
                                              plant_state.qd)
        x = chain.forward_kinematics(plant.robot, plant_state.q)
        record(log, k, t, plant_state.q, plant_state.qd, y, tau, lam, phi,
               task_normal(plant.robot, normal3), est, ctrl_state.xhat[1], x)
        status, saturated_for = health(tau, plant_state.qd, plant.torque_limit, velocity_limit,
                                       est, saturated_for, ctrl.T, max_saturation_s)
        if status != OK:
            return status, k + 1, plant_state, ctrl_state
        plant_state, lam, separated = rigid.sample_step(plant, plant_state, tau, substeps)
        if separated and plant.on_separation == rigid.STOP:
            return LOST_CONTACT, k + 1, plant_state, ctrl_state
    return OK, n_samples, plant_state, ctrl_state
