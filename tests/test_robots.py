"""Robot models: dynamics identities, kinematics, exports and cross-checks.

The two built-in robots are checked against their own derivatives (finite differences),
against Pinocchio on the exported URDF, against MuJoCo on the exported MJCF, and by
energy conservation of free motion. Measured numbers are printed (``pytest -s``).
"""

from __future__ import annotations

import dataclasses
import functools
import types
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from numba import njit
from numba.core.registry import cpu_target

from helpers import installed
from palpate.errors import InputError
from palpate.robots import chain, from_urdf, load
from palpate.robots.chain import ChainParams, joint_ids_of
from palpate.robots.export import exported_position_limits, rotation_to_quat, rotation_to_rpy
from palpate.robots.model import RobotModel

ROBOTS = ("crs-a465-planar", "geomagic-touch")
TASKS = {"crs-a465-planar": ("x", "y", "rz"), "geomagic-touch": ("x", "y", "z")}
N_SAMPLES = 100
FD_STEP = 1e-6


# --- helpers ---------------------------------------------------------------------------
@pytest.fixture(params=ROBOTS)
def model(request: pytest.FixtureRequest) -> RobotModel:
    """Each built-in robot."""
    return load(request.param)


def random_q(model: RobotModel, rng: np.random.Generator, k: int) -> np.ndarray:
    """``k`` configurations uniform inside the published position limits."""
    lo, hi = model.position_limits[:, 0], model.position_limits[:, 1]
    return lo + (hi - lo) * rng.random((k, model.n))


def random_qd(model: RobotModel, rng: np.random.Generator, k: int) -> np.ndarray:
    """``k`` joint velocities uniform in ±1 rad/s."""
    return rng.uniform(-1.0, 1.0, (k, model.n))


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative error ``‖a − b‖ / ‖b‖``."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def with_params(model: RobotModel, **changes: np.ndarray) -> RobotModel:
    """A copy of the model with some ChainParams fields replaced."""
    return dataclasses.replace(model, params=model.params._replace(**changes))


def pinocchio_model(model: RobotModel) -> pin.Model:
    """Pinocchio model of the exported URDF with the armature and gravity set."""
    pmodel = pin.buildModelFromXML(model.to_urdf())
    pmodel.armature = np.array(model.armature)
    pmodel.gravity.linear = np.array(model.gravity_vector)
    return pmodel


def write_urdf(path: Path, text: str) -> Path:
    """Write URDF text to ``path`` and return it."""
    path.write_text(text)
    return path


# --- inertia matrix and Coriolis -------------------------------------------------------
def test_mass_matrix_symmetric_positive_definite(model: RobotModel) -> None:
    rng = np.random.default_rng(1)
    for q in random_q(model, rng, N_SAMPLES):
        H = model.mass_matrix(q)
        assert np.abs(H - H.T).max() <= 1e-14 * np.abs(H).max()
        assert np.linalg.eigvalsh(H).min() > 0.0


def test_hdot_minus_2c_is_skew(model: RobotModel) -> None:
    rng = np.random.default_rng(2)
    worst = 0.0
    for q, qd in zip(random_q(model, rng, N_SAMPLES), random_qd(model, rng, N_SAMPLES),
                     strict=True):
        Hdot = (model.mass_matrix(q + FD_STEP * qd)
                - model.mass_matrix(q - FD_STEP * qd)) / (2 * FD_STEP)
        N = Hdot - 2.0 * model.coriolis_matrix(q, qd)
        worst = max(worst, float(np.linalg.norm(N + N.T) / np.linalg.norm(Hdot)))
    print(f"\n{model.name}: max ‖(Ḣ−2C) + (Ḣ−2C)ᵀ‖/‖Ḣ‖ = {worst:.2e}")
    assert worst <= 1e-6


# --- kinematics ------------------------------------------------------------------------
def test_jacobian_matches_finite_differences(model: RobotModel) -> None:
    rng = np.random.default_rng(3)
    worst = 0.0
    for q in random_q(model, rng, N_SAMPLES):
        J_fd = np.empty((model.n, model.n))
        for j in range(model.n):
            dq = np.zeros(model.n)
            dq[j] = FD_STEP
            J_fd[:, j] = (model.forward_kinematics(q + dq)
                          - model.forward_kinematics(q - dq)) / (2 * FD_STEP)
        worst = max(worst, rel(model.jacobian(q), J_fd))
    print(f"\n{model.name}: max J vs FD(FK) relative error = {worst:.2e}")
    assert worst <= 1e-7


def test_jacobian_dot_qd_matches_finite_differences(model: RobotModel) -> None:
    rng = np.random.default_rng(4)
    worst = 0.0
    for q, qd in zip(random_q(model, rng, N_SAMPLES), random_qd(model, rng, N_SAMPLES),
                     strict=True):
        Jdot = (model.jacobian(q + FD_STEP * qd)
                - model.jacobian(q - FD_STEP * qd)) / (2 * FD_STEP)
        worst = max(worst, rel(model.jacobian_dot_qd(q, qd), Jdot @ qd))
    print(f"\n{model.name}: max J̇q̇ vs FD relative error = {worst:.2e}")
    assert worst <= 1e-7


def regular_samples(model: RobotModel, rng: np.random.Generator, k: int) -> np.ndarray:
    """Configurations with manipulability above 1e-3 of the largest one sampled.

    For the Touch only configurations with the gimbal in front of the waist axis are
    kept: behind it the closed form returns the equivalent solution turned by π.
    """
    qs = random_q(model, rng, k)
    w = np.array([model.manipulability(q) for q in qs])
    keep = w > 1e-3 * w.max()
    if model.name == "geomagic-touch":
        ahead = [model.tip_position(q) @ [np.cos(q[0]), np.sin(q[0]), 0.0] for q in qs]
        keep &= np.array(ahead) > 0.0
    return qs[keep]


def test_inverse_kinematics_reaches_forward_kinematics(model: RobotModel) -> None:
    rng = np.random.default_rng(5)
    qs = regular_samples(model, rng, N_SAMPLES)
    task_err = joint_err = 0.0
    for q in qs:
        x = model.forward_kinematics(q)
        task_err = max(task_err, float(np.abs(model.forward_kinematics(
            model.inverse_kinematics(x)) - x).max()))
        joint_err = max(joint_err, float(np.abs(model.inverse_kinematics(x, q_hint=q) - q).max()))
    print(f"\n{model.name}: {len(qs)} poses, max |FK(IK(x)) − x| = {task_err:.2e}, "
          f"max |IK(FK(q), hint q) − q| = {joint_err:.2e} rad")
    assert len(qs) >= N_SAMPLES // 2
    assert task_err <= 1e-10
    assert joint_err <= 1e-9


def test_inverse_kinematics_rejects_unreachable(model: RobotModel) -> None:
    with pytest.raises(InputError, match="out of reach"):
        model.inverse_kinematics(np.full(model.n, 5.0))


# --- Pinocchio on the exported URDF ----------------------------------------------------
def task_rows_of_pinocchio_jacobian(model: RobotModel, J6: np.ndarray) -> np.ndarray:
    """Rows of a LOCAL_WORLD_ALIGNED frame Jacobian matching the task rows."""
    return np.array([J6[code] for code in model.params.task_rows])


def test_exported_urdf_agrees_with_pinocchio(model: RobotModel) -> None:
    pmodel = pinocchio_model(model)
    data = pmodel.createData()
    tip = pmodel.getFrameId("tip")
    rng = np.random.default_rng(6)
    errors = dict.fromkeys(("H", "Cqd", "N", "g", "J", "tip"), 0.0)
    for q, qd in zip(random_q(model, rng, N_SAMPLES), random_qd(model, rng, N_SAMPLES),
                     strict=True):
        M = pin.crba(pmodel, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        g = pin.computeGeneralizedGravity(pmodel, data, q)
        cqd = pin.rnea(pmodel, data, q, qd, np.zeros(model.n)) - g
        J6 = pin.computeFrameJacobian(pmodel, data, q, tip, pin.LOCAL_WORLD_ALIGNED)
        pin.framesForwardKinematics(pmodel, data, q)
        errors["H"] = max(errors["H"], rel(model.mass_matrix(q), M))
        errors["Cqd"] = max(errors["Cqd"], rel(model.coriolis_matrix(q, qd) @ qd, cqd))
        errors["N"] = max(errors["N"], rel(model.nonlinear_effects(q, qd)
                                           - model.damping * qd, cqd + g))
        errors["g"] = max(errors["g"], rel(model.gravity(q), g))
        errors["J"] = max(errors["J"], rel(model.jacobian(q),
                                           task_rows_of_pinocchio_jacobian(model, J6)))
        errors["tip"] = max(errors["tip"], rel(model.tip_position(q),
                                               data.oMf[tip].translation))
    print(f"\n{model.name}: Pinocchio max relative errors "
          + ", ".join(f"{k} {v:.1e}" for k, v in errors.items()))
    assert max(errors.values()) <= 1e-10


def test_pinocchio_rnea_ignores_damping(model: RobotModel) -> None:
    """The damping is parsed from ``<dynamics>`` but ``rnea`` does not apply it."""
    pmodel = pinocchio_model(model)
    np.testing.assert_allclose(pmodel.damping, model.damping, rtol=1e-15)
    data = pmodel.createData()
    q, qd = model.home, np.ones(model.n)
    with_d = pin.rnea(pmodel, data, q, qd, np.zeros(model.n))
    pmodel.damping = np.zeros(model.n)
    without_d = pin.rnea(pmodel, data, q, qd, np.zeros(model.n))
    np.testing.assert_allclose(with_d, without_d, rtol=0, atol=1e-15)


def test_exported_urdf_limits(model: RobotModel) -> None:
    pmodel = pinocchio_model(model)
    limits = exported_position_limits(model)
    np.testing.assert_array_equal(pmodel.lowerPositionLimit, limits[:, 0])
    np.testing.assert_array_equal(pmodel.upperPositionLimit, limits[:, 1])
    np.testing.assert_array_equal(pmodel.velocityLimit, model.velocity_limits)
    np.testing.assert_array_equal(pmodel.effortLimit, model.torque_limits)
    assert list(pmodel.names)[1:] == list(model.joint_names)


# --- free-motion energy ----------------------------------------------------------------
def _overloaded(func: types.FunctionType) -> bool:
    """True for a plain-Python function that numba compiles through its overload (the
    chain's dispatch on its structure, say)."""
    context = cpu_target.typing_context
    context.refresh()
    try:
        context.resolve_value_type(func)
    except ValueError:
        return False
    return True


class _CompiledGlobals(dict):
    """Globals in which palpate's plain-Python functions are their compiled twins."""

    def __getitem__(self, key):
        value = super().__getitem__(key)
        if (isinstance(value, types.FunctionType) and value.__module__.startswith("palpate.")
                and not _overloaded(value)):
            return compiled(value)
        return value


@functools.cache
def compiled(func: types.FunctionType):
    """``njit`` of one of palpate's plain-Python helpers (``chain.mass_matrix``, ...), with
    the plain-Python palpate functions it calls compiled too (its compiled kernels as they
    are): the same arithmetic, fast enough for 10⁵ RK4 stages."""
    return njit(cache=False)(types.FunctionType(func.__code__, _CompiledGlobals(func.__globals__),
                                                func.__name__, func.__defaults__,
                                                func.__closure__))


_coriolis_matrix = compiled(chain.coriolis_matrix)
_gravity_torque = compiled(chain.gravity_torque)
_mass_matrix = compiled(chain.mass_matrix)
_potential_energy = compiled(chain.potential_energy)


def test_compiled_twins_are_the_helpers() -> None:
    model = load("geomagic-touch")
    q, qd = model.home + 0.1, np.array([0.3, -0.2, 0.5])
    np.testing.assert_array_equal(_coriolis_matrix(model.params, q, qd),
                                  chain.coriolis_matrix(model.params, q, qd))
    np.testing.assert_array_equal(_gravity_torque(model.params, q),
                                  chain.gravity_torque(model.params, q))
    np.testing.assert_array_equal(_mass_matrix(model.params, q), chain.mass_matrix(model.params, q))
    assert _potential_energy(model.params, q) == chain.potential_energy(model.params, q)


@njit(cache=False)
def _acceleration(P: ChainParams, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """``q̈`` of ``H q̈ = −C q̇ − D q̇ − g`` (τ = 0), with the Christoffel ``C``."""
    rhs = -(_coriolis_matrix(P, q, qd) @ qd + P.damping * qd + _gravity_torque(P, q))
    return np.linalg.solve(_mass_matrix(P, q), rhs)


@njit(cache=False)
def _energy(P: ChainParams, q: np.ndarray, qd: np.ndarray) -> tuple[float, float]:
    kinetic = 0.5 * qd @ _mass_matrix(P, q) @ qd
    return kinetic, _potential_energy(P, q)


@njit(cache=False)
def _rk4_energy(P: ChainParams, q0: np.ndarray, qd0: np.ndarray, dt: float,
                steps: int) -> tuple[float, float]:
    """Classic RK4 of the free motion; returns (max |E − E0|, max kinetic energy)."""
    q, qd = q0.copy(), qd0.copy()
    k0, u0 = _energy(P, q, qd)
    e0 = k0 + u0
    drift, kmax = 0.0, k0
    for _ in range(steps):
        a1 = _acceleration(P, q, qd)
        a2 = _acceleration(P, q + 0.5 * dt * qd, qd + 0.5 * dt * a1)
        a3 = _acceleration(P, q + 0.5 * dt * (qd + 0.5 * dt * a1), qd + 0.5 * dt * a2)
        a4 = _acceleration(P, q + dt * (qd + 0.5 * dt * a2), qd + dt * a3)
        q = q + dt * qd + dt * dt / 6.0 * (a1 + a2 + a3)
        qd = qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        k, u = _energy(P, q, qd)
        drift = max(drift, abs(k + u - e0))
        kmax = max(kmax, k)
    return drift, kmax


@functools.cache
def energy_drift_ratio(name: str, dt: float, duration: float = 10.0) -> float:
    """max |E(t) − E(0)| / max KE of undamped, unforced motion from a seeded random state."""
    model = load(name)
    P = model.params._replace(damping=np.zeros(model.n))
    rng = np.random.default_rng(7)
    q0, qd0 = random_q(model, rng, 1)[0], random_qd(model, rng, 1)[0]
    drift, kmax = _rk4_energy(P, q0, qd0, dt, round(duration / dt))
    print(f"\n{model.name}: RK4 dt = {dt * 1e3:g} ms, {duration:g} s: max|E−E0| = "
          f"{drift:.2e} J, max KE = {kmax:.2e} J, ratio {drift / kmax:.2e}")
    return drift / kmax


TOUCH_1MS_REASON = (
    "measured 5.1e-8 > 1e-8 at 1 ms: RK4 truncation (the drift falls 15.6x per halving of "
    "dt) of the light Touch links (elbow ω ≈ √(p8 g / p3) ≈ 7 rad/s); 0.5 ms gives 3.3e-9"
)


@pytest.mark.parametrize(
    ("name", "dt"),
    [
        ("crs-a465-planar", 1e-3),
        pytest.param("geomagic-touch", 1e-3,
                     marks=pytest.mark.xfail(strict=True, reason=TOUCH_1MS_REASON)),
        ("geomagic-touch", 5e-4),
    ],
)
def test_free_motion_conserves_energy(name: str, dt: float) -> None:
    assert energy_drift_ratio(name, dt) <= 1e-8


def test_energy_error_is_rk4_truncation(model: RobotModel) -> None:
    """Halving dt divides the drift by about 2⁴: no model inconsistency is left over."""
    order_ratio = energy_drift_ratio(model.name, 1e-3) / energy_drift_ratio(model.name, 5e-4)
    print(f"{model.name}: drift(1 ms)/drift(0.5 ms) = {order_ratio:.1f}")
    assert 12.0 <= order_ratio <= 20.0


# --- MuJoCo on the exported MJCF -------------------------------------------------------
def test_exported_mjcf_agrees_with_mujoco(model: RobotModel) -> None:
    mj = mujoco.MjModel.from_xml_string(model.to_mjcf())
    data = mujoco.MjData(mj)
    rng = np.random.default_rng(8)
    errors = dict.fromkeys(("H", "bias", "tip"), 0.0)
    for q, qd in zip(random_q(model, rng, N_SAMPLES), random_qd(model, rng, N_SAMPLES),
                     strict=True):
        data.qpos[:], data.qvel[:] = q, qd
        mujoco.mj_forward(mj, data)
        M = np.zeros((model.n, model.n))
        mujoco.mj_fullM(mj, data, M)
        bias = model.coriolis_matrix(q, qd) @ qd + model.gravity(q)
        errors["H"] = max(errors["H"], rel(M, model.mass_matrix(q)))
        errors["bias"] = max(errors["bias"], rel(data.qfrc_bias, bias))
        errors["tip"] = max(errors["tip"], rel(data.site("tip").xpos, model.tip_position(q)))
    print(f"\n{model.name}: MuJoCo max relative errors "
          + ", ".join(f"{k} {v:.1e}" for k, v in errors.items()))
    assert max(errors.values()) <= 1e-8


def test_exported_mjcf_structure(model: RobotModel) -> None:
    mj = mujoco.MjModel.from_xml_string(model.to_mjcf())
    np.testing.assert_allclose(mj.opt.gravity, model.gravity_vector)
    assert mj.opt.timestep == 1e-3
    assert mj.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_array_equal(mj.dof_armature, model.armature)
    np.testing.assert_array_equal(mj.dof_damping, model.damping)
    np.testing.assert_array_equal(mj.jnt_range, model.position_limits)
    assert not mj.jnt_limited.any()
    np.testing.assert_array_equal(mj.actuator_ctrlrange[:, 1], model.torque_limits)
    np.testing.assert_array_equal(mj.actuator_ctrlrange[:, 0], -model.torque_limits)
    assert mj.actuator_ctrllimited.all()
    assert not mj.geom_contype.any() and not mj.geom_conaffinity.any()
    assert mj.geom("tip_geom").type == mujoco.mjtGeom.mjGEOM_SPHERE


# --- URDF import -----------------------------------------------------------------------
def test_from_urdf_reproduces_builtin(model: RobotModel, tmp_path: Path) -> None:
    path = write_urdf(tmp_path / "robot.urdf", model.to_urdf())
    loaded = from_urdf(path, tip_frame="tip", task=TASKS[model.name])
    assert loaded.name == model.name
    assert loaded.closed_form_ik is None
    assert loaded.joint_names == model.joint_names
    assert loaded.link_names == model.link_names
    np.testing.assert_array_equal(loaded.damping, model.damping)
    np.testing.assert_array_equal(loaded.gravity_vector, [0.0, 0.0, -9.81])  # Pinocchio's
    # URDF stores neither armature nor gravity: compare with those set
    loaded = with_params(loaded, armature=model.armature, gravity=model.gravity_vector)
    rng = np.random.default_rng(9)
    worst = 0.0
    for q in random_q(model, rng, N_SAMPLES):
        for a, b in ((loaded.mass_matrix(q), model.mass_matrix(q)),
                     (loaded.gravity(q), model.gravity(q)),
                     (loaded.jacobian(q), model.jacobian(q)),
                     (loaded.forward_kinematics(q), model.forward_kinematics(q))):
            worst = max(worst, rel(a, b))
    print(f"\n{model.name}: from_urdf max relative error (H, g, J, FK) = {worst:.1e}")
    assert worst <= 1e-10


def test_from_urdf_newton_ik(model: RobotModel, tmp_path: Path) -> None:
    path = write_urdf(tmp_path / "robot.urdf", model.to_urdf())
    loaded = from_urdf(path, tip_frame="tip", task=TASKS[model.name])
    assert loaded.manipulability(loaded.home) > 0.0
    qs = regular_samples(model, np.random.default_rng(10), 20)
    q = max(qs, key=model.manipulability)
    x = model.forward_kinematics(q)
    np.testing.assert_allclose(loaded.inverse_kinematics(x, q_hint=q + 0.05), q, atol=1e-9)


LINK = ('<link name="{name}"><inertial><origin xyz="0.1 0 0"/><mass value="1"/>'
        '<inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>')
JOINT = ('<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
         '<origin xyz="{x} 0 0"/><axis xyz="{axis}"/>'
         '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>')


BROKEN_LINK = ("<robot name='x'><link name='a'/><joint name='j' type='fixed'>"
               "<parent link='a'/><child link='missing'/></joint></robot>")


def two_joint_urdf(kind2: str = "revolute", axis2: str = "0 0 1",
                   parent2: str = "l1") -> str:
    """A small planar URDF whose second joint can be changed."""
    return "\n".join([
        '<robot name="two">', '<link name="base"/>', LINK.format(name="l1"),
        LINK.format(name="l2"), '<link name="hand"/>',
        JOINT.format(name="j1", kind="revolute", parent="base", child="l1", x=0, axis="0 0 1"),
        JOINT.format(name="j2", kind=kind2, parent=parent2, child="l2", x=0.2, axis=axis2),
        '<joint name="hand_joint" type="fixed"><parent link="l2"/><child link="hand"/>'
        '<origin xyz="0.2 0 0"/></joint>', "</robot>",
    ])


def test_from_urdf_small_robot(tmp_path: Path) -> None:
    path = write_urdf(tmp_path / "two.urdf", two_joint_urdf())
    robot = from_urdf(path, tip_frame="hand", task=("x", "y"))
    assert robot.name == "two"
    np.testing.assert_allclose(robot.forward_kinematics([0.0, 0.0]), [0.4, 0.0], atol=1e-15)
    np.testing.assert_allclose(robot.tip_position([np.pi / 2, 0.0]), [0, 0.4, 0], atol=1e-15)
    angle = from_urdf(path, tip_frame="hand", task=("x", "rz"))
    assert angle.forward_kinematics([0.3, 0.4])[1] == pytest.approx(0.7, abs=1e-15)


@pytest.mark.parametrize(
    ("text", "tip", "task", "match"),
    [
        (None, "hand", ("x", "y"), "does not exist"),
        ("<robot name='x'><link name='a'></robot", "hand", ("x", "y"), "not well-formed XML"),
        ("<robot name='x'></robot>", "hand", ("x", "y"), "has no <link> element"),
        (BROKEN_LINK, "hand", ("x", "y"), "not a valid URDF model"),
        (two_joint_urdf(), "gripper", ("x", "y"),
         r"tip_frame 'gripper' not found; allowed: .*hand"),
        (two_joint_urdf(), "l1", ("x", "y"), "allowed: a frame on the last joint 'j2'"),
        (two_joint_urdf(), "hand", ("x",), "task must have 2 entries"),
        (two_joint_urdf(), "hand", ("x", "w"), r"task names \['w'\] unknown; allowed: x, y, z"),
        (two_joint_urdf(), "hand", ("x", "x"), "must be distinct"),
        (two_joint_urdf("prismatic", "1 0 0"), "hand", ("x", "y"),
         "joint 'j2' has type JointModelPX"),
        (two_joint_urdf("continuous"), "hand", ("x", "y"), "joint 'j2' has type JointModelRUBZ"),
        (two_joint_urdf(parent2="base"), "hand", ("x", "y"), "allowed: a serial chain"),
        (two_joint_urdf(axis2="0 1 0"), "hand", ("x", "rz"),
         "task row 'rz' needs every joint axis parallel to base axis z; joint 2"),
    ],
)
def test_from_urdf_rejects_bad_input(tmp_path: Path, text: str | None, tip: str,
                                     task: tuple[str, ...], match: str) -> None:
    path = tmp_path / "bad.urdf"
    if text is not None:
        write_urdf(path, text)
    with pytest.raises(InputError, match=match) as info:
        from_urdf(path, tip_frame=tip, task=task)
    assert "\n" not in str(info.value)


# --- export helpers ------------------------------------------------------------------
def test_rotation_conversions_round_trip() -> None:
    rng = np.random.default_rng(11)
    for _ in range(200):
        R = pin.exp3(rng.normal(size=3) * 2.0)
        rpy = rotation_to_rpy(R)
        np.testing.assert_allclose(pin.rpy.rpyToMatrix(*rpy), R, atol=1e-14)
        quat = rotation_to_quat(R)
        w, x, y, z = quat
        np.testing.assert_allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), R,
                                   atol=1e-14)
    for R in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
              pin.rpy.rpyToMatrix(0.3, np.pi / 2, -0.2)):
        np.testing.assert_allclose(pin.rpy.rpyToMatrix(*rotation_to_rpy(R)), R, atol=1e-14)
        w, x, y, z = rotation_to_quat(R)
        np.testing.assert_allclose(pin.Quaternion(w, x, y, z).toRotationMatrix(), R,
                                   atol=1e-14)


# --- a generic chain: rotated frames, unaligned axes, full inertia tensors ------------
def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A random rotation matrix."""
    return pin.exp3(rng.normal(size=3))


def random_inertia(rng: np.random.Generator) -> np.ndarray:
    """A full inertia tensor about the COM (principal moments obey the triangle rule)."""
    a, b = rng.uniform(0.01, 0.02, 2)
    c = rng.uniform(abs(a - b), a + b)
    R = random_rotation(rng)
    return R @ np.diag([a, b, c]) @ R.T


def generic_chain(seed: int = 12) -> RobotModel:
    """A 3R arm with every frame rotated, to exercise rpy/quat and unaligned axes."""
    rng = np.random.default_rng(seed)
    n = 3
    axes = rng.normal(size=(n, 3))
    params = ChainParams(
        joint_xyz=rng.uniform(-0.2, 0.2, (n, 3)),
        joint_rot=np.array([random_rotation(rng) for _ in range(n)]),
        joint_axis=axes / np.linalg.norm(axes, axis=1, keepdims=True),
        mass=rng.uniform(0.5, 2.0, n),
        com=rng.uniform(-0.1, 0.1, (n, 3)),
        inertia=np.array([random_inertia(rng) for _ in range(n)]),
        armature=rng.uniform(0.0, 0.1, n),
        damping=rng.uniform(0.0, 0.5, n),
        gravity=9.81 * random_rotation(rng)[:, 0],
        tip_xyz=rng.uniform(-0.2, 0.2, 3),
        tip_rot=random_rotation(rng),
        task_rows=np.array([0, 1, 2], dtype=np.int64),
        angle_offset=np.zeros(n),
        angle_sign=np.zeros((n, n)),
        joint_ids=joint_ids_of(n),
    )
    return RobotModel(
        name="generic", params=params, joint_names=("a", "b", "c"),
        task_names=("x", "y", "z"), link_names=("la", "lb", "lc"),
        position_limits=np.tile([-np.pi, np.pi], (n, 1)), velocity_limits=np.ones(n),
        torque_limits=np.full(n, 10.0), home=np.array([0.3, 0.8, -0.5]),
    )


def test_generic_chain_exports_and_import(tmp_path: Path) -> None:
    model = generic_chain()
    pmodel = pinocchio_model(model)
    pdata = pmodel.createData()
    mj = mujoco.MjModel.from_xml_string(model.to_mjcf())
    mdata = mujoco.MjData(mj)
    path = write_urdf(tmp_path / "generic.urdf", model.to_urdf())
    loaded = from_urdf(path, tip_frame="tip", task=("x", "y", "z"))
    loaded = with_params(loaded, armature=model.armature, gravity=model.gravity_vector)
    tip = pmodel.getFrameId("tip")
    rng = np.random.default_rng(13)
    pin_err = mj_err = urdf_err = 0.0
    for q, qd in zip(random_q(model, rng, 20), random_qd(model, rng, 20), strict=True):
        H, g, cqd = (model.mass_matrix(q), model.gravity(q),
                     model.coriolis_matrix(q, qd) @ qd)
        M = pin.crba(pmodel, pdata, q)
        pg = pin.computeGeneralizedGravity(pmodel, pdata, q)
        J6 = pin.computeFrameJacobian(pmodel, pdata, q, tip, pin.LOCAL_WORLD_ALIGNED)
        pin_err = max(pin_err, rel(np.triu(M) + np.triu(M, 1).T, H), rel(pg, g),
                      rel(pin.rnea(pmodel, pdata, q, qd, np.zeros(3)) - pg, cqd),
                      rel(J6[:3], model.jacobian(q)))
        mdata.qpos[:], mdata.qvel[:] = q, qd
        mujoco.mj_forward(mj, mdata)
        Mj = np.zeros((3, 3))
        mujoco.mj_fullM(mj, mdata, Mj)
        mj_err = max(mj_err, rel(Mj, H), rel(mdata.qfrc_bias, cqd + g),
                     rel(mdata.site("tip").xpos, model.tip_position(q)),
                     rel(mdata.site("tip").xmat.reshape(3, 3),
                         chain.link_frames(model.params, q)[4]))
        urdf_err = max(urdf_err, rel(loaded.mass_matrix(q), H), rel(loaded.gravity(q), g),
                       rel(loaded.coriolis_matrix(q, qd) @ qd, cqd),
                       rel(loaded.jacobian(q), model.jacobian(q)),
                       rel(loaded.forward_kinematics(q), model.forward_kinematics(q)))
    print(f"\ngeneric chain: max relative errors Pinocchio {pin_err:.1e}, MuJoCo {mj_err:.1e}, "
          f"from_urdf {urdf_err:.1e}")
    assert pin_err <= 1e-10
    assert mj_err <= 1e-8
    assert urdf_err <= 1e-10
    np.testing.assert_allclose(loaded.damping, model.damping, rtol=1e-15)


# --- the paper's tasks -----------------------------------------------------------------
CRS_START = np.array([0.1934, 0.090091, -np.pi / 2])
CRS_END = np.array([0.1, 0.0866025, -np.pi / 2])
CRS_KP = np.array([4000.0, 4000.0, 200.0])
CRS_KV = np.array([100.0, 100.0, 10.0])


def test_crs_task_on_circle() -> None:
    for x in (CRS_START, CRS_END):
        assert (x[0] - 0.15) ** 2 + x[1] ** 2 == pytest.approx(0.01, abs=1e-7)


@pytest.mark.parametrize("x", [CRS_START, CRS_END], ids=["start", "end"])
def test_crs_task_reachable_elbow_up(x: np.ndarray) -> None:
    crs = load("crs-a465-planar")
    q = crs.inverse_kinematics(x)  # hint: crs.home (elbow up)
    np.testing.assert_allclose(crs.forward_kinematics(q), x, atol=1e-12)
    w = crs.manipulability(q)
    elbow_deg = np.degrees(q[1])
    print(f"\nCRS at {x.round(6).tolist()}: q = {np.degrees(q).round(2).tolist()} deg, "
          f"manipulability {w:.4f}")
    assert q[1] < 0.0  # same elbow branch as home
    assert w > 1e-2
    assert abs(elbow_deg) > 110.0
    assert crs.check_limits(q) == ["joint3_elbow"]


def test_crs_damping_ratio_at_start() -> None:
    crs = load("crs-a465-planar")
    H = crs.mass_matrix(crs.inverse_kinematics(CRS_START))
    zeta = CRS_KV / (2.0 * np.sqrt(CRS_KP * np.diag(H)))
    print(f"\nCRS start: diag(H) = {np.diag(H).round(4).tolist()} kg m², "
          f"ζ = {zeta.round(3).tolist()}")
    assert np.all((zeta >= 0.3) & (zeta <= 2.0))


def test_joints_outside_limits_flags_excursions_and_nan():
    from palpate.metrics import joints_outside_limits

    model = load("crs-a465-planar")
    inside = model.position_limits.mean(axis=1)
    assert joints_outside_limits(model, inside[None]) == [] == model.check_limits(inside)
    wide, bad = inside.copy(), inside.copy()
    wide[1] = model.position_limits[1, 1] + 0.01
    bad[2] = np.nan
    names = list(model.joint_names)
    assert joints_outside_limits(model, np.stack([inside, wide])) == [names[1]]
    assert joints_outside_limits(model, np.stack([inside, bad])) == [names[2]]
    assert joints_outside_limits(model, np.empty((0, 3))) == []


@pytest.mark.parametrize("name", ["crs-a465-planar", "geomagic-touch", "ur5", "panda"])
def test_both_inertia_matrix_forms_agree(name: str) -> None:
    """The O(n²) composite-rigid-body form (the spatial arms') and the O(n³) sum over links
    (the 3-joint arms') give the same H(q) to round-off at random states (the general
    kernels: the planar ones leave the world inertias these forms read unfilled)."""
    if name in ("ur5", "panda") and not installed("example-robot-data"):
        pytest.skip("example-robot-data is not installed (pip install palpate[robots])")
    model = load(name)
    params = model.params._replace(planar=())
    rng = np.random.default_rng(7)
    W = chain.chain_work(model.n)
    H_sum, H_composite = np.empty((model.n, model.n)), np.empty((model.n, model.n))
    for _ in range(10):
        q = rng.uniform(-2.0, 2.0, model.n)
        chain.frames_into(params, q, W)
        chain._bodies(params, W)
        chain._mass_matrix_sum(params, W, H_sum)
        chain._mass_matrix_composite(params, W, H_composite)
        scale = np.max(np.abs(H_sum))
        assert np.max(np.abs(H_composite - H_sum)) <= 1e-13 * scale
        assert np.array_equal(H_composite, H_composite.T)
