"""The paper's two robots: the CRS A465 (planar, joints 2, 3, 5) and the Geomagic Touch.

Every number below carries its provenance; ``docs/robots.md`` tabulates them. Values
marked *assumed* are not published anywhere we could find and were chosen (and checked
against the paper's gains) as documented there.
"""

from __future__ import annotations

import numpy as np

from palpate.errors import InputError
from palpate.robots.chain import ChainParams, joint_ids_of
from palpate.robots.model import RobotModel

GRAVITY = 9.81
INCH = 0.0254


def _rod_inertia(mass: float, length: float, radius: float) -> np.ndarray:
    """Solid cylinder along the link x axis, about its centre."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3.0 * radius**2 + length**2) / 12.0
    return np.diag([axial, transverse, transverse])


def _nearest_branch(angle: float, hint: float) -> float:
    """The angle plus the multiple of 2π closest to the hint (keeps IK continuous)."""
    return angle + 2.0 * np.pi * np.round((hint - angle) / (2.0 * np.pi))


def _two_link(u: float, v: float, l1: float, l2: float, elbow_hint: float, what: str):
    """Planar 2R inverse kinematics for the point (u, v); elbow sign follows the hint."""
    c = (u * u + v * v - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= c <= 1.0:
        reach = np.hypot(u, v)
        raise InputError(
            f"inverse kinematics: {what} at distance {reach:.4f} m is out of reach; "
            f"allowed range [{abs(l1 - l2):.4f}, {l1 + l2:.4f}] m"
        )
    elbow = np.arccos(c)
    if elbow_hint < 0.0:
        elbow = -elbow
    shoulder = np.arctan2(v, u) - np.arctan2(l2 * np.sin(elbow), l1 + l2 * np.cos(elbow))
    return shoulder, elbow


# --- CRS A465, joints 2, 3, 5 as a planar 3R arm in the vertical xy plane -------------
CRS_LENGTHS = (12 * INCH, 13 * INCH, 3 * INCH)  # 0.3048, 0.3302, 0.0762 m (public DH tables)
CRS_MASSES = (4.0, 3.0, 0.5)  # assumed [kg]
CRS_RADII = (0.045, 0.035, 0.025)  # assumed link section radii [m]
CRS_ARMATURE = (1.0, 1.0, 0.1)  # assumed: 1e-4 / 1e-4 / 1e-5 kg m^2 rotors at 100:1
CRS_DAMPING = (0.5, 0.5, 0.1)  # assumed [N m s/rad]
CRS_TORQUE_LIMITS = (80.0, 40.0, 10.0)  # assumed [N m], see docs/robots.md


def _crs_ik(P: ChainParams, x: np.ndarray, hint: np.ndarray) -> np.ndarray:
    l1, l2, l3 = CRS_LENGTHS
    wx = x[0] - l3 * np.cos(x[2])
    wy = x[1] - l3 * np.sin(x[2])
    q1, q2 = _two_link(wx, wy, l1, l2, hint[1], "the wrist (joint 5)")
    q1 = _nearest_branch(q1, hint[0])
    q3 = x[2] - q1 - q2
    return np.array([q1, q2, q3])


def crs_a465_planar() -> RobotModel:
    """CRS A465 restricted to joints 2, 3 and 5: planar 3R, task (x, y, ϕ), gravity −y."""
    n = 3
    lengths = np.array(CRS_LENGTHS)
    masses = np.array(CRS_MASSES)
    joint_xyz = np.zeros((n, 3))
    joint_xyz[1, 0] = lengths[0]
    joint_xyz[2, 0] = lengths[1]
    com = np.zeros((n, 3))
    com[:, 0] = 0.5 * lengths
    inertia = np.stack(
        [_rod_inertia(m, ln, r) for m, ln, r in zip(masses, lengths, CRS_RADII, strict=True)]
    )
    params = ChainParams(
        joint_xyz=joint_xyz,
        joint_rot=np.tile(np.eye(3), (n, 1, 1)),
        joint_axis=np.tile(np.array([0.0, 0.0, 1.0]), (n, 1)),
        mass=masses,
        com=com,
        inertia=inertia,
        armature=np.array(CRS_ARMATURE),
        damping=np.array(CRS_DAMPING),
        gravity=np.array([0.0, -GRAVITY, 0.0]),
        tip_xyz=np.array([lengths[2], 0.0, 0.0]),
        tip_rot=np.eye(3),
        task_rows=np.array([0, 1, 5], dtype=np.int64),
        angle_offset=np.zeros(n),
        angle_sign=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]),
        joint_ids=joint_ids_of(n),
    )
    deg = np.pi / 180.0
    return RobotModel(
        name="crs-a465-planar",
        params=params,
        joint_names=("joint2_shoulder", "joint3_elbow", "joint5_wrist"),
        task_names=("x", "y", "rz"),
        link_names=("upper_arm", "forearm", "wrist_tool"),
        # shoulder ±110° about the vertical (model zero is +x), elbow and wrist relative
        position_limits=np.array([[-20 * deg, 200 * deg], [-110 * deg, 110 * deg],
                                  [-105 * deg, 105 * deg]]),
        # the paper's task bends the elbow to -145.3 deg (docs/robots.md): the URDF export
        # leaves the elbow a full turn, which the paper's ideal planar arm has
        export_limits=np.array([[-20 * deg, 200 * deg], [-np.pi, np.pi],
                                [-105 * deg, 105 * deg]]),
        velocity_limits=np.array([3.14, 3.14, 3.02]),
        torque_limits=np.array(CRS_TORQUE_LIMITS),
        home=np.array([1.6, -2.3, -0.85]),
        closed_form_ik=_crs_ik,
        provenance={
            "lengths": "public DH tables / ReaK CRS_A465 models: 12, 13, 3 in",
            "masses": "assumed 4 / 3 / 0.5 kg (ref. [36] unavailable)",
            "inertia": "assumed solid cylinders of radii 45 / 35 / 25 mm",
            "armature": "assumed rotors 1e-4 / 1e-4 / 1e-5 kg m^2 behind 100:1 gears",
            "damping": "assumed 0.5 / 0.5 / 0.1 N m s/rad",
            "position_limits": "public tables: J2 ±110° (about vertical), J3 ±110°, J5 ±105°",
            "export_limits": "URDF export: the elbow ±180° (the paper's task needs −145°)",
            "velocity_limits": "public tables: 3.14 / 3.14 / 3.02 rad/s",
            "torque_limits": "assumed: 2x the static torque with a 2 kg payload at full reach",
        },
    )


# --- Geomagic Touch (Phantom Omni), 3 actuated joints, task = gimbal centre ------------
TOUCH_SHOULDER_HEIGHT = 0.125  # 0.09 + 0.035 m (omni.urdf / touch.urdf)
TOUCH_UPPER_ARM = 0.145  # p2/p8 of the identified model = DH a2 (URDF says 0.134)
TOUCH_LOWER_ARM = 0.1325  # 0.08 + 0.0525 m, elbow to gimbal centre (URDF)
# identified lumped model: p1..p3 [kg m^2], p4..p6 [N m s/rad], p7, p8 [kg m]
TOUCH_P = (0.00349359, 0.00246677, 0.00333632, 0.00076823, 0.03526735, 0.00744473,
           0.00449158, 0.01701218)
TOUCH_FOREARM_MASS = 0.15  # assumed (any m2 in (p8/l2, p1/l1^2) realizes the model)
TOUCH_UPPER_MASS = 1.2  # assumed (with the counterweight behind the shoulder)
TOUCH_WAIST_INERTIA = 1.0e-3  # assumed [kg m^2]
TOUCH_MAX_FORCE = 3.3  # N, CHAI3D device table
TOUCH_NOMINAL_LEVERS = (0.20, 0.21, TOUCH_LOWER_ARM)  # m, at the workspace centre


def touch_lumped_inertials() -> dict[str, float]:
    """Rigid-body values that reproduce the identified lumped model exactly.

    With ``l1 = p2/p8`` the planar block is the standard two-link model:
    ``p1 = I1 + m1 c1² + m2 l1²``, ``p2 = m2 l1 c2``, ``p3 = I2 + m2 c2²``,
    ``p7 = m1 c1 + m2 l1``, ``p8 = m2 c2``; given ``m1``, ``m2`` the rest follows.
    """
    p1, p2, p3, _, _, _, p7, p8 = TOUCH_P
    l1 = TOUCH_UPPER_ARM
    m2 = TOUCH_FOREARM_MASS
    c2 = p8 / m2
    i2 = p3 - m2 * c2**2
    m1 = TOUCH_UPPER_MASS
    c1 = (p7 - m2 * l1) / m1
    i1 = p1 - m1 * c1**2 - m2 * l1**2
    assert i1 > 0 and i2 > 0 and abs(p2 - m2 * l1 * c2) < 1e-5 * p2
    return {"m1": m1, "c1": c1, "i1": i1, "m2": m2, "c2": c2, "i2": i2}


def _touch_ik(P: ChainParams, x: np.ndarray, hint: np.ndarray) -> np.ndarray:
    q1 = _nearest_branch(np.arctan2(x[1], x[0]), hint[0])
    u = np.hypot(x[0], x[1])
    v = x[2] - TOUCH_SHOULDER_HEIGHT
    q2, q3 = _two_link(u, v, TOUCH_UPPER_ARM, TOUCH_LOWER_ARM, hint[2], "the gimbal centre")
    return np.array([q1, _nearest_branch(q2, hint[1]), q3])


def geomagic_touch() -> RobotModel:
    """Geomagic Touch: waist about z, shoulder elevation and relative elbow about −y.

    ``q = (waist, shoulder elevation from horizontal, elbow relative to the upper arm)``,
    task ``(x, y, z)`` of the gimbal centre, gravity −z.
    """
    n = 3
    v = touch_lumped_inertials()
    slender = 1.0e-6  # axial inertia of the slender links: ≈0, kept > 0 for MuJoCo
    joint_xyz = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, TOUCH_SHOULDER_HEIGHT],
                          [TOUCH_UPPER_ARM, 0.0, 0.0]])
    axes = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [0.0, -1.0, 0.0]])
    com = np.array([[0.0, 0.0, 0.0], [v["c1"], 0.0, 0.0], [v["c2"], 0.0, 0.0]])
    # the slender links' two transverse inertias are equal, so m11 takes the lumped form
    inertia = np.stack([
        np.diag([0.5 * TOUCH_WAIST_INERTIA, 0.5 * TOUCH_WAIST_INERTIA, TOUCH_WAIST_INERTIA]),
        np.diag([slender, v["i1"], v["i1"]]),
        np.diag([slender, v["i2"], v["i2"]]),
    ])
    params = ChainParams(
        joint_xyz=joint_xyz,
        joint_rot=np.tile(np.eye(3), (n, 1, 1)),
        joint_axis=axes,
        mass=np.array([0.3, v["m1"], v["m2"]]),
        com=com,
        inertia=inertia,
        armature=np.zeros(n),
        damping=np.array(TOUCH_P[3:6]),
        gravity=np.array([0.0, 0.0, -GRAVITY]),
        tip_xyz=np.array([TOUCH_LOWER_ARM, 0.0, 0.0]),
        tip_rot=np.eye(3),
        task_rows=np.array([0, 1, 2], dtype=np.int64),
        angle_offset=np.zeros(n),
        angle_sign=np.zeros((n, n)),
        joint_ids=joint_ids_of(n),
    )
    return RobotModel(
        name="geomagic-touch",
        params=params,
        joint_names=("waist", "shoulder", "elbow"),
        task_names=("x", "y", "z"),
        link_names=("turret", "upper_arm", "lower_arm"),
        # URDF limits: waist ±0.98, shoulder 0..1.75, elbow −0.81..1.25 (their zeros);
        # in this model's convention the elbow is relative to the upper arm, see docs
        position_limits=np.array([[-0.98, 0.98], [-0.35, 1.75], [-2.6, 0.5]]),
        velocity_limits=np.array([10.0, 10.0, 10.0]),
        torque_limits=TOUCH_MAX_FORCE * np.array(TOUCH_NOMINAL_LEVERS),
        home=np.array([0.0, 0.35, -1.25]),
        closed_form_ik=_touch_ik,
        provenance={
            "shoulder_height": "omni.urdf / touch.urdf: 0.09 + 0.035 m",
            "upper_arm": "0.145 m = p2/p8 of the identified model = DH a2 (URDF: 0.134)",
            "lower_arm": "touch.urdf: 0.08 + 0.0525 m to the gimbal centre",
            "p1..p8": "identified lumped model (public MATLAB scripts of a Touch study)",
            "link masses": "assumed m1 = 1.2, m2 = 0.15 kg; COMs and inertias then follow",
            "waist": "assumed 0.3 kg turret, 1e-3 kg m^2 about the waist axis",
            "torque_limits": "3.3 N (CHAI3D) times the lever of each joint at the centre",
            "velocity_limits": "assumed 10 rad/s (not published)",
        },
    )


def ur5() -> RobotModel:
    """Universal Robots UR5 (6-DoF) from ``example-robot-data`` (:mod:`palpate.robots.arms`)."""
    from palpate.robots.arms import ur5 as _ur5

    return _ur5()


def panda() -> RobotModel:
    """Franka Panda (7-DoF) from ``example-robot-data`` (:mod:`palpate.robots.arms`)."""
    from palpate.robots.arms import panda as _panda

    return _panda()


BUILTIN = {"crs-a465-planar": crs_a465_planar, "geomagic-touch": geomagic_touch,
           "ur5": ur5, "panda": panda}
