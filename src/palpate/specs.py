"""The building blocks of the scenario schema that the blocks' own spec models share.

A block that reads its own keys (a plant's knobs, say) declares them beside its code, on
:class:`Strict`; :mod:`palpate.scenarios.schema` assembles the scenario from them. This
module imports nothing of palpate, so that any block may use it.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag

MAX_SUBSTEPS = 1000
"""Most plant steps per control sample (``plant.substeps``; on MuJoCo
``controller.T / plant.mujoco.timestep``)."""

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]

UNION_TAGS = ("number", "list")
"""The tags of :func:`number_or_list` unions (pydantic puts them in an error's location)."""


def _shape_of(value: Any) -> str:
    return "list" if isinstance(value, list | tuple) else "number"


def number_or_list(number: Any) -> Any:
    """``number | tuple[number, ...]`` validated as the one the input looks like, so that a
    bad value gets one error (for its own shape), not one per member of the union."""
    return Annotated[Annotated[number, Tag("number")] | Annotated[tuple[number, ...], Tag("list")],
                     Discriminator(_shape_of)]


class Strict(BaseModel):
    """Base: unknown keys are errors, numbers must be finite, instances are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
