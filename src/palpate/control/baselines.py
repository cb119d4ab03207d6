"""The baseline controllers: what the paper's controller is compared with (``palpate
compare``, ``docs/baselines.md``).

Each is a parameter type wrapping the paper's :class:`~palpate.control.controller.
ControllerParams` (``core``) and an in-place step registered in
:data:`palpate.control.registry.CONTROLLERS`, built from the paper's stages
(:func:`~palpate.control.controller.estimate_into`, ``task_reference_into``,
``command_into``) wherever it reuses the paper's blocks. Unlike the paper's step, the
oracle's and the admittance's take a second input besides the joint reading ``y``: the
:class:`~palpate.sim.ftsensor.Readings` ``r`` of the extra sensors their real
counterparts have (a wrist F/T sensor, a measured velocity, the oracle's known normal),
filled by the loop from the plant's truth through :mod:`palpate.sim.ftsensor`. The
momentum baseline reads joint positions only, as the paper's controller, which never sees
``r``.

Their buffers are the paper's :class:`~palpate.control.controller.ControllerBuffers`, with
each row's meaning kept where the log, the supervisor and the real-time class read it:
``xhat[1]`` the velocity the law uses, ``J_hat`` the normal it uses, ``lam_hat`` the force
its force loop reads, ``dF`` the integral of that force's error.

``oracle``
    The law (29)-(34) with the true normal ``r.normal`` as ``Ĵ_φx`` (held: ``γ = 0``), the
    F/T sensor's force along it as ``λ̂`` (signed, ``Ĵ_φx f``) and the measured velocity
    ``r.qd`` as ``q̂2``. No observer runs (``xhat[0] = y``, ``xhat[2:] = 0``).
``momentum``
    Joint positions only, as the paper: the finite-difference velocity
    ``q̇_k = (y_k − y_{k−1}) / T`` and De Luca's generalized-momentum observer for the
    external torque, ``r = K_O (p − p₀ − ∫(τ + Cᵀq̇ − D q̇ − g + r) dt)`` with ``p = H q̇``,
    whose residual follows ``ṙ = K_O (τ_ext − r)``, ``τ_ext = J_φᵀ λ``
    (De Luca and Mattone, ICRA 2003). Since ``ṗ − Cᵀq̇ = H q̈ + C q̇``, it is computed as
    ``I_k = I_{k−1} + H(y_k) Δq̇_k + T (N(y_k, q̇_k) − τ_{k−1} − r_{k−1})``,
    ``r_k = K_O I_k``, with palpate's Newton-Euler ``N = C q̇ + D q̇ + g``: by summation by
    parts ``Σ H_j Δq̇_j = p_k − p₀ − Σ (H_j − H_{j−1}) q̇_{j−1}``, the momentum with
    ``Ḣ q̇ = (C + Cᵀ) q̇`` from the change of ``H``, and no acceleration or ``Cᵀ`` is formed.
    Then the paper's (23)-(34) on ``f̂ = J⁻ᵀ r`` (instead of ``J⁻ᵀ H ẑ1``). Its observer
    state is ``xhat``: row 0 the last reading, row 1 ``q̇_k``, row 2 ``I`` (rows 3.. zero).
``admittance``
    Indirect force control along the measured force direction, with the F/T sensor and the
    measured velocity: ``Ĵ_φx`` is the direction of the F/T force ``f``, low-passed at the
    admittance's bandwidth, ``d/dt Ĵ = ω_a (f / ‖f‖ − Ĵ)`` (Remark 3.1: the normal estimate
    of the literature with a force sensor; held while ``‖f‖`` is below ``min_force``),
    which also plans the path (27)-(28); the damper admittance ``D_a δ̇ = λ_d − ‖f‖``
    moves the commanded position ``x_c = x_d − δ Ĵ_φx`` into the surface, and a joint PID
    tracks ``q_c = IK(x_c)``:
    ``τ = −K_p (y − q_c) − K_v (q̇ − q̇_c) − Q̂ K_i ∫(y − q_c)`` (``Q̂`` of (32): the integral
    acts along the surface only, the force is held by ``δ``). No force feed-forward, no
    explicit force loop (the paper's introduction: compliance control). ``δ = −ΔF̄ / D_a``
    with ``ΔF̄ = ∫(‖f‖ − λ_d)`` in ``dF``; ``D_a = k_n / ω_a`` with ``k_n`` the position
    loop's stiffness ``(Ĵ J K_p⁻¹ Jᵀ Ĵᵀ)⁻¹`` along the initial normal guess at the start,
    so that on a rigid surface the force follows ``λ_d`` with bandwidth ``ω_a``.

The baselines run on arms whose task coordinates are one per joint (``m = n``: the CRS arm
and the Touch of the paper's scenarios); the scenario layer refuses a spatial arm.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import fused, linked
from palpate.control import estimators, law, phases, planner
from palpate.control.controller import (
    ControllerParams,
    ControllerWork,
    controller_work,
    frames_into,
    law_stages_into,
    task_reference_into,
)
from palpate.small import dot, solve_inplace


class OracleParams(NamedTuple):
    """The oracle: the paper's law on the true normal, an F/T sensor and a measured
    velocity (``core.gamma`` is 0, ``core.signed_force`` True)."""

    core: ControllerParams


class MomentumParams(NamedTuple):
    """Finite-difference velocity, De Luca's momentum observer, then the paper's (23)-(34)."""

    core: ControllerParams
    gain: np.ndarray  # (n,) K_O of the momentum observer [1/s]


class AdmittanceParams(NamedTuple):
    """Admittance control along the measured force direction."""

    core: ControllerParams  # the gains Kp, Kv, Ki of the joint PID, the planner
    compliance: float  # 1 / D_a = ω_a / k_n of the damper admittance [m / (N s)]
    direction_rate: float  # ω [1/s] of the force direction's low-pass (ω_a)
    min_force: float  # [N] below which the measured force direction is held


class AdmittanceWork(NamedTuple):
    """Scratch of one admittance step (allocate once with :func:`admittance_work`)."""

    core: ControllerWork
    x_c: np.ndarray  # (m,) the commanded position x_d − δ Ĵ_φx
    xc_d: np.ndarray  # (m,) its rate


def baseline_work(P, n: int, p: int) -> ControllerWork:
    """A zeroed work of the oracle or the momentum baseline ``P`` (the paper's)."""
    return controller_work(n, p)


def admittance_work(P: AdmittanceParams, n: int, p: int) -> AdmittanceWork:
    """A zeroed :class:`AdmittanceWork` for ``n`` joints and observer order ``p``."""
    return AdmittanceWork(controller_work(n, p), np.zeros(n), np.zeros(n))


def position_stiffness(J: np.ndarray, Kp: np.ndarray, direction: np.ndarray) -> float:
    """``k_n = (d J K_p⁻¹ Jᵀ dᵀ)⁻¹`` [N/m]: the task stiffness of the joint gains ``K_p``
    along the unit task ``direction`` (the force a displacement of the position reference
    along it produces on a rigid surface, per metre)."""
    along = J.T @ direction
    return float(1.0 / np.sum(along * along / Kp))


# The paper's stages (frames_into and the law's stages after the force vector, fused, and
# the linked chain kernels, estimate_into, task_reference_into, command_into and
# joint_reference_into in them) are called with the core parameters, work and buffers of
# every baseline, of the paper's types: the baseline steps reuse the paper's compiled
# linked stages. (With every stage fused into
# each step, the oracle, momentum and admittance steps took 33, 36 and 19 s of compilation
# on the shared 2-core machine.)


# --- the stages the baselines add ------------------------------------------------------


@fused
def _measured_state_into(xhat, y, qd, n):
    """No observer: ``xhat[0] = y`` and ``xhat[1]`` the measured velocity."""
    for i in range(n):
        xhat[0, i] = y[i]
        xhat[1, i] = qd[i]


@fused
def finite_difference_into(T, xhat, y, dqd, n):
    """``q̇_k = (y_k − y_{k−1}) / T`` into ``xhat[1]`` and ``y_k`` into ``xhat[0]`` (which
    held ``y_{k−1}``), the change ``q̇_k − q̇_{k−1}`` into ``dqd``."""
    for i in range(n):
        qd = (y[i] - xhat[0, i]) / T
        dqd[i] = qd - xhat[1, i]
        xhat[1, i] = qd
        xhat[0, i] = y[i]


@fused
def momentum_residual_into(gain, T, xhat, tau, H, N, dqd, r, n):
    """The momentum observer one sample on (module docstring): ``I`` in ``xhat[2]``
    advanced with the torque ``tau`` held over the last sample, ``H = H(y_k)``,
    ``N = N(y_k, q̇_k)`` and ``dqd = Δq̇_k``; the residual ``r_k = K_O I_k`` into ``r``."""
    for i in range(n):
        push = 0.0
        for j in range(n):
            push += H[i, j] * dqd[j]
        r_prev = gain[i] * xhat[2, i]
        xhat[2, i] = xhat[2, i] + push + T * (N[i] - tau[i] - r_prev)
        r[i] = gain[i] * xhat[2, i]


@fused
def task_force_into(J, tau_ext, M, f, n):
    """``f = J⁻ᵀ τ_ext`` (eq. (22) with the torque estimate); ``M`` (n, n) is scratch."""
    for i in range(n):
        for c in range(n):
            M[i, c] = J[c, i]
        f[i] = tau_ext[i]
    solve_inplace(M, f, n)


@fused
def force_direction_into(f, min_force, omega, T, J_hat, rate, m):
    """``‖f‖``, with ``J_hat`` one sample on along the low-passed force direction
    ``d/dt Ĵ = ω (f / ‖f‖ − Ĵ)`` (its rate into ``rate``), renormalized (Remark 3.1's
    filtered force direction, the literature's normal estimate with a force sensor), while
    ``‖f‖ ≥ min_force``; held below (``rate`` 0): without contact the direction is noise."""
    lam = np.sqrt(dot(f, f, m))
    if lam >= min_force:
        estimators.normal_rate_into(f, lam, J_hat, omega, 0.0, estimators.LOWPASS, rate, m)
        estimators.normal_step_into(J_hat, rate, T, J_hat, m)
    else:
        for i in range(m):
            rate[i] = 0.0
    return lam


# --- the steps ---------------------------------------------------------------------------
@linked
def oracle_step_into(P, W, B, t, y, r):
    """One sample of the oracle at time ``t`` from the reading ``y`` and the extra sensors'
    readings ``r`` (module docstring), in place as the paper's step."""
    K = P.core
    n = len(K.robot.joint_ids)
    _measured_state_into(B.xhat, y, r.qd, n)
    frames_into(K, W, B, y)
    for i in range(n):
        W.f_hat[i] = r.force[i]
        B.J_hat[i] = r.normal[i]
    law_stages_into(K, W, B, t, y, n, n)


@linked
def momentum_step_into(P, W, B, t, y):
    """One sample of the momentum baseline at time ``t`` from the reading ``y`` (joint
    positions only, as the paper's step), in place."""
    K = P.core
    n = len(K.robot.joint_ids)
    finite_difference_into(K.T, B.xhat, y, W.v, n)
    frames_into(K, W, B, y)
    tau_ext = W.d[0]
    momentum_residual_into(P.gain, K.T, B.xhat, B.tau, W.H, W.N, W.v, tau_ext, n)
    task_force_into(W.J, tau_ext, W.M, W.f_hat, n)
    law_stages_into(K, W, B, t, y, n, n)


@linked
def admittance_step_into(P, W, B, t, y, r):
    """One sample of the admittance baseline at time ``t`` from the reading ``y`` and the
    readings ``r`` (module docstring), in place."""
    K, Wc = P.core, W.core
    n = len(K.robot.joint_ids)
    T = K.T
    _measured_state_into(B.xhat, y, r.qd, n)
    frames_into(K, Wc, B, y)
    lam = force_direction_into(r.force, P.min_force, P.direction_rate, T, B.J_hat, Wc.rate,
                               n)
    lam_d, _ = planner.profile_value(K.planner.profiles, K.planner.n_segments,
                                     K.planner.force_profile, t)
    # (27)-(28) on Ĵ and its rate, as in CONTACT; int64 arguments, not literals, so that
    # the paper's compiled stage is the one called (literals compiled a copy, 3 s)
    task_reference_into(K, Wc, B, np.int64(phases.CONTACT), np.int64(0), t, n)
    delta = -P.compliance * B.dF[0]
    delta_rate = P.compliance * (lam_d - lam)
    for i in range(n):
        W.x_c[i] = B.x_d[i] - delta * B.J_hat[i]
        W.xc_d[i] = B.xd_d[i] - delta_rate * B.J_hat[i]
    ik_res = planner.joint_reference_into(K.robot, Wc.chain, W.x_c, W.xc_d, B.q_d, B.qd_d,
                                          Wc.M, Wc.err, Wc.dq)
    e1 = Wc.e1
    for i in range(n):
        e1[i] = y[i] - B.q_d[i]
    law.constraint_row_into(Wc.J, B.J_hat, Wc.J_phi, n, n)
    law.hybrid_torque_into(Wc.J_phi, e1, B.xhat[1], B.qd_d, B.int_e1, 0.0, 0.0, K.Kp, K.Kv,
                           K.Ki, 0.0, False, B.tau, n)
    # the integrators advance after the law, which reads their previous values
    for i in range(n):
        B.x_a[i] = B.x_a[i] + T * Wc.xa_rate[i]
        B.int_e1[i] = B.int_e1[i] + T * e1[i]
    B.dF[0] = B.dF[0] + T * (lam - lam_d)
    B.lam_hat[0] = lam
    B.lam_d[0] = lam_d
    B.ik_residual[0] = ik_res
