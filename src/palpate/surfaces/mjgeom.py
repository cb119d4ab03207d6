"""Helpers shared by the kinds' MuJoCo geometry builders (``Surface.build_mujoco_geom``).

The builders shape the surface geom that :func:`palpate.sim.mujoco_plant.add_surface`
adds; these helpers hold the pieces several kinds use. numpy only: ``mujoco`` itself is
imported by the builders when they run, so importing :mod:`palpate.surfaces` never loads it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from palpate.errors import InputError

if TYPE_CHECKING:
    from palpate.surfaces.base import Surface


def frame_with_z(z: np.ndarray, x_hint: np.ndarray | None = None) -> np.ndarray:
    """A rotation matrix whose third column is the unit vector along ``z``.

    Parameters
    ----------
    z : array_like
        Direction of the third column (normalized here).
    x_hint : array_like, optional
        Direction the first column leans to (its part orthogonal to ``z``); default the
        base axis least aligned with ``z``.

    Returns
    -------
    numpy.ndarray
        (3, 3) rotation matrix.
    """
    z = np.asarray(z, dtype=float) / np.linalg.norm(z)
    if x_hint is None:
        x_hint = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = x_hint - (x_hint @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion ``(w, x, y, z)`` of the rotation matrix ``R``."""
    from palpate.robots.export import rotation_to_quat

    return rotation_to_quat(R)


def require_outside(surface: Surface) -> None:
    """Raise unless free space is outside the surface (``side == "outside"``).

    Raises
    ------
    InputError
        For ``side = "inside"``: MuJoCo's primitives are solid inside.
    """
    if getattr(surface, "side", "outside") != "outside":
        raise InputError(f"surface: free space 'inside' ({surface.describe()}) is not "
                         "supported on the mujoco plant; use the rigid plant")


def require_radius_above(radius: float, rho: float) -> None:
    """Raise unless ``radius > rho``: the inward offset by the tool radius must stay a body.

    Raises
    ------
    InputError
        When the surface radius does not exceed the tool radius.
    """
    if not radius > rho:
        raise InputError(f"surface: radius {radius} m must exceed the tool radius "
                         f"{rho} m on the mujoco plant")
