"""Model files: a controller's dynamic parameters of a robot, as JSON.

``palpate identify`` writes one (:mod:`palpate.identify`); a scenario's
``controller.model_file`` makes the controller use it instead of its nominal (perturbed)
model. The file holds the inertial and friction parameters of every link of a robot whose
kinematics are palpate's own (``robot`` names it; the joint placements, axes, tool point
and gravity come from that robot):

.. code-block:: json

    {"format": "palpate-model/1", "robot": "geomagic-touch",
     "joint_names": ["waist", "shoulder", "elbow"],
     "mass": [...], "com": [[...], ...], "inertia": [[[...]]], "armature": [...],
     "damping": [...], "coulomb": [...], "source": {...}}

``mass`` [kg], ``com`` [m] (centre of mass in the link frame), ``inertia`` [kg m²] (about
the centre of mass, link frame), ``armature`` [kg m²], ``damping`` (viscous) [N m s/rad]
and ``coulomb`` [N m] per joint. The chain kernels have no Coulomb term: ``coulomb`` is
what identification found, used by the friction-aware observer (``observer.friction``,
:mod:`palpate.control.friction`) and not by the paper's controller. ``source`` is free
provenance (what produced the file).
"""

from __future__ import annotations

import json
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from palpate.atomic import atomic_output
from palpate.errors import InputError
from palpate.robots.chain import ChainParams
from palpate.robots.model import RobotModel

FORMAT = "palpate-model/1"
SHAPES = {"mass": (), "com": (3,), "inertia": (3, 3), "armature": (), "damping": (),
          "coulomb": ()}
"""Per-joint shape of every array of a model file."""
ROUND_OFF = 1e-12  # relative asymmetry and negative eigenvalue of an inertia taken as round-off


def write_model_file(path: Path, robot: RobotModel, params: ChainParams,
                     coulomb: np.ndarray, source: dict[str, Any]) -> None:
    """Write the dynamic parameters of ``params`` (a model of ``robot``) atomically.

    Parameters
    ----------
    path : Path
        The JSON file (a temporary file beside it is renamed onto it).
    robot : RobotModel
        The robot whose kinematics the parameters belong to.
    params : ChainParams
        The model; its ``mass``, ``com``, ``inertia``, ``armature`` and ``damping`` are
        written.
    coulomb : ndarray (n,)
        Coulomb friction per joint [N m] (used by the friction-aware observer only).
    source : dict
        Provenance, written as it is (JSON values).
    """
    payload = {"format": FORMAT, "robot": robot.name, "joint_names": list(robot.joint_names),
               "mass": params.mass.tolist(), "com": params.com.tolist(),
               "inertia": params.inertia.tolist(), "armature": params.armature.tolist(),
               "damping": params.damping.tolist(), "coulomb": np.asarray(coulomb).tolist(),
               "source": source}
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2) + "\n")


def read_model_file(path: str | PathLike[str], robot: RobotModel, field: str
                    ) -> tuple[ChainParams, np.ndarray]:
    """The controller model of ``robot`` held in a model file.

    Parameters
    ----------
    path : str or path-like
        The JSON file written by :func:`write_model_file`.
    robot : RobotModel
        The scenario's robot: the file must be a model of it (name and joint count).
    field : str
        The scenario key that named the file (every error message starts with it).

    Returns
    -------
    (ChainParams, ndarray)
        ``robot.params`` with the file's inertial and friction parameters, and the
        Coulomb friction per joint.

    Raises
    ------
    InputError
        For a missing or unreadable file, another format or robot, a wrong joint count,
        non-finite values, a non-positive mass, an inertia that is not symmetric positive
        semi-definite, or a negative armature, damping or Coulomb friction.
    """
    file = Path(path)
    where = f"{field} = {str(file)!r}"
    if not file.is_file():
        raise InputError(f"{where}: the file does not exist; allowed: a model file written "
                         "by palpate identify")
    try:
        data = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{where}: not a readable JSON model file ({err})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{where}: not a palpate model file (format {FORMAT!r} expected)")
    if data.get("robot") != robot.name:
        raise InputError(f"{where}: a model of {data.get('robot')!r}; allowed: a model of "
                         f"the scenario's robot {robot.name!r}")
    values = {key: _array(data, key, shape, robot.n, where) for key, shape in SHAPES.items()}
    _check_physical(values, robot, where)
    params = robot.params._replace(mass=values["mass"], com=values["com"],
                                   inertia=values["inertia"], armature=values["armature"],
                                   damping=values["damping"])
    return params, values["coulomb"]


def _array(data: dict, key: str, shape: tuple[int, ...], n: int, where: str) -> np.ndarray:
    """``data[key]`` as a finite float array of shape ``(n, *shape)``."""
    try:
        arr = np.asarray(data[key], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: {key!r} missing or not numbers") from None
    if arr.shape != (n, *shape):
        count = arr.shape[0] if arr.ndim else 0
        raise InputError(f"{where}: {key!r} has shape {arr.shape} ({count} joints); allowed: "
                         f"{(n, *shape)}, one entry per joint of the {n}-joint robot")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: {key!r} must be finite")
    return arr


def _check_physical(values: dict[str, np.ndarray], robot: RobotModel, where: str) -> None:
    """Positive masses, symmetric positive semi-definite inertias, non-negative friction."""
    for i, name in enumerate(robot.joint_names):
        if not values["mass"][i] > 0.0:
            raise InputError(f"{where}: mass of link {i + 1} ({name}) is "
                             f"{values['mass'][i]:g} kg; allowed: > 0")
        inertia = values["inertia"][i]
        size = np.abs(inertia).max()
        if not (np.allclose(inertia, inertia.T, rtol=0.0, atol=ROUND_OFF * size)
                and np.linalg.eigvalsh(inertia).min() >= -ROUND_OFF * size):
            raise InputError(f"{where}: inertia of link {i + 1} ({name}) must be symmetric "
                             "positive semi-definite")
    for key in ("armature", "damping", "coulomb"):
        if np.any(values[key] < 0.0):
            raise InputError(f"{where}: {key!r} = {values[key].tolist()}; allowed: >= 0")
