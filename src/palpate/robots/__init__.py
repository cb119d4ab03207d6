"""Robot models: ``load(name)`` for built-ins, ``from_urdf(path, ...)`` for others."""

from __future__ import annotations

from functools import cache

from palpate.errors import InputError
from palpate.robots.builtin import BUILTIN
from palpate.robots.chain import ChainParams
from palpate.robots.model import RobotModel

__all__ = ["BUILTIN", "ChainParams", "RobotModel", "from_urdf", "load", "names"]


def names() -> list[str]:
    """Names accepted by :func:`load`."""
    return sorted(BUILTIN)


@cache
def load(name: str) -> RobotModel:
    """A built-in robot model by name (see :func:`names`)."""
    try:
        factory = BUILTIN[name]
    except KeyError:
        raise InputError(f"unknown robot {name!r}; allowed: {', '.join(names())}") from None
    return factory()


def from_urdf(path, *, tip_frame: str, task) -> RobotModel:
    """A model from a URDF file through Pinocchio (see :mod:`palpate.robots.urdf`)."""
    from palpate.robots.urdf import from_urdf as _from_urdf

    return _from_urdf(path, tip_frame=tip_frame, task=task)
