"""Build surfaces from specs: the scenario's ``surface`` model or a plain dictionary.

Example::

    from_spec({"type": "circle", "center": [0.15, 0.0], "radius": 0.1})

A scenario file's ``[surface]`` table is validated by pydantic as
:data:`~palpate.surfaces.registry.SurfaceSpec` (one spec model per ``type``, from the
registry); :func:`from_spec` accepts such a model or the same dictionary.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError

from palpate.errors import InputError
from palpate.surfaces.base import SpecModel, Surface
from palpate.surfaces.registry import SPEC_MODELS, SURFACE_TYPES, SurfaceSpec

__all__ = ["SPEC_MODELS", "SURFACE_TYPES", "SurfaceSpec", "from_spec", "parse_spec"]


def parse_spec(spec: Mapping[str, Any] | SpecModel) -> SpecModel:
    """Validate a spec dictionary into its spec model.

    Parameters
    ----------
    spec : mapping or SpecModel
        ``{"type": <one of SURFACE_TYPES>, ...constructor keywords...}``; a model is
        returned as is.

    Returns
    -------
    SpecModel
        The model of ``spec["type"]`` (its surface already constructed).

    Raises
    ------
    InputError
        On a missing/unknown type, missing or unknown keys, or invalid values; the message
        names the key and its allowed range.
    """
    if isinstance(spec, SpecModel):
        return spec
    if not isinstance(spec, Mapping):
        raise InputError(f"surface spec: expected a mapping, got {type(spec).__name__}")
    kind = spec.get("type")
    if not isinstance(kind, str) or kind not in SPEC_MODELS:
        raise InputError(f"surface spec: 'type' must be one of {list(SPEC_MODELS)}, got {kind!r}")
    model = SPEC_MODELS[kind]
    try:
        return model.model_validate(dict(spec))
    except ValidationError as err:
        raise InputError(_message(kind, model, err)) from None


def from_spec(spec: Mapping[str, Any] | SpecModel) -> Surface:
    """Construct a surface from a spec model or its :meth:`Surface.spec` dictionary.

    Parameters
    ----------
    spec : mapping or SpecModel
        See :func:`parse_spec`.

    Returns
    -------
    Surface
        The validated surface; ``from_spec(s.spec()) == s``.

    Raises
    ------
    InputError
        See :func:`parse_spec` (a ``ValueError``).
    """
    return parse_spec(spec).build()


def _message(kind: str, model: type[SpecModel], err: ValidationError) -> str:
    """One line per problem: missing keys, unknown keys, then each invalid value."""
    allowed = [name for name in model.model_fields if name != "type"]
    missing, unknown, values = [], [], []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"])
        if e["type"] == "missing":
            missing.append(loc)
        elif e["type"] == "extra_forbidden":
            unknown.append(loc)
        elif e["type"] == "value_error" and not e["loc"]:
            # raised by the surface constructor; its message starts with the field name
            values.append(str(e["ctx"]["error"]))
        else:
            values.append(f"{loc}: {e['msg']}, got {e['input']!r}")
    lines = []
    if missing:
        lines.append(f"surface spec ({kind}): missing required key(s) {missing}")
    if unknown:
        lines.append(f"surface spec ({kind}): unknown key(s) {sorted(unknown)}; allowed: "
                     f"{allowed}")
    return "; ".join(values + lines)
