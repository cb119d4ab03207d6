"""The sweep file: pydantic models, loading and validation (everything checked at the edge).

:func:`load_sweep` reads a TOML sweep file (or a dict), validates it against
:class:`SweepSpec`, checks that every key names a field of the scenario schema, that every
value written in the file can be a scenario value, and that the base scenario loads with
the fixed ``[overrides]``. Any mistake is an :class:`~palpate.errors.InputError` whose one
line names the field, raised before anything runs. :class:`BaseScenario` then turns the
overrides of one run into a validated :class:`~palpate.scenarios.schema.Scenario`, in the
driver process: that object, not TOML text, is what a worker receives.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from palpate.errors import InputError

if TYPE_CHECKING:
    from palpate.scenarios.schema import Scenario

__all__ = [
    "BaseScenario",
    "Choice",
    "Grid",
    "Normal",
    "Parameter",
    "SweepSpec",
    "Uniform",
    "check_sweep",
    "load_sweep",
    "resolved_base",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Parameter(_Strict):
    key: str = Field(min_length=1)

    @field_validator("key")
    @classmethod
    def _dotted(cls, key: str) -> str:
        if any(not part.strip() for part in key.split(".")):
            raise ValueError(f"{key!r} is not a dotted scenario key like 'model_error.scale'")
        return key


class Uniform(_Parameter):
    """``low + (high - low) · U(0, 1)`` per run."""

    distribution: Literal["uniform"]
    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or self.high < self.low:
            raise ValueError(f"need finite low <= high, got low = {self.low}, high = {self.high}")
        return self


class Normal(_Parameter):
    """``mean + std · N(0, 1)`` per run."""

    distribution: Literal["normal"]
    mean: float
    std: Annotated[float, Field(ge=0)]


class Choice(_Parameter):
    """One of ``values``, uniformly at random per run."""

    distribution: Literal["choice"]
    values: list[Any] = Field(min_length=1)


class Grid(_Parameter):
    """Every one of ``values``: grids form a Cartesian product."""

    distribution: Literal["grid"]
    values: list[Any] = Field(min_length=1)


Parameter = Annotated[Union[Uniform, Normal, Choice, Grid], Field(discriminator="distribution")]  # noqa: UP007


class SweepSpec(_Strict):
    """A validated sweep file.

    Attributes
    ----------
    base : str
        Built-in scenario name or scenario TOML path.
    samples : int
        Runs per grid point (with random parameters drawn afresh for each).
    seed : int
        The sweep seed; run ``i`` gets ``SeedSequence(seed).spawn(...)[i]``.
    name, description : str
        Free text (the name defaults to the sweep file's stem).
    overrides : dict
        Fixed ``dotted.key -> value`` applied to every run (nested tables are flattened).
    parameters : list
        The swept parameters (:class:`Uniform`, :class:`Normal`, :class:`Choice`,
        :class:`Grid`).
    """

    base: str = Field(min_length=1)
    samples: Annotated[int, Field(ge=1)] = 1
    seed: Annotated[int, Field(ge=0)] = 0
    name: str = "sweep"
    description: str = ""
    overrides: dict[str, Any] = Field(default_factory=dict)
    parameters: list[Parameter] = Field(default_factory=list)

    @field_validator("overrides", mode="before")
    @classmethod
    def _flatten(cls, value: Any) -> Any:
        return _flatten_tables(value) if isinstance(value, dict) else value

    @model_validator(mode="after")
    def _distinct_keys(self) -> SweepSpec:
        seen: set[str] = set()
        for i, p in enumerate(self.parameters):
            if p.key in seen:
                raise ValueError(f"parameters[{i}].key: {p.key!r} is swept twice")
            if p.key in self.overrides:
                raise ValueError(f"parameters[{i}].key: {p.key!r} is also fixed in [overrides]")
            if p.key == "seed":
                raise ValueError(f"parameters[{i}].key: 'seed' is derived per run from the "
                                 "sweep seed, it cannot be swept")
            seen.add(p.key)
        if "seed" in self.overrides:
            raise ValueError("overrides: 'seed' is derived per run from the sweep seed; set the "
                             "sweep's top-level seed instead")
        return self

    @property
    def grid(self) -> list[Grid]:
        """The grid parameters, in file order."""
        return [p for p in self.parameters if isinstance(p, Grid)]

    @property
    def n_grid_points(self) -> int:
        """Size of the Cartesian product of the grids (1 without grids)."""
        return math.prod(len(p.values) for p in self.grid)

    @property
    def n_runs(self) -> int:
        """Total number of runs: grid points × samples."""
        return self.n_grid_points * self.samples


def _flatten_tables(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"task": {"duration": 1}}`` and ``{"task.duration": 1}`` -> ``{"task.duration": 1}``."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten_tables(v, f"{key}."))
        else:
            out[key] = v
    return out


def _format_validation(err: ValidationError, origin: str) -> str:
    """Every pydantic error as ``origin: dotted.location: message``, on one line."""
    lines = []
    for e in err.errors():
        where = ".".join(str(p) for p in e["loc"]) or "sweep"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{origin}: {where}: {msg}")
    return "; ".join(lines)


def _scenario_field_type(key: str) -> None:
    """Raise :class:`InputError` unless ``key`` names a field of :class:`Scenario`."""
    from palpate.scenarios.schema import Scenario

    parts = key.split(".")
    node: Any = Scenario
    for i, part in enumerate(parts):
        where = ".".join(parts[:i]) or "the scenario"
        if node is Any:
            return
        if isinstance(node, tuple):  # alternative tables (the surface kinds): one must have it
            having = [m for m in node if part in m.model_fields]
            if not having:
                allowed = ", ".join(dict.fromkeys(f for m in node for f in m.model_fields))
                raise InputError(f"unknown scenario key {key!r}: {where} has no field "
                                 f"{part!r} (allowed: {allowed})")
            node = _unwrap(having[0].model_fields[part].annotation)
        elif isinstance(node, type) and issubclass(node, BaseModel):
            if part not in node.model_fields:
                allowed = ", ".join(node.model_fields)
                raise InputError(f"unknown scenario key {key!r}: {where} has no field "
                                 f"{part!r} (allowed: {allowed})")
            node = _unwrap(node.model_fields[part].annotation)
        elif get_origin(node) is dict:
            node = _unwrap(get_args(node)[1])
        else:
            raise InputError(f"unknown scenario key {key!r}: {where} is a value, not a table")


def _unwrap(annotation: Any) -> Any:
    """The table type inside ``Annotated``/``Optional``/unions, or the leaf annotation.

    A union of several tables (the surface's spec models) gives the tuple of them.
    """
    while get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    args = get_args(annotation)
    if args and get_origin(annotation) is not dict:
        tables = [a for a in map(_unwrap, args)
                  if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(tables) > 1:
            return tuple(tables)
        for a in args:
            a = _unwrap(a)
            if (isinstance(a, type) and issubclass(a, BaseModel)) or get_origin(a) is dict:
                return a
    if annotation is dict:
        return dict[str, Any]
    return annotation


def _resolve_base(base: str, relative_to: Path | None) -> str:
    """A built-in name as it is; a path relative to the sweep file's folder, resolved."""
    from palpate.scenarios import builtin_names

    if base in builtin_names() or relative_to is None:
        return base
    candidate = relative_to / base
    return str(candidate.resolve()) if candidate.is_file() else base


def _python_value(value: Any) -> Any:
    """A NumPy scalar as the Python scalar it holds; anything else as it is."""
    if isinstance(value, np.generic):
        return value.item()
    return value


def _toml_value(value: Any) -> str:
    """A TOML literal for a Python value (so that ``--set``-style parsing reads it back)."""
    value = _python_value(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else
                                                          ("inf" if value > 0 else "-inf"))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = ", ".join(f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in value.items())
        return "{" + items + "}"
    raise InputError(f"value {value!r} of type {type(value).__name__} cannot be a scenario value")


def _override_strings(values: dict[str, Any]) -> list[str]:
    """``{"a.b": 1.5}`` -> ``["a.b=1.5"]`` (the form :func:`apply_overrides` takes)."""
    return [f"{k}={_toml_value(v)}" for k, v in values.items()]


def _check_values(spec: SweepSpec, origin: str) -> None:
    """Raise :class:`InputError`, naming the field, for a value no scenario can hold."""
    for key, value in spec.overrides.items():
        try:
            _toml_value(value)
        except InputError as err:
            raise InputError(f"{origin}: overrides.{key}: {err}") from None
    for i, p in enumerate(spec.parameters):
        for j, value in enumerate(p.values if isinstance(p, (Choice, Grid)) else ()):
            try:
                _toml_value(value)
            except InputError as err:
                raise InputError(f"{origin}: parameters[{i}].values[{j}]: {err}") from None


def load_sweep(source: str | os.PathLike | dict[str, Any],
               origin: str | None = None, folder: Path | None = None
               ) -> tuple[SweepSpec, str]:
    """Read and validate a sweep file (or a dict with its content).

    Parameters
    ----------
    source : str, path or dict
        A TOML file, or the already-parsed content.
    origin : str, optional
        Name used in error messages (default: the file name, or ``"sweep"``).
    folder : path, optional
        Where a relative ``base`` of a dict ``source`` is resolved (a file's: its folder).

    Returns
    -------
    spec : SweepSpec
        The validated sweep.
    base : str
        The base scenario as :func:`palpate.scenarios.load_scenario` takes it (a relative
        path is resolved against the sweep file's folder).

    Raises
    ------
    InputError
        Bad TOML, an unknown or invalid field (named in the message), an unknown scenario
        key, a value that cannot be a scenario value, or a base scenario that does not load
        with the fixed overrides.
    """
    import tomllib

    if isinstance(source, dict):
        raw = source
        origin = origin or "sweep"
    else:
        path = Path(source)
        origin = origin or str(path)
        if not path.is_file():
            raise InputError(f"sweep file {str(path)!r} does not exist")
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"{origin}: not valid TOML: {err}") from None
        folder = path.parent
        raw = {"name": path.stem, **raw}
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as err:
        raise InputError(_format_validation(err, origin)) from None
    base = _resolve_base(spec.base, folder)
    check_sweep(spec, base, origin)
    return spec, base


def check_sweep(spec: SweepSpec, base: str, origin: str = "sweep") -> None:
    """The checks of :func:`load_sweep` beyond the sweep file's own schema.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario.
    origin : str
        Name used in error messages.

    Raises
    ------
    InputError
        A key that names no scenario field, a value that cannot be a scenario value, or a
        base scenario that does not load with the fixed overrides.
    """
    for key in spec.overrides:
        try:
            _scenario_field_type(key)
        except InputError as err:
            raise InputError(f"{origin}: overrides: {err}") from None
    for i, p in enumerate(spec.parameters):
        try:
            _scenario_field_type(p.key)
        except InputError as err:
            raise InputError(f"{origin}: parameters[{i}].key: {err}") from None
    _check_values(spec, origin)
    try:
        resolved_base(spec, base)
    except InputError as err:
        raise InputError(f"{origin}: base {spec.base!r} with the [overrides]: {err}") from None


def resolved_base(spec: SweepSpec, base: str) -> Scenario:
    """The base scenario with the sweep's fixed ``[overrides]``, validated (what every run
    starts from before its own parameters and seed).

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario (second value of :func:`load_sweep`).

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    InputError
        ``base`` does not load, or a fixed override does not validate.
    """
    from palpate.scenarios import load_scenario

    return load_scenario(base, _override_strings(spec.overrides))


@dataclass(frozen=True, eq=False)
class BaseScenario:
    """The base scenario's content, read once, from which every run's scenario is validated.

    ``BaseScenario.load(base).scenario(overrides)`` is
    ``palpate.scenarios.load_scenario(base, overrides)`` without reading and parsing the
    base file again for every run.

    Attributes
    ----------
    raw : dict
        The base scenario's TOML content, with the sweep's fixed overrides applied.
    origin : str
        The base's name or path, as scenario error messages start.
    """

    raw: dict[str, Any]
    origin: str

    @classmethod
    def load(cls, base: str, fixed: Sequence[str] = ()) -> BaseScenario:
        """Read ``base`` (a built-in name or a TOML path) and apply the ``fixed`` overrides.

        Parameters
        ----------
        base : str
            The resolved base scenario (second value of :func:`load_sweep`).
        fixed : sequence of str
            ``dotted.key=value`` overrides shared by every run.

        Returns
        -------
        BaseScenario
            The content, not validated yet (:meth:`scenario` validates).

        Raises
        ------
        InputError
            ``base`` is neither a built-in scenario nor a TOML file.
        """
        from palpate.scenarios import _raw, apply_overrides

        raw, origin = _raw(base)
        return cls(apply_overrides(raw, list(fixed)), origin)

    def scenario(self, overrides: Sequence[str]) -> Scenario:
        """The validated scenario of the base with ``overrides`` applied.

        Parameters
        ----------
        overrides : sequence of str
            ``dotted.key=value`` overrides, applied in order after the fixed ones.

        Returns
        -------
        Scenario
            A frozen, picklable pydantic object.

        Raises
        ------
        InputError
            A value is invalid; the one-line message names the field.
        """
        from palpate.scenarios import apply_overrides, validate

        return validate(apply_overrides(_tree_copy(self.raw), list(overrides)), self.origin)


def _tree_copy(value: Any) -> Any:
    """A copy of parsed TOML content: every dict and list fresh (no run shares a list)."""
    if isinstance(value, dict):
        return {k: _tree_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_tree_copy(v) for v in value]
    return value
