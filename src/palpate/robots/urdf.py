"""Serial revolute robots from URDF files, through Pinocchio.

Pinocchio parses the file and merges the bodies behind fixed joints into their moving
parent; this module checks that the result is a serial chain of 1-DoF revolute joints
and copies its placements, inertias, limits, damping, armature and gravity into a
:class:`~palpate.robots.chain.ChainParams`:

* joint frames: ``model.jointPlacements[i]`` (placement in the parent joint frame at
  ``q = 0``) gives ``joint_xyz``/``joint_rot``; the axis is the angular part of the
  joint's motion subspace (so ``RX``/``RY``/``RZ`` and ``RevoluteUnaligned`` look alike);
* inertias: ``model.inertias[i]`` is expressed in the joint frame, with ``lever`` the
  centre of mass and ``inertia`` the rotational inertia about that centre of mass, which
  is exactly what the kernels take (``com``, ``inertia``);
* tool point: the placement of ``tip_frame`` in its parent joint frame gives
  ``tip_xyz``/``tip_rot`` (the frame must hang on the last joint).

Angle task rows (``rx``, ``ry``, ``rz``) are the planar angle of the tool frame about a
base axis; they need every joint axis parallel to that axis. ``task=None`` builds a model
without task coordinates: its dynamics, tool-frame kinematics, 6×n geometric Jacobian and
classical tool acceleration work for any ``n`` (the 6- and 7-DoF built-in arms).
:func:`from_pinocchio` converts an already built (e.g. reduced) Pinocchio model.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from os import PathLike
from pathlib import Path

import numpy as np
import pinocchio as pin

from palpate.errors import InputError
from palpate.robots.chain import (
    ChainParams,
    joint_ids_of,
    manipulability,
)
from palpate.robots.model import SPATIAL_TASK, TASK_CODES, RobotModel

REVOLUTE_TYPES = ("JointModelRX", "JointModelRY", "JointModelRZ",
                  "JointModelRevoluteUnaligned")
PARALLEL_TOL = 1e-9  # |axis × base axis| allowed for angle rows
HOME_CANDIDATES = 256  # deterministic samples searched for a regular home configuration
HOME_SEED = 0
UNBOUNDED_RANGE = np.pi  # half-range searched for home when a limit is infinite


# --- parsing -------------------------------------------------------------------------
def _read_urdf(path: str | PathLike[str]) -> pin.Model:
    """The Pinocchio model of a URDF file; every failure becomes a one-line InputError."""
    file = Path(path)
    if not file.is_file():
        raise InputError(f"path: URDF file {str(file)!r} does not exist")
    try:
        root = ET.parse(file).getroot()
    except ET.ParseError as exc:
        raise InputError(f"path: {str(file)!r} is not well-formed XML ({exc})") from None
    if root.tag != "robot":
        raise InputError(f"path: {str(file)!r} has root <{root.tag}>; a URDF needs <robot>")
    if root.find("link") is None:
        raise InputError(f"path: {str(file)!r} has no <link> element; a URDF needs >= 1")
    try:
        return pin.buildModelFromUrdf(str(file))
    except (ValueError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"path: {str(file)!r} is not a valid URDF model ({first})") from None


def _check_serial_revolute(pmodel: pin.Model) -> None:
    """Every joint is a 1-DoF revolute whose parent is the previous joint."""
    if pmodel.njoints < 2:
        raise InputError(f"{pmodel.name}: the URDF has no moving joint; need >= 1 revolute")
    for i in range(1, pmodel.njoints):
        joint, name = pmodel.joints[i], pmodel.names[i]
        kind = joint.shortname()
        if kind not in REVOLUTE_TYPES or joint.nq != 1 or joint.nv != 1:
            raise InputError(
                f"joint {name!r} has type {kind} (nq={joint.nq}, nv={joint.nv}); allowed: "
                f"1-DoF revolute with limits ({', '.join(REVOLUTE_TYPES)})"
            )
        if pmodel.parents[i] != i - 1:
            parent = pmodel.names[pmodel.parents[i]]
            raise InputError(
                f"joint {name!r} is attached to {parent!r}, not to the previous joint "
                f"{pmodel.names[i - 1]!r}; allowed: a serial chain"
            )


def _task_codes(task: Sequence[str] | None, n: int) -> np.ndarray:
    """Task row codes of :data:`palpate.robots.model.TASK_CODES`, checked (empty for
    ``task=None``)."""
    if task is None:
        return np.zeros(0, dtype=np.int64)
    if isinstance(task, str):
        raise InputError(f"task must be a sequence of {n} names, got the string {task!r}")
    names = list(task)
    if names == list(SPATIAL_TASK) and n >= 6:
        return np.array([TASK_CODES[t] for t in names], dtype=np.int64)
    if len(names) != n:
        raise InputError(f"task must have {n} entries (one per joint), or be "
                         f"{list(SPATIAL_TASK)} for an arm of 6 or more joints (the tool "
                         f"position; the spatial planner sets the orientation), got "
                         f"{len(names)}")
    unknown = [t for t in names if t not in TASK_CODES]
    if unknown:
        raise InputError(f"task names {unknown} unknown; allowed: {', '.join(TASK_CODES)}")
    if len(set(names)) != n:
        raise InputError(f"task names {names} must be distinct")
    return np.array([TASK_CODES[t] for t in names], dtype=np.int64)


def _tip_frame_id(pmodel: pin.Model, tip_frame: str) -> int:
    """Index of the tool frame, which must hang on the last joint."""
    if not pmodel.existFrame(tip_frame):
        available = ", ".join(f.name for f in pmodel.frames if f.name != "universe")
        raise InputError(f"tip_frame {tip_frame!r} not found; allowed: {available}")
    fid = pmodel.getFrameId(tip_frame)
    last = pmodel.njoints - 1
    parent = pmodel.frames[fid].parentJoint
    if parent != last:
        raise InputError(
            f"tip_frame {tip_frame!r} is attached to joint {pmodel.names[parent]!r}; "
            f"allowed: a frame on the last joint {pmodel.names[last]!r}"
        )
    return int(fid)


# --- conversion ----------------------------------------------------------------------
def _joint_axis(joint: pin.JointModel) -> np.ndarray:
    """Unit rotation axis in the joint frame: the angular part of the motion subspace."""
    jdata = joint.createData()
    joint.calc(jdata, np.zeros(1))
    axis = np.asarray(jdata.S, dtype=float).reshape(6)[3:]
    return axis / np.linalg.norm(axis)


def _link_names(pmodel: pin.Model) -> tuple[str, ...]:
    """Name of the first body frame carried by each joint (the URDF child link)."""
    names = []
    for i in range(1, pmodel.njoints):
        bodies = [f.name for f in pmodel.frames
                  if f.type == pin.FrameType.BODY and f.parentJoint == i]
        names.append(bodies[0] if bodies else f"link{i}")
    return tuple(names)


def _base_axes_at_zero(joint_rot: np.ndarray, joint_axis: np.ndarray,
                       tip_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint axes and the tool rotation in the base frame at ``q = 0``."""
    R = np.eye(3)
    axes = np.empty_like(joint_axis)
    for i in range(joint_axis.shape[0]):
        R = R @ joint_rot[i]
        axes[i] = R @ joint_axis[i]
    return axes, R @ tip_rot


def _planar_angle(direction: np.ndarray, k: int) -> float:
    """Angle about base axis ``k`` of a vector, from axis ``k+1`` toward axis ``k+2``."""
    return float(np.arctan2(direction[(k + 2) % 3], direction[(k + 1) % 3]))


def _angle_rows(task_rows: np.ndarray, axes: np.ndarray, tool_rot: np.ndarray,
                task: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``angle_offset`` and ``angle_sign`` for the angle rows (zeros elsewhere).

    The angle is that of the tool frame's x axis in the plane normal to the base axis
    (its y axis minus π/2 when x is normal to the plane); each joint adds ``±q_j``.
    """
    m = task_rows.shape[0]
    offset = np.zeros(m)
    sign = np.zeros((m, axes.shape[0]))
    for r, code in enumerate(task_rows):
        if code < 3:
            continue
        k = int(code) - 3
        e = np.eye(3)[k]
        off_axis = np.linalg.norm(np.cross(axes, e), axis=1)
        if np.any(off_axis > PARALLEL_TOL):
            bad = int(np.argmax(off_axis))
            raise InputError(
                f"task row {task[r]!r} needs every joint axis parallel to base axis "
                f"{'xyz'[k]}; joint {bad + 1} has axis {np.round(axes[bad], 6).tolist()}"
            )
        sign[r] = np.sign(axes @ e)
        x_tool, y_tool = tool_rot[:, 0], tool_rot[:, 1]
        if np.linalg.norm(np.cross(x_tool, e)) > 1e-6:
            offset[r] = _planar_angle(x_tool, k)
        else:
            offset[r] = _planar_angle(y_tool, k) - 0.5 * np.pi
    return offset, sign


def _chain_params(pmodel: pin.Model, tip_id: int, task_rows: np.ndarray,
                  task: Sequence[str] | None) -> ChainParams:
    """The kernels' parameters from a checked Pinocchio model."""
    joints = range(1, pmodel.njoints)
    joint_xyz = np.array([pmodel.jointPlacements[i].translation for i in joints])
    joint_rot = np.array([pmodel.jointPlacements[i].rotation for i in joints])
    joint_axis = np.array([_joint_axis(pmodel.joints[i]) for i in joints])
    inertias = [pmodel.inertias[i] for i in joints]
    tip = pmodel.frames[tip_id].placement
    tip_xyz = np.array(tip.translation, dtype=float)
    tip_rot = np.array(tip.rotation, dtype=float)
    axes, tool_rot = _base_axes_at_zero(joint_rot, joint_axis, tip_rot)
    if task is None:
        n = joint_xyz.shape[0]
        offset, sign = np.zeros(n), np.zeros((n, n))
    else:
        offset, sign = _angle_rows(task_rows, axes, tool_rot, task)
    return ChainParams(
        joint_xyz=joint_xyz,
        joint_rot=joint_rot,
        joint_axis=joint_axis,
        mass=np.array([I.mass for I in inertias], dtype=float),
        com=np.array([I.lever for I in inertias], dtype=float),
        inertia=np.array([I.inertia for I in inertias], dtype=float),
        armature=np.array(pmodel.armature, dtype=float),
        damping=np.array(pmodel.damping, dtype=float),
        gravity=np.array(pmodel.gravity.linear, dtype=float),
        tip_xyz=tip_xyz,
        tip_rot=tip_rot,
        task_rows=task_rows,
        angle_offset=offset,
        angle_sign=sign,
        joint_ids=joint_ids_of(joint_xyz.shape[0]),
    )


def _home(params: ChainParams, limits: np.ndarray) -> np.ndarray:
    """A regular configuration: the most manipulable of the limit midpoint and samples."""
    lo = np.where(np.isfinite(limits[:, 0]), limits[:, 0], -UNBOUNDED_RANGE)
    hi = np.where(np.isfinite(limits[:, 1]), limits[:, 1], UNBOUNDED_RANGE)
    rng = np.random.default_rng(HOME_SEED)
    samples = lo + (hi - lo) * rng.random((HOME_CANDIDATES, lo.shape[0]))
    candidates = np.vstack([0.5 * (lo + hi), samples])
    scores = [manipulability(params, q) for q in candidates]
    return candidates[int(np.argmax(scores))].copy()


def from_urdf(path: str | PathLike[str], *, tip_frame: str,
              task: Sequence[str] | None) -> RobotModel:
    """A :class:`RobotModel` of a serial revolute robot described by a URDF file.

    Parameters
    ----------
    path : str or path-like
        The URDF file.
    tip_frame : str
        Name of a frame (link or fixed joint) rigidly attached to the last joint: the
        tool point ``tip``.
    task : sequence of str or None
        One task coordinate per joint, from ``x``, ``y``, ``z`` (tool position in the base
        frame) and ``rx``, ``ry``, ``rz`` (planar tool angle about a base axis; every
        joint axis must be parallel to it); ``None`` for a model without task coordinates
        (dynamics, tool-frame kinematics and the geometric Jacobian only).

    Returns
    -------
    RobotModel
        Named after the URDF's ``<robot name>``; damping, armature, gravity and limits
        from the Pinocchio model; Newton inverse kinematics (``closed_form_ik=None``);
        ``home`` the most manipulable of the limit midpoint and 256 seeded samples.

    Raises
    ------
    InputError
        For a missing or malformed file, a non-serial or non-revolute chain, an unknown
        tip frame, or a bad task.
    """
    pmodel = _read_urdf(path)
    return from_pinocchio(pmodel, tip_frame=tip_frame, task=task,
                          source=f"URDF {Path(path)} (Pinocchio {pin.__version__})")


def from_pinocchio(pmodel: pin.Model, *, tip_frame: str, task: Sequence[str] | None,
                   source: str, name: str | None = None, home: np.ndarray | None = None,
                   provenance: dict[str, str] | None = None) -> RobotModel:
    """A :class:`RobotModel` of a Pinocchio model of a serial revolute chain.

    Parameters
    ----------
    pmodel : pinocchio.Model
        The model, e.g. from ``pinocchio.buildModelFromUrdf`` or a reduced model with some
        joints locked (``pinocchio.buildReducedModel``).
    tip_frame : str
        A frame rigidly attached to the last joint: the tool point ``tip``.
    task : sequence of str or None
        As in :func:`from_urdf`.
    source : str
        Where the model comes from (``provenance["source"]``).
    name : str, optional
        Registry name; the Pinocchio model's name by default.
    home : ndarray (n,), optional
        The home configuration; the most manipulable of the limit midpoint and 256 seeded
        samples by default.
    provenance : dict, optional
        Extra provenance entries.

    Returns
    -------
    RobotModel

    Raises
    ------
    InputError
        For a non-serial or non-revolute chain, an unknown tip frame, or a bad task.
    """
    _check_serial_revolute(pmodel)
    n = pmodel.nq
    task_rows = _task_codes(task, n)
    tip_id = _tip_frame_id(pmodel, tip_frame)
    params = _chain_params(pmodel, tip_id, task_rows, task)
    limits = np.column_stack([pmodel.lowerPositionLimit, pmodel.upperPositionLimit])
    return RobotModel(
        name=pmodel.name if name is None else name,
        params=params,
        joint_names=tuple(list(pmodel.names)[1:]),
        task_names=() if task is None else tuple(task),
        position_limits=limits,
        velocity_limits=np.array(pmodel.velocityLimit, dtype=float),
        torque_limits=np.array(pmodel.effortLimit, dtype=float),
        home=_home(params, limits) if home is None else np.array(home, dtype=float),
        closed_form_ik=None,
        provenance={
            "source": source,
            "armature": "from the Pinocchio model (URDF stores none: zero unless set)",
            "tip": f"frame {tip_frame!r}",
            **(provenance or {}),
        },
        link_names=_link_names(pmodel),
    )
