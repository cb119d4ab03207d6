"""The MuJoCo plant: the same closed loop on a soft-contact physics engine.

The robot comes from :meth:`palpate.robots.model.RobotModel.to_mjcf` (same kinematics,
inertias, armature, damping, torque motors limited to ``±τ_max``); the surface is added
as native MuJoCo geometry and only the tool sphere ``tip_geom`` may touch it (one
explicit contact ``<pair>``). Nothing of MuJoCo reaches the controller: per sample it gets
the sensor reading ``y_k`` of ``data.qpos`` and nothing else.

Geometry (φ > 0 in free space, outward normal)
    The tool is a sphere of radius :data:`TIP_RADIUS_M` centred at the ``tip`` site. To make
    the tool *point* touch when it reaches φ = 0, every surface is built offset inward by
    that radius: plane → MuJoCo plane through ``point − ρ n``; circle / cylinder → cylinder
    of radius ``r − ρ`` along the axis (half-length twice the robot's reach); sphere →
    sphere of radius ``r − ρ``; sine wave → height field of the inward offset curve
    (never a mesh). Free space must be outside cylinders and spheres; expressions are not
    supported. Each kind's builder lives in its module (:mod:`palpate.surfaces.kinds`).

Contact (knobs ``plant.mujoco``)
    Friction: Coulomb ``μ = friction`` (``plant.friction`` when set: :func:`make`;
    elliptic cone, ``condim = 3``; ``condim = 1`` when ``μ = 0``), with
    ``noslip_iterations`` of MuJoCo's no-slip solver (0: none, its soft friction lets a
    stuck tool creep; tests/test_coulomb.py measures both against the rigid plant).
    Normal compliance: MuJoCo's soft constraint with a constant impedance
    ``d`` (:data:`IMPEDANCE`, ``solimp = (d, d, …)``) and ``solref = (timeconst,
    dampratio)`` chosen so the *static* contact stiffness is ``k = stiffness`` [N/m]:
    in equilibrium MuJoCo's constraint gives ``R f = k_ref r`` with ``R = (1 − d)/d · Â``,
    ``k_ref = 1/(d · timeconst² · dampratio²)`` and ``Â = 1/m̂`` its approximation of the
    inverse effective mass at the tip, hence ``f / r = m̂ ω² / (1 − d)`` with
    ``ω = 1/(timeconst · dampratio)``. So ``ω = sqrt((1 − d) k / m̂)``,
    ``timeconst = 1/(ζ ω)``, ``dampratio = ζ = damping_ratio``: the penetration under a
    push λ is ``λ/k``, and the constraint-space transient is a spring of stiffness ``k``
    with damping ratio ``ζ``. ``m̂ = 1/body_invweight0`` of the tool body: the constant
    that MuJoCo itself uses in ``R`` (computed at ``qpos0 = 0``; it is not the exact
    effective mass ``1/(J_φ H⁻¹ J_φᵀ)`` at the contact, which only changes the transient,
    not the static stiffness).

    Friction dimensions get their own reference ``solreffriction = (friction_timeconst_s,
    1)`` (0.2 s by default) and
    ``impratio = 10``. MuJoCo's convex soft contact lifts a sliding tool off the surface
    at a rate that grows with the friction damping ``b_f`` (the lift ``≈ μ b_f v_t/k_ref``,
    relative to the static penetration ``μ b_f v_t d m̂ / ((1 − d) λ)``); with the default
    ``b_f = b`` of the normal reference that exceeded the penetration ``λ/k`` and the tool
    hopped off for single steps (chatter) whenever ``k ≳ 5e3 N/m`` on the Touch at
    μ = 0.2. The long friction time constant (``b_f ≈ 10.5 s⁻¹``) keeps the lift at ≈ 20 %
    of the penetration; the larger ``impratio`` keeps the friction's creep (soft stick
    below ≈ 0.5 mm/s) small. The lift grows with ``m̂ v_t / λ``: a UR5 (m̂ = 6.5 kg,
    against the Touch's 0.26 kg) sliding at 0.17 m/s hopped off 203 times in 13 s at 0.2 s
    (force error 13 % of 15 N), 14 times at 1 s (4 %); the spatial scenarios set 1 s, with
    the same tilt of the estimated normal while sliding (4°), i.e. the same friction.

Joints
    Unmodelled Coulomb friction ``frictionloss = joint_coulomb`` and viscous friction
    ``joint_viscous`` added to the model damping (the controller knows neither).

Time
    ``timestep`` [s] must divide the control period ``T``: ``m = T / timestep`` MuJoCo
    steps per sample with the torque held (``implicitfast`` integrator). The run starts at
    rest at the scenario's start pose: on the surface exactly at zero penetration (no
    pre-load), or ``task.start_distance`` off it in free space. From a start in contact the
    first sample already carries the force of the first command (the impedance ``d``
    transmits a push at once); the penetration settles to ``λ/k`` with the contact time
    constant.

Input (:class:`palpate.sim.inputs.PlantInput`, held over the sample like ``τ``)
    ``u.tau`` goes to the motors (``ctrl``, limited by MuJoCo's ``ctrlrange``). The external
    force ``u.f_ext`` (world frame, on the tool point, not saturated) enters as the
    generalized force ``qfrc_applied = J_v(q_k)ᵀ f_ext`` with the ``tip`` site's Jacobian
    (``mj_jacSite``) at the sample's start. ``u.brake[0] == 1`` locks every joint: no step
    is taken, ``qpos`` is held and ``qvel`` set to 0, and one forward pass at that state
    with the held command evaluates the contact force (the force MuJoCo's constraint
    solver gives at the locked pose).

Logged ground truth of sample ``k`` (:func:`truth_into`, :func:`advance`)
    ``λ_k``: MuJoCo's normal force between tool and surface (``mj_contactForce``, summed over
    the tool–surface contacts) from the forward pass at ``(q_k, q̇_k, τ_k)``, i.e. of the
    first step of the sample; ``φ_k``: the surface's own φ at the ``tip`` site;
    the true normal: the surface normal there, and the task coordinates, both with one
    entry per task row (``m`` of them, 3 for a spatial arm of 6 or 7 joints whose task is
    the tool position, :func:`task_coordinates_into`); ``q̇_k = data.qvel``; the impulse of the
    sample: ``∫ λ dt`` over its steps (each step's force times the time step; a soft
    contact has no impulsive force, so an impact shows as a force peak instead).

Separation (``plant.on_separation``)
    MuJoCo's contact is unilateral by construction: the tool leaves and meets the surface
    by itself. With ``"stop"``, no tool–surface contact for more than
    :data:`LOST_CONTACT_S` after the tool has touched the surface once stops the run with
    ``Status.LOST_CONTACT`` (a run that starts off the surface is not stopped before its
    first touch; locked joints never count); with ``"free"`` the run goes on.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING, Annotated

import numpy as np
from pydantic import Field

from palpate.errors import InputError
from palpate.robots import chain
from palpate.robots.chain import ChainParams
from palpate.sim import soft_contact
from palpate.sim.rigid import FREE, STOP
from palpate.specs import MAX_SUBSTEPS, NonNegativeFloat, PositiveFloat, Strict, number_or_list
from palpate.status import Status
from palpate.surfaces import Surface, SurfaceParams, surface_eval

if TYPE_CHECKING:
    import mujoco

    from palpate.robots.model import RobotModel
    from palpate.scenarios.build import Built


class _Lazy:
    """``mujoco``, imported at its first use: the scenario schema reads this module's
    :class:`MujocoSpec` (every ``palpate`` command), and ``import mujoco`` takes 0.3-0.7 s."""

    def __getattr__(self, name: str):
        import mujoco as module

        globals()["mujoco"] = module
        return getattr(module, name)


if not TYPE_CHECKING:
    mujoco = _Lazy()


class MujocoSpec(Strict):
    """Realism knobs of the MuJoCo plant (``[plant.mujoco]``, read when ``plant.type =
    "mujoco"``; see the module docstring)."""

    friction: Annotated[float, Field(ge=0)] = 0.2
    stiffness: PositiveFloat = 3.0e4
    damping_ratio: PositiveFloat = 1.0
    # [N m], [N m s/rad]: one value per joint, or one for all (any joint count)
    joint_coulomb: number_or_list(NonNegativeFloat) = 0.0
    joint_viscous: number_or_list(NonNegativeFloat) = 0.0
    timestep: PositiveFloat = 2.5e-4
    # solreffriction time constant [s]: the friction's damping lifts a sliding tool by
    # ≈ μ b_f v_t d m̂ / ((1 − d) λ) of its penetration (sim.mujoco_plant); heavy, fast arms
    # need a longer one than the Touch's 0.2 s (docs/spatial.md)
    friction_timeconst_s: Annotated[float, Field(gt=0, le=10.0)] = 0.2
    # MuJoCo's no-slip solver iterations (model.opt.noslip_iterations): 0 keeps its soft,
    # regularized friction; some 10 make a stick hard (no creep)
    noslip_iterations: Annotated[int, Field(ge=0, le=1000)] = 0


Knobs = MujocoSpec  # the plant API's name for its keys
KNOBS_TABLE = "mujoco"  # they are the table [plant.mujoco]
IMPULSIVE = False  # soft contact: an impact shows as a force peak, not an impulse


def contact_friction(spec) -> float:
    """The contact's Coulomb μ: ``plant.friction`` if set, else ``plant.mujoco.friction``."""
    return float(spec.mujoco.friction if spec.friction is None else spec.friction)


def check_period(spec, T: float) -> None:
    """A scenario's ``[plant]`` ``spec`` at the sample period ``T``: at most
    :data:`palpate.specs.MAX_SUBSTEPS` MuJoCo steps per sample (``ValueError`` otherwise)."""
    steps = T / spec.mujoco.timestep
    if not steps <= MAX_SUBSTEPS:
        raise ValueError(
            f"controller.T / plant.mujoco.timestep = {T:g} s / "
            f"{spec.mujoco.timestep:g} s = {steps:.4g} steps per sample; "
            f"allowed: 1 to {MAX_SUBSTEPS}")


TIP_RADIUS_M = 0.002  # tool sphere radius [m]
IMPEDANCE = 0.95  # constant solimp impedance d (0 < d < 1)
IMPRATIO = 10.0  # friction-to-normal impedance ratio (R_friction = R_normal / impratio)
SOLIMP_WIDTH = 0.001  # solimp width [m] (irrelevant with d0 = dmax)
LOST_CONTACT_S = 0.05  # longest time without tool–surface contact [s]
SURFACE_GEOM = "surface"
TIP_GEOM = "tip_geom"
TIP_SITE = "tip"
SOLVER_TOLERANCE = 1e-10
SOLVER_ITERATIONS = 100
STEP_RATIO_TOL = 1e-9


@dataclass(frozen=True)
class ContactSetting:
    """The MuJoCo contact parameters derived from the ``plant.mujoco`` knobs.

    Attributes
    ----------
    stiffness : float
        Static normal stiffness ``k`` [N/m] (penetration = λ/k).
    damping_ratio : float
        Damping ratio ``ζ`` of the constraint-space transient.
    impedance : float
        Constant MuJoCo impedance ``d`` (``solimp[0] = solimp[1]``).
    effective_mass : float
        ``m̂ = 1/Â`` [kg], MuJoCo's approximate effective mass of the tool body.
    timeconst, dampratio : float
        The ``solref`` pair.
    friction : float
        Coulomb coefficient ``μ``.
    """

    stiffness: float
    damping_ratio: float
    impedance: float
    effective_mass: float
    timeconst: float
    dampratio: float
    friction: float

    @property
    def solref(self) -> np.ndarray:
        """``(timeconst, dampratio)``."""
        return np.array([self.timeconst, self.dampratio])

    @property
    def solimp(self) -> np.ndarray:
        """``(d, d, width, 0.5, 2)``: a constant impedance."""
        return np.array([self.impedance, self.impedance, SOLIMP_WIDTH, 0.5, 2.0])


def contact_setting(stiffness: float, damping_ratio: float, effective_mass: float,
                    friction: float, impedance: float = IMPEDANCE) -> ContactSetting:
    """``solref``/``solimp`` giving a static contact stiffness ``k`` (see the module docstring).

    Parameters
    ----------
    stiffness : float
        Normal stiffness [N/m], > 0.
    damping_ratio : float
        Damping ratio, > 0.
    effective_mass : float
        MuJoCo's effective mass ``m̂`` of the tool body [kg], > 0.
    friction : float
        Coulomb coefficient, >= 0.
    impedance : float, default :data:`IMPEDANCE`
        Constant impedance ``d`` in (0, 1).

    Returns
    -------
    ContactSetting
        With ``timeconst = 1/(ζ ω)``, ``ω = sqrt((1 − d) k / m̂)``, ``dampratio = ζ``.
    """
    if not (stiffness > 0 and damping_ratio > 0 and effective_mass > 0):
        raise InputError("plant.mujoco: stiffness, damping_ratio and the effective mass "
                         "must be > 0")
    if not 0.0 < impedance < 1.0:
        raise InputError(f"contact impedance must be in (0, 1), got {impedance}")
    omega = np.sqrt((1.0 - impedance) * stiffness / effective_mass)
    return ContactSetting(
        stiffness=float(stiffness), damping_ratio=float(damping_ratio),
        impedance=float(impedance), effective_mass=float(effective_mass),
        timeconst=float(1.0 / (damping_ratio * omega)), dampratio=float(damping_ratio),
        friction=float(friction))


# --- surface geometry -------------------------------------------------------------------
def _reach(robot: RobotModel) -> float:
    """An upper bound of the distance of the tool point from the base origin [m]."""
    P = robot.params
    return float(np.linalg.norm(P.joint_xyz, axis=1).sum() + np.linalg.norm(P.tip_xyz))


def add_surface(spec: mujoco.MjSpec, surface: Surface, rho: float, reach: float) -> None:
    """Add the surface, offset inward by the tool radius ``rho``, as geom ``surface``.

    The geom gets its name, contact bits and colour here; its shape comes from the
    surface's own builder, :meth:`~palpate.surfaces.Surface.build_mujoco_geom`, in its
    kind module (:mod:`palpate.surfaces.kinds`).

    Parameters
    ----------
    spec : mujoco.MjSpec
        The model being assembled.
    surface : Surface
        A palpate surface (plane, circle, cylinder, sphere or sine wave).
    rho : float
        Tool sphere radius [m].
    reach : float
        Robot reach [m]: sizes the cylinder length and the height-field patch.

    Raises
    ------
    InputError
        For kinds without MuJoCo geometry (expressions), "inside" free space, or a body
        smaller than the tool.
    """
    g = spec.worldbody.add_geom()
    g.name = SURFACE_GEOM
    g.contype = 0
    g.conaffinity = 0
    g.group = 0
    g.rgba = [0.55, 0.75, 0.55, 0.6]
    surface.build_mujoco_geom(spec, g, rho, reach)


# --- the plant ----------------------------------------------------------------------------
@dataclass
class MujocoPlant:
    """A compiled MuJoCo model of robot + surface, with the ids the loop needs (the plant's
    frozen part: its ``mjData`` is in :class:`Data`).

    Attributes
    ----------
    model : mujoco.MjModel
        The physics (ground truth; never given to the controller).
    n : int
        Number of robot joints (``qpos[:n]``).
    substeps : int
        MuJoCo steps per control sample.
    contact : ContactSetting
        Contact parameters in use.
    tip_site, tip_geom, surface_geom : int
        MuJoCo ids.
    """

    model: mujoco.MjModel
    n: int
    substeps: int
    contact: ContactSetting
    tip_site: int
    tip_geom: int
    surface_geom: int
    robot: ChainParams  # the true robot, for the logged task coordinates
    surface: SurfaceParams  # the true surface, for the logged φ and normal
    on_separation: int = STOP  # palpate.sim.rigid.STOP or FREE (see the module docstring)

    def normal_force(self, d: mujoco.MjData) -> tuple[float, int]:
        """Normal force of the tool on the surface and the number of tool–surface contacts
        in ``d`` (this model's ``mjData``).

        Returns
        -------
        lam : float
            Sum over tool–surface contacts of the normal component of
            ``mj_contactForce`` (contact frame, first component) [N], from the last
            forward pass.
        count : int
            Number of those contacts.
        """
        lam = 0.0
        count = 0
        buf = np.zeros(6)
        pair = {self.tip_geom, self.surface_geom}
        for i in range(d.ncon):
            c = d.contact[i]
            if {int(c.geom1), int(c.geom2)} == pair:
                mujoco.mj_contactForce(self.model, d, i, buf)
                lam += float(buf[0])
                count += 1
        return lam, count

    def tip_position(self, d: mujoco.MjData) -> np.ndarray:
        """World position of the ``tip`` site in ``d`` from the last forward pass."""
        return d.site_xpos[self.tip_site].copy()


@dataclass
class Data:
    """The MuJoCo plant's state: ``mjData`` and what it carries between samples."""

    mj: mujoco.MjData  # the physics state (ground truth; never given to the controller)
    without_contact_s: float = 0.0  # time since the last tool–surface contact
    touched: bool = False  # the tool has touched the surface at least once
    jacp: np.ndarray | None = None  # (3, nv) scratch: the tip site's linear Jacobian
    applied: bool = False  # qfrc_applied holds an external force


def steps_per_sample(T: float, timestep: float) -> int:
    """The integer number of MuJoCo steps per control sample.

    Parameters
    ----------
    T : float
        Control period [s].
    timestep : float
        MuJoCo time step [s].

    Returns
    -------
    int
        ``T / timestep``.

    Raises
    ------
    InputError
        When ``T / timestep`` is not an integer.
    """
    m = round(T / timestep)
    if m < 1 or abs(m * timestep - T) > STEP_RATIO_TOL * T:
        raise InputError(f"plant.mujoco.timestep = {timestep} s must divide controller.T = "
                         f"{T} s into a whole number of steps")
    return int(m)


def _per_joint(name: str, value: float | tuple[float, ...], n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise InputError(f"plant.mujoco.{name} must hold {n} finite values >= 0, "
                         f"got {np.ravel(arr).tolist()}")
    return arr


def make_plant(robot: RobotModel, surface: Surface, knobs: MujocoSpec, T: float,
               q0: np.ndarray, saturate: bool = True,
               tip_radius: float = TIP_RADIUS_M, on_separation: int = STOP
               ) -> tuple[MujocoPlant, Data]:
    """Assemble and compile robot + surface, set the contact, start at rest at ``q0``.

    Parameters
    ----------
    robot : RobotModel
        The true robot (the plant, not the controller's perturbed model).
    surface : Surface
        The true surface.
    knobs : MujocoSpec
        ``plant.mujoco`` of the scenario.
    T : float
        Control period [s].
    q0 : ndarray (n,)
        Start configuration.
    saturate : bool, default True
        Limit the motor torques to ``±robot.torque_limits``.
    tip_radius : float, default :data:`TIP_RADIUS_M`
        Tool sphere radius [m].
    on_separation : int, default ``STOP``
        :data:`palpate.sim.rigid.STOP` (a separation of more than :data:`LOST_CONTACT_S`
        ends the run) or :data:`palpate.sim.rigid.FREE` (the run goes on).

    Returns
    -------
    (MujocoPlant, Data)
        The model, and its data with ``qpos = q0``, ``qvel = 0`` and kinematics computed.
    """
    n = robot.n
    substeps = steps_per_sample(T, knobs.timestep)
    coulomb = _per_joint("joint_coulomb", knobs.joint_coulomb, n)
    viscous = _per_joint("joint_viscous", knobs.joint_viscous, n)
    spec = mujoco.MjSpec.from_string(robot.to_mjcf())
    spec.option.timestep = knobs.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.noslip_iterations = int(knobs.noslip_iterations)
    spec.option.tolerance = SOLVER_TOLERANCE
    spec.option.iterations = SOLVER_ITERATIONS
    spec.option.impratio = IMPRATIO
    for name, fl, dv in zip(robot.joint_names, coulomb, viscous, strict=True):
        j = spec.joint(name)
        j.frictionloss = float(fl)
        damping = np.atleast_1d(np.array(j.damping, dtype=float))
        damping[0] += float(dv)  # MuJoCo 4 stores a damping polynomial: add to the linear term
        j.damping = damping if np.ndim(j.damping) else float(damping[0])
    if not saturate:
        for a in spec.actuators:
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    tip = spec.geom(TIP_GEOM)
    tip.size = [tip_radius, 0.0, 0.0]
    add_surface(spec, surface, tip_radius, _reach(robot))
    pair = spec.add_pair()
    pair.geomname1 = SURFACE_GEOM
    pair.geomname2 = TIP_GEOM
    pair.condim = 3 if knobs.friction > 0 else 1
    model = spec.compile()
    data = mujoco.MjData(model)
    tip_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TIP_GEOM)
    tip_body = int(model.geom_bodyid[tip_geom])
    setting = contact_setting(knobs.stiffness, knobs.damping_ratio,
                              1.0 / float(model.body_invweight0[tip_body, 0]), knobs.friction,
                              IMPEDANCE)
    if setting.timeconst < 2.0 * knobs.timestep:
        raise InputError(
            f"plant.mujoco: stiffness {knobs.stiffness:g} N/m gives a contact time constant "
            f"{setting.timeconst:.3g} s < 2 x timestep; lower the stiffness or the timestep")
    model.pair_solref[0] = setting.solref
    model.pair_solimp[0] = setting.solimp
    model.pair_solreffriction[0] = [knobs.friction_timeconst_s, 1.0]
    model.pair_friction[0] = [knobs.friction, knobs.friction, 0.0, 0.0, 0.0]
    mujoco.mj_resetData(model, data)
    data.qpos[:n] = q0
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    plant = MujocoPlant(
        model=model, n=n, substeps=substeps, contact=setting,
        tip_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TIP_SITE),
        tip_geom=tip_geom,
        surface_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, SURFACE_GEOM),
        robot=robot.params, surface=surface.params, on_separation=int(on_separation))
    return plant, Data(data, jacp=np.zeros((3, model.nv)))


Model = MujocoPlant  # the plant API's name for the frozen part (see palpate.sim)


def make(built: Built) -> tuple[MujocoPlant, Data]:
    """The MuJoCo plant of a built scenario, at rest at its start pose."""
    sc = built.scenario
    knobs = soft_contact.mujoco_knobs(sc.surface, sc.plant.mujoco)  # a soft surface's k
    knobs = knobs.model_copy(update={"friction": contact_friction(sc.plant)})
    return make_plant(built.robot, built.surface, knobs, sc.controller.T, built.q_start,
                      saturate=sc.plant.saturate,
                      on_separation=STOP if sc.plant.on_separation == "stop" else FREE)


def _per_joint_knob(built: Built, name: str) -> np.ndarray:
    return _per_joint(name, getattr(built.scenario.plant.mujoco, name), built.robot.n)


def true_dynamics(built: Built) -> tuple[ChainParams, np.ndarray]:
    """The robot this plant steps (ground truth, for reports only): the robot's model with
    the unmodelled joint friction, ``joint_viscous`` added to the damping, and the joints'
    Coulomb friction ``joint_coulomb`` [N m]."""
    params = built.robot.params
    return (params._replace(damping=params.damping + _per_joint_knob(built, "joint_viscous")),
            _per_joint_knob(built, "joint_coulomb"))


def extra_metrics(built: Built, log, after: np.ndarray) -> dict:
    """The metrics of a run on this plant besides the shared ones: the contact's friction
    coefficient, the model error, and how deep the tool point sits below φ = 0 after the
    settling time (a soft contact's mean penetration)."""
    sc = built.scenario
    return {"friction_coefficient": contact_friction(sc.plant),
            "model_error": sc.model_error.scale,
            "mean_penetration_m": (float(np.mean(np.maximum(-log.phi[after], 0.0)))
                                   if after.any() else float("nan"))}


def task_dim(robot: ChainParams) -> int:
    """The number ``m`` of task coordinates of a chain: one per entry of ``task_rows``
    (``m = n`` on the 3-DoF built-ins, 3, the tool position, on a spatial arm)."""
    return int(robot.task_rows.shape[0])


def task_coordinates_into(robot: ChainParams, q: np.ndarray, x: np.ndarray) -> None:
    """The task coordinates ``x(q)`` of eq. (3) into ``x``, for any number ``m`` of them.

    ``m = task_dim(robot)`` need not be the joint count ``n``: a spatial arm's task is the
    tool position (``m = 3`` rows x, y, z of ``n = 6`` or 7 joints). Position rows are read
    from the tool point of :func:`palpate.robots.chain.frames_into`, angle rows are
    ``angle_offset[r] + Σ_j angle_sign[r, j] q_j`` summed in joint order: the arithmetic of
    :func:`palpate.robots.chain.task_coordinates_from`, so that a 3-DoF arm's logged ``x``
    is the same to the bit.
    """
    tip = chain.tip_position(robot, q)
    for r in range(task_dim(robot)):
        code = int(robot.task_rows[r])
        if code < 3:
            x[r] = tip[code]
            continue
        s = 0.0
        for j in range(q.shape[0]):
            s += robot.angle_sign[r, j] * q[j]
        x[r] = robot.angle_offset[r] + s


def truth_into(plant: MujocoPlant, data: Data, truth) -> None:
    """The ground truth at the current state (from the last forward pass) into ``truth``:
    ``q``, ``q̇``, the surface's own φ and normal at the ``tip`` site, the task coordinates
    (``m`` of them, :func:`task_coordinates_into`) and, provisionally, the contact force of
    the last step (:func:`advance` replaces it by the force of the sample's first step)."""
    n, d = plant.n, data.mj
    mujoco.mj_kinematics(plant.model, d)  # the tip site at q_k, not at the last step
    truth.q[:] = d.qpos[:n]
    truth.qd[:] = d.qvel[:n]
    phi, normal3, _ = surface_eval(plant.surface, plant.tip_position(d))
    truth.phi[0] = phi
    rows = plant.robot.task_rows
    truth.normal[:] = [normal3[c] if c < 3 else 0.0 for c in rows]
    task_coordinates_into(plant.robot, truth.q, truth.x)
    truth.lam[0] = plant.normal_force(d)[0]
    truth.impulse[0] = 0.0  # nothing applied yet at t_k: advance writes the sample's


def advance(plant: MujocoPlant, data: Data, u, truth) -> Status:
    """One control sample: ``plant.substeps`` MuJoCo steps with the input ``u``
    (:class:`palpate.sim.inputs.PlantInput`) held; a non-finite command is replaced by
    zero torque.

    ``truth.lam`` receives MuJoCo's normal force between tool and surface from the forward
    pass of the sample's first step, at ``(q_k, q̇_k, τ_k)``, and ``truth.impulse`` the
    sample's ``∫ λ dt`` (the sum of every step's force times the time step). With the
    brakes on (``u.brake[0] == 1``) no step is taken: ``qpos`` is held, ``qvel`` set to 0,
    and ``truth.lam`` is the force of one forward pass at that state (``truth.impulse``
    ``λ T``). The external force ``u.f_ext`` is applied as ``J_v(q_k)ᵀ f_ext``
    (``qfrc_applied``, held over the sample). With ``on_separation = STOP``, no
    tool–surface contact for more than :data:`LOST_CONTACT_S` after the first touch is
    ``LOST_CONTACT``; a state MuJoCo flags as bad is ``NOT_FINITE``.
    """
    model, d, n = plant.model, data.mj, plant.n
    tau = u.tau
    d.ctrl[:n] = tau if np.all(np.isfinite(tau)) else 0.0
    dt = model.opt.timestep
    if u.brake[0] == 1:
        d.qvel[:] = 0.0
        d.qfrc_applied[:] = 0.0  # the locked joints take every load
        data.applied = False
        mujoco.mj_forward(model, d)
        lam, count = plant.normal_force(d)
        truth.lam[0] = lam
        truth.impulse[0] = lam * dt * plant.substeps
        data.touched = data.touched or count > 0
        d.time += dt * plant.substeps
        return Status.OK
    f = u.f_ext
    if f[0] != 0.0 or f[1] != 0.0 or f[2] != 0.0:
        if data.jacp is None:
            data.jacp = np.zeros((3, model.nv))
        # the Jacobian at q_k: the kinematics and the com-based frames of this state
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        mujoco.mj_jacSite(model, d, data.jacp, None, plant.tip_site)
        d.qfrc_applied[:] = data.jacp.T @ f
        data.applied = True
    elif data.applied:
        d.qfrc_applied[:] = 0.0
        data.applied = False
    impulse = 0.0
    for j in range(plant.substeps):
        mujoco.mj_step(model, d)
        lam, count = plant.normal_force(d)  # of the forward pass at the step's start
        impulse += lam * dt
        if count:
            data.without_contact_s = 0.0
            data.touched = True
        else:
            data.without_contact_s += dt
        if j == 0:
            truth.lam[0] = lam
        if (data.without_contact_s > LOST_CONTACT_S and data.touched
                and plant.on_separation == STOP):
            truth.impulse[0] = impulse
            return Status.LOST_CONTACT
    truth.impulse[0] = impulse
    if diverged(d):
        return Status.NOT_FINITE
    return Status.OK


@cache
def _bad_state() -> tuple[int, ...]:
    w = mujoco.mjtWarning
    return int(w.mjWARN_BADQPOS), int(w.mjWARN_BADQVEL), int(w.mjWARN_BADQACC)


def diverged(data: mujoco.MjData) -> bool:
    """True when MuJoCo flagged a non-finite or huge state (and reset it)."""
    return any(data.warning[w].number > 0 for w in _bad_state())
