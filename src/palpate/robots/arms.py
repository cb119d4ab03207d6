"""The 6- and 7-DoF built-in arms, UR5 and Franka Panda, from ``example-robot-data``.

The URDFs are the ones that the PyPI package ``example-robot-data`` installs (the optional
extra ``palpate[robots]``); they are found offline in its installed files
(``cmeel.prefix/share/example-robot-data/robots``, located through
``importlib.metadata``), or through the ``example_robot_data`` Python module of older
releases. Nothing is downloaded.

* ``ur5``: ``ur_description/urdf/ur5_robot.urdf``, 6 revolute joints, tool point
  ``tool0`` (the tool flange, ``z`` out of the flange).
* ``panda``: ``panda_description/urdf/panda.urdf``, the 7 revolute arm joints; the two
  prismatic finger joints are locked at 0 (``pinocchio.buildReducedModel``), so the
  closed hand is a rigid part of link 7. Tool point ``panda_hand`` (on the flange,
  0.107 m beyond joint 7's frame, turned −45° about ``z``).

Both have the spatial task ``(x, y, z)``, the tool point (:data:`palpate.robots.model.
SPATIAL_TASK`): the spatial planner sets the tool's orientation (``docs/spatial.md``).
Gravity is Pinocchio's ``(0, 0, −9.81)``; damping,
limits and inertias are the URDFs'; armature 0 (URDF stores none).
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np

from palpate.errors import InputError
from palpate.robots.model import SPATIAL_TASK, RobotModel

DISTRIBUTION = "example-robot-data"
DATA_SUBDIR = "cmeel.prefix/share/example-robot-data/robots"
EXTRA_HINT = "pip install palpate[robots]"

UR5_URDF = "ur_description/urdf/ur5_robot.urdf"
UR5_TIP = "tool0"
# shoulder pan 0, upper arm up-back, elbow 90°, wrist 1 −90°, wrist 2 −90° (tool down)
UR5_HOME = (0.0, -0.5 * np.pi, 0.5 * np.pi, -0.5 * np.pi, -0.5 * np.pi, 0.0)

PANDA_URDF = "panda_description/urdf/panda.urdf"
PANDA_TIP = "panda_hand"
PANDA_LOCKED = ("panda_finger_joint1", "panda_finger_joint2")
# the "default" group state of example-robot-data's panda.srdf (arm joints)
PANDA_HOME = (0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398)


def robots_dir() -> Path:
    """The folder of robot descriptions installed by ``example-robot-data``.

    Returns
    -------
    Path
        The ``robots`` folder (``ur_description``, ``panda_description``, ...).

    Raises
    ------
    InputError
        When ``example-robot-data`` is not installed (the extra ``palpate[robots]``).
    """
    try:
        dist = importlib.metadata.distribution(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        raise InputError(
            f"the built-in arms need the URDFs of the package {DISTRIBUTION!r}, which is "
            f"not installed: {EXTRA_HINT}"
        ) from None
    folder = Path(str(dist.locate_file(DATA_SUBDIR)))
    if folder.is_dir():
        return folder
    try:  # releases with a Python module (example_robot_data.robots_loader)
        from example_robot_data.robots_loader import EXAMPLE_ROBOT_DATA_MODEL_DIR
    except ImportError:
        EXAMPLE_ROBOT_DATA_MODEL_DIR = None
    if EXAMPLE_ROBOT_DATA_MODEL_DIR and Path(EXAMPLE_ROBOT_DATA_MODEL_DIR).is_dir():
        return Path(EXAMPLE_ROBOT_DATA_MODEL_DIR)
    raise InputError(
        f"{DISTRIBUTION} {dist.version} is installed but its robot folder {str(folder)!r} "
        f"was not found; reinstall it: {EXTRA_HINT}"
    )


def urdf_path(relative: str) -> Path:
    """The installed URDF ``relative`` to :func:`robots_dir`.

    Raises
    ------
    InputError
        When ``example-robot-data`` or the file is missing.
    """
    path = robots_dir() / relative
    if not path.is_file():
        raise InputError(f"{DISTRIBUTION} has no {relative!r} (looked in {str(path)!r}); "
                         f"{EXTRA_HINT}")
    return path


def _source(relative: str) -> str:
    import pinocchio as pin

    version = importlib.metadata.version(DISTRIBUTION)
    return f"URDF {relative} of {DISTRIBUTION} {version} (Pinocchio {pin.__version__})"


def ur5() -> RobotModel:
    """Universal Robots UR5 (6-DoF), tool point ``tool0`` (the flange)."""
    import pinocchio as pin

    from palpate.robots.urdf import _read_urdf, from_pinocchio

    path = urdf_path(UR5_URDF)
    return from_pinocchio(
        _read_urdf(path), tip_frame=UR5_TIP, task=SPATIAL_TASK, source=_source(UR5_URDF),
        name="ur5", home=np.array(UR5_HOME),
        provenance={
            "limits": "URDF: ±2π (elbow ±π) rad, 3.15/3.2 rad/s, 150/28 N m",
            "home": "chosen: elbow bent, tool pointing down (regular: no wrist singularity)",
            "gravity": f"Pinocchio default {pin.Model().gravity.linear.tolist()} m/s^2",
        },
    )


def panda() -> RobotModel:
    """Franka Emika Panda (7-DoF), fingers locked at 0, tool point ``panda_hand``."""
    import pinocchio as pin

    from palpate.robots.urdf import _read_urdf, from_pinocchio

    path = urdf_path(PANDA_URDF)
    full = _read_urdf(path)
    locked = [full.getJointId(name) for name in PANDA_LOCKED]
    if any(jid >= full.njoints for jid in locked):
        raise InputError(f"{PANDA_URDF}: finger joints {PANDA_LOCKED} not found")
    reduced = pin.buildReducedModel(full, locked, pin.neutral(full))
    return from_pinocchio(
        reduced, tip_frame=PANDA_TIP, task=SPATIAL_TASK, source=_source(PANDA_URDF),
        name="panda", home=np.array(PANDA_HOME),
        provenance={
            "fingers": f"{', '.join(PANDA_LOCKED)} locked at 0 m (closed hand, rigid)",
            "home": "the 'default' group state of example-robot-data's panda.srdf",
            "gravity": f"Pinocchio default {pin.Model().gravity.linear.tolist()} m/s^2",
        },
    )
