"""The plants: one module each, with the same small API, and one registry entry each.

A plant module defines (see :mod:`palpate.sim.rigid`, the reference):

* ``Model`` (frozen parameters) and ``Data`` (state and buffers, updated in place);
* ``make(built) -> (model, data)``: the plant of a built scenario at its start state;
* ``advance(model, data, u, truth) -> Status``: one control sample with the input ``u``
  (:class:`palpate.sim.inputs.PlantInput`: the joint torques ``u.tau``, the brakes
  ``u.brake``, the external force ``u.f_ext`` on the tool point) held; writes the contact
  force it reports for the sample into ``truth.lam`` (or leaves the value of
  ``truth_into``) and the contact impulse of the sample into ``truth.impulse``;
* ``truth_into(model, data, truth)``: the ground truth at the current state;
* ``Knobs`` (a :class:`palpate.specs.Strict` model: the plant's own scenario keys) and
  ``KNOBS_TABLE`` (``None``: they are keys of ``[plant]`` itself; a name: the table
  ``[plant.<name>]``); the scenario's ``[plant]`` is derived from them
  (:func:`knob_fields`), as its ``surface`` is from the surface kinds;
* ``IMPULSIVE``: True when the plant reports an impact as an impulse (``truth.impulse``
  of a rigid impact map), False when as a force peak (a soft contact);
* ``true_dynamics(built) -> (ChainParams, coulomb)``: the robot the plant integrates and
  its joints' Coulomb friction (ground truth, for reports only);
* optionally ``check_period(spec, T)`` (a ``ValueError`` for knobs that do not fit the
  sample period ``T``) and ``extra_metrics(built, log, after) -> dict`` (metrics of this
  plant only).

Nothing outside :mod:`palpate.sim` asks a plant for its name: the rest of palpate reads
these attributes, through the functions here.

:func:`advance` and :func:`truth_into` here dispatch on the model's type, from Python and
from compiled code alike, so the one closed loop of :mod:`palpate.loop` drives every plant.
A compiled plant (numba kernels) enters :data:`PLANTS` as its module, imported here: the
closed loop compiled for it links its kernels, and the on-disk cache of the loop must see
that dependency. A Python plant (such as MuJoCo's, which steps a C library from Python)
enters as its import path and is loaded only when used.
"""

from __future__ import annotations

from importlib import import_module
from types import ModuleType

import numpy as np
from numba.core.extending import overload
from pydantic import Field

from palpate._jit import OVERLOAD_OPTIONS
from palpate.errors import InputError
from palpate.sim import rigid

PLANTS: dict[str, ModuleType | str] = {
    "rigid": rigid,
    "mujoco": "palpate.sim.mujoco_plant",
}

_COMPILED = {module.Model: module for module in PLANTS.values() if isinstance(module, ModuleType)}


def plant_module(name: str) -> ModuleType:
    """The module of the plant called ``name``."""
    entry = PLANTS.get(name)
    if entry is None:
        raise InputError(f"plant.type: unknown plant {name!r}; allowed: {', '.join(PLANTS)}")
    return entry if isinstance(entry, ModuleType) else import_module(entry)


def is_compiled(name: str) -> bool:
    """True when the plant's ``advance`` is a compiled kernel (the loop is then compiled)."""
    return isinstance(PLANTS[name], ModuleType)


def knob_fields() -> dict[str, tuple]:
    """The fields of the scenario's ``[plant]`` that the registered plants add, for
    :func:`pydantic.create_model`: each plant's ``Knobs``, as keys of ``[plant]`` or as
    its table ``[plant.<KNOBS_TABLE>]`` (see the module docstring)."""
    fields: dict[str, tuple] = {}
    for name in PLANTS:
        module = plant_module(name)
        if module.KNOBS_TABLE is None:
            fields.update({k: (f.annotation, f) for k, f in module.Knobs.model_fields.items()})
        else:
            fields[module.KNOBS_TABLE] = (module.Knobs, Field(default_factory=module.Knobs))
    return fields


def check_period(spec, T: float) -> None:
    """The chosen plant's check of its knobs against the sample period ``T`` (a
    ``ValueError``), for a ``[plant]`` ``spec`` of a registered ``type``."""
    if spec.type in PLANTS:
        check = getattr(plant_module(spec.type), "check_period", None)
        if check is not None:
            check(spec, T)


def contact_friction(spec) -> float:
    """The Coulomb μ at the tool of the plant a ``[plant]`` ``spec`` names (its
    ``friction`` key, else the plant's own default; 0 for a plant without friction)."""
    rule = getattr(plant_module(spec.type), "contact_friction", None)
    return 0.0 if rule is None else rule(spec)


def impulsive(name: str) -> bool:
    """True when the plant ``name`` reports an impact as an impulse (see the module
    docstring), False when as a force peak."""
    return bool(plant_module(name).IMPULSIVE)


def true_dynamics(built):
    """``(ChainParams, coulomb)``: the robot that the scenario's plant integrates and its
    joints' Coulomb friction [N m] (ground truth: reports only, never the controller)."""
    return plant_module(built.scenario.plant.type).true_dynamics(built)


def extra_metrics(name: str, built, log, after: np.ndarray) -> dict:
    """The metrics that only the plant ``name`` reports (none for most)."""
    extra = getattr(plant_module(name), "extra_metrics", None)
    return {} if extra is None else extra(built, log, after)


def _module_of(model) -> ModuleType:
    for name in PLANTS:
        module = plant_module(name)
        if isinstance(model, module.Model):
            return module
    raise TypeError(f"no registered plant has the model type {type(model).__name__}")


def advance(model, data, u, truth):
    """One control sample of the plant that ``model`` belongs to (see the module docstring)."""
    return _module_of(model).advance(model, data, u, truth)


def truth_into(model, data, truth):
    """The ground truth of the plant that ``model`` belongs to into ``truth``."""
    return _module_of(model).truth_into(model, data, truth)


def _compiled_plant(model) -> ModuleType | None:
    return _COMPILED.get(getattr(model, "instance_class", None))


@overload(advance, inline="always", jit_options=OVERLOAD_OPTIONS)
def _advance_compiled(model, data, u, truth):
    module = _compiled_plant(model)
    if module is None:
        return None
    kernel = module.advance

    def impl(model, data, u, truth):
        return kernel(model, data, u, truth)

    return impl


@overload(truth_into, inline="always", jit_options=OVERLOAD_OPTIONS)
def _truth_into_compiled(model, data, truth):
    module = _compiled_plant(model)
    if module is None:
        return None
    kernel = module.truth_into

    def impl(model, data, truth):
        kernel(model, data, truth)

    return impl
