"""The closed loop: plant -> sensor -> controller -> plant, one integer sample at a time.

::

        ┌────────────── ground truth (q, q̇, λ, n): log and metrics only ─────────────┐
        │                                                                           v
   τ_k ─┴─> [plant: `substeps` RK4 steps, τ held] ─q(t_k+1)─> [sensor] ─y_k+1─> [controller]
    ^                                                                              │
    └──────────────────────────────────────────────────────────────────────────────┘

``t_k = k · T``; the plant covers a sample in an integer number of substeps. The compiled
:func:`rollout` runs the rigid plant entirely in numba;
:func:`palpate.sim.mujoco_plant.simulate_mujoco` drives the MuJoCo plant from Python with
the same sensor, controller and log.

Speed: :func:`rollout` allocates the plant's and the controller's workspaces once and then
:func:`_run_samples`, compiled without reference counting, runs every sample in place
(:func:`palpate.sim.rigid.sample_step_into`,
:func:`palpate.control.controller.controller_step_into`); the ground truth it logs at
``t_k`` (λ, φ, the normal, ``x``) comes from the plant's own evaluation of its state,
which the next sample's first RK4 stage reuses.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import allocating, inplace
from palpate.control.controller import (
    IK_RESIDUAL,
    LAM_D,
    LAM_HAT,
    controller_buffers,
    controller_step_into,
    controller_work,
    state_of,
)
from palpate.robots import chain
from palpate.sim import rigid
from palpate.sim.sensor import sense_into

OK = 0
NOT_FINITE = 1
LOST_CONTACT = 2
IK_FAILED = 3
SATURATED = 4
RUNAWAY = 5

STATUS_TEXT = {
    OK: "ok",
    NOT_FINITE: "a state or torque became NaN/inf",
    LOST_CONTACT: ("the tool left the surface (contact force < 0; on MuJoCo: no contact "
                   "for 50 ms)"),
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


@inplace
def task_normal_into(robot, normal3, out):
    """The true ``J_φx`` in task coordinates into ``out`` (position rows; 0 for angle rows)."""
    for r in range(robot.task_rows.shape[0]):
        code = robot.task_rows[r]
        out[r] = normal3[code] if code < 3 else 0.0


@allocating
def task_normal(robot, normal3):
    """The true ``J_φx`` in task coordinates (position rows; 0 for angle rows)."""
    out = np.empty(robot.task_rows.shape[0])
    task_normal_into(robot, normal3, out)
    return out


@inplace
def record(log, k, t, q, qd, y, tau, lam, phi, normal, B, x, n):
    """Write sample ``k`` into the log (the controller's signals from its buffers ``B``)."""
    log.t[k] = t
    log.lam[k] = lam
    log.phi[k] = phi
    log.lam_hat[k] = B.scalars[LAM_HAT]
    log.lam_d[k] = B.scalars[LAM_D]
    # rows as plain loops: row assignment carries a shape check (a raise path), which keeps
    # numba from pruning reference counts here
    for i in range(n):
        log.q[k, i] = q[i]
        log.qd[k, i] = qd[i]
        log.y[k, i] = y[i]
        log.tau[k, i] = tau[i]
        log.normal[k, i] = normal[i]
        log.J_hat[k, i] = B.J_hat[i]
        log.qd_hat[k, i] = B.xhat[1, i]
        log.x[k, i] = x[i]
        log.x_d[k, i] = B.x_d[i]
        log.q_d[k, i] = B.q_d[i]


@inplace
def _all_finite(v, n):
    """``np.all(np.isfinite(v[:n]))`` without the temporary."""
    for i in range(n):
        if not np.isfinite(v[i]):
            return False
    return True


@inplace
def _health(tau, qd, torque_limit, velocity_limit, ik_residual, saturated_for, T,
            max_saturation_s, n):
    """:func:`health` from the IK residual alone (no Estimates, no temporaries)."""
    if not (_all_finite(tau, n) and _all_finite(qd, n)):
        return NOT_FINITE, saturated_for
    for i in range(n):
        if abs(qd[i]) > 10.0 * velocity_limit[i]:
            return RUNAWAY, saturated_for
    if not ik_residual < IK_FAIL_RESIDUAL:
        return IK_FAILED, saturated_for
    at_limit = False
    for i in range(n):
        if abs(tau[i]) >= torque_limit[i]:
            at_limit = True
    if at_limit:
        saturated_for += T
        if saturated_for > max_saturation_s:
            return SATURATED, saturated_for
    else:
        saturated_for = 0.0
    return OK, saturated_for


@allocating
def health(tau, qd, torque_limit, velocity_limit, est, saturated_for, T, max_saturation_s):
    """Status of one sample and the updated time spent at the torque limit."""
    return _health(tau, qd, torque_limit, velocity_limit, est.reference.ik_residual,
                   saturated_for, T, max_saturation_s, tau.shape[0])


@allocating
def rollout(plant, sensor, ctrl, plant_state, sensor_state, ctrl_state, noise, substeps,
            velocity_limit, max_saturation_s, log):
    """Run the rigid-plant closed loop for ``len(log.t)`` samples, filling ``log``.

    Returns ``(status, samples_done, plant_state, ctrl_state)``.
    """
    n = len(plant.robot.joint_ids)
    plant_work = rigid.plant_work(n)
    ctrl_work = controller_work(n, ctrl_state.xhat.shape[0] - 2)
    ctrl_buf = controller_buffers(ctrl_state)
    held = sensor_state.held.copy()
    rigid.load_into(plant, plant_work, plant_state, ctrl_state.tau)
    status, done, contact = _run_samples(plant, sensor, ctrl, plant_work, ctrl_work, ctrl_buf,
                                         held, plant_state.contact, noise, substeps,
                                         velocity_limit, max_saturation_s, log, np.empty(n),
                                         np.empty(n), np.empty(n))
    # the workspaces are local: the returned states may share their arrays
    return (status, done, rigid.PlantState(plant_work.q, plant_work.qd, contact),
            state_of(ctrl_buf))


@inplace
def _run_samples(plant, sensor, ctrl, plant_work, ctrl_work, ctrl_buf, held, contact, noise,
                 substeps, velocity_limit, max_saturation_s, log, y, x, normal):
    """The sample loop of :func:`rollout` on its workspaces (the plant work loaded and
    evaluated at the start state); returns ``(status, samples_done, contact)``.

    Compiled without numba's reference counting (``_nrt=False``), like the two per-sample
    kernels it calls: it allocates nothing and returns no array, so no count is needed,
    and the counts numba otherwise keeps on the arrays of the NamedTuples it unpacks were
    measured to cost more than the arithmetic (closed loop 4.9 → 2.6 µs per sample).
    """
    n_samples = log.t.shape[0]
    n = len(plant.robot.joint_ids)
    q, qd, held_tau, terms = plant_work.q, plant_work.qd, plant_work.tau, plant_work.terms
    robot, torque_limit, T = plant.robot, plant.torque_limit, ctrl.T
    frames, normal3 = plant_work.chain, plant_work.normal
    tau, scalars = ctrl_buf.tau, ctrl_buf.scalars
    saturated_for = 0.0
    # λ logged at t_k is the force just before τ_k takes over (λ(t_k⁻), with τ_{k−1}):
    # the estimate at t_k can only know the past torques
    lam = rigid.contact_force_from(plant, plant_work, contact)
    for k in range(n_samples):
        t = k * T
        sense_into(sensor, held, q, noise[k], y, n)
        controller_step_into(ctrl, ctrl_work, ctrl_buf, t, y)
        # the plant work holds the evaluation of the state at t_k (frames, φ, normal)
        chain.task_coordinates_from(robot, frames, q, x)
        task_normal_into(robot, normal3, normal)
        record(log, k, t, q, qd, y, tau, lam, terms[rigid.PHI], normal, ctrl_buf, x, n)
        status, saturated_for = _health(tau, qd, torque_limit, velocity_limit,
                                        scalars[IK_RESIDUAL], saturated_for, T, max_saturation_s,
                                        n)
        if status != OK:
            return status, k + 1, contact
        rigid.saturate_into(tau, torque_limit, held_tau, n)
        contact, lam, separated = rigid.sample_step_into(plant, plant_work, contact, substeps,
                                                         True)
        if separated and plant.on_separation == rigid.STOP:
            return LOST_CONTACT, k + 1, contact
    return OK, n_samples, contact
