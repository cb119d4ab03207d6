"""Drive ``palpate.Controller`` from your own MuJoCo model of a UR5 polishing a table.

Nothing of palpate's plants is used: the arm is example-robot-data's UR5 URDF (the file
palpate's own ``ur5`` model was read from), loaded by MuJoCo's URDF compiler, with a table
and a tool sphere added here in Python (``mujoco.MjSpec``). The loop is what a real arm's
1 kHz servo loop does: read the joint encoders, call ``controller.step``, send the torque;
engage the brakes when the controller asks, and report why.

The arm starts 0.3 rad off the controller's start pose on its last joint (the controller
is not told: it re-bases its plan on the first reading, ``controller.start_from``).

Run: ``python examples/outside_mujoco_loop.py [--duration 6] [--offset 0.3]``
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

import palpate
from palpate.robots import arms, load
from palpate.status import Status

TABLE_Z = 0.43  # the table's height [m] (the scenario's surface; the controller is not told)
TOOL_RADIUS = 0.002  # the polishing tool, a sphere at the flange (tool0) [m]
TIMESTEP = 2.5e-4  # MuJoCo's step [s]: four per 1 ms control sample
CONTACT_STIFFNESS = 3e4  # the table's contact stiffness [N/m], critically damped


def urdf_for_mujoco(path) -> str:
    """The URDF without its meshes and Gazebo tags (MuJoCo cannot resolve package:// paths;
    only the tool touches the table here), the fixed tool frame kept as a body."""
    root = ET.parse(path).getroot()
    for parent in root.iter():
        for child in list(parent):
            if child.tag in ("visual", "collision", "gazebo", "transmission"):
                parent.remove(child)
    compiler = ET.SubElement(ET.SubElement(root, "mujoco"), "compiler")
    compiler.set("fusestatic", "false")  # keep tool0, a fixed child of the last link
    compiler.set("discardvisual", "true")
    return ET.tostring(root, encoding="unicode")


def build_model(armature: np.ndarray, damping: np.ndarray) -> mujoco.MjModel:
    """The UR5 on a table, the tool sphere the only geometry that touches it."""
    spec = mujoco.MjSpec.from_string(urdf_for_mujoco(arms.urdf_path(arms.UR5_URDF)))
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    for joint, a, d in zip(spec.joints, armature, damping, strict=True):
        joint.armature = float(a)  # the rotor inertia the controller's model holds
        polynomial = np.atleast_1d(np.array(joint.damping, dtype=float))
        polynomial[0] = d  # MuJoCo 4 keeps a damping polynomial: its linear term
        joint.damping = polynomial if np.ndim(joint.damping) else float(d)
    table = spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE,
                                    size=[1.0, 1.0, 0.01], pos=[0.0, 0.0, TABLE_Z])
    tool = spec.body("tool0").add_geom(name="tool", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                                       size=[TOOL_RADIUS, 0, 0], mass=0.0)
    pair = spec.add_pair(geomname1=table.name, geomname2=tool.name, condim=3)
    pair.friction = [0.2, 0.2, 0.0, 0.0, 0.0]
    # solref (-stiffness, -damping): a spring of CONTACT_STIFFNESS under the tool's mass
    pair.solref = [-CONTACT_STIFFNESS, -2.0 * np.sqrt(CONTACT_STIFFNESS * 5.0)]
    pair.solimp = [0.95, 0.95, 0.001, 0.5, 2.0]
    # the friction's own reference, slow: a heavy arm sliding fast is otherwise lifted off
    # by the friction's damping in MuJoCo's soft contact (palpate's docs/spatial.md)
    pair.solreffriction = [1.0, 1.0]
    return spec.compile()


def main(duration: float, offset: float) -> dict:
    """Run the loop for ``duration`` seconds; returns what it saw (for the tests)."""
    controller = palpate.Controller("ur5-polish")  # compiles and warms up here, not in the loop
    robot = load("ur5")  # what the scenario's controller models: armature, damping, limits
    model = build_model(robot.params.armature, robot.params.damping)
    data = mujoco.MjData(model)
    joints = [model.joint(name).qposadr[0] for name in robot.joint_names]
    start = controller.start_pose
    start[-1] += offset  # the arm is not where the controller planned from
    data.qpos[joints] = start
    mujoco.mj_forward(model, data)
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    substeps = round(1e-3 / TIMESTEP)
    limits = robot.torque_limits
    seen = {"phases": [controller.readout.phase], "statuses": []}
    r = controller.readout
    for k in range(round(duration / 1e-3)):
        t = k * 1e-3
        tau = controller.step(t, data.qpos[joints])  # the encoders
        if r.phase != seen["phases"][-1]:
            seen["phases"].append(r.phase)
            print(f"t = {t:6.3f} s: {r.phase}")
        if r.status != Status.OK and r.status not in seen["statuses"]:
            seen["statuses"].append(r.status)
            print(controller.message)
        if controller.brake:  # a real arm: engage the brakes, cut the drives' power
            print(f"brakes engaged: {controller.stop_reason.name}")
            break
        data.qfrc_applied[joints] = np.clip(tau, -limits, limits)  # held over the sample
        mujoco.mj_step(model, data, nstep=substeps)
    pushed = sum(_normal_force(model, data, i) for i in range(data.ncon)
                 if table in (data.contact[i].geom1, data.contact[i].geom2))
    seen.update(t=t, lam_hat=float(r.lam_hat), contact_force=pushed,
                brake=controller.brake, status=controller.status.name)
    print(f"after {t + 1e-3:.3f} s ({controller.status.name}): λ̂ = {float(r.lam_hat):.2f} N, "
          f"MuJoCo's contact force = {pushed:.2f} N, phase {r.phase}")
    return seen


def _normal_force(model, data, i: int) -> float:
    force = np.zeros(6)
    mujoco.mj_contactForce(model, data, i, force)
    return float(force[0])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--offset", type=float, default=0.3,
                        help="start the last joint this far off the start pose [rad]")
    args = parser.parse_args()
    main(args.duration, args.offset)
