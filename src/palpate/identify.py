"""Identification of the controller's model from joint positions only (``palpate identify``).

A controller that sees only its quantized joint readings ``y`` and its own torques ``τ``
fits the base parameters of its model (gravity, inertia, joint friction) by least squares
on a free-motion excitation, and writes the identified model as a model file
(:mod:`palpate.robots.modelfile`) that a scenario's ``controller.model_file`` makes the
controller use. The steps:

1. **Excitation** (:func:`design_excitation`, :func:`excitation_build`): the scenario
   moved ``start_distance`` off the surface (``task.start_distance``), run through the
   normal closed loop on its own plant, the controller in its free-motion mode (the joint
   PID of Remark 3.4, step 2) tracking a persistently exciting reference: a Fourier series
   per joint, ``Δq_i(t) = Σ_l a_il sin(lωt) + b_il cos(lωt)``, constrained to start at rest
   (``Δq = q̇ = q̈ = 0`` at ``t = 0``), scaled to ``amplitude`` (less where the tool would
   come near the surface or a joint near its limit) and mapped to the task rows
   through ``J(q0)`` (planner rows ``SINES``; the inverse kinematics turns them back into
   joint references). Of :data:`CANDIDATES` seeded designs the one whose base regressor
   along the reference is best conditioned and that stays inside the supervised joint
   limits, away from singularities and :data:`CLEARANCE_M` off the surface is run.
2. **Estimates** (:func:`observer_replay`): the GPI observer (16)-(21), the same kernels
   with the controller's own model, run again on the logged readings and torques: its
   velocity ``q̂2`` and its acceleration ``q̈̂ = Ĥ⁻¹(τ − N̂(y, q̂2)) + ẑ1`` (the model's
   acceleration plus ``ẑ1``, which absorbs the model error), each taken at the time it
   estimates (the observer is a predictor, :func:`regression_samples`). Offline
   identification may look ahead: every regressor column and the torque are filtered by
   the same zero-phase Butterworth low-pass (``scipy.signal.sosfiltfilt``,
   :data:`CUTOFF_HZ`) and decimated (Gautier's parallel filtering: the model is linear in
   the parameters, so ``filter(τ) = filter(W) π`` holds exactly). The filter also removes
   what ``ẑ1`` cannot follow: above the observer's bandwidth ``q̈̂`` is ``Ĥ⁻¹τ`` of the
   nominal model, which would pull the inertias back towards it.
3. **Regressor** (:func:`regressor`): Pinocchio's ``computeJointTorqueRegressor`` (10
   inertial parameters per link, about the link frame's origin) on a Pinocchio model of
   the controller's chain (its URDF export, whose RNEA is checked against
   :func:`palpate.robots.chain.inverse_dynamics`), plus armature (``q̈_i``), viscous
   (``q̇_i``) and, when the plant has Coulomb friction, Coulomb (``sign q̇_i``) columns.
4. **Base parameters** (:func:`base_map`): QR with column pivoting of the regressor at
   random states gives the rank ``r`` and ``β = K π`` (``K = [I  R1⁻¹R2] Pᵀ``).
5. **Least squares** (:func:`fit`): weighted least squares (rows weighted by each joint's
   residual spread) of the full parameters with a small ridge towards the nominal ``π0``
   (which picks, among the parameter sets with the same base parameters, the one nearest
   the nominal), constrained to be physically consistent (every link's pseudo-inertia
   positive semi-definite, the armature and friction non-negative:
   :func:`constrained_minimum`). A least-change mapping of unconstrained base parameters
   back to the full set, ``π = π0 + K⁺(β̂ − Kπ0)``, left the Touch's slender links
   inconsistent on every seed tried.
6. **Report** (:func:`identification_report`): against the plant's truth (ground truth:
   the report only), the base parameters, the gravity-torque error and the mass-matrix
   relative error over random states within the joint limits, nominal and identified.

docs/identification.md has the measurements behind these choices.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy import linalg, signal

import palpate
from palpate import compile_notice, loop, sim
from palpate.control import controller, observer, phases, planner
from palpate.errors import InputError
from palpate.robots import RobotModel, chain
from palpate.robots.chain import ChainParams
from palpate.robots.modelfile import write_model_file
from palpate.run import write_json_atomic
from palpate.scenarios import validate
from palpate.scenarios.build import SINGULAR_RATIO, Built, build, load_robot
from palpate.scenarios.schema import Scenario
from palpate.sim.contact import surface_terms
from palpate.status import Status

DEFAULT_DURATION_S = 20.0
DEFAULT_AMPLITUDE_RAD = 0.25
DEFAULT_START_DISTANCE_M = 0.06
PERIOD_S = 5.0  # base period of the Fourier excitation
HARMONICS = 5  # harmonics l = 1 .. HARMONICS of 1 / PERIOD_S
CANDIDATES = 12  # seeded designs compared by their condition number
EXCITATION_SEED = 13
SHRINK = 0.8  # a design that comes too close is scaled by this, again and again
SHRINK_STEPS = 11  # down to SHRINK**10 = 0.11 of the amplitude
LIMIT_SHARE = 0.8  # of the room between the start and a supervised joint limit
CLEARANCE_M = 0.015  # tool-to-surface distance the planned excitation keeps
PLAN_POINTS_PER_S = 50  # plan checks along the reference
COULOMB_MIN_SPEED = 0.1  # rad/s: slower joint equations are left out with Coulomb friction
CUTOFF_HZ = 4.0  # zero-phase low-pass of the regressor and the torque
FILTER_ORDER = 4
SKIP_S = 0.5  # dropped at both ends: observer warm-up and the filter's edges
RANK_TOL = 1e-9  # |R_ii| / |R_00| below which a regressor column is dependent
STRUCTURE_STATES = 64  # random states of the base-parameter structure
RIDGE = 1e-4  # ridge towards the nominal, relative to the regressor's largest singular value
SCALE_FLOOR = 0.1  # parameter size floor, as a share of the mean size of its kind
CONSISTENCY_TOL = 1e-9  # relative eigenvalue below zero taken as round-off
THICKEN = 1e-3  # share of a link's largest pseudo-inertia eigenvalue added for the start
BARRIER_ROUNDS = 25  # of the barrier weight
NEWTON_STEPS = 50  # per barrier weight
NEWTON_TOL = 1e-10  # Newton decrement at which a barrier weight is done
BARRIER_GAP = 1e-10  # relative bound on the barrier's duality gap at the end
REPORT_STATES = 200  # random states of the model-error report
RNEA_TOL = 1e-9  # relative agreement of Pinocchio's RNEA with the chain kernels
DYNAMIC_NAMES = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
"""Pinocchio's 10 inertial parameters of a link (first moments ``m c``, inertia about the
link frame's origin)."""
LINK_KINDS = ("mass", "moment", "moment", "moment", *("inertia",) * 6)
TAIL_KINDS = ("inertia", "viscous", "coulomb")  # the armature is an inertia


# --- the regressor ----------------------------------------------------------------------
def pinocchio_model(robot: RobotModel, params: ChainParams) -> pin.Model:
    """A Pinocchio model of ``robot``'s chain with the dynamic parameters ``params``.

    Built from the URDF export (:meth:`RobotModel.to_urdf`), with the chain's gravity and
    armature (which URDF cannot store) set afterwards, and checked: its RNEA must equal
    :func:`palpate.robots.chain.inverse_dynamics` at random states.

    Raises
    ------
    RuntimeError
        When the two disagree (a bug in the export or the kernels, not the user's).
    """
    model = pin.buildModelFromXML(dataclasses.replace(robot, params=params).to_urdf())
    model.gravity.linear = params.gravity.copy()
    model.armature = params.armature.copy()
    data = model.createData()
    rng = np.random.default_rng(0)
    for q, v, a in rng.uniform(-1.0, 1.0, size=(8, 3, robot.n)):
        ours = chain.inverse_dynamics(params, q, v, a)
        theirs = pin.rnea(model, data, q, v, a)
        if not np.allclose(theirs, ours, rtol=RNEA_TOL, atol=RNEA_TOL * np.abs(ours).max()):
            raise RuntimeError(f"Pinocchio's RNEA {theirs} differs from the chain's {ours} "
                               f"for {robot.name} at q = {q}")
    return model


def parameter_vector(params: ChainParams, coulomb: np.ndarray | None) -> np.ndarray:
    """``π``: Pinocchio's 10 inertial parameters per link, then armature, viscous friction
    and (unless ``coulomb`` is None) Coulomb friction per joint."""
    inertial = [pin.Inertia(float(m), c, inertia).toDynamicParameters()
                for m, c, inertia in zip(params.mass, params.com, params.inertia, strict=True)]
    parts = [*inertial, params.armature, params.damping]
    return np.concatenate(parts if coulomb is None else [*parts, coulomb])


def parameter_names(robot: RobotModel, coulomb: bool) -> list[str]:
    """Names of the entries of :func:`parameter_vector` (``Izz_upper_arm``, ``damping_waist``)."""
    links = robot.link_names or tuple(f"link{i + 1}" for i in range(robot.n))
    names = [f"{p}_{link}" for link in links for p in DYNAMIC_NAMES]
    kinds = ("armature", "damping", "coulomb") if coulomb else ("armature", "damping")
    return names + [f"{kind}_{joint}" for kind in kinds for joint in robot.joint_names]


def chain_from_parameters(params: ChainParams, pi: np.ndarray) -> tuple[ChainParams, np.ndarray]:
    """The chain ``params`` with the dynamic parameters ``π``, and the Coulomb friction
    (zeros when ``π`` has none)."""
    n = params.mass.shape[0]
    links = [pin.Inertia.FromDynamicParameters(pi[10 * i:10 * i + 10]) for i in range(n)]
    rest = pi[10 * n:].reshape(-1, n)
    coulomb = rest[2] if rest.shape[0] > 2 else np.zeros(n)
    return params._replace(
        mass=np.array([link.mass for link in links]),
        com=np.array([np.array(link.lever) for link in links]),
        inertia=np.array([np.array(link.inertia) for link in links]),
        armature=rest[0].copy(), damping=rest[1].copy()), coulomb.copy()


def regressor(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray, a: np.ndarray,
              coulomb: bool) -> np.ndarray:
    """``W(q, q̇, q̈)`` with ``τ = W π`` (:func:`parameter_vector`): Pinocchio's joint
    torque regressor, then the armature, viscous and (with ``coulomb``) Coulomb columns."""
    inertial = pin.computeJointTorqueRegressor(model, data, q, v, a)
    cols = [inertial, np.diag(a), np.diag(v)]
    if coulomb:
        cols.append(np.diag(np.sign(v)))
    return np.hstack(cols)


@dataclass(frozen=True)
class BaseMap:
    """The base parameters ``β = K π`` of a chain.

    Attributes
    ----------
    K : ndarray (r, p)
        ``[I  R1⁻¹R2] Pᵀ`` from the pivoted QR of the regressor at random states.
    columns : ndarray (r,) int
        The independent columns of ``W``: ``W π = W[:, columns] β`` for every state.
    names : list of str
        Each base parameter as its leading parameter and the ones regrouped into it
        (``Izz_turret + 0.0211 m_upper_arm``).
    """

    K: np.ndarray
    columns: np.ndarray
    names: list[str]


def base_map(model: pin.Model, robot: RobotModel, coulomb: bool,
             rng: np.random.Generator) -> BaseMap:
    """The base parameters of ``robot``'s regressor by QR with column pivoting of ``W``
    stacked at :data:`STRUCTURE_STATES` random states (joint positions within the limits,
    or ±π where a limit is infinite)."""
    data = model.createData()
    lo = np.where(np.isfinite(robot.position_limits[:, 0]), robot.position_limits[:, 0], -np.pi)
    hi = np.where(np.isfinite(robot.position_limits[:, 1]), robot.position_limits[:, 1], np.pi)
    rows = [regressor(model, data, rng.uniform(lo, hi), rng.uniform(-1, 1, robot.n),
                      rng.uniform(-1, 1, robot.n), coulomb) for _ in range(STRUCTURE_STATES)]
    _, R, perm = linalg.qr(np.vstack(rows), mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    r = int(np.sum(diag > RANK_TOL * diag[0]))
    regroup = linalg.solve_triangular(R[:r, :r], R[:r, r:])
    regroup[np.abs(regroup) < 1e-10] = 0.0
    K = np.zeros((r, R.shape[1]))
    K[np.arange(r), perm[:r]] = 1.0
    K[:, perm[r:]] = regroup
    names = parameter_names(robot, coulomb)
    labels = []
    for j in range(r):
        terms = [names[perm[j]]] + [f"{c:+.4g} {names[perm[r + k]]}"
                                    for k, c in enumerate(regroup[j]) if c != 0.0]
        labels.append(" ".join(terms))
    return BaseMap(K=K, columns=perm[:r].copy(), names=labels)


# --- the excitation ---------------------------------------------------------------------
@dataclass(frozen=True)
class Excitation:
    """A Fourier excitation around ``q0``:
    ``Δq_i(t) = Σ_l a[i, l] sin(lωt) + b[i, l] cos(lωt)``, ``l = 1 .. L``.

    ``Δq``, ``q̇`` and ``q̈`` are zero at ``t = 0`` (:func:`_fourier_coefficients`).
    """

    q0: np.ndarray  # (n,) start joint positions
    x0: np.ndarray  # (n,) start task coordinates
    omega: float  # base angular frequency [rad/s]
    a: np.ndarray  # (n, L) sine coefficients [rad]
    b: np.ndarray  # (n, L) cosine coefficients [rad]
    condition: float  # of the column-scaled base regressor along the reference

    def joint_offsets(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Δq``, ``q̇`` and ``q̈`` of the reference at the times ``t``, each (len(t), n)."""
        w = self.omega * np.arange(1, self.a.shape[1] + 1)
        s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
        return (s @ self.a.T + c @ self.b.T, (c * w) @ self.a.T - (s * w) @ self.b.T,
                -(s * w**2) @ self.a.T - (c * w**2) @ self.b.T)

    def peaks(self) -> np.ndarray:
        """The largest ``|Δq_i|`` of the reference over one period, per joint [rad]."""
        grid = np.linspace(0.0, 2.0 * np.pi / self.omega, 400, endpoint=False)
        return np.abs(self.joint_offsets(grid)[0]).max(axis=0)

    def task_sines(self, J0: np.ndarray) -> np.ndarray:
        """The planner's ``sines`` (n, L, 3) of ``x0 + J(q0) Δq(t)``: per task row and
        harmonic ``[A, lω, φ]`` with ``A sin(lωt + φ) = c sin(lωt) + d cos(lωt)``."""
        c, d = J0 @ self.a, J0 @ self.b
        w = self.omega * np.arange(1, self.a.shape[1] + 1)
        return np.stack([np.hypot(c, d), np.broadcast_to(w, c.shape), np.arctan2(d, c)],
                        axis=-1)


def _fourier_coefficients(rng: np.random.Generator, n: int, harmonics: int
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Random Fourier coefficients (decaying as ``1/l``) projected so that the series
    starts at rest: ``Σ_l b_l = 0`` (position), ``Σ_l l a_l = 0`` (velocity) and
    ``Σ_l l² b_l = 0`` (acceleration)."""
    l = np.arange(1, harmonics + 1, dtype=float)
    a = rng.normal(size=(n, harmonics)) / l
    b = rng.normal(size=(n, harmonics)) / l
    for coeffs, constraints in ((a, l[None]), (b, np.vstack([np.ones_like(l), l**2]))):
        basis, _ = np.linalg.qr(constraints.T)
        coeffs -= (coeffs @ basis) @ basis.T
    return a, b


def _joint_room(built: Built, q0: np.ndarray, amplitude: float) -> np.ndarray:
    """Per-joint amplitude: ``amplitude``, at most :data:`LIMIT_SHARE` of the room between
    ``q0`` and the supervised joint limits (when the scenario supervises them)."""
    S = built.supervisor
    if not S.joint_limits:
        return np.full(q0.shape[0], amplitude)
    room = LIMIT_SHARE * np.minimum(q0 - S.position_low, S.position_high - q0)
    if not np.all(room > 0.0):
        raise InputError(f"identify: the excitation's start {np.round(q0, 4).tolist()} rad "
                         "has no room inside the supervised joint limits; allowed: another "
                         "--start-distance")
    return np.minimum(amplitude, room)


def _plan_ok(built: Built, exc: Excitation, J0: np.ndarray, duration: float) -> bool:
    """The planned excitation, through the inverse kinematics the controller runs, stays
    inside the supervised joint limits, away from singularities (as the task plan must,
    :data:`palpate.scenarios.build.SINGULAR_RATIO`) and :data:`CLEARANCE_M` off the
    surface (a check of the scenario's set-up on its surface, before anything runs)."""
    robot, S = built.robot, built.supervisor
    times = np.linspace(0.0, duration, max(2, int(PLAN_POINTS_PER_S * duration)))
    dq, _, _ = exc.joint_offsets(times)
    m0 = robot.manipulability(exc.q0)
    q = exc.q0
    for row in exc.x0 + dq @ J0.T:
        try:
            q = robot.inverse_kinematics(row, q)
        except InputError:
            return False
        if S.joint_limits and not np.all((S.position_low <= q) & (q <= S.position_high)):
            return False
        phi = surface_terms(robot.params, built.surface.params, q, np.zeros(robot.n))[0]
        if robot.manipulability(q) < SINGULAR_RATIO * m0 or not phi >= CLEARANCE_M:
            return False
    return True


def _reference_condition(model: pin.Model, base: BaseMap, exc: Excitation, coulomb: bool
                         ) -> float:
    """Condition number of the base regressor along one period of the joint reference,
    its columns scaled to unit norm (what the design is chosen by)."""
    data = model.createData()
    times = np.linspace(0.0, 2.0 * np.pi / exc.omega, 200, endpoint=False)
    dq, qd, qdd = exc.joint_offsets(times)
    rows = np.vstack([regressor(model, data, exc.q0 + d, v, a, coulomb)[:, base.columns]
                      for d, v, a in zip(dq, qd, qdd, strict=True)])
    rows /= np.maximum(np.linalg.norm(rows, axis=0), 1e-300)
    return float(np.linalg.cond(rows))


def design_excitation(built: Built, model: pin.Model, base: BaseMap, coulomb: bool,
                      amplitude: float, duration: float) -> Excitation:
    """The best conditioned of :data:`CANDIDATES` seeded Fourier designs around the start
    of ``built`` whose plan is feasible (:func:`_plan_ok`), at the largest amplitude that
    makes one feasible (``amplitude`` times a power of :data:`SHRINK`).

    Raises
    ------
    InputError
        When no design is feasible (naming ``--start-distance``).
    """
    q0, x0 = built.q0, built.x0
    room = _joint_room(built, q0, amplitude)
    J0 = built.robot.jacobian(q0)
    rng = np.random.default_rng(EXCITATION_SEED)
    omega = 2.0 * np.pi / PERIOD_S
    designs = []
    for _ in range(CANDIDATES):
        a, b = _fourier_coefficients(rng, built.robot.n, HARMONICS)
        exc = Excitation(q0, x0, omega, a, b, np.inf)
        scale = (room / exc.peaks())[:, None]
        exc = dataclasses.replace(exc, a=a * scale, b=b * scale)
        designs.append(dataclasses.replace(
            exc, condition=_reference_condition(model, base, exc, coulomb)))
    for shrink in SHRINK ** np.arange(SHRINK_STEPS):
        for exc in sorted(designs, key=lambda e: e.condition):
            smaller = dataclasses.replace(exc, a=shrink * exc.a, b=shrink * exc.b)
            if _plan_ok(built, smaller, J0, duration):
                return dataclasses.replace(
                    smaller, condition=_reference_condition(model, base, smaller, coulomb))
    raise InputError(f"identify: no excitation of amplitude {amplitude:g} rad down to "
                     f"{amplitude * SHRINK ** (SHRINK_STEPS - 1):.3g} rad stays inside the "
                     f"supervised joint limits, away from singularities and "
                     f"{CLEARANCE_M * 1e3:g} mm off the surface; allowed: a larger "
                     "--start-distance")


def excitation_scenario(sc: Scenario, duration: float, start_distance: float) -> Scenario:
    """The scenario of the excitation run: ``start_distance`` off the surface, free to
    leave it (palpate's robust start-up builds a start off the surface), ``duration``
    long, without faults."""
    raw = sc.model_dump(mode="json")
    raw["task"].update(duration=duration, start_distance=start_distance)
    raw["controller"].update(startup="robust", free_motion=True)
    raw["plant"]["on_separation"] = "free"
    raw.update(settle_time_s=0.0, faults=[])
    return validate(raw, "identify")


def excitation_planner(exc: Excitation, J0: np.ndarray) -> planner.PlannerParams:
    """Planner rows ``SINES`` centred on the start, no solved row, λ_d = 0."""
    n = exc.x0.shape[0]
    profiles, counts = planner.pack_profiles([[(0.0, 1.0, 0.0, 0.0)]])
    return planner.PlannerParams(
        eta=0.0, solve_row=0, row_kind=np.full(n, planner.SINES, dtype=np.int64),
        row_profile=-np.ones(n, dtype=np.int64), row_center=exc.x0.copy(),
        row_radius=np.zeros(n), plane_rows=np.zeros(2, dtype=np.int64), normal_angle0=0.0,
        orientation0=0.0, profiles=profiles, n_segments=counts, force_profile=0,
        sines=exc.task_sines(J0))


def excitation_build(base: Built, exc: Excitation) -> Built:
    """``base`` (built from :func:`excitation_scenario`) with the controller in free
    motion (no contact phases, normal estimator off) tracking the excitation."""
    n = base.robot.n
    ctrl = base.controller._replace(
        planner=excitation_planner(exc, base.robot.jacobian(exc.q0)), free_motion=True,
        gamma=0.0, phases=phases.disabled(n))
    state = controller.initial_state(ctrl, base.sensor_state.held,
                                     base.controller_state.J_hat)
    return dataclasses.replace(base, controller=ctrl, controller_state=state)


# --- estimates from the readings and the torques ----------------------------------------
def observer_replay(P: controller.ControllerParams, y: np.ndarray, tau: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The controller's GPI observer (16)-(21) run again on its readings and torques.

    The same kernels as :func:`palpate.control.controller.controller_step_into` (the
    frames, ``H``, ``N`` and the observer's right-hand side with its forward-Euler step),
    with the same torque timing: sample ``k`` reads ``y_k`` and the command ``τ_{k−1}``
    held over the last sample (zero at ``k = 0``), from the cold start at ``y_0``.

    Parameters
    ----------
    P : ControllerParams
        The controller (its model ``P.robot``, gains and period).
    y, tau : ndarray (K, n)
        The readings and the commands of the run.

    Returns
    -------
    qd_hat : ndarray (K, n)
        ``q̂2`` after sample ``k`` (the controller's logged velocity estimate).
    qdd_hat : ndarray (K, n)
        ``q̈̂_k = Ĥ⁻¹(y_k)(τ_{k−1} − N̂(y_k, q̂2)) + ẑ1`` (before the update): the
        observer's own model of the acceleration, the rate at which step ``k`` moves
        ``q̂2``.

    Notes
    -----
    The forward-Euler observer with the newest reading in its innovation is a predictor:
    ``q̂1`` after step ``k`` estimates ``q(t_{k+1})``, ``q̂2`` (the rate of ``q̂1``)
    ``q̇(t_{k+3/2})`` and ``q̈̂_k`` (the rate of ``q̂2``) ``q̈(t_{k+1})``. Measured on
    paper-experiment against MuJoCo's state: leads of 1.56-1.57 and 0.94-1.27 samples
    (docs/identification.md).
    """
    K, n = y.shape
    gains, T = P.obs_gains, P.T
    p = gains.shape[0] - 2
    xhat = observer.initial_observer_state(y[0], p)
    work = chain.chain_work(n)
    H, M, N, v = np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty(n)
    d = np.empty_like(xhat)
    qd_hat, qdd_hat = np.empty((K, n)), np.empty((K, n))
    tau_prev = np.zeros(n)
    for k in range(K):
        chain.position_into(P.robot, y[k], work, H)
        chain.newton_euler_into(P.robot, work, xhat[1], work.zero, True, N)
        observer.observer_derivative_into(gains, xhat, y[k], tau_prev, H, N, M, v, d, n)
        qdd_hat[k] = d[1] - gains[p] * (y[k] - xhat[0])  # without the innovation
        observer.observer_step_into(T, xhat, d, n)
        qd_hat[k] = xhat[1]
        tau_prev = tau[k]
    return qd_hat, qdd_hat


@dataclass(frozen=True)
class Samples:
    """Filtered, decimated regression data: ``tau ≈ W[:, :, base.columns] β`` row by row."""

    W: np.ndarray  # (m, n, p) full regressor per kept sample
    tau: np.ndarray  # (m, n) torque per kept sample [N m]
    t: np.ndarray  # (m,) sample times [s]
    use: np.ndarray  # (m, n) bool: the joint's equation of the sample enters the fit
    dropped_saturated: int  # samples left out near a torque limit


def regression_samples(model: pin.Model, log: loop.Log, qd_hat: np.ndarray,
                       qdd_hat: np.ndarray, T: float, torque_limit: np.ndarray,
                       coulomb: bool) -> Samples:
    """The regressor and the torque of every sample interval, filtered and decimated.

    The torque ``τ_k`` is held over ``[t_k, t_{k+1}]``; the row of that interval takes
    every estimate at its midpoint ``t_{k+1/2}``. The readings are the positions at the
    sample times, so ``q = (y_k + y_{k+1})/2``. The observer is a predictor
    (:func:`observer_replay`): after step ``k`` its ``q̂2`` estimates ``q̇(t_{k+3/2})``
    and ``q̈̂_k`` is ``q̈(t_{k+1})``, so the interval's ``q̇`` is ``q̂2_{k−1}`` and its
    ``q̈`` is ``(q̈̂_{k−1} + q̈̂_k)/2``. Both sides are filtered by the same zero-phase
    low-pass (:data:`CUTOFF_HZ`), :data:`SKIP_S` are dropped at both ends, and the rest
    is decimated to four samples per cutoff period; intervals within one cutoff period of
    a command at a torque limit (where the applied torque is not the command) are left
    out, and with Coulomb friction a joint's equation where its filtered speed is below
    :data:`COULOMB_MIN_SPEED` (where it may stick).
    """
    data = model.createData()
    y = log.y
    q_mid = 0.5 * (y[1:-1] + y[2:])
    v_mid = qd_hat[:-2]
    a_mid = 0.5 * (qdd_hat[:-2] + qdd_hat[1:-1])
    tau = log.tau[1:-1]
    W = np.stack([regressor(model, data, q, v, a, coulomb)
                  for q, v, a in zip(q_mid, v_mid, a_mid, strict=True)])
    sos = signal.butter(FILTER_ORDER, CUTOFF_HZ, fs=1.0 / T, output="sos")
    W = signal.sosfiltfilt(sos, W, axis=0)
    tau_f = signal.sosfiltfilt(sos, tau, axis=0)
    skip = round(SKIP_S / T)
    keep = np.zeros(tau.shape[0], dtype=bool)
    keep[skip:tau.shape[0] - skip] = True
    saturated = np.any(np.abs(tau) >= torque_limit, axis=1)
    reach = round(1.0 / (CUTOFF_HZ * T))  # the filter's memory, about one period
    near = np.convolve(saturated, np.ones(2 * reach + 1), mode="same") > 0
    step = max(1, round(1.0 / (4.0 * CUTOFF_HZ * T)))
    chosen = np.flatnonzero(keep & ~near)[::step]
    use = np.ones((chosen.shape[0], tau.shape[1]), dtype=bool)
    if coulomb:  # a slow joint may stick, which sign(q̇) does not model
        use = np.abs(signal.sosfiltfilt(sos, v_mid, axis=0)[chosen]) >= COULOMB_MIN_SPEED
    return Samples(W=W[chosen], tau=tau_f[chosen], t=log.t[1:-1][chosen] + 0.5 * T, use=use,
                   dropped_saturated=int(np.sum(keep & near)))


# --- estimation ---------------------------------------------------------------------------
def parameter_scales(pi0: np.ndarray, n: int) -> np.ndarray:
    """The size ``S`` of each parameter: ``|π0|`` plus :data:`SCALE_FLOOR` times the mean
    size of its kind (mass, first moments, inertias with the armature, viscous, Coulomb),
    or 1 for a kind the nominal model does not have (Coulomb friction)."""
    tail = TAIL_KINDS[:pi0.shape[0] // n - 10]
    kinds = np.array([*LINK_KINDS * n, *(kind for kind in tail for _ in range(n))])
    size = np.abs(pi0)
    floor = np.ones_like(size)
    for kind in set(kinds):
        mean = size[kinds == kind].mean()
        if mean > 0.0:
            floor[kinds == kind] = SCALE_FLOOR * mean
    return size + floor


@dataclass(frozen=True)
class Fit:
    """The least-squares fit (:func:`fit`)."""

    pi: np.ndarray  # (p,) the identified, physically consistent parameters
    beta_ls: np.ndarray  # (r,) the unconstrained weighted least-squares base parameters
    beta_std: np.ndarray  # (r,) their standard deviations
    sigma: np.ndarray  # (n,) the residual spread per joint of the ordinary fit [N m]
    constrained: bool  # whether the consistency constraints were active


def fit(samples: Samples, base: BaseMap, pi0: np.ndarray, n: int) -> Fit:
    """Weighted least squares of the parameters, physically consistent, near the nominal.

    A first ordinary fit of the base parameters gives each joint's residual spread
    ``σ_j``; the rows of joint ``j`` are then weighted by ``1/σ_j`` (Gautier's weighted
    least squares), which gives ``beta_ls`` and its standard deviations (decimated
    samples taken as independent). The model is the minimizer over the full parameters
    ``π = π0 + S u`` (``S``: :func:`parameter_scales`) of ``½‖Λ(W π − τ)‖² + ½ρ²‖u‖²``,
    the ridge ``ρ`` :data:`RIDGE` times the largest singular value of the weighted,
    scaled regressor (it picks the nearest-nominal model among those the data cannot tell
    apart, and leaves what the data see alone), subject to physical consistency
    (:func:`constrained_minimum`).
    """
    used = samples.use.reshape(-1)
    W = samples.W.reshape(used.shape[0], -1)[used]
    Wb = W[:, base.columns]
    tau = samples.tau.reshape(-1)[used]
    joint = np.tile(np.arange(n), samples.W.shape[0])[used]
    first, *_ = np.linalg.lstsq(Wb, tau, rcond=None)
    sigma = np.sqrt(np.bincount(joint, (tau - Wb @ first) ** 2, n)
                    / np.maximum(np.bincount(joint, minlength=n), 1))
    weights = 1.0 / np.maximum(sigma, 1e-12 * sigma.max())[joint]
    A = Wb * weights[:, None]
    beta_ls, *_ = np.linalg.lstsq(A, tau * weights, rcond=None)
    s2 = float(np.sum((A @ beta_ls - tau * weights) ** 2) / max(A.shape[0] - A.shape[1], 1))
    beta_std = np.sqrt(np.diag(s2 * np.linalg.inv(A.T @ A)))
    scale = parameter_scales(pi0, n)
    G = W * weights[:, None] * scale
    ridge = RIDGE * np.linalg.norm(G, 2)
    Q = G.T @ G + ridge**2 * np.eye(G.shape[1])
    u, constrained = constrained_minimum(Q, G.T @ ((tau - W @ pi0) * weights), pi0, scale, n)
    return Fit(pi0 + scale * u, beta_ls, beta_std, sigma, constrained)


def pseudo_inertia(pi: np.ndarray, i: int) -> np.ndarray:
    """The 4x4 pseudo-inertia of link ``i`` (Pinocchio's), linear in its 10 parameters:
    positive semi-definite exactly when a mass distribution has them (``m ≥ 0`` and the
    triangle inequalities of the principal inertias about the centre of mass, which make
    that inertia positive semi-definite too)."""
    return pin.PseudoInertia.FromDynamicParameters(pi[10 * i:10 * i + 10]).toMatrix()


def consistent(pi: np.ndarray, n: int) -> bool:
    """Every link's pseudo-inertia positive semi-definite and the armature and the
    friction non-negative (to round-off)."""
    for i in range(n):
        J = pseudo_inertia(pi, i)
        if np.linalg.eigvalsh(J).min() < -CONSISTENCY_TOL * np.abs(J).max():
            return False
    return bool(np.all(pi[10 * n:] >= 0.0))


def constrained_minimum(Q: np.ndarray, c: np.ndarray, pi0: np.ndarray, scale: np.ndarray,
                        n: int) -> tuple[np.ndarray, bool]:
    """``argmin ½uᵀQu − cᵀu`` over ``π = π0 + S u`` with every link's pseudo-inertia
    positive semi-definite and the armature and friction non-negative.

    The unconstrained minimum when it is :func:`consistent`; else a log-barrier
    interior-point method (the problem is convex, the pseudo-inertia being linear in
    ``π``: Wensing, Kim and Slotine's consistency condition) started inside (the nominal
    with each link thickened by :data:`THICKEN` of its pseudo-inertia's largest
    eigenvalue, the armature and friction raised by that share of their size), Newton
    steps with backtracking, the barrier weight divided by 10 until the duality-gap bound
    is below :data:`BARRIER_GAP` of the objective.

    Returns
    -------
    (u, constrained)
        The minimizer and whether the constraints were active.
    """
    u = np.linalg.solve(Q, c)
    if consistent(pi0 + scale * u, n):
        return u, False
    tail = slice(10 * n, pi0.shape[0])
    start = pi0.copy()
    for i in range(n):  # an isotropic thickening: m and Ixx = Iyy = Izz up
        thick = THICKEN * np.linalg.eigvalsh(pseudo_inertia(pi0, i)).max()
        start[10 * i:10 * i + 10] += thick * np.array([1, 0, 0, 0, 1, 0, 1, 0, 0, 1.0])
    start[tail] = np.maximum(start[tail], 0.0) + THICKEN * scale[tail]
    u = (start - pi0) / scale
    count = 4 * n + (pi0.shape[0] - 10 * n)  # the barrier's number of constraints

    def objective(u, weight):
        terms = _barrier(pi0 + scale * u, scale, n)
        if terms is None:
            return None
        value, grad, hess = terms
        return (weight * (0.5 * u @ Q @ u - c @ u) + value, weight * (Q @ u - c) + grad,
                weight * Q + hess)

    weight = 1.0
    for _ in range(BARRIER_ROUNDS):
        for _ in range(NEWTON_STEPS):
            value, grad, hess = objective(u, weight)
            step = -np.linalg.solve(hess, grad)
            decrement = -grad @ step
            if decrement < NEWTON_TOL:
                break
            s = 1.0
            while True:  # backtracking inside the consistent set (Armijo)
                trial = objective(u + s * step, weight)
                if trial is not None and trial[0] <= value - 0.25 * s * decrement:
                    break
                s *= 0.5
            u = u + s * step
        if count / weight < BARRIER_GAP * (1.0 + abs(0.5 * u @ Q @ u - c @ u)):
            break
        weight *= 10.0
    return u, True


PSEUDO_UNITS = np.stack([pin.PseudoInertia.FromDynamicParameters(e).toMatrix()
                         for e in np.eye(10)])
"""``∂J/∂π_p`` of a link's pseudo-inertia for each of its 10 parameters (it is linear)."""


def _barrier(pi: np.ndarray, scale: np.ndarray, n: int):
    """Value, gradient and Hessian in ``u = (π − π0)/S`` of ``−Σ_i log det J_i(π) −
    Σ_j log π_tail,j``, or None outside the consistent set."""
    p = pi.shape[0]
    value, grad, hess = 0.0, np.zeros(p), np.zeros((p, p))
    for i in range(n):
        try:
            L = np.linalg.cholesky(pseudo_inertia(pi, i))
        except np.linalg.LinAlgError:
            return None
        block = slice(10 * i, 10 * i + 10)
        JE = np.einsum("ab,pbc->pac", linalg.cho_solve((L, True), np.eye(4)), PSEUDO_UNITS)
        value -= 2.0 * np.sum(np.log(np.diag(L)))
        grad[block] -= np.einsum("paa->p", JE) * scale[block]
        hess[block, block] += np.einsum("pab,qba->pq", JE, JE) * np.outer(scale[block],
                                                                          scale[block])
    x = pi[10 * n:]
    if np.any(x <= 0.0):
        return None
    value -= np.sum(np.log(x))
    grad[10 * n:] -= scale[10 * n:] / x
    hess[10 * n:, 10 * n:] += np.diag((scale[10 * n:] / x) ** 2)
    return value, grad, hess



# --- the plant's truth and the report -------------------------------------------------------
def plant_truth(built: Built) -> tuple[ChainParams, np.ndarray]:
    """The plant's own dynamic parameters (ground truth, for the report only): the robot's
    model as the scenario's plant integrates it, and its joints' Coulomb friction
    (:func:`palpate.sim.true_dynamics`; on MuJoCo ``plant.mujoco.joint_viscous`` is added
    to the damping, ``joint_coulomb`` is the Coulomb friction)."""
    return sim.true_dynamics(built)


def _relative(error: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return error / np.maximum(np.abs(reference), 1e-300)


def model_errors(robot: RobotModel, truth: ChainParams, model: ChainParams,
                 states: np.ndarray) -> dict:
    """The gravity-torque error per joint (max over ``states``, absolute and relative to
    the largest true gravity torque of the joint) and the largest relative mass-matrix
    error ``‖H − H*‖₂ / ‖H*‖₂`` of ``model`` against ``truth``."""
    g_true = np.array([chain.gravity_torque(truth, q) for q in states])
    g_err = np.abs(np.array([chain.gravity_torque(model, q) for q in states]) - g_true)
    h_err = [np.linalg.norm(chain.mass_matrix(model, q) - chain.mass_matrix(truth, q), 2)
             / np.linalg.norm(chain.mass_matrix(truth, q), 2) for q in states]
    return {"gravity_torque_error_Nm": g_err.max(axis=0).tolist(),
            "gravity_torque_error_rel": _relative(g_err.max(axis=0),
                                                  np.abs(g_true).max(axis=0)).tolist(),
            "mass_matrix_error_rel": float(max(h_err)),
            "damping_error_rel": _relative(model.damping - truth.damping,
                                           truth.damping).tolist()}


def report_states(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """:data:`REPORT_STATES` random joint positions within the joint limits (±π where a
    limit is infinite)."""
    lo = np.where(np.isfinite(robot.position_limits[:, 0]), robot.position_limits[:, 0], -np.pi)
    hi = np.where(np.isfinite(robot.position_limits[:, 1]), robot.position_limits[:, 1], np.pi)
    return rng.uniform(lo, hi, size=(REPORT_STATES, robot.n))


@dataclass
class Identification:
    """The outcome of :func:`identify`.

    Attributes
    ----------
    scenario : Scenario
        The scenario identified (its controller's nominal model is the starting point).
    excitation : Excitation
        The excitation run.
    built : Built
        The excitation run's build (its controller tracks the excitation).
    log : loop.Log
        The excitation run's log.
    samples : Samples
        The regression data.
    base : BaseMap
        The base parameters.
    fit : Fit
        The least-squares fit (the identified parameters ``fit.pi``).
    params : ChainParams
        The identified model (the controller's chain with the parameters mapped back).
    coulomb : ndarray (n,)
        Identified Coulomb friction [N m] (zero when not identified).
    report : dict
        Errors against the plant's truth (:func:`identification_report`).
    """

    scenario: Scenario
    excitation: Excitation
    built: Built
    log: loop.Log
    samples: Samples
    base: BaseMap
    fit: Fit
    params: ChainParams
    coulomb: np.ndarray
    report: dict


def identification_report(ident: Identification, with_coulomb: bool, duration: float,
                          amplitude: float) -> dict:
    """The JSON report: the excitation, the fit, and the base parameters, gravity torque,
    mass matrix and damping of the nominal and the identified model against the plant's
    truth (the identified base parameters are those of the consistent model, ``K π``; the
    unconstrained least-squares ones are given with their standard deviations)."""
    built, base, result = ident.built, ident.base, ident.fit
    robot = built.robot
    truth, truth_coulomb = plant_truth(built)
    nominal = built.controller.robot
    beta_true = base.K @ parameter_vector(truth, truth_coulomb if with_coulomb else None)
    coulomb0 = np.zeros(robot.n) if with_coulomb else None
    beta_nominal = base.K @ parameter_vector(nominal, coulomb0)
    beta = base.K @ result.pi
    states = report_states(robot, np.random.default_rng(1))
    y = ident.log.y
    samples = ident.samples
    count = np.maximum(samples.use.sum(axis=0), 1)
    rms_tau = np.sqrt(np.sum(samples.use * samples.tau**2, axis=0) / count)
    residual = {key: _relative(np.sqrt(np.sum(samples.use * (samples.tau - samples.W @ pi) ** 2,
                                              axis=0) / count), rms_tau).tolist()
                for key, pi in (("nominal", parameter_vector(nominal, coulomb0)),
                                ("identified", result.pi))}
    return {
        "scenario": ident.scenario.name, "seed": ident.scenario.seed,
        "plant": built.scenario.plant.type, "palpate_version": palpate.__version__,
        "excitation": {
            "duration_s": duration, "amplitude_rad": amplitude,
            "reference_amplitude_rad": ident.excitation.peaks().tolist(),
            "start_distance_m": built.scenario.task.start_distance,
            "period_s": PERIOD_S, "harmonics": HARMONICS,
            "condition_number": ident.excitation.condition,
            "joint_range_rad": (y.max(axis=0) - y.min(axis=0)).tolist(),
            "samples_used": int(ident.samples.t.shape[0]),
            "equations_used": int(ident.samples.use.sum()),
            "samples_dropped_near_torque_limit": ident.samples.dropped_saturated,
            "cutoff_Hz": CUTOFF_HZ},
        "fit": {"torque_residual_rel": residual,
                "consistency_constraints_active": result.constrained},
        "coulomb_identified": with_coulomb,
        "base_parameters": [
            {"name": name, "true": float(b_t), "nominal": float(b_n), "identified": float(b),
             "least_squares": float(b_ls), "std": float(s)}
            for name, b_t, b_n, b, b_ls, s in zip(base.names, beta_true, beta_nominal, beta,
                                                  result.beta_ls, result.beta_std,
                                                  strict=True)],
        "nominal": model_errors(robot, truth, nominal, states),
        "identified": model_errors(robot, truth, ident.params, states),
        "coulomb": {"true": truth_coulomb.tolist(), "identified": ident.coulomb.tolist()},
    }


def identify(sc: Scenario, *, duration: float = DEFAULT_DURATION_S,
             amplitude: float = DEFAULT_AMPLITUDE_RAD,
             start_distance: float = DEFAULT_START_DISTANCE_M,
             on_compile: Callable[[bool], None] | None = None) -> Identification:
    """Identify the controller's model of ``sc`` on its plant (see the module docstring).

    Parameters
    ----------
    sc : Scenario
        The scenario: its robot, plant, sensor, controller gains and nominal model.
    duration : float
        Length of the excitation [s], a whole number of samples, longer than twice
        :data:`SKIP_S`.
    amplitude : float
        Largest joint excursion of the reference [rad] (less near a joint limit).
    start_distance : float
        Distance of the excitation's centre from the surface [m].
    on_compile : callable, optional
        Told when the excitation's loop compiles (:func:`palpate.compile_notice.runner`).

    Raises
    ------
    InputError
        For bad options, an infeasible excitation, an excitation that stopped or touched
        the surface, or an identified model that is not physically consistent.
    """
    _check_options(sc, duration, amplitude, start_distance)
    robot = load_robot(sc.robot)
    if robot.spatial:
        raise InputError(f"identify: {robot.name} is a spatial arm ({robot.m} task "
                         f"coordinates, {robot.n} joints); allowed: a robot with one task "
                         "coordinate per joint (its excitation is planned in task space)")
    base_built = build(excitation_scenario(sc, duration, start_distance))
    with_coulomb = bool(np.any(plant_truth(base_built)[1] > 0.0))  # a modelling choice
    model = pinocchio_model(robot, base_built.controller.robot)
    base = base_map(model, robot, with_coulomb, np.random.default_rng(0))
    exc = design_excitation(base_built, model, base, with_coulomb, amplitude, duration)
    built = excitation_build(base_built, exc)
    status, log = loop.simulate(built, sc.plant.type, None if on_compile is None
                                else compile_notice.runner(sc.plant.type, on_compile))
    if status != Status.OK:
        raise InputError(f"identify: the excitation stopped at t = {log.t[-1]:.3f} s "
                         f"({status.message}); allowed: a smaller --amplitude")
    if np.any(log.lam > 0.0):  # ground truth, as a guard of the simulation only
        first = log.t[np.argmax(log.lam > 0.0)]
        raise InputError(f"identify: the excitation touched the surface at t = {first:.3f} "
                         f"s; allowed: a larger --start-distance (now {start_distance:g} m) "
                         "or a smaller --amplitude")
    qd_hat, qdd_hat = observer_replay(built.controller, log.y, log.tau)
    samples = regression_samples(model, log, qd_hat, qdd_hat, sc.controller.T,
                                 loop.loop_params(built).torque_limit,
                                 with_coulomb)
    nominal = built.controller.robot
    pi0 = parameter_vector(nominal, np.zeros(robot.n) if with_coulomb else None)
    result = fit(samples, base, pi0, robot.n)
    params, coulomb = chain_from_parameters(nominal, result.pi)
    ident = Identification(sc, exc, built, log, samples, base, result, params, coulomb, {})
    ident.report = identification_report(ident, with_coulomb, duration, amplitude)
    return ident


def _check_options(sc: Scenario, duration: float, amplitude: float,
                   start_distance: float) -> None:
    """The command-line options, each with its allowed range."""
    T = sc.controller.T
    if not (np.isfinite(duration) and duration > 2 * SKIP_S + 1.0 / CUTOFF_HZ):
        raise InputError(f"--duration = {duration:g} s; allowed: > "
                         f"{2 * SKIP_S + 1.0 / CUTOFF_HZ:g} s")
    if abs(round(duration / T) * T - duration) > 1e-9 * duration:
        raise InputError(f"--duration = {duration:g} s; allowed: a whole number of samples "
                         f"of controller.T = {T:g} s")
    if not (np.isfinite(amplitude) and 0.0 < amplitude <= np.pi / 2):
        raise InputError(f"--amplitude = {amplitude:g} rad; allowed: (0, {np.pi / 2:.4g}]")
    if not (np.isfinite(start_distance) and start_distance > CLEARANCE_M):
        raise InputError(f"--start-distance = {start_distance:g} m; allowed: > "
                         f"{CLEARANCE_M:g} m (the excitation keeps that clearance)")


def write_results(ident: Identification, out: Path) -> list[Path]:
    """``model.json`` (the model file) and ``identification.json`` (the report) in
    ``out``, each written atomically."""
    model_path, report_path = out / "model.json", out / "identification.json"
    source = {"by": "palpate identify", "palpate_version": palpate.__version__,
              "scenario": ident.scenario.name, "seed": ident.scenario.seed,
              "plant": ident.scenario.plant.type}
    write_model_file(model_path, ident.built.robot, ident.params, ident.coulomb, source)
    write_json_atomic(report_path, ident.report)
    return [model_path, report_path]


def summary_table(ident: Identification):
    """A ``rich`` table of the nominal and identified model errors against the truth."""
    from rich.table import Table

    r = ident.report
    table = Table(title=f"identify {r['scenario']} (seed {r['seed']}, {r['plant']} plant): "
                  f"{len(ident.base.names)} base parameters, condition number "
                  f"{r['excitation']['condition_number']:.3g}")
    table.add_column("error against the plant's truth")
    table.add_column("nominal", justify="right")
    table.add_column("identified", justify="right")
    joints = ident.built.robot.joint_names
    for key, label, form in (("gravity_torque_error_rel", "gravity torque (max |Δg|)", ".3g"),
                             ("damping_error_rel", "damping", "+.3g")):
        for j, name in enumerate(joints):
            table.add_row(f"{label}, {name}", f"{100 * r['nominal'][key][j]:{form}} %",
                          f"{100 * r['identified'][key][j]:{form}} %")
    table.add_row("mass matrix (max ‖ΔH‖/‖H‖)",
                  f"{100 * r['nominal']['mass_matrix_error_rel']:.3g} %",
                  f"{100 * r['identified']['mass_matrix_error_rel']:.3g} %")
    table.add_row("torque residual on the excitation (RMS, worst joint)",
                  f"{100 * max(r['fit']['torque_residual_rel']['nominal']):.3g} %",
                  f"{100 * max(r['fit']['torque_residual_rel']['identified']):.3g} %")
    return table


# --- the HTML report ------------------------------------------------------------------------
IDENTIFY_MARKER = "identification.json"


def _scalar_rows(tree, prefix=""):
    """``(dotted key, value)`` of every number, string or boolean in a JSON tree (lists of
    numbers joined), depth first."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _scalar_rows(value, f"{prefix}{key}.")
    elif isinstance(tree, list) and all(isinstance(v, (int, float)) for v in tree):
        yield prefix[:-1], ", ".join(f"{v:.4g}" for v in tree)
    elif not isinstance(tree, list):
        yield prefix[:-1], tree


def identify_report(folder: str | Path, *, command: str | None = None):
    """The :class:`palpate.html_report.Report` of a ``palpate identify`` output folder:
    every entry of ``identification.json`` (the errors against the plant's truth, the
    excitation), and the model file."""
    import json

    from palpate.html_report import Report

    folder = Path(folder)
    try:
        report_json = json.loads((folder / IDENTIFY_MARKER).read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{folder}: not the output of palpate identify "
                         f"({' '.join(str(err).split())})") from None
    report = Report(f"palpate identify: {report_json.get('scenario', folder.name)}",
                    version=palpate.__version__, seed=report_json.get("seed"),
                    command=command)
    report.add_meta("plant", report_json.get("plant"))
    report.section("Identification").add_table(["entry", "value"],
                                               list(_scalar_rows(report_json)))
    model = folder / "model.json"
    if model.is_file():
        report.section("Model file").add_code(model.read_text())
    return report


def _register_report() -> None:
    from palpate.html_report import register_folder_kind

    register_folder_kind(IDENTIFY_MARKER, identify_report)


_register_report()
