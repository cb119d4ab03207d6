"""Scenarios: built-in TOML files and user files, validated by pydantic, with overrides."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from palpate.errors import InputError
from palpate.scenarios.schema import UNION_TAGS, Scenario
from palpate.surfaces.registry import SPEC_MODELS

__all__ = ["Scenario", "apply_overrides", "builtin_names", "load_scenario", "parse_override",
           "to_toml"]


def _builtin_dir():
    return resources.files("palpate.scenarios") / "builtin"


def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def _read_toml(text: str, origin: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{origin}: not valid TOML: {err}") from None


def _raw(name_or_path: str) -> tuple[dict[str, Any], str]:
    if name_or_path in builtin_names():
        text = (_builtin_dir() / f"{name_or_path}.toml").read_text()
        return _read_toml(text, name_or_path), name_or_path
    path = Path(name_or_path)
    if not path.is_file():
        raise InputError(f"scenario {name_or_path!r} is neither a built-in "
                         f"({', '.join(builtin_names())}) nor a file")
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise InputError(f"{path}: cannot read the scenario file ({err.strerror or err})"
                         ) from None
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not valid TOML: not UTF-8 text (byte {err.start})") from None
    return _read_toml(text, str(path)), str(path)


def parse_override(item: str) -> tuple[list[str], Any]:
    """``"a.b.c=value"`` -> (["a", "b", "c"], value), the value read as TOML when it parses."""
    key, sep, text = item.partition("=")
    if not sep or not key.strip():
        raise InputError(f"--set {item!r}: expected dotted.key=value")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    return key.strip().split("."), value


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """A copy of ``raw`` with every ``dotted.key=value`` applied."""
    out = _deep_copy(raw)
    for item in overrides:
        keys, value = parse_override(item)
        node = out
        for k in keys[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise InputError(f"--set {item!r}: {k!r} is not a table")
        node[keys[-1]] = value
    return out


def _deep_copy(d):
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in d.items()}


def validate(raw: dict[str, Any], origin: str = "scenario") -> Scenario:
    """A :class:`Scenario` from a plain dict, with pydantic errors turned into one line each."""
    try:
        return Scenario.model_validate(raw)
    except ValidationError as err:
        lines = []
        for e in err.errors():
            loc, msg = [p for p in e["loc"] if p not in UNION_TAGS], e["msg"]
            if loc and loc[0] == "surface":
                # the discriminated union puts the type into the path: name the key instead
                tag = loc.pop(1) if len(loc) > 1 and loc[1] in SPEC_MODELS else None
                if e["type"] == "value_error":
                    msg = str(e["ctx"]["error"])  # the surface constructor names its field
                elif tag is not None and e["type"] == "extra_forbidden":
                    allowed = ", ".join(f for f in SPEC_MODELS[tag].model_fields if f != "type")
                    msg = f"unknown key for surface type {tag!r} (allowed: {allowed})"
                elif tag is not None:
                    msg = f"{msg} (surface type {tag!r})"
            where = ".".join(str(p) for p in loc)
            msg = msg.removeprefix("Value error, ")
            lines.append(f"{origin}: {where}: {msg}" if where else f"{origin}: {msg}")
        raise InputError("; ".join(lines)) from None


def load_scenario(name_or_path: str, overrides: list[str] | None = None) -> Scenario:
    """A built-in scenario by name or a TOML file, with ``--set`` overrides applied."""
    raw, origin = _raw(name_or_path)
    return validate(apply_overrides(raw, overrides or []), origin)


def to_toml(scenario: Scenario | dict[str, Any]) -> str:
    """The TOML text of a resolved scenario, which :func:`load_scenario` reads back to it.

    Parameters
    ----------
    scenario : Scenario or dict
        A validated scenario, or its JSON form (``Scenario.model_dump(mode="json")``, as
        the NetCDF attribute ``scenario_json`` of a run holds it).

    Returns
    -------
    str
        Every field, defaults included. TOML has no null: a field that is None (unset,
        e.g. ``task.start_hint``) is left out, which reads back as None.
    """
    import tomli_w

    raw = scenario.model_dump(mode="json") if isinstance(scenario, Scenario) else scenario
    return tomli_w.dumps(_without_none(raw))


def _without_none(value: Any) -> Any:
    """``value`` with the None entries of its tables dropped, recursively."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_none(v) for v in value]
    return value
