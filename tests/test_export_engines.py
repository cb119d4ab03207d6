"""``palpate robot export`` read by the engines a user would load it into.

For every built-in robot the CLI writes the URDF and the MJCF to a temporary folder, and

* MuJoCo's URDF compiler (``mujoco.MjModel.from_xml_path``) and Pinocchio
  (``pin.buildModelFromUrdf``) give palpate's ``H(q)`` less the armature (neither reads
  URDF rotor inertia) and ``g(q)``: MuJoCo with the gravity of the file's ``<mujoco>``
  extension, Pinocchio with the gravity set (URDF stores none);
* MuJoCo on the MJCF gives ``H(q)`` with the armature and ``g(q)`` (``qfrc_bias`` at rest);

relative error ``‖a − b‖ / ‖b‖`` ≤ 1e-10, the maximum over seeded random configurations in
the published limits (joint order: the URDF's joints are the model's, checked by name).
The file itself: every link has an explicit ``<inertial>`` (zeros for ``base`` and ``tip``,
so no reader can default them to 1 kg), each joint a ``<transmission>`` whose rotor inertia
is the armature, and limits that hold the paper's task. About 2 s.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from helpers import installed
from palpate.cli import main
from palpate.robots import load, names
from palpate.robots.export import DRAKE_NAMESPACE, exported_position_limits
from palpate.robots.model import RobotModel

N_STATES = 5
TOL = 1e-10
DRAKE = f"{{{DRAKE_NAMESPACE}}}"  # ElementTree's spelling of the drake: prefix


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative error ``‖a − b‖ / ‖b‖``."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


@pytest.fixture(scope="module", params=names())
def robot(request: pytest.FixtureRequest) -> RobotModel:
    """Each built-in robot (the arms need example-robot-data's URDFs)."""
    if request.param in ("ur5", "panda") and not installed("example-robot-data"):
        pytest.skip("example-robot-data is not installed (pip install palpate[robots])")
    return load(request.param)


@pytest.fixture(scope="module")
def exported(robot: RobotModel, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The robot's URDF and MJCF as ``palpate robot export`` writes them."""
    folder = tmp_path_factory.mktemp(robot.name)
    files = {"urdf": folder / f"{robot.name}.urdf", "mjcf": folder / f"{robot.name}.xml"}
    assert main(["robot", "export", robot.name, "--urdf", str(files["urdf"]),
                 "--mjcf", str(files["mjcf"])]) == 0
    return files


def random_q(robot: RobotModel) -> np.ndarray:
    """Seeded configurations uniform inside the published position limits."""
    lo, hi = robot.position_limits[:, 0], robot.position_limits[:, 1]
    return lo + (hi - lo) * np.random.default_rng(21).random((N_STATES, robot.n))


def max_errors(robot: RobotModel, label: str, dynamics, armature: bool) -> dict:
    """Max relative errors of an engine's ``(H, g)`` at :func:`random_q` against the model's
    ``H`` (with or without the armature) and ``g``; printed with ``label``."""
    errors = {"H": 0.0, "g": 0.0}
    for q in random_q(robot):
        M, g = dynamics(q)
        H = robot.mass_matrix(q) - (0.0 if armature else np.diag(robot.armature))
        errors["H"] = max(errors["H"], rel(M, H))
        errors["g"] = max(errors["g"], rel(g, robot.gravity(q)))
    print(f"\n{robot.name}: {label} vs model: "
          + ", ".join(f"{k} {v:.1e}" for k, v in errors.items()))
    return errors


def mujoco_dynamics(model: mujoco.MjModel):
    """``q ↦ (mj_fullM, qfrc_bias at rest)`` after ``mj_forward``."""
    data = mujoco.MjData(model)

    def dynamics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        data.qpos[:], data.qvel[:] = q, 0.0
        mujoco.mj_forward(model, data)
        M = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, M)
        return M, data.qfrc_bias.copy()

    return dynamics


def pinocchio_dynamics(model: pin.Model):
    """``q ↦ (crba symmetrized, computeGeneralizedGravity)``."""
    data = model.createData()

    def dynamics(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M = pin.crba(model, data, q)
        return np.triu(M) + np.triu(M, 1).T, pin.computeGeneralizedGravity(model, data, q)

    return dynamics


def test_mujoco_urdf_compiler_gives_the_rigid_body_model(robot: RobotModel,
                                                         exported: dict[str, Path]) -> None:
    model = mujoco.MjModel.from_xml_path(str(exported["urdf"]))
    assert [model.joint(i).name for i in range(model.njnt)] == list(robot.joint_names)
    np.testing.assert_array_equal(model.opt.gravity, robot.gravity_vector)  # <mujoco> ext.
    assert not model.dof_armature.any()  # URDF's rotor inertia is not read
    assert np.isfinite(model.body_inertia).all()
    # the range is read and enforced (limited): it is the exported one
    np.testing.assert_array_equal(model.jnt_range, exported_position_limits(robot))
    assert model.jnt_limited.all()
    errors = max_errors(robot, "MuJoCo URDF compiler (H less armature, g)",
                        mujoco_dynamics(model), armature=False)
    assert max(errors.values()) <= TOL, errors


def test_pinocchio_gives_the_rigid_body_model(robot: RobotModel,
                                              exported: dict[str, Path]) -> None:
    model = pin.buildModelFromUrdf(str(exported["urdf"]))
    assert list(model.names)[1:] == list(robot.joint_names)
    assert not model.armature.any()
    model.gravity.linear = np.array(robot.gravity_vector)  # URDF has none
    errors = max_errors(robot, "Pinocchio on the URDF (H less armature, g)",
                        pinocchio_dynamics(model), armature=False)
    assert max(errors.values()) <= TOL, errors


def test_mjcf_gives_the_model_with_armature(robot: RobotModel,
                                            exported: dict[str, Path]) -> None:
    model = mujoco.MjModel.from_xml_path(str(exported["mjcf"]))
    np.testing.assert_array_equal(model.dof_armature, robot.armature)
    errors = max_errors(robot, "MuJoCo on the MJCF (H with armature, g)",
                        mujoco_dynamics(model), armature=True)
    assert max(errors.values()) <= TOL, errors


# --- the URDF's contents ----------------------------------------------------------------
def test_every_link_has_an_explicit_inertial(robot: RobotModel,
                                             exported: dict[str, Path]) -> None:
    links = ET.parse(exported["urdf"]).getroot().findall("link")
    assert [link.get("name") for link in links] == ["base", *robot.link_names, "tip"]
    for link in links:
        assert link.find("inertial/mass") is not None, link.get("name")
        assert len(link.find("inertial/inertia").attrib) == 6, link.get("name")
    for link in (links[0], links[-1]):  # massless, not left to a reader's default
        assert float(link.find("inertial/mass").get("value")) == 0.0
        assert all(float(v) == 0.0 for v in link.find("inertial/inertia").attrib.values())
    masses = [float(link.find("inertial/mass").get("value")) for link in links[1:-1]]
    np.testing.assert_array_equal(masses, robot.params.mass)


def test_transmissions_carry_the_rotor_inertia(robot: RobotModel,
                                               exported: dict[str, Path]) -> None:
    transmissions = ET.parse(exported["urdf"]).getroot().findall("transmission")
    assert [t.find("joint").get("name") for t in transmissions] == list(robot.joint_names)
    rotor = [float(t.find(f"actuator/{DRAKE}rotor_inertia").get("value"))
             for t in transmissions]
    np.testing.assert_array_equal(rotor, robot.armature)  # gear ratio 1: reflected = rotor
    for t in transmissions:
        assert "SimpleTransmission" in t.find("type").text
        assert float(t.find(f"actuator/{DRAKE}gear_ratio").get("value")) == 1.0
        assert float(t.find("actuator/mechanicalReduction").text) == 1.0


def test_cli_warns_what_plain_urdf_readers_drop(tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    """The CRS's armature (1, 1, 0.1 kg m²) and gravity (−y) are lost to a plain reader:
    two warnings; the Touch has no armature and Pinocchio's gravity: none. The MJCF alone
    loses nothing."""
    for name, expected in (("crs-a465-planar", ["rotor inertia", "gravity"]),
                           ("geomagic-touch", [])):
        assert main(["robot", "export", name, "--urdf", str(tmp_path / "r.urdf")]) == 0
        lines = capsys.readouterr().err.splitlines()
        assert len(lines) == len(expected)
        for line, word in zip(lines, expected, strict=True):
            assert line.startswith(f"warning: {name}: the {word}")
    assert main(["robot", "export", "crs-a465-planar", "--mjcf", str(tmp_path / "r.xml")]) == 0
    assert capsys.readouterr().err == ""


# --- limits -----------------------------------------------------------------------------
def test_exported_limits_contain_the_published_ones(robot: RobotModel) -> None:
    """Widened where the built-in tasks need it, never narrowed."""
    limits = exported_position_limits(robot)
    assert np.all(limits[:, 0] <= robot.position_limits[:, 0])
    assert np.all(limits[:, 1] >= robot.position_limits[:, 1])


def test_exported_limits_hold_the_paper_task() -> None:
    """The CRS's paper task (the circle arc from the start to the end, tool down, elbow up)
    bends the elbow beyond its published ±110°; the exported limits hold the whole arc with
    a margin of 0.2 rad, far more than the runs' excursions beyond the planned arc (≤ 0.005
    rad, measured in docs/robots.md)."""
    crs = load("crs-a465-planar")
    angles = np.linspace(np.arctan2(0.090091, 0.1934 - 0.15), np.arctan2(0.0866025, -0.05), 50)
    q = np.array([crs.inverse_kinematics([0.15 + 0.1 * np.cos(a), 0.1 * np.sin(a), -np.pi / 2])
                  for a in angles])
    limits = exported_position_limits(crs)
    assert "joint3_elbow" in crs.check_limits(q[-1])  # the published limits do not hold it
    assert np.all(q >= limits[:, 0] + 0.2) and np.all(q <= limits[:, 1] - 0.2)
