"""The planner: filter (27), online tangent-plane constraint (28), inverse kinematics.

Offline profiles are piecewise fifth-order (rest-to-rest) polynomials in time. A task
coordinate row is one of

* ``QUINTIC``: the value of a profile,
* ``COS`` / ``SIN``: ``center + radius · cos/sin(s(t))`` of an angle profile ``s`` (a circle
  planned by a quintic in its angle, as in the paper's experiment),
* ``SOLVED``: the row fixed online by (28), ``Ĵ_φx (x_d − x_a) = 0``,
* ``NORMAL``: a planar orientation row turned with the estimated normal (the tool keeps
  its initial angle to ``−Ĵ_φx``),
* ``SINES``: ``center + Σ_k A_k sin(ω_k t + φ_k)``, the terms in ``sines[row]`` (the
  persistently exciting free motion of :mod:`palpate.identify`; a planner without a
  ``SOLVED`` row leaves (28) out).

Filter (27) ``ẋ_a = η (x − x_a)`` is integrated by explicit Euler, so with ``η = 1/T``
``x_a`` is the previous sample's tip position (Remark 3.4, item 5). The desired velocity
of the solved row is the analytic time derivative of (28):
``Ĵ̇ (x_d − x_a) + Ĵ (ẋ_d − ẋ_a) = 0``, with ``Ĵ̇`` from eq. (24) and ``ẋ_a`` from (27).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from palpate._jit import fused, linked
from palpate.robots import chain
from palpate.small import copy_vector, solve_inplace

QUINTIC = 0
COS = 1
SIN = 2
SOLVED = 3
NORMAL = 4
SINES = 5

NO_SINES = np.zeros((0, 0, 3))
"""The ``sines`` of a planner without ``SINES`` rows."""

IK_TOL = 1e-12
IK_MAX_ITER = 20


class PlannerParams(NamedTuple):
    """Frozen planner parameters (see the module docstring)."""

    eta: float  # filter (27) bandwidth [1/s]
    solve_row: int  # row fixed by (28)
    row_kind: np.ndarray  # (n,) int
    row_profile: np.ndarray  # (n,) int index into profiles (-1: none)
    row_center: np.ndarray  # (n,) for COS / SIN
    row_radius: np.ndarray  # (n,) for COS / SIN
    plane_rows: np.ndarray  # (2,) int rows spanning the plane of a NORMAL row
    normal_angle0: float  # angle of −Ĵ_φx at t = 0 in that plane
    orientation0: float  # the NORMAL row's value at t = 0
    profiles: np.ndarray  # (m, max_seg, 4) segments [t0, t1, v0, v1]
    n_segments: np.ndarray  # (m,) int
    force_profile: int  # index of λ_d's profile
    sines: np.ndarray = NO_SINES  # (n, m, 3) terms [A, ω, φ] of the SINES rows (zero-padded)


class Reference(NamedTuple):
    """What the planner commands at one sample."""

    x_d: np.ndarray
    xd_d: np.ndarray
    q_d: np.ndarray
    qd_d: np.ndarray
    lam_d: float
    ik_residual: float


@fused
def quintic(t, t0, t1, v0, v1):
    """Rest-to-rest quintic from ``v0`` at ``t0`` to ``v1`` at ``t1``: (value, rate)."""
    if t <= t0:
        return v0, 0.0
    if t >= t1:
        return v1, 0.0
    dur = t1 - t0
    s = (t - t0) / dur
    shape = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    slope = 30.0 * s * s * (1.0 - 2.0 * s + s * s) / dur
    return v0 + (v1 - v0) * shape, (v1 - v0) * slope


@fused
def profile_value(profiles, n_segments, index, t):
    """Value and rate of a piecewise-quintic profile (held between and after segments)."""
    segs = profiles[index]
    m = n_segments[index]
    if t <= segs[0, 0]:
        return segs[0, 2], 0.0
    for j in range(m):
        if t < segs[j, 1]:
            if t < segs[j, 0]:
                return segs[j, 2], 0.0
            return quintic(t, segs[j, 0], segs[j, 1], segs[j, 2], segs[j, 3])
    return segs[m - 1, 3], 0.0


@fused
def _planar_angle(J_hat, J_rate, rows):
    """Angle of −Ĵ_φx in the plane of two task rows, and its rate."""
    a = -J_hat[rows[0]]
    b = -J_hat[rows[1]]
    da = -J_rate[rows[0]]
    db = -J_rate[rows[1]]
    r2 = a * a + b * b
    return np.arctan2(b, a), (a * db - b * da) / r2


@fused
def _sines(sines, r, t):
    """``Σ_k A_k sin(ω_k t + φ_k)`` of row ``r`` and its rate."""
    value = 0.0
    rate = 0.0
    for k in range(sines.shape[1]):
        amplitude, omega, phase = sines[r, k, 0], sines[r, k, 1], sines[r, k, 2]
        value += amplitude * np.sin(omega * t + phase)
        rate += amplitude * omega * np.cos(omega * t + phase)
    return value, rate


@fused
def offline_rows_into(P, t, J_hat, J_rate, offset, x_d, xd_d):
    """:func:`offline_rows` into ``x_d``, ``xd_d`` (the solved row is set to 0), each
    profile row translated by ``offset`` (zero but after a contact phase switch, see
    :mod:`palpate.control.phases`)."""
    row_kind, row_profile = P.row_kind, P.row_profile
    center, radius = P.row_center, P.row_radius
    profiles, n_segments = P.profiles, P.n_segments
    for r in range(row_kind.shape[0]):
        kind = row_kind[r]
        x_d[r] = 0.0
        xd_d[r] = 0.0
        if kind == SOLVED:
            continue
        if kind == NORMAL:
            ang, rate = _planar_angle(J_hat, J_rate, P.plane_rows)
            turn = ang - P.normal_angle0
            turn -= 2.0 * np.pi * np.round(turn / (2.0 * np.pi))
            x_d[r] = P.orientation0 + turn
            xd_d[r] = rate
            continue
        if kind == SINES:
            x_d[r], xd_d[r] = _sines(P.sines, r, t)
            x_d[r] += center[r] + offset[r]
            continue
        s, sd = profile_value(profiles, n_segments, row_profile[r], t)
        if kind == COS:
            x_d[r] = center[r] + radius[r] * np.cos(s) + offset[r]
            xd_d[r] = -radius[r] * np.sin(s) * sd
        elif kind == SIN:
            x_d[r] = center[r] + radius[r] * np.sin(s) + offset[r]
            xd_d[r] = radius[r] * np.cos(s) * sd
        else:
            x_d[r] = s + offset[r]
            xd_d[r] = sd


def offline_rows(P, t, J_hat, J_rate):
    """Desired value and rate of every row except the solved one."""
    n = P.row_kind.shape[0]
    x_d = np.zeros(n)
    xd_d = np.zeros(n)
    offline_rows_into(P, t, J_hat, J_rate, np.zeros(n), x_d, xd_d)
    return x_d, xd_d


@fused
def solve_tangent_plane(P, x_d, xd_d, x_a, xa_rate, J_hat, J_rate, n):
    """Fill the solved row from (28) and its analytic time derivative (nothing without a
    ``SOLVED`` row)."""
    c = P.solve_row
    if P.row_kind[c] != SOLVED:
        return
    s = 0.0
    sd = 0.0
    for i in range(n):
        if i != c:
            s += J_hat[i] * (x_d[i] - x_a[i])
            sd += J_hat[i] * (xd_d[i] - xa_rate[i])
    x_d[c] = x_a[c] - s / J_hat[c]
    for i in range(n):
        sd += J_rate[i] * (x_d[i] - x_a[i])
    xd_d[c] = xa_rate[c] - sd / J_hat[c]


@fused
def filter_rate_into(eta, x, x_a, xa_rate, n):
    """``ẋ_a = η (x − x_a)`` of filter (27)."""
    for i in range(n):
        xa_rate[i] = eta * (x[i] - x_a[i])


@fused
def task_reference_into(P, t, x_a, xa_rate, J_hat, J_rate, offset, rebase, x_ref, x_d, xd_d,
                        n):
    """``x_d``, ``ẋ_d`` at ``t``: the offline rows and the row solved from (28).

    With ``rebase`` the path is first translated (``offset`` updated) so that its profile
    rows pass through ``x_ref`` now: a contact phase switch (:mod:`palpate.control.phases`)
    goes on from where the tool is.
    """
    offline_rows_into(P, t, J_hat, J_rate, offset, x_d, xd_d)
    if rebase:
        for r in range(n):
            kind = P.row_kind[r]
            if kind == QUINTIC or kind == COS or kind == SIN:
                offset[r] += x_ref[r] - x_d[r]
                x_d[r] = x_ref[r]
    solve_tangent_plane(P, x_d, xd_d, x_a, xa_rate, J_hat, J_rate, n)


@linked
def joint_reference_into(robot, W, x_d, xd_d, q_d, qd_d, M, err, dq):
    """``q_d`` by inverse kinematics of ``x_d`` (from the hint held in ``q_d``) and
    ``q̇_d = J(q_d)⁻¹ ẋ_d``; returns the IK residual.

    ``W`` is the robot's :class:`~palpate.robots.chain.ChainWork` (left at the frames of
    ``q_d``); ``M`` (n, n), ``err`` and ``dq`` (n,) are scratch.
    """
    n = len(robot.joint_ids)
    res, _ = chain.inverse_kinematics_into(robot, W, x_d, q_d, IK_TOL, IK_MAX_ITER, M, err, dq)
    # q̇_d = J(q_d)⁻¹ ẋ_d, with the frames the IK left at q_d
    chain.tip_jacobian_into(robot, W)
    chain.task_jacobian_from(robot, W, M)
    copy_vector(xd_d, qd_d, n)
    solve_inplace(M, qd_d, n)
    return res


def plan(P, robot, t, x, x_a, J_hat, J_rate, q_hint):
    """Reference at one sample; returns ``(Reference, ẋ_a)`` (the rate of filter (27)).

    ``x`` is the tip position computed from the newest measurement and ``x_a`` the state
    of filter (27).
    """
    n = x.shape[0]
    q_d = q_hint.copy()
    x_d = np.empty(n)
    xd_d = np.empty(n)
    qd_d = np.empty(n)
    xa_rate = np.empty(n)
    filter_rate_into(P.eta, x, x_a, xa_rate, n)
    task_reference_into(P, t, x_a, xa_rate, J_hat, J_rate, np.zeros(n), False, x, x_d, xd_d, n)
    res = joint_reference_into(robot, chain.chain_work(n), x_d, xd_d, q_d, qd_d,
                               np.empty((n, n)), np.empty(n), np.empty(n))
    lam_d, _ = profile_value(P.profiles, P.n_segments, P.force_profile, t)
    return Reference(x_d, xd_d, q_d, qd_d, lam_d, res), xa_rate


def pack_profiles(profiles: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Stack segment lists ``[(t0, t1, v0, v1), ...]`` into the padded planner arrays."""
    width = max(len(p) for p in profiles)
    out = np.zeros((len(profiles), width, 4))
    counts = np.zeros(len(profiles), dtype=np.int64)
    for i, segs in enumerate(profiles):
        segs = np.asarray(segs, dtype=float).reshape(-1, 4)
        out[i, : len(segs)] = segs
        counts[i] = len(segs)
    return out, counts
