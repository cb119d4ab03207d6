"""The 6- and 7-DoF built-in arms (UR5, Panda) from example-robot-data, against Pinocchio.

Pinocchio's reference is built here from the same installed URDFs, independently of
palpate's conversion (``buildModelFromUrdf``, the Panda's fingers locked with
``buildReducedModel``). Errors are relative, ``‖a − b‖ / ‖b‖`` (Frobenius for matrices),
per state; the test asserts the maximum over the states is ≤ 1e-10.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from helpers import needs_arms
from palpate import cli
from palpate.errors import InputError
from palpate.robots import arms, chain, from_urdf, load
from palpate.robots.model import RobotModel

pytestmark = needs_arms

ARMS = {"ur5": (arms.UR5_URDF, arms.UR5_TIP, ()),
        "panda": (arms.PANDA_URDF, arms.PANDA_TIP, arms.PANDA_LOCKED)}
N_STATES = 20
TOL = 1e-10


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative error ``‖a − b‖ / ‖b‖``."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def reference(name: str) -> tuple[pin.Model, int]:
    """Pinocchio's own model of the arm (fingers locked at 0) and its tip frame id."""
    relative, tip, locked = ARMS[name]
    full = pin.buildModelFromUrdf(str(arms.urdf_path(relative)))
    if locked:
        full = pin.buildReducedModel(full, [full.getJointId(j) for j in locked],
                                     pin.neutral(full))
    return full, full.getFrameId(tip)


def states(model: RobotModel, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random ``(q, q̇)``: ``q`` uniform in the limits, ``q̇`` uniform in ±2 rad/s."""
    rng = np.random.default_rng(seed)
    lo, hi = model.position_limits[:, 0], model.position_limits[:, 1]
    return [(lo + (hi - lo) * rng.random(model.n), rng.uniform(-2.0, 2.0, model.n))
            for _ in range(N_STATES)]


@pytest.fixture(params=sorted(ARMS))
def arm(request: pytest.FixtureRequest) -> RobotModel:
    """Each built-in spatial arm."""
    return load(request.param)


def test_arm_structure(arm: RobotModel) -> None:
    assert arm.n == {"ur5": 6, "panda": 7}[arm.name]
    assert arm.task_names == ("x", "y", "z") and arm.has_task and arm.spatial and arm.m == 3
    assert arm.params.joint_ids == tuple(range(arm.n))
    assert np.all(arm.params.mass > 0.0)
    assert np.all(arm.position_limits[:, 0] <= arm.home)
    assert np.all(arm.home <= arm.position_limits[:, 1])
    J = arm.geometric_jacobian(arm.home)
    assert np.linalg.matrix_rank(J, tol=1e-6) == 6  # home is regular


def test_arm_agrees_with_pinocchio(arm: RobotModel) -> None:
    pmodel, tip = reference(arm.name)
    data = pmodel.createData()
    zero = np.zeros(arm.n)
    keys = ("H", "Cqd", "bias", "g", "g_drive", "J", "Jdqd", "tip", "R")
    work, g_drive = chain.chain_work(arm.n), np.empty(arm.n)
    errors = dict.fromkeys(keys, 0.0)
    for q, qd in states(arm, seed=12):
        M = pin.crba(pmodel, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        g = pin.computeGeneralizedGravity(pmodel, data, q)
        bias = pin.rnea(pmodel, data, q, qd, zero)  # C q̇ + g (rnea applies no damping)
        J6 = pin.computeFrameJacobian(pmodel, data, q, tip, pin.LOCAL_WORLD_ALIGNED)
        pin.forwardKinematics(pmodel, data, q, qd, zero)
        pin.updateFramePlacements(pmodel, data)
        acc = pin.getFrameClassicalAcceleration(pmodel, data, tip, pin.LOCAL_WORLD_ALIGNED)
        chain.gravity_into(arm.params, q, work, g_drive)
        found = {
            "H": (arm.mass_matrix(q), M),
            "Cqd": (arm.coriolis_matrix(q, qd) @ qd, bias - g),
            "bias": (arm.nonlinear_effects(q, qd) - arm.damping * qd, bias),
            "g": (arm.gravity(q), g),
            "g_drive": (g_drive.copy(), g),  # the drives' O(n) form
            "J": (arm.geometric_jacobian(q), J6),
            "Jdqd": (arm.geometric_jacobian_dot_qd(q, qd), acc.vector),
            "tip": (arm.tip_position(q), data.oMf[tip].translation),
            "R": (arm.tip_rotation(q), data.oMf[tip].rotation),
        }
        for key, (ours, theirs) in found.items():
            errors[key] = max(errors[key], rel(ours, theirs))
    print(f"\n{arm.name}: Pinocchio max relative errors over {N_STATES} states: "
          + ", ".join(f"{k} {v:.1e}" for k, v in errors.items()))
    assert max(errors.values()) <= TOL, errors


def test_panda_fingers_locked_at_zero() -> None:
    """The reduced model is the full one with the finger joints held at 0."""
    panda = load("panda")
    full = pin.buildModelFromUrdf(str(arms.urdf_path(arms.PANDA_URDF)))
    assert full.nq == 9 and panda.n == 7
    data = full.createData()
    for q, qd in states(panda, seed=4)[:5]:
        q9, qd9 = np.concatenate([q, [0.0, 0.0]]), np.concatenate([qd, [0.0, 0.0]])
        M = pin.crba(full, data, q9)
        M = np.triu(M) + np.triu(M, 1).T
        assert rel(panda.mass_matrix(q), M[:7, :7]) <= TOL
        bias = pin.rnea(full, data, q9, qd9, np.zeros(9))[:7]
        assert rel(panda.nonlinear_effects(q, qd) - panda.damping * qd, bias) <= TOL
        pin.framesForwardKinematics(full, data, q9)
        hand = data.oMf[full.getFrameId(arms.PANDA_TIP)]
        assert rel(panda.tip_position(q), hand.translation) <= TOL


def test_tip_frames() -> None:
    """UR5: ``tool0`` 0.0823 m beyond wrist 3 along its y axis; Panda: ``panda_hand``
    0.107 m beyond joint 7's frame along its z axis, turned −45° about it."""
    ur5 = load("ur5")
    assert ur5.provenance["tip"] == "frame 'tool0'"
    np.testing.assert_allclose(ur5.params.tip_xyz, [0.0, 0.0823, 0.0], atol=1e-15)
    panda = load("panda")
    assert panda.provenance["tip"] == "frame 'panda_hand'"
    np.testing.assert_allclose(panda.params.tip_xyz, [0.0, 0.0, 0.107], atol=1e-15)
    np.testing.assert_allclose(panda.params.tip_rot,
                               pin.rpy.rpyToMatrix(0.0, 0.0, -np.pi / 4), atol=1e-15)


def test_task_less_urdf_model_has_no_task_methods() -> None:
    user = from_urdf(arms.urdf_path(arms.UR5_URDF), tip_frame="tool0", task=None)
    for call in (lambda: user.jacobian(user.home), lambda: user.manipulability(user.home),
                 lambda: user.forward_kinematics(user.home),
                 lambda: user.jacobian_dot_qd(user.home, user.home),
                 lambda: user.inverse_kinematics(np.zeros(3))):
        with pytest.raises(InputError, match="needs task coordinates"):
            call()


def test_spatial_task_kinematics(arm: RobotModel) -> None:
    """The spatial task is the tool point: ``x(q)``, ``J = J_v`` (3×n), ``J̇q̇`` the tool
    point's classical acceleration, Yoshikawa's ``√det(J Jᵀ)`` of the 6×n geometric
    Jacobian; the pose IK reaches a moved target and keeps the hint's rotation."""
    q, qd = states(arm, seed=11)[0]
    np.testing.assert_array_equal(arm.forward_kinematics(q), arm.tip_position(q))
    np.testing.assert_array_equal(arm.jacobian(q), arm.geometric_jacobian(q)[:3])
    np.testing.assert_allclose(arm.jacobian_dot_qd(q, qd),
                               arm.geometric_jacobian_dot_qd(q, qd)[:3], rtol=1e-14)
    J = arm.geometric_jacobian(q)
    assert arm.manipulability(q) == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)), rel=1e-12)
    target = arm.forward_kinematics(arm.home) + np.array([0.05, -0.03, 0.02])
    q_ik = arm.inverse_kinematics(target, arm.home)
    np.testing.assert_allclose(arm.forward_kinematics(q_ik), target, atol=1e-12)
    np.testing.assert_allclose(arm.tip_rotation(q_ik), arm.tip_rotation(arm.home), atol=1e-12)


def test_from_urdf_with_the_spatial_task_is_the_builtin() -> None:
    ur5 = load("ur5")
    user = from_urdf(arms.urdf_path(arms.UR5_URDF), tip_frame="tool0", task=("x", "y", "z"))
    for a, b in zip(user.params, ur5.params, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert user.task_names == ("x", "y", "z")


def test_missing_example_robot_data_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(arms, "DISTRIBUTION", "palpate-no-such-distribution")
    for factory in (arms.ur5, arms.panda):
        with pytest.raises(InputError, match=r"pip install palpate\[robots\]"):
            factory()


@pytest.mark.parametrize("name", sorted(ARMS))
def test_cli_robot_info(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["robot", "info", name]) == 0
    out = capsys.readouterr().out
    n = {"ur5": 6, "panda": 7}[name]
    assert out.startswith(f"{name}: n = {n}, task = x, y, z")
    assert "example-robot-data" in out


def test_paper_scenario_on_an_arm_is_a_clear_input_error(capsys: pytest.CaptureFixture[str],
                                                        tmp_path) -> None:
    """paper-simulation on a UR5: its start is out of reach, a one-line error naming it."""
    code = cli.main(["run", "paper-simulation", "--set", "robot.name=ur5",
                     "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("palpate: error: task.start") and err.count("\n") == 1
