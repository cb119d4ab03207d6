"""URDF and MJCF text for a :class:`~palpate.robots.model.RobotModel`.

Both exports reproduce the chain of :mod:`palpate.robots.chain` exactly: body ``i`` sits
at ``(joint_xyz[i], joint_rot[i])`` in its parent and carries the joint frame, so the
link frame of the kernels *is* the URDF link frame / MJCF body frame after the joint
rotation. Numbers are written with 17 significant digits so that a parser reads back the
same doubles.

* URDF: a ``base`` link, one link per chain link (inertial at the centre of mass with the
  full tensor), revolute joints with limits and ``<dynamics damping>``, and a fixed joint
  ``tip_joint`` to a link ``tip`` at the tool point. Every link has an explicit
  ``<inertial>``, zeros for ``base`` and ``tip``: a reader that gives a link without one a
  default (Bullet: 1 kg, unit inertia) would otherwise add a mass at the tool point. URDF
  has no armature: it is written as each joint's ``<transmission>`` with the Drake
  extension ``<drake:rotor_inertia>`` (gear ratio 1, so the rotor inertia is the
  armature), which MuJoCo's URDF compiler, Pinocchio and most readers drop
  (:func:`urdf_warnings`). The gravity is in MuJoCo's ``<mujoco><option gravity>``
  extension, read by MuJoCo's URDF compiler only. The limits are
  :func:`exported_position_limits` (MuJoCo's URDF compiler enforces them).
* MJCF: the same tree as nested bodies with hinge joints (armature, damping, reported
  range, ``limited="false"``), one torque ``<motor>`` per joint limited to ``±τ_max``, a
  ``tip`` site and a ``tip_geom`` sphere, and capsule visuals. Every geom has
  ``contype="0" conaffinity="0"``: contact is added by the MuJoCo plant.
"""

from __future__ import annotations

from typing import TYPE_CHECKING
from xml.sax.saxutils import quoteattr

import numpy as np

from palpate.errors import InputError

if TYPE_CHECKING:
    from palpate.robots.model import RobotModel

BASE_LINK = "base"
TIP_LINK = "tip"
TIP_JOINT = "tip_joint"
TIP_GEOM_RADIUS = 0.005  # m, the tool-point sphere (contact is enabled by the plant)
CAPSULE_RADIUS_PER_REACH = 0.03  # visual capsule radius as a fraction of the total reach
MIN_CAPSULE_LENGTH = 1e-9  # m, shorter link segments are drawn as spheres
TIMESTEP = 0.001  # s, MJCF option timestep
GIMBAL_LOCK = 1e-12  # |cos(pitch)| below which the rpy decomposition is degenerate
DRAKE_NAMESPACE = "http://drake.mit.edu"  # the xmlns of the drake: URDF extensions
TRANSMISSION_TYPE = "transmission_interface/SimpleTransmission"
EFFORT_INTERFACE = "hardware_interface/EffortJointInterface"
PINOCCHIO_GRAVITY = (0.0, 0.0, -9.81)  # what Pinocchio (and MuJoCo) assume without one


# --- number formatting and rotations -------------------------------------------------
def _num(value: float) -> str:
    """A float with enough digits to round-trip exactly (``-0`` written as ``0``)."""
    value = float(value)
    return "0" if value == 0.0 else f"{value:.17g}"


def _vec(values: np.ndarray) -> str:
    """Space-separated numbers."""
    return " ".join(_num(v) for v in np.ravel(values))


def _short(values: np.ndarray) -> str:
    """Space-separated numbers for a message (6 significant digits)."""
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def rotation_to_rpy(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw of a rotation matrix, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Parameters
    ----------
    R : ndarray (3, 3)
        A rotation matrix.

    Returns
    -------
    ndarray (3,)
        ``(roll, pitch, yaw)`` [rad]; at gimbal lock (``pitch = ±π/2``) roll is set to 0.
    """
    R = np.asarray(R, dtype=float)
    cos_pitch = np.hypot(R[0, 0], R[1, 0])
    pitch = np.arctan2(-R[2, 0], cos_pitch)
    if cos_pitch > GIMBAL_LOCK:
        roll = np.arctan2(R[2, 1], R[2, 2])
        yaw = np.arctan2(R[1, 0], R[0, 0])
    else:
        roll = 0.0
        yaw = np.arctan2(-R[0, 1], R[1, 1])
    return np.array([roll, pitch, yaw])


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (Shepperd's method).

    Parameters
    ----------
    R : ndarray (3, 3)
        A rotation matrix.

    Returns
    -------
    ndarray (4,)
        The quaternion with ``w >= 0`` (MuJoCo's ``quat`` order).
    """
    R = np.asarray(R, dtype=float)
    trace = np.trace(R)
    diag = np.diag(R)
    k = int(np.argmax(diag))
    if trace >= diag[k]:
        w = 0.5 * np.sqrt(1.0 + trace)
        f = 0.25 / w
        q = np.array([w, (R[2, 1] - R[1, 2]) * f, (R[0, 2] - R[2, 0]) * f,
                      (R[1, 0] - R[0, 1]) * f])
    else:
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        s = 0.5 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[m, m])
        f = 0.25 / s
        q = np.empty(4)
        q[0] = (R[m, j] - R[j, m]) * f
        q[1 + i] = s
        q[1 + j] = (R[j, i] + R[i, j]) * f
        q[1 + m] = (R[m, i] + R[i, m]) * f
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


# --- names and geometry shared by both formats ----------------------------------------
def _link_names(model: RobotModel) -> tuple[str, ...]:
    """Link names of the model (``link1``… when it has none), checked for clashes."""
    names = model.link_names or tuple(f"link{i + 1}" for i in range(model.n))
    if len(names) != model.n:
        raise InputError(f"link_names must have {model.n} entries, got {len(names)}")
    reserved = {BASE_LINK, TIP_LINK}
    taken = [name for name in names if name in reserved]
    if taken or len(set(names)) != len(names):
        raise InputError(
            f"link_names {list(names)} must be distinct and not use {sorted(reserved)}"
        )
    return names


def _segment_ends(model: RobotModel) -> np.ndarray:
    """End point (in each link frame) of the visual segment: next joint or the tip."""
    P = model.params
    return np.vstack([P.joint_xyz[1:], P.tip_xyz[None, :]])


def _reach(model: RobotModel) -> float:
    """Sum of the segment lengths (a length scale for the visuals)."""
    P = model.params
    lengths = np.linalg.norm(np.vstack([P.joint_xyz, P.tip_xyz[None, :]]), axis=1)
    return float(max(lengths.sum(), 1e-3))


def exported_position_limits(model: RobotModel) -> np.ndarray:
    """Position limits written to the URDF: the published ones unless the model says its
    tasks need wider ones.

    URDF has no unlimited revolute joint that keeps one coordinate (``continuous`` is a
    ``(cos, sin)`` pair in Pinocchio), and MuJoCo's URDF compiler enforces every range it
    reads, so the limits written must hold the built-in tasks: ``model.export_limits``
    where set (the CRS A465's paper task bends the elbow beyond the published ±110°),
    else ``model.position_limits``.

    Returns
    -------
    ndarray (n, 2)
        ``[lower, upper]`` per joint [rad].
    """
    limits = model.position_limits if model.export_limits is None else model.export_limits
    return np.asarray(limits, dtype=float)


def _check_limits_finite(model: RobotModel) -> None:
    """URDF revolute joints need finite limits."""
    arrays = (model.position_limits, model.velocity_limits, model.torque_limits)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise InputError(f"{model.name}: position, velocity and torque limits must be finite")


# --- URDF -----------------------------------------------------------------------------
def _urdf_origin(xyz: np.ndarray, R: np.ndarray) -> str:
    """``<origin>`` of a placement."""
    return f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rotation_to_rpy(R))}"/>'


def _urdf_inertial(mass: float, com: np.ndarray, inertia: np.ndarray) -> list[str]:
    """``<inertial>`` at the COM with the full (symmetrized) tensor about it."""
    I = 0.5 * (inertia + inertia.T)
    return [
        "    <inertial>",
        f'      <origin xyz="{_vec(com)}" rpy="0 0 0"/>',
        f'      <mass value="{_num(mass)}"/>',
        f'      <inertia ixx="{_num(I[0, 0])}" ixy="{_num(I[0, 1])}" ixz="{_num(I[0, 2])}" '
        f'iyy="{_num(I[1, 1])}" iyz="{_num(I[1, 2])}" izz="{_num(I[2, 2])}"/>',
        "    </inertial>",
    ]


def _urdf_link(name: str, mass: float = 0.0, com: np.ndarray | None = None,
               inertia: np.ndarray | None = None) -> list[str]:
    """A ``<link>`` with its ``<inertial>`` (zeros by default: ``base`` and ``tip``)."""
    com = np.zeros(3) if com is None else com
    inertia = np.zeros((3, 3)) if inertia is None else inertia
    return [f"  <link name={quoteattr(name)}>", *_urdf_inertial(mass, com, inertia),
            "  </link>"]


def _urdf_joint(model: RobotModel, i: int, parent: str, child: str) -> list[str]:
    """Revolute ``<joint>`` ``i`` with origin, axis, limits and damping."""
    P = model.params
    lo, hi = exported_position_limits(model)[i]
    return [
        f'  <joint name={quoteattr(model.joint_names[i])} type="revolute">',
        f"    <parent link={quoteattr(parent)}/>",
        f"    <child link={quoteattr(child)}/>",
        f"    {_urdf_origin(P.joint_xyz[i], P.joint_rot[i])}",
        f'    <axis xyz="{_vec(P.joint_axis[i])}"/>',
        f'    <limit lower="{_num(lo)}" upper="{_num(hi)}" '
        f'velocity="{_num(model.velocity_limits[i])}" effort="{_num(model.torque_limits[i])}"/>',
        f'    <dynamics damping="{_num(P.damping[i])}" friction="0"/>',
        "  </joint>",
    ]


def _urdf_tip(parent: str, model: RobotModel) -> list[str]:
    """The massless ``tip`` link and its fixed joint at the tool point."""
    P = model.params
    return [
        *_urdf_link(TIP_LINK),
        f'  <joint name="{TIP_JOINT}" type="fixed">',
        f"    <parent link={quoteattr(parent)}/>",
        f'    <child link="{TIP_LINK}"/>',
        f"    {_urdf_origin(P.tip_xyz, P.tip_rot)}",
        "  </joint>",
    ]


def _urdf_transmission(model: RobotModel, i: int) -> list[str]:
    """Joint ``i``'s ``<transmission>``: a ros_control simple transmission of reduction 1
    whose actuator carries the armature as Drake's ``rotor_inertia`` (Drake's reflected
    inertia is ``rotor_inertia · gear_ratio²``)."""
    joint = model.joint_names[i]
    return [
        f"  <transmission name={quoteattr(joint + '_transmission')}>",
        f"    <type>{TRANSMISSION_TYPE}</type>",
        f"    <joint name={quoteattr(joint)}>",
        f"      <hardwareInterface>{EFFORT_INTERFACE}</hardwareInterface>",
        "    </joint>",
        f"    <actuator name={quoteattr(joint + '_motor')}>",
        f"      <hardwareInterface>{EFFORT_INTERFACE}</hardwareInterface>",
        "      <mechanicalReduction>1</mechanicalReduction>",
        f'      <drake:rotor_inertia value="{_num(model.armature[i])}"/>',
        '      <drake:gear_ratio value="1"/>',
        "    </actuator>",
        "  </transmission>",
    ]


def _urdf_mujoco(model: RobotModel) -> list[str]:
    """MuJoCo's URDF extension: the gravity, which URDF itself cannot store."""
    return ["  <mujoco>", f'    <option gravity="{_vec(model.gravity_vector)}"/>',
            "  </mujoco>"]


def chain_to_urdf(model: RobotModel) -> str:
    """URDF text of the model's kinematic tree and rigid-body dynamics.

    Parameters
    ----------
    model : RobotModel
        The robot to export.

    Returns
    -------
    str
        A URDF document: links ``base``, the chain links and ``tip``, each with an
        explicit ``<inertial>`` (zeros for ``base`` and ``tip``); revolute joints with
        origin, axis, :func:`exported_position_limits` and damping; a fixed
        ``tip_joint``; one ``<transmission>`` per joint carrying the armature as
        ``drake:rotor_inertia``; the gravity in a ``<mujoco><option>`` element.
    """
    _check_limits_finite(model)
    P = model.params
    links = _link_names(model)
    lines = ['<?xml version="1.0"?>',
             f"<robot name={quoteattr(model.name)} xmlns:drake={quoteattr(DRAKE_NAMESPACE)}>",
             *_urdf_link(BASE_LINK)]
    parent = BASE_LINK
    for i, link in enumerate(links):
        lines += _urdf_link(link, P.mass[i], P.com[i], P.inertia[i])
        lines += _urdf_joint(model, i, parent, link)
        parent = link
    lines += _urdf_tip(parent, model)
    for i in range(model.n):
        lines += _urdf_transmission(model, i)
    lines += _urdf_mujoco(model)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def urdf_warnings(model: RobotModel) -> list[str]:
    """What a plain URDF reader loses from :func:`chain_to_urdf` (one line each).

    Returns
    -------
    list of str
        A line for a nonzero armature (only Drake reads the ``<transmission>``'s rotor
        inertia) and one for a gravity other than ``(0, 0, −9.81)`` (only MuJoCo reads
        the ``<mujoco>`` extension); empty when nothing is lost.
    """
    warnings = []
    if np.any(model.armature != 0.0):
        warnings.append(
            f"{model.name}: the rotor inertia (armature {_short(model.armature)} kg m^2) is "
            "written as <transmission> drake:rotor_inertia, which MuJoCo's URDF compiler, "
            "Pinocchio and other plain URDF readers drop: set it after loading "
            "(MuJoCo dof_armature, Pinocchio model.armature) or use --mjcf")
    if not np.array_equal(model.gravity_vector, PINOCCHIO_GRAVITY):
        warnings.append(
            f"{model.name}: the gravity ({_short(model.gravity_vector)}) m/s^2 is in the "
            "<mujoco> extension only, which readers other than MuJoCo drop (they assume "
            "0 0 -9.81): set it after loading (Pinocchio model.gravity)")
    return warnings


# --- MJCF -----------------------------------------------------------------------------
def _mjcf_geom(name: str, end: np.ndarray, radius: float) -> str:
    """A visual capsule from the body origin to ``end`` (a sphere when degenerate)."""
    common = 'contype="0" conaffinity="0" group="1" rgba="0.6 0.6 0.7 1"'
    if np.linalg.norm(end) < MIN_CAPSULE_LENGTH:
        return f'<geom name={quoteattr(name)} type="sphere" size="{_num(radius)}" {common}/>'
    return (f'<geom name={quoteattr(name)} type="capsule" fromto="0 0 0 {_vec(end)}" '
            f'size="{_num(radius)}" {common}/>')


def _mjcf_inertial(mass: float, com: np.ndarray, inertia: np.ndarray) -> str:
    """``<inertial>`` with ``fullinertia`` (xx yy zz xy xz yz) about the COM."""
    I = 0.5 * (inertia + inertia.T)
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    return f'<inertial pos="{_vec(com)}" mass="{_num(mass)}" fullinertia="{_vec(full)}"/>'


def _mjcf_joint(model: RobotModel, i: int) -> str:
    """Hinge ``<joint>`` ``i`` with armature, damping and a reported range."""
    P = model.params
    return (f'<joint name={quoteattr(model.joint_names[i])} type="hinge" '
            f'axis="{_vec(P.joint_axis[i])}" armature="{_num(P.armature[i])}" '
            f'damping="{_num(P.damping[i])}" limited="false" '
            f'range="{_vec(model.position_limits[i])}"/>')


def _mjcf_tip(model: RobotModel) -> list[str]:
    """The ``tip`` site and the collision-disabled ``tip_geom`` sphere."""
    P = model.params
    quat = _vec(rotation_to_quat(P.tip_rot))
    return [
        f'<site name="{TIP_LINK}" pos="{_vec(P.tip_xyz)}" quat="{quat}" size="0.002"/>',
        f'<geom name="tip_geom" type="sphere" pos="{_vec(P.tip_xyz)}" '
        f'size="{_num(TIP_GEOM_RADIUS)}" contype="0" conaffinity="0" group="1" '
        f'rgba="0.9 0.3 0.2 1"/>',
    ]


def _mjcf_bodies(model: RobotModel) -> list[str]:
    """Nested ``<body>`` elements of the chain, innermost last."""
    P = model.params
    links = _link_names(model)
    ends = _segment_ends(model)
    radius = CAPSULE_RADIUS_PER_REACH * _reach(model)
    opened: list[str] = []
    for i, link in enumerate(links):
        pad = "  " * (i + 3)
        opened.append(f"{pad}<body name={quoteattr(link)} pos=\"{_vec(P.joint_xyz[i])}\" "
                      f"quat=\"{_vec(rotation_to_quat(P.joint_rot[i]))}\">")
        opened.append(f"{pad}  {_mjcf_joint(model, i)}")
        opened.append(f"{pad}  {_mjcf_inertial(P.mass[i], P.com[i], P.inertia[i])}")
        opened.append(f"{pad}  {_mjcf_geom(link + '_geom', ends[i], radius)}")
    pad = "  " * (model.n + 2)
    opened += [f"{pad}  {line}" for line in _mjcf_tip(model)]
    closing = ["  " * (i + 3) + "</body>" for i in reversed(range(model.n))]
    return opened + closing


def _mjcf_actuators(model: RobotModel) -> list[str]:
    """One torque ``<motor>`` per joint, limited to ``±τ_max``."""
    lines = ["  <actuator>"]
    for name, limit in zip(model.joint_names, model.torque_limits, strict=True):
        lines.append(f'    <motor name={quoteattr(name + "_motor")} joint={quoteattr(name)} '
                     f'gear="1" ctrllimited="true" ctrlrange="{_num(-limit)} {_num(limit)}"/>')
    lines.append("  </actuator>")
    return lines


def chain_to_mjcf(model: RobotModel) -> str:
    """MJCF text of the model for MuJoCo (armature, damping, gravity, torque motors).

    Parameters
    ----------
    model : RobotModel
        The robot to export.

    Returns
    -------
    str
        An MJCF document with ``compiler angle="radian"``, ``option`` gravity, 1 ms RK4
        time step, a ``base`` body holding the chain, hinge joints whose ``range`` is
        reported but not enforced, one ``<motor>`` per joint with ``ctrlrange = ±τ_max``,
        a ``tip`` site and a collision-disabled ``tip_geom`` sphere at the tool point.
    """
    _check_limits_finite(model)
    P = model.params
    base_radius = CAPSULE_RADIUS_PER_REACH * _reach(model)
    lines = [
        f"<mujoco model={quoteattr(model.name)}>",
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option gravity="{_vec(P.gravity)}" timestep="{_num(TIMESTEP)}" integrator="RK4"/>',
        "  <worldbody>",
        f'    <body name="{BASE_LINK}">',
        # explicit and massless (MuJoCo rejects a zero fullinertia, not a zero diagonal)
        '      <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>',
        f"      {_mjcf_geom(BASE_LINK + '_geom', np.zeros(3), 1.5 * base_radius)}",
        *_mjcf_bodies(model),
        "    </body>",
        "  </worldbody>",
        *_mjcf_actuators(model),
        "</mujoco>",
    ]
    return "\n".join(lines) + "\n"
