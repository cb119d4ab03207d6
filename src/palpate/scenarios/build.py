"""From a validated :class:`Scenario` to the frozen kernel parameters and initial states."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from palpate import palpation, surfaces
from palpate.control import (
    baselines,
    estimators,
    friction,
    phases,
    planner,
    spatial,
    stiffness,
)
from palpate.control.controller import ControllerBuffers, ControllerParams, initial_state
from palpate.control.observer import gains_from_poles
from palpate.control.registry import reads_sensors
from palpate.control.supervisor import FORCE_LIMIT_FACTOR, SupervisorParams, start_from
from palpate.errors import InputError
from palpate.robots import RobotModel, chain, from_urdf, load, pose
from palpate.robots.chain import ChainParams
from palpate.robots.modelfile import read_model_file
from palpate.scenarios.schema import Scenario
from palpate.sim import ftsensor, plant_module, sensor
from palpate.sim.contact import surface_terms
from palpate.sim.drive import DriveParams, drive_params
from palpate.sim.faults import FaultParams, fault_params

START_TOLERANCE_M = 1e-6
OFF_SURFACE_TOL_M = 1e-12  # |φ(q0) − task.start_distance| at which the start search stops
MIN_NORMAL_SLOPE = 0.1  # dφ/ds along the start normal below which the search gives up
MIN_SOLVED_COMPONENT = 1e-6  # of the unit initial normal estimate on the solved row
SINGULAR_RATIO = 1e-2  # manipulability along the plan relative to the start


@dataclass(frozen=True)
class Built:
    """Everything a run needs, derived once from a scenario."""

    scenario: Scenario
    robot: RobotModel
    surface: surfaces.Surface
    sensor: sensor.SensorParams
    controller: (ControllerParams | baselines.OracleParams | baselines.MomentumParams
                 | baselines.AdmittanceParams)  # registered params (stages in ControllerParams)
    supervisor: SupervisorParams
    sensor_state: sensor.SensorState
    controller_state: ControllerBuffers  # the controller's state at the start
    noise: np.ndarray  # (K, n) measurement noise samples
    n_samples: int
    x0: np.ndarray  # start pose in task coordinates (off the surface by task.start_distance)
    q0: np.ndarray  # start joint positions, the inverse kinematics of x0
    q_start: np.ndarray  # where the plant starts: q0 + plant.start_offset_rad
    model_factors: np.ndarray  # controller model scale factor per parameter group
    faults: FaultParams  # the injected faults, as frozen arrays (sim.faults)
    drive: DriveParams  # the robot's torque interface (sim.drive)
    x_surface: np.ndarray  # the on-surface start (task.start, projected): x0 at distance 0
    aux: ftsensor.AuxParams | ftsensor.NoAux  # a baseline's extra sensors (none: NoAux)
    aux_noise: np.ndarray  # (K, m) the F/T sensor's noise samples ((0, m) when disabled)

    @property
    def core(self) -> ControllerParams:
        """The paper's controller parameters, with its stages (a baseline's ``core``)."""
        return getattr(self.controller, "core", self.controller)


def _per_joint(name: str, value, n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy() if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise InputError(f"{name} must hold {n} values (one per joint), got {arr.size}")
    return arr


def _per_task(name: str, value, robot: RobotModel) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (robot.m,):
        raise InputError(f"{name} must hold {robot.m} values (one per task coordinate: "
                         f"{', '.join(robot.task_names)}), got {arr.size}")
    return arr


def load_robot(spec) -> RobotModel:
    """The scenario's robot model."""
    try:
        if spec.urdf:
            robot = from_urdf(spec.urdf, tip_frame=spec.tip_frame, task=spec.task)
        else:
            robot = load(spec.name)
    except InputError as err:
        raise InputError(f"robot.{'urdf' if spec.urdf else 'name'}: {err}") from None
    if not robot.has_task:
        raise InputError(f"robot.name: {robot.name!r} has no task coordinates (n = {robot.n}); "
                         f"the closed loop needs one per joint, or the tool position "
                         f"(x, y, z) of an arm of 6 or more joints")
    return robot


def load_surface(spec: dict) -> surfaces.Surface:
    """The scenario's surface, compiled (an expression's errors show up here)."""
    try:
        surface = surfaces.from_spec(spec)
        surface.params  # noqa: B018 (compiles an expression)
    except InputError as err:
        raise InputError(f"surface: {err}") from None
    return surface


def _row_index(robot: RobotModel, name: str, field: str) -> int:
    if name not in robot.task_names:
        raise InputError(f"{field}: unknown task coordinate {name!r}; allowed: "
                         f"{', '.join(robot.task_names)}")
    return robot.task_names.index(name)


def _surface_at(robot: RobotModel, surface, q):
    phi, normal3, _, _, _ = surface_terms(robot.params, surface.params, q, np.zeros(robot.n))
    normal = np.array([normal3[c] if c < 3 else 0.0 for c in robot.params.task_rows])
    return phi, normal


def _start_ik(robot: RobotModel, x: np.ndarray, hint: np.ndarray,
              field: str = "task.start") -> np.ndarray:
    """Inverse kinematics of a start pose; its failure is the user's ``field``.

    Floating-point warnings are silenced: a far-off pose (e.g. projected onto a huge
    surface) overflows on its way to the out-of-reach error, and the result is checked.
    """
    what = f"task.start = {x.tolist()}" if field == "task.start" else field
    try:
        with np.errstate(all="ignore"):
            q = robot.inverse_kinematics(x, hint)
    except InputError as err:
        raise InputError(f"{what}: {err}") from None
    if not np.all(np.isfinite(q)):
        raise InputError(f"{what}: inverse kinematics found no finite joint angles")
    return q


def _solve_row(sc: Scenario, robot: RobotModel, normal: np.ndarray) -> int:
    solved = [k for k, r in sc.task.rows.items() if r.type == "solved"]
    if len(solved) > 1:
        raise InputError(f"task.rows: only one row may be 'solved', got {solved}")
    if solved:
        return _row_index(robot, solved[0], "task.rows")
    return int(np.argmax(np.abs(normal)))


def _off_surface(robot: RobotModel, surface, x_on: np.ndarray, q_on: np.ndarray,
                 normal: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """The start pose ``distance`` [m] off the surface along the outward normal at ``x_on``.

    The position rows move along the line ``x_on + s n`` (``n`` the true normal at the
    on-surface start in task coordinates, 0 on the angle rows, which are kept), and ``s``
    solves ``φ(q(s)) = distance`` by Newton steps ``s ← s − (φ − d) / (n(s) · n)``, each with
    the inverse kinematics continued from the last: exact in one step for signed-distance
    surfaces, a few for a normalized φ (sine wave) or a normal with a component outside the
    task coordinates.

    Returns
    -------
    (x0, q0)
        The start pose and its joint positions, with ``|φ(q0) − distance| ≤
        START_TOLERANCE_M``.
    """
    field = f"task.start_distance = {distance} m"
    with np.errstate(all="ignore"):  # a far-off distance fails below, with its message
        x, q, phi = _along_normal(robot, surface, x_on, q_on, normal, distance, field)
    if not abs(phi - distance) <= START_TOLERANCE_M:
        raise InputError(f"{field}: the start found is {phi:.6g} m from the surface; "
                         "allowed: a distance the start can be moved along the normal")
    return x, q


def _along_normal(robot: RobotModel, surface, x_on: np.ndarray, q_on: np.ndarray,
                  normal: np.ndarray, distance: float, field: str
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """The Newton search of :func:`_off_surface`; returns ``(x, q, φ(q))``."""
    s = distance
    x, q, phi = x_on, q_on, 0.0
    for _ in range(50):
        x = x_on + s * normal
        q = _start_ik(robot, x, q, field)
        phi, here = _surface_at(robot, surface, q)
        phi = float(phi)
        if not np.isfinite(phi) or abs(phi - distance) <= OFF_SURFACE_TOL_M:
            break
        slope = float(here @ normal)
        if not slope > MIN_NORMAL_SLOPE:
            raise InputError(f"{field}: moving the start along the surface normal "
                             f"{normal.tolist()} does not lead away from the surface (it "
                             "curves back); allowed: a smaller distance")
        s -= (phi - distance) / slope
    return x, q, phi


def _start(sc: Scenario, robot: RobotModel, surface):
    """Start pose: on the surface (projected along the solved row when asked), then moved
    ``task.start_distance`` off it along the true outward normal.

    Returns ``(x0, q0, normal, solved_row, x_surface)``: the start pose and joint
    positions, the true normal at the on-surface start (task coordinates), the solved
    row, and the on-surface start pose.
    """
    if len(sc.task.start) != robot.m:
        raise InputError(f"task.start must hold {robot.m} task coordinates "
                         f"({', '.join(robot.task_names)}), got {len(sc.task.start)}")
    hint = robot.home if sc.task.start_hint is None else _per_joint(
        "task.start_hint", sc.task.start_hint, robot.n)
    x0 = np.asarray(sc.task.start, dtype=float)
    q0 = _start_ik(robot, x0, hint)
    phi, normal = _surface_at(robot, surface, q0)
    c = _solve_row(sc, robot, normal)
    if sc.task.project_start:
        for _ in range(50):
            if abs(phi) < 1e-13:
                break
            if abs(normal[c]) < 1e-6:
                raise InputError(f"task.start: cannot project along {robot.task_names[c]}, "
                                 "the surface normal has no component on it")
            x0[c] -= phi / normal[c]
            q0 = _start_ik(robot, x0, q0)
            phi, normal = _surface_at(robot, surface, q0)
    if not (np.isfinite(phi) and np.all(np.isfinite(normal)) and np.any(normal != 0.0)):
        raise InputError(f"surface: at the start pose task.start = {x0.tolist()} the surface "
                         f"value {phi:.3g} or its normal {normal.tolist()} (in the task "
                         f"coordinates {', '.join(robot.task_names)}) is not finite or zero; "
                         "allowed: a finite surface whose normal has a component in the "
                         "task coordinates")
    if not abs(phi) <= START_TOLERANCE_M:
        raise InputError(f"task.start is {phi:.3e} m off the surface (allowed: "
                         f"{START_TOLERANCE_M:g} m); set task.project_start = true to project it")
    surface.check_contact_point(robot.tip_position(q0))
    x_surface = x0.copy()
    if sc.task.start_distance > 0:
        x0, q0 = _off_surface(robot, surface, x_surface, q0, normal, sc.task.start_distance)
    return x0, q0, normal, c, x_surface


def _initial_normal(sc: Scenario, robot: RobotModel, normal: np.ndarray) -> np.ndarray:
    t = sc.task
    if t.initial_normal is not None:
        v = _per_task("task.initial_normal", t.initial_normal, robot)
        if not np.linalg.norm(v) > 0:
            raise InputError("task.initial_normal must be a non-zero vector")
        return v / np.linalg.norm(v)
    i = _row_index(robot, t.initial_normal_plane[0], "task.initial_normal_plane")
    j = _row_index(robot, t.initial_normal_plane[1], "task.initial_normal_plane")
    if i == j:
        raise InputError(f"task.initial_normal_plane must name two different task "
                         f"coordinates, got {list(t.initial_normal_plane)}")
    v = _turned(normal, i, j, t.initial_normal_rotation_deg)
    return v / np.linalg.norm(v)


def _turned(v: np.ndarray, i: int, j: int, angle_deg: float) -> np.ndarray:
    """``v`` turned by ``angle_deg`` in the plane of its coordinates ``i`` and ``j``."""
    a = np.deg2rad(angle_deg)
    out = v.copy()
    out[i] = np.cos(a) * v[i] - np.sin(a) * v[j]
    out[j] = np.sin(a) * v[i] + np.cos(a) * v[j]
    return out


def _plane_rows(robot: RobotModel, row: int) -> np.ndarray:
    axis = robot.params.task_rows[row] - 3
    if axis < 0:
        raise InputError(f"task.rows.{robot.task_names[row]}: 'normal' is only for angle rows")
    plane = [(axis + 1) % 3, (axis + 2) % 3]
    codes = list(robot.params.task_rows)
    if not all(c in codes for c in plane):
        raise InputError(f"task.rows.{robot.task_names[row]}: 'normal' needs the two position "
                         "coordinates of its plane among the task coordinates")
    return np.array([codes.index(c) for c in plane], dtype=np.int64)


def planner_params(sc: Scenario, robot: RobotModel, x0, J_hat0, solve_row) -> planner.PlannerParams:
    """The planner arrays: row kinds and piecewise-quintic profiles (profile 0 is λ_d)."""
    n = robot.m
    for name in sc.task.rows:
        _row_index(robot, name, "task.rows")
    kinds = np.zeros(n, dtype=np.int64)
    index = -np.ones(n, dtype=np.int64)
    center = np.zeros(n)
    radius = np.zeros(n)
    profiles = [list(sc.task.force)]
    plane = np.zeros(2, dtype=np.int64)
    normal_angle0 = 0.0
    orientation0 = 0.0
    kind_of = {"quintic": planner.QUINTIC, "hold": planner.QUINTIC, "circle_cos": planner.COS,
               "circle_sin": planner.SIN, "solved": planner.SOLVED, "normal": planner.NORMAL}
    for r, name in enumerate(robot.task_names):
        spec = sc.task.rows.get(name)
        kind = spec.type if spec is not None else "hold"
        if r == solve_row:
            kind = "solved"
        elif kind == "solved":
            raise InputError(f"task.rows.{name}: only the solved row may be 'solved'")
        kinds[r] = kind_of[kind]
        if kind == "hold":
            profiles.append([(0.0, sc.task.duration, x0[r], x0[r])])
        elif kind in ("quintic", "circle_cos", "circle_sin"):
            profiles.append(list(spec.segments))
            center[r], radius[r] = spec.center, spec.radius
        elif kind == "normal":
            plane = _plane_rows(robot, r)
            normal_angle0 = float(np.arctan2(-J_hat0[plane[1]], -J_hat0[plane[0]]))
            orientation0 = float(x0[r])
            continue
        else:
            continue
        index[r] = len(profiles) - 1
    packed, counts = planner.pack_profiles(profiles)
    return planner.PlannerParams(
        eta=sc.controller.eta, solve_row=int(solve_row), row_kind=kinds, row_profile=index,
        row_center=center, row_radius=radius, plane_rows=plane, normal_angle0=normal_angle0,
        orientation0=orientation0, profiles=packed, n_segments=counts, force_profile=0)


def perturbed_model(params: ChainParams, scale: float, rng: np.random.Generator):
    """Controller model error: each link's inertial and friction parameters off by 1 + U(−e, e).

    The factors apply to the identifiable quantities: mass ``m``, first moment ``m c`` (so the
    gravity parameters are off by at most ``e``, not ``2e``), inertia about the COM, armature
    and viscous friction. Returns the perturbed parameters and the (5, n) factors.
    """
    n = params.mass.shape[0]
    f = 1.0 + rng.uniform(-scale, scale, size=(5, n))
    mass = params.mass * f[0]
    perturbed = params._replace(
        mass=mass,
        com=params.com * (f[1] / f[0])[:, None],
        inertia=params.inertia * f[2][:, None, None],
        armature=params.armature * f[3],
        damping=params.damping * f[4],
    )
    return perturbed, f


def _plan_manipulability(robot, P, x0, q0, J_hat0, times):
    """Manipulability along the planned path on the initial tangent-plane guess (a spatial
    arm's tool rotation held at the start's).

    Returns ``(manipulability (len(times),), IK residual (len(times),))``, IK continued from
    one sample to the next so the branch of the start is kept.
    """
    zero = np.zeros(x0.shape[0])
    m = np.empty(times.shape[0])
    res = np.empty(times.shape[0])
    q = q0.copy()
    spatial = x0.shape[0] < q0.shape[0]
    R0 = chain.tip_rotation(robot, q0)
    for i in range(times.shape[0]):
        x_d, xd_d = planner.offline_rows(P, times[i], J_hat0, zero)
        planner.solve_tangent_plane(P, x_d, xd_d, x0, zero, J_hat0, zero, x0.shape[0])
        if spatial:
            q, res[i], _ = pose.pose_ik(robot, x_d, R0, q, 1e-12, 50)
        else:
            q, res[i], _ = chain.inverse_kinematics_newton(robot, x_d, q, 1e-12, 50)
        m[i] = chain.manipulability(robot, q)
    return m, res


def _check_plan(robot: RobotModel, P: planner.PlannerParams, x0, q0, J_hat0, duration):
    """Footnote 1: the planned path (on the initial tangent-plane guess) avoids singularities."""
    times = np.linspace(0.0, duration, 201)
    m, res = _plan_manipulability(robot.params, P, x0, q0, J_hat0, times)
    m0 = robot.manipulability(q0)
    bad_ik = np.flatnonzero(~(res < 1e-9))
    if bad_ik.size:
        t = times[bad_ik[0]]
        raise InputError(f"task: the planned path is not feasible at t = {t:.2f} s (inverse "
                         f"kinematics residual {res[bad_ik[0]]:.2e} m: out of reach)")
    low = np.flatnonzero(m < SINGULAR_RATIO * m0)
    if low.size:
        t = times[low[0]]
        raise InputError(f"task: the planned path nears a singularity at t = {t:.2f} s "
                         f"(manipulability {m[low[0]]:.2e} < {SINGULAR_RATIO:g} x start {m0:.2e})")


def controller_params(sc: Scenario, model: ChainParams, plan: planner.PlannerParams, n: int,
                      m: int):
    """The frozen controller parameters (``n`` joints, ``m`` task coordinates)."""
    c = sc.controller
    gains = {k: _per_joint(f"controller.{k}", getattr(c, k), n) for k in ("Kp", "Kv", "Ki")}
    variant = estimators.PROJECTED if c.estimator == "projected" else estimators.LOWPASS
    return ControllerParams(
        robot=model, T=c.T, obs_gains=gains_from_poles(sc.observer.poles, sc.observer.p),
        Kp=gains["Kp"], Kv=gains["Kv"], Ki=gains["Ki"], kFi=c.kFi, gamma=c.gamma, eps=c.eps,
        estimator_variant=variant, signed_force=c.signed, free_motion=c.free_motion,
        planner=plan, phases=phases.disabled(m), gravity_comp=_gravity_comp(sc, n, m))


def stiffness_params(sc: Scenario) -> stiffness.StiffnessParams:
    """The stiffness stage (``controller.stiffness_adaptation``, issue 23); the paper's
    start-up has no touch to start the estimate from, so it forbids it."""
    c = sc.controller
    if c.startup == "paper":
        raise InputError("controller.stiffness_adaptation = true needs the contact phases; "
                         "allowed with controller.startup = 'paper': false")
    k_ref = c.stiffness_reference
    track = c.stiffness_field == "plane"
    memory, learn = (FIELD_MEMORY_S, FIELD_LEARN_TIME_S) if track else (STIFFNESS_MEMORY_S,
                                                                          LEARN_TIME_S)
    return stiffness.StiffnessParams(
        forget=1.0 - c.T / memory, max_trace=1e9, p0=1e8,
        k0=k_ref, k_min=1e2, k_max=1e7, k_ref=k_ref, exponent=STIFFNESS_EXPONENT,
        still_speed=STILL_SPEED, learn_samples=round(learn / c.T), track=int(track))


STIFFNESS_MEMORY_S = 1.0  # the RLS forgetting window [s]
LEARN_TIME_S = 1.0  # [s] after a touch the stiffness estimate learns (its ramp), then holds
STILL_SPEED = 0.0  # [m/s] the estimate learns below this tangential speed (stiffness)
STIFFNESS_EXPONENT = 0.5  # (34)'s rate ∝ √(k̂/k_ref): the integral loop's limit ∝ √k
# controller.stiffness_field = "plane": the window's fit sets the face's plane that the
# field's k̂ is referenced to, so it learns longer (the tool held still after its touch) and
# forgets the touch's fast transient sooner (measured on tissue-palpation's touch, an
# overshoot to 5 λ_d: k̂ 13.5 % off after 1 s with a 1 s memory, 0.3 % after 3 s with 0.5 s)
FIELD_LEARN_TIME_S = 3.0
FIELD_MEMORY_S = 0.5


def _gravity_comp(sc: Scenario, n: int, m: int) -> bool:
    spatial_arm = m < n
    wanted = sc.controller.gravity_compensation
    if wanted and not spatial_arm:
        raise InputError("controller.gravity_compensation = true is for spatial arms (a task "
                         "of the tool position, n >= 6); allowed here: false")
    return spatial_arm if wanted is None else wanted


CHORD_QUANTA = 40.0
"""The friction-aware observer reads the direction of the tool's motion on chords of the
readings this many tip quanta long (:func:`palpate.control.friction.chord_into`; the Touch:
3.6 mm at its start, direction within 2.9°); unquantized readings use their low-passed rate."""


def tip_quantum(sc: Scenario, robot: RobotModel, q0: np.ndarray) -> float:
    """The largest step [m] of the tool point for one step of one encoder at ``q0``
    (``sensor.resolution`` in the driver convention's coordinates, as the supervisor reads
    it); 0 for unquantized readings."""
    n = robot.n
    M = np.column_stack([sensor.to_driver(sc.sensor.adapter, e) for e in np.eye(n)])
    res = np.abs(np.linalg.inv(M)) @ _per_joint("sensor.resolution", sc.sensor.resolution, n)
    if robot.spatial:
        J = robot.geometric_jacobian(q0)[:3]
    else:
        rows = np.array([c < 3 for c in robot.params.task_rows])
        J = robot.jacobian(q0)[rows]
    return float(np.max(np.linalg.norm(J, axis=0) * res))


def friction_model(sc: Scenario, robot: RobotModel, file_coulomb: np.ndarray,
                   q0: np.ndarray) -> friction.FrictionModel:
    """The friction-aware observer's parameters (``observer.friction = true``); the joints'
    Coulomb friction is ``observer.joint_coulomb``, else ``file_coulomb`` (that of
    ``controller.model_file``, zero without one); the motion's chord from the tip quantum
    at the start ``q0``."""
    o, T = sc.observer, sc.controller.T
    if sc.controller.kind != "paper":
        raise InputError(f"observer.friction = true with controller.kind = "
                         f"{sc.controller.kind!r}: the friction-aware observer is the paper's "
                         "controller's; allowed: controller.kind = 'paper'")
    for key in ("friction_filter_s", "friction_memory_s", "friction_rest_s"):
        if not getattr(o, key) >= T:
            raise InputError(f"observer.{key} = {getattr(o, key):g} s; allowed: >= "
                             f"controller.T = {T:g} s")
    coulomb = file_coulomb if o.joint_coulomb is None else _per_joint(
        "observer.joint_coulomb", o.joint_coulomb, robot.n)
    rows = np.array([1.0 if c < 3 else 0.0 for c in robot.params.task_rows])
    return friction.FrictionModel(
        position_rows=rows, speed=o.friction_speed, velocity_rate=1.0 / o.friction_filter_s,
        memory_rate=1.0 / o.friction_memory_s,
        sine_max=o.friction_mu_max / np.sqrt(1.0 + o.friction_mu_max**2),
        rest_rate=1.0 / o.friction_rest_s, learn_after=o.friction_after_s,
        joint_coulomb=coulomb,
        coulomb_speed=o.joint_coulomb_speed, motion_rate=o.friction_motion_rate,
        chord=CHORD_QUANTA * tip_quantum(sc, robot, q0))


def _with_viscous(sc: Scenario, model: ChainParams, robot: RobotModel) -> ChainParams:
    """The controller's model with ``observer.joint_viscous`` added to its damping ``D``."""
    extra = _per_joint("observer.joint_viscous", sc.observer.joint_viscous, robot.n)
    return model._replace(damping=model.damping + extra)


DEFAULT_RAMP_FROM = "hold_push"
"""``contact.ramp_from`` when not given (:class:`palpate.control.phases.ContactSpec`): the
ramp restarts at the command's push when the impact hold ends (measured against the
others: ``docs/soft.md``)."""
DEFAULT_IMPACT_HOLD_S: float | None = 0.1
"""``contact.impact_hold_s`` when not given [s] (None: the ramp's time, before issue 23)."""


def default_impact_hold_s(k: phases.ContactSpec) -> float:
    """``contact.impact_hold_s`` when not given: :data:`DEFAULT_IMPACT_HOLD_S`, or the
    ramp's time."""
    return k.ramp_time_s if DEFAULT_IMPACT_HOLD_S is None else DEFAULT_IMPACT_HOLD_S


def phase_params(sc: Scenario, robot: RobotModel, J_hat0: np.ndarray) -> phases.PhaseParams:
    """The contact phases of the robust start-up (``[contact]``)."""
    k = sc.contact
    ramp_from = DEFAULT_RAMP_FROM if k.ramp_from is None else k.ramp_from
    rows = np.array([1.0 if c < 3 else 0.0 for c in robot.params.task_rows])
    if k.approach_direction is None:
        direction = -J_hat0 * rows
    else:
        direction = _per_task("contact.approach_direction", k.approach_direction,
                              robot) * rows
    if not np.linalg.norm(direction) > 0:
        raise InputError(f"contact.approach_direction = {direction.tolist()} has no component "
                         f"on the position coordinates ({', '.join(robot.task_names)}); "
                         "allowed: a non-zero vector")
    release = k.liftoff_threshold_N if k.liftoff_threshold_N is not None \
        else 0.5 * k.detect_threshold_N
    if not release < k.detect_threshold_N:
        raise InputError(f"contact.liftoff_threshold_N = {release} must be below "
                         f"contact.detect_threshold_N = {k.detect_threshold_N}")
    direction = direction / np.linalg.norm(direction)
    return phases.PhaseParams(
        enabled=True, direction=direction, position_rows=rows,
        speed=k.approach_speed, accel_time=k.accel_time_s,
        return_speed=3.0 * k.approach_speed if k.search_return_speed is None
        else k.search_return_speed,
        max_distance=k.approach_max_distance,
        detect=k.detect_threshold_N, release=release, persistence=k.detect_persistence_s,
        liftoff_persistence=k.detect_persistence_s if k.liftoff_persistence_s is None
        else k.liftoff_persistence_s, liftoff_distance=k.liftoff_distance,
        liftoff_timeout=k.liftoff_timeout_s,
        ramp_time=k.ramp_time_s, retreat_distance=k.retreat_distance, warmup=k.warmup_s,
        normal_from_force=k.normal_guess == "force",
        impact_hold=default_impact_hold_s(k) if k.impact_hold_s is None else k.impact_hold_s,
        bias_rate=1.0 / k.bias_time_s,
        bumpless_dynamic=robot.spatial if k.bumpless is None else k.bumpless == "dynamic",
        probe=k.warmup_exit == "probe",
        error_clip=np.inf if k.force_error_clip is None else k.force_error_clip,
        search=_search_directions(k.search_angles_deg, direction, rows),
        ramp_from=phases.RAMP_FROM_CODES[ramp_from],
        rebound_height=k.rebound_height if k.rebound_push > 0 else np.inf,
        rebound_push=k.rebound_push)


def _search_directions(angles_deg, direction: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The directions of the search's approaches (``contact.search_angles_deg``): the first
    approach's ``direction`` turned by each angle in the plane of the two position rows."""
    plane = np.flatnonzero(rows)
    if angles_deg and plane.size != 2:
        raise InputError(f"contact.search_angles_deg = {list(angles_deg)}: a search turns the "
                         f"approach in the plane of two position rows, and this arm has "
                         f"{plane.size}; allowed: [] (no search)")
    if not angles_deg:
        return np.zeros((0, direction.shape[0]))
    return np.array([_turned(direction, plane[0], plane[1], a) for a in angles_deg])


def _start_phase(sc: Scenario, robot: RobotModel, surface, q0) -> int:
    """The controller's phase at ``t₀``: the paper's CONTACT (which needs a start in
    contact), else WARMUP."""
    phi0, _ = _surface_at(robot, surface, q0)
    in_contact = abs(phi0) <= START_TOLERANCE_M
    if sc.controller.startup == "paper":
        if not in_contact:
            raise InputError(f"controller.startup = 'paper' assumes contact at t0, but the "
                             f"start is {phi0:.3g} m off the surface; allowed: a start on "
                             "the surface, or controller.startup = 'robust'")
        return phases.CONTACT
    return phases.WARMUP


def _samples(seconds: float, T: float) -> int:
    """A duration as a whole number of samples, at least one."""
    return max(1, round(seconds / T))


def _weight_at_tool(robot: RobotModel, q: np.ndarray) -> float:
    """``‖J⁻ᵀ(q) g(q)‖``: the task force of the robot's own weight at ``q`` [N] (what an arm
    resting on the surface pushes with); for a spatial arm the force part of the wrench
    ``(J Jᵀ)⁻¹ J g`` with the geometric Jacobian."""
    if robot.spatial:
        J = robot.geometric_jacobian(q)
        return float(np.linalg.norm(np.linalg.solve(J @ J.T, J @ robot.gravity(q))[:3]))
    return float(np.linalg.norm(np.linalg.solve(robot.jacobian(q).T, robot.gravity(q))))


def supervisor_params(sc: Scenario, robot: RobotModel, sens: sensor.SensorParams,
                      ctrl: ControllerParams, q0: np.ndarray) -> SupervisorParams:
    """The frozen supervisor parameters: the ``[supervisor]`` table over the robot's limits,
    the encoders of the sensor and the controller's gains.

    The encoder map ``M`` is the driver convention's linear map (``sensor.to_driver`` of the
    unit vectors), in whose coordinates ``sensor.resolution`` is given. The jump gate of
    joint ``i`` admits ``jump_speed_factor x velocity_limit_i x T`` per sample plus
    ``jump_steps`` times the resolution seen on that joint, ``Σ_j |M⁻¹_ij| res_j`` (one step
    of every encoder it is read from). Durations become whole samples.
    """
    spec, n, T = sc.supervisor, robot.n, sc.controller.T
    M = np.column_stack([sensor.to_driver(sens.adapter, e) for e in np.eye(n)])
    res = sens.resolution
    damping = ctrl.Kv if spec.stop_damping is None else _per_joint(
        "supervisor.stop_damping", spec.stop_damping, n)
    max_force = spec.max_force_N
    if max_force is None:
        max_force = FORCE_LIMIT_FACTOR * (max(max(s[2], s[3]) for s in sc.task.force)
                                          + _weight_at_tool(robot, q0))
    limits = robot.position_limits
    margin = spec.joint_limit_margin_rad
    if spec.joint_limits and not np.all(limits[:, 1] - limits[:, 0] > 2 * margin):
        raise InputError(f"supervisor.joint_limit_margin_rad = {margin}: leaves no range "
                         f"between the position limits {limits.tolist()} rad")
    return SupervisorParams(
        encoder_map=M,
        jump_per_sample=spec.jump_speed_factor * np.asarray(robot.velocity_limits) * T,
        jump_quantization=spec.jump_steps * (np.abs(np.linalg.inv(M)) @ res),
        watchdog_samples=_samples(spec.watchdog_s, T),
        stuck_samples=_samples(spec.stuck_window_s, T),
        stuck_tolerance=np.maximum(0.5 * res, 1e-12),
        stuck_travel=np.maximum(spec.stuck_steps * res, spec.stuck_min_travel_rad),
        torque_limit=np.asarray(robot.torque_limits, dtype=float),
        saturation_samples=_samples(spec.max_saturation_s, T), max_force=float(max_force),
        velocity_limit=spec.velocity_factor * np.asarray(robot.velocity_limits, dtype=float),
        joint_limits=spec.joint_limits, position_low=limits[:, 0] + margin,
        position_high=limits[:, 1] - margin, stop_damping=np.asarray(damping, dtype=float),
        standstill_speed=spec.standstill_speed_rad_s, stop_samples=_samples(spec.max_stop_s, T),
        start=start_from(sc.controller.rebased))


def _offset_start(sc: Scenario, robot: RobotModel, surface, q0: np.ndarray) -> np.ndarray:
    """The plant's start, ``q0 + plant.start_offset_rad``; a start inside the surface
    (``φ < 0``) is the field's error."""
    offset = _per_joint("plant.start_offset_rad", sc.plant.start_offset_rad, robot.n)
    q = q0 + offset
    phi, _ = _surface_at(robot, surface, q)
    if not float(phi) >= -START_TOLERANCE_M:
        raise InputError(f"plant.start_offset_rad = {offset.tolist()}: puts the tool "
                         f"{-float(phi):.3g} m inside the surface; allowed: offsets that "
                         "leave the tool on or outside it (phi >= 0)")
    return q


def _check_start_limits(S: SupervisorParams, robot: RobotModel, y0: np.ndarray,
                        field: str = "task.start") -> None:
    """A start reading outside the supervised position limits would stop at once."""
    if not S.joint_limits:
        return
    for i, name in enumerate(robot.joint_names):
        if not S.position_low[i] <= y0[i] <= S.position_high[i]:
            raise InputError(
                f"{field}: joint {name} starts at {y0[i]:.4f} rad, outside its supervised "
                f"limits [{S.position_low[i]:.4f}, {S.position_high[i]:.4f}] rad (the robot's "
                "position limits less supervisor.joint_limit_margin_rad); allowed: a start "
                "inside them, or supervisor.joint_limits = false")


def _tool_axis(sc: Scenario) -> np.ndarray:
    axis = np.asarray(sc.spatial.tool_axis, dtype=float)
    return axis / np.linalg.norm(axis)


def _aligned_start(sc: Scenario, robot: RobotModel, x0: np.ndarray, q0: np.ndarray,
                   J_hat0: np.ndarray) -> np.ndarray:
    """A spatial arm's start with ``spatial.orientation = "normal"``: the tool turned about
    its tool point (φ unchanged) by the smallest rotation that aligns its axis with the
    initial guess ``−Ĵ_φx(t₀)``, where the controller believes the normal is."""
    if sc.spatial.orientation != "normal":
        return q0
    from scipy.spatial.transform import Rotation  # 0.2 s to import: spatial arms only

    R = robot.tip_rotation(q0)
    axis = R @ _tool_axis(sc)
    target = -J_hat0 / np.linalg.norm(J_hat0)
    turn, _ = Rotation.align_vectors([target], [axis])  # the smallest rotation
    return _start_ik_pose(robot, x0, turn.as_matrix() @ R, q0)


def _start_ik_pose(robot: RobotModel, x: np.ndarray, R: np.ndarray, hint: np.ndarray):
    try:
        return robot.inverse_kinematics(x, hint, rotation=R)
    except InputError as err:
        raise InputError(f"spatial.orientation = 'normal': the start pose with the tool "
                         f"axis along the initial normal guess: {err}") from None


def _spatial_controller(sc: Scenario, robot: RobotModel, ctrl: ControllerParams,
                        q0: np.ndarray):
    """The spatial arm's controller parameters: ``ctrl`` with its pose stage."""
    spec = sc.spatial
    params = spatial.PoseParams(
        orientation=spatial.ORIENTATIONS[spec.orientation], tool_axis=_tool_axis(sc),
        turn_rate=1.0 / spec.turn_time_s, posture=q0.copy(),
        posture_gain=spec.posture_gain if robot.n > 6 else 0.0,
        ik_damping=spec.ik_damping, ik_manipulability=spec.ik_manipulability)
    return ctrl._replace(pose=params)


def _ft_noise_std(sc: Scenario, robot: RobotModel) -> float:
    std = sc.baseline.ft_noise_std_N
    return ftsensor.FORCE_STD_N.get(robot.name, ftsensor.DEFAULT_FORCE_STD_N) if std is None \
        else std


def _baseline_controller(sc: Scenario, robot: RobotModel, controller, y0: np.ndarray,
                         J_hat0: np.ndarray):
    """The controller of ``controller.kind``: the paper's ``controller`` itself, or a
    baseline around its parameters (:mod:`palpate.control.baselines`)."""
    kind = sc.controller.kind
    if kind == "paper":
        return controller
    if robot.spatial:
        raise InputError(f"controller.kind = {kind!r}: the baselines run on arms with one task "
                         f"coordinate per joint; {robot.name} has {robot.m} for {robot.n} "
                         "joints; allowed here: 'paper'")
    ctrl, spec = controller, sc.baseline
    if kind == "oracle":
        return baselines.OracleParams(ctrl._replace(gamma=0.0, signed_force=True))
    if kind == "momentum":
        gain = spec.momentum_gain
        if gain is None:
            gain = float(np.min(np.abs(np.real(np.atleast_1d(sc.observer.poles)))))
        return baselines.MomentumParams(ctrl, np.full(robot.n, float(gain)))
    if sc.controller.startup != "paper":
        raise InputError("controller.kind = 'admittance' runs with controller.startup = "
                         "'paper' (its force loop starts in contact at t0); allowed: 'paper'")
    stiffness = baselines.position_stiffness(chain.jacobian(ctrl.robot, y0), ctrl.Kp, J_hat0)
    min_force = spec.admittance_min_force_N
    if min_force is None:
        min_force = 0.25 * max(max(s[2], s[3]) for s in sc.task.force)
    return baselines.AdmittanceParams(ctrl, spec.admittance_bandwidth / stiffness,
                                      spec.admittance_bandwidth, float(min_force))


def _aux_sensors(sc: Scenario, robot: RobotModel, controller, n_samples: int):
    """The extra sensors of a baseline that reads them, with their noise (drawn from the
    seed's third stream: the paper's two are unchanged), or none."""
    position_rows = np.array([1.0 if c < 3 else 0.0 for c in robot.params.task_rows])
    if not reads_sensors(controller):
        return ftsensor.disabled(sc.controller.T), np.zeros((0, robot.m))
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(2,)))
    noise = ftsensor.force_noise(rng, n_samples, _ft_noise_std(sc, robot), position_rows)
    return ftsensor.aux_params(sc.controller.T, sc.baseline.ft_cutoff_hz), noise


def _free_start(sc: Scenario, robot: RobotModel, x0: np.ndarray):
    """A start in free space that the caller chose without the true surface (palpate
    explore's probes): ``task.start`` itself, the normal guess ``task.initial_normal``."""
    hint = robot.home if sc.task.start_hint is None else _per_joint(
        "task.start_hint", sc.task.start_hint, robot.n)
    q0 = _start_ik(robot, x0, hint)
    normal = _initial_normal(sc, robot, np.zeros(robot.m))
    return x0, q0, normal, _solve_row(sc, robot, normal), x0.copy()


def build(sc: Scenario, robot: RobotModel | None = None, free_start: bool = False) -> Built:
    """Validate the scenario against its robot and surface and derive every parameter
    (``robot``: the loaded robot, to skip loading it again; ``free_start``: start at
    ``task.start`` in free space, :func:`_free_start`)."""
    plant_module(sc.plant.type)  # a registered plant (InputError naming the allowed ones)
    robot = load_robot(sc.robot) if robot is None else robot
    surface = load_surface(sc.surface)
    n = robot.n
    x0, q0, normal, c, x_surface = (_free_start(sc, robot, np.asarray(sc.task.start, float))
                                    if free_start else _start(sc, robot, surface))
    J_hat0 = _initial_normal(sc, robot, normal)
    # the robust start-up re-bases the path where it first touches, and with the force
    # guess reads the normal there: the guess's tangent plane through the start is then no
    # path the controller follows (a path out of reach stops the run: Status.IK_FAILED)
    robust = sc.controller.startup == "robust"
    force_guess = robust and sc.contact.normal_guess == "force"
    rebased = force_guess or (robust and sc.task.start_distance > 0)
    if not abs(J_hat0[c]) >= MIN_SOLVED_COMPONENT and not force_guess:
        field = ("task.initial_normal" if sc.task.initial_normal is not None
                 else "task.initial_normal_rotation_deg")
        raise InputError(f"{field}: the initial normal estimate {np.round(J_hat0, 6).tolist()} "
                         f"has no component on the solved row {robot.task_names[c]} (allowed: "
                         f"|component| >= {MIN_SOLVED_COMPONENT:g} of the unit vector)")
    plan = planner_params(sc, robot, x0, J_hat0, c)
    if not rebased:
        _check_plan(robot, plan, x0, q0, J_hat0, sc.task.duration)

    seeds = np.random.SeedSequence(sc.seed).spawn(2)
    model, factors = perturbed_model(robot.params, sc.model_error.scale,
                                     np.random.default_rng(seeds[0]))
    file_coulomb = np.zeros(n)
    if sc.controller.model_file is not None:  # model_factors still records the draw
        model, file_coulomb = read_model_file(sc.controller.model_file, robot,
                                              "controller.model_file")
    ctrl = controller_params(sc, model, plan, n, robot.m)
    if sc.controller.startup == "robust":
        ctrl = ctrl._replace(phases=phase_params(sc, robot, J_hat0))
    if sc.controller.adapts_stiffness:
        ctrl = ctrl._replace(stiffness=stiffness_params(sc))
    elif sc.controller.stiffness_field != "hold":
        raise InputError("controller.stiffness_field: needs controller.stiffness_adaptation "
                         "= true; allowed with it off: 'hold'")
    palpation.check_inclusion(sc)
    if sc.friction_observer:
        ctrl = ctrl._replace(robot=_with_viscous(sc, ctrl.robot, robot))
    start_phase = _start_phase(sc, robot, surface, q0)
    controller = ctrl
    if robot.spatial:
        q0 = _aligned_start(sc, robot, x0, q0, J_hat0)
        controller = _spatial_controller(sc, robot, ctrl, q0)
    if sc.friction_observer:
        controller = controller._replace(friction=friction_model(sc, robot, file_coulomb,
                                                                        q0))

    n_samples = sc.n_samples  # a whole number within the schema's cap
    noise_std = _per_joint("sensor.noise_std", sc.sensor.noise_std, n)
    noise = np.random.default_rng(seeds[1]).normal(size=(n_samples, n)) * noise_std
    adapter = sensor.OPENHAPTICS if sc.sensor.adapter == "openhaptics" else sensor.IDENTITY
    if adapter == sensor.OPENHAPTICS and n != 3:
        raise InputError("sensor.adapter = 'openhaptics' needs a 3-joint robot")
    sens = sensor.SensorParams(_per_joint("sensor.resolution", sc.sensor.resolution, n),
                               int(sc.sensor.delay), adapter)
    # the controller starts from what its encoders read, not from the true pose
    y0 = sensor.from_driver(adapter, sensor.quantize(sensor.to_driver(adapter, q0),
                                                     sens.resolution))
    sensor_state = sensor.SensorState(y0.copy())
    supervisor = supervisor_params(sc, robot, sens, ctrl, q0)
    _check_start_limits(supervisor, robot, y0)
    q_start = _offset_start(sc, robot, surface, q0)
    if sc.plant.start_offset_rad != 0.0:
        sensor_state = sensor.SensorState(sensor.from_driver(adapter, sensor.quantize(
            sensor.to_driver(adapter, q_start), sens.resolution)))
        _check_start_limits(supervisor, robot, sensor_state.held, "plant.start_offset_rad")
    state = initial_state(controller, y0, J_hat0, start_phase, ctrl.phases.direction, q0)
    controller = _baseline_controller(sc, robot, controller, y0, J_hat0)
    aux, aux_noise = _aux_sensors(sc, robot, controller, n_samples)
    return Built(
        scenario=sc, robot=robot, surface=surface, sensor=sens,
        controller=controller, supervisor=supervisor, sensor_state=sensor_state,
        controller_state=state,
        noise=noise, n_samples=n_samples, x0=x0, q0=q0, q_start=q_start, model_factors=factors,
        faults=fault_params(sc.faults, sc.controller.T, n_samples, n), x_surface=x_surface,
        drive=drive_params(sc.plant.drive, ctrl.robot, robot.params), aux=aux,
        aux_noise=aux_noise)
