"""The registered surface kinds, and the compiled dispatch over their kernels.

:data:`KINDS` lists one :class:`~palpate.surfaces.base.SurfaceKind` per kind module of
:mod:`palpate.surfaces.kinds`, in kind-code order. Everything else is derived from it:
the spec types (:data:`SPEC_MODELS`, :data:`SURFACE_TYPES`), the scenario's discriminated
union :data:`SurfaceSpec`, :data:`KIND_NAMES` and :data:`P_LENGTHS`. Only the compiled
dispatch (:func:`surface_eval_into`, :func:`surface_grad_norm`) is written out by hand,
right below :data:`KINDS`.

Why the dispatch is written by hand
    The kernels are ``cache=True`` and the dispatch is called from the compiled closed
    loop, so it must be an ordinary module-level function: numba caches a function
    through its source file, and one generated with ``exec`` has none (it is recompiled
    in every process, or its cache is keyed to a file that does not hold its source).
    Generating the chain without ``exec`` needs a loop over a tuple of kernels
    (``literal_unroll``), which numba types only through its experimental first-class
    function types (tried with numba 0.68: it does not type). An explicit ``if`` chain
    compiles to the same branches, caches like every other kernel, and is covered by the
    project-wide cache key (:mod:`palpate._jit_cache`) when any kind module changes.
    ``tests/test_surfaces.py::test_every_registered_type_parses_round_trips_and_evaluates``
    checks that every registered kind reaches its own kernel through it, bit for bit (a
    kind without a branch gets NaN), and :func:`_check_registry` that ``KINDS[i].code == i``.

Adding a kind: its module in :mod:`palpate.surfaces.kinds`, its ``KIND`` in :data:`KINDS`
(code = position) and its branch in :func:`surface_eval_into` (and in
:func:`surface_grad_norm` if it is normalized); see ``docs/surfaces.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Union

import numpy as np
from pydantic import Discriminator, Tag

from palpate._jit import allocating, inplace
from palpate.surfaces.base import (
    SpecModel,
    Surface,
    SurfaceKind,
    SurfaceParams,
    normalize,
    zero_outputs,
)
from palpate.surfaces.kinds import cylinder, ellipsoid, expression, plane, sine_wave, sphere

KINDS: tuple[SurfaceKind, ...] = (
    plane.KIND,
    cylinder.KIND,
    sphere.KIND,
    sine_wave.KIND,
    expression.KIND,
    ellipsoid.KIND,
)
"""The registered kinds; ``KINDS[code].code == code``."""


@inplace
def surface_eval_into(S: SurfaceParams, x: np.ndarray, n: np.ndarray, hess: np.ndarray) -> float:
    """Evaluate surface ``S`` at ``x`` into caller-provided buffers.

    Allocation-free except the small VM work array of expression surfaces.

    Parameters
    ----------
    S : SurfaceParams
        Surface description.
    x : numpy.ndarray
        Point, float64 of shape (3,).
    n : numpy.ndarray
        Output, shape (3,): outward unit normal (zeros where undefined).
    hess : numpy.ndarray
        Output, shape (3, 3): signed-distance Hessian (zeros where undefined).

    Returns
    -------
    float
        φ(x): exact signed distance (plane, cylinder, sphere) or φ_r/‖∇φ_r‖; NaN (with
        zero outputs) for an unknown kind, which ``check_params`` rejects at the edge.

    Notes
    -----
    Called from the closed loop's hot path, so it holds no ``raise`` (a raise path keeps
    numba from pruning reference counts in reference-counted callers;
    ``surface_eval`` checks the shape of ``x``). The expression kernel is
    ``@allocating`` and called out of line: compiled into this function, its VM call made
    every surface kind pay for it (frames, ``H``, ``J`` and the circle at one
    configuration: 313 ns, 197 ns with the VM out of line, measured in a compiled loop).
    One branch per entry of :data:`KINDS` (see the module docstring); each calls the
    kind's ``eval_into``, or its pieces when that saves a call (the sine wave). The test
    of the registry checks every branch against ``eval_into``, bit for bit.
    """
    kind = S.kind
    if kind == plane.CODE:
        return plane.eval_into(S, x, n, hess)
    if kind == cylinder.CODE:
        return cylinder.eval_into(S, x, n, hess)
    if kind == sphere.CODE:
        return sphere.eval_into(S, x, n, hess)
    if kind == sine_wave.CODE:
        # = sine_wave.eval_into, one call level flatter: LLVM does not inline eval_into
        # here, and the call cost 77 vs 53 ns per evaluation (compiled loop)
        phi_r = sine_wave.raw_into(S, x, n, hess)
        return normalize(phi_r, n, hess)
    if kind == expression.CODE:
        return expression.eval_into(S, x, n, hess)
    if kind == ellipsoid.CODE:
        return ellipsoid.eval_into(S, x, n, hess)
    zero_outputs(n, hess)
    return np.nan


@allocating
def surface_grad_norm(S: SurfaceParams, x: np.ndarray) -> float:
    """Return ‖∇φ_r(x)‖ of the raw function.

    The normalized kinds (``SurfaceKind.grad_norm`` set) have a branch each; for the exact
    distance kinds it is ‖n‖: 1, or 0 where their normal is undefined.
    """
    kind = S.kind
    if kind == sine_wave.CODE:
        return sine_wave.grad_norm(S, x)
    if kind == expression.CODE:
        return expression.grad_norm(S, x)
    if kind == ellipsoid.CODE:
        return ellipsoid.grad_norm(S, x)
    n = np.empty(3, dtype=np.float64)
    hess = np.empty((3, 3), dtype=np.float64)
    surface_eval_into(S, x, n, hess)
    return math.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)


# ----------------------------------------------------------------------------------------
# Derived tables
# ----------------------------------------------------------------------------------------

SPEC_MODELS: dict[str, type[SpecModel]] = {
    spec.model_fields["type"].default: spec for kind in KINDS for spec in kind.specs
}
"""Spec ``"type"`` value → spec model."""

SURFACE_TYPES: dict[str, type[Surface]] = {
    name: spec.surface_class for name, spec in SPEC_MODELS.items()
}
"""Spec ``"type"`` value → surface class."""

KIND_NAMES: dict[int, str] = {kind.code: kind.name for kind in KINDS}
"""Kind code → kernel kind name."""

P_LENGTHS: dict[int, int] = {kind.code: kind.p_length for kind in KINDS}
"""Kind code → required ``len(SurfaceParams.p)``."""


def _spec_tag(value: Any) -> str | None:
    """The ``type`` of a spec mapping or model (the union's discriminator)."""
    if isinstance(value, Mapping):
        tag = value.get("type")
    else:
        tag = getattr(value, "type", None)
    return tag if isinstance(tag, str) else None


SurfaceSpec = Annotated[
    # built from the registry: Union[...] over a tuple (there is no ``X | Y`` to write)
    Union[tuple(Annotated[spec, Tag(name)] for name, spec in SPEC_MODELS.items())],  # noqa: UP007
    Discriminator(
        _spec_tag,
        custom_error_type="surface_type",
        custom_error_message=f"'type' must be one of {', '.join(SPEC_MODELS)}",
    ),
]
"""The scenario's ``surface`` table: one spec model per type, chosen by ``type``."""


def kind_of(code: int) -> SurfaceKind:
    """The registered kind with this code.

    Raises
    ------
    ValueError
        For an unregistered code.
    """
    if not (isinstance(code, int | np.integer) and 0 <= code < len(KINDS)):
        raise ValueError(f"kind: expected one of {KIND_NAMES}, got {code}")
    return KINDS[int(code)]


def mujoco_type_names() -> list[str]:
    """Spec types whose surface class builds MuJoCo geometry."""
    return [name for name, cls in SURFACE_TYPES.items()
            if cls.build_mujoco_geom is not Surface.build_mujoco_geom]


def _check_registry() -> None:
    """Fail at import when a kind module and the registry disagree."""
    for position, kind in enumerate(KINDS):
        if kind.code != position:
            raise RuntimeError(f"surface kind {kind.name!r} has code {kind.code}, but it is "
                               f"entry {position} of registry.KINDS")
    if len(set(KIND_NAMES.values())) != len(KINDS):
        raise RuntimeError(f"surface kind names are not unique: {KIND_NAMES}")
    if len(SPEC_MODELS) != sum(len(kind.specs) for kind in KINDS):
        raise RuntimeError("two surface spec models share a 'type'")
    for name, spec in SPEC_MODELS.items():
        if spec.surface_class.type_name != name:
            raise RuntimeError(f"spec {spec.__name__} has type {name!r} but builds "
                               f"{spec.surface_class.__name__} ({spec.surface_class.type_name!r})")


_check_registry()
