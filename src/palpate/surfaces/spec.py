"""Build surfaces from plain dictionaries, as named in scenario files.

Example::

    from_spec({"type": "circle", "center": [0.15, 0.0], "radius": 0.1})
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from palpate.errors import InputError
from palpate.surfaces.shapes import (
    Circle,
    Cylinder,
    Expression,
    Plane,
    SineWave,
    Sphere,
    Surface,
)

SURFACE_TYPES: dict[str, type[Surface]] = {
    cls.type_name: cls for cls in (Plane, Circle, Cylinder, Sphere, SineWave, Expression)
}
"""Spec ``"type"`` value → surface class."""

_FIELDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "plane": ((), ("normal", "point")),
    "circle": (("center", "radius"), ("plane", "side")),
    "cylinder": (("center", "axis", "radius"), ("side",)),
    "sphere": (("center", "radius"), ("side",)),
    "sine_wave": (("origin", "up", "wave_vector", "amplitude"), ("phase",)),
    "expression": (("text",), ("variables",)),
}
"""Per type: (required keys, optional keys) besides ``"type"``."""


def from_spec(spec: Mapping[str, Any]) -> Surface:
    """Construct a surface from its :meth:`Surface.spec` dictionary.

    Parameters
    ----------
    spec : mapping
        ``{"type": <one of SURFACE_TYPES>, ...constructor keywords...}``.

    Returns
    -------
    Surface
        The validated surface; ``from_spec(s.spec()) == s``.

    Raises
    ------
    InputError
        On a missing/unknown type, missing or unknown keys, or invalid values.
    """
    if not isinstance(spec, Mapping):
        raise InputError(f"surface spec: expected a mapping, got {type(spec).__name__}")
    kind = spec.get("type")
    if not isinstance(kind, str) or kind not in SURFACE_TYPES:
        raise InputError(f"surface spec: 'type' must be one of {list(SURFACE_TYPES)}, got {kind!r}")
    required, optional = _FIELDS[kind]
    keys = set(spec) - {"type"}
    missing = [k for k in required if k not in keys]
    if missing:
        raise InputError(f"surface spec ({kind}): missing required key(s) {missing}")
    unknown = sorted(keys - set(required) - set(optional), key=str)
    if unknown:
        raise InputError(
            f"surface spec ({kind}): unknown key(s) {unknown}; allowed: "
            f"{list(required) + list(optional)}"
        )
    kwargs = {k: spec[k] for k in keys}
    return SURFACE_TYPES[kind](**kwargs)
