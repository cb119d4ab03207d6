"""The optional stages of the controller step, chosen by type.

The step (:func:`palpate.control.controller.controller_step_into`) runs the paper's stages
in order and, at fixed points, calls a *hook* on one of its optional stages: a slot of
:class:`~palpate.control.controller.ControllerParams` (``pose``, ``friction``) that holds
the stage's own parameter type, or :data:`NO_STAGE`. A stage type is registered once, in
:data:`palpate.control.registry.STAGES`, with the kernels of the hooks it fills (by the
hook's name), the allocator of its work (``W.<slot>``) and that of its state
(``B.<slot>``); its state is its own (for an absent stage, :data:`NO_STAGE` again).

Every hook has the step's signature ``hook(S, P, W, B, t, y, m, n)`` (``S`` the slot's
stage, ``m`` task coordinates, ``n`` joints). Compiled, a hook is an overload inlined into
the step and chosen by the type of ``S``: the stage's kernel, or the hook's default
(nothing, or the paper's own block) for a stage that is absent or does not fill it. So an
absent stage is no code at all in the paper's kernel (a call site behind a run-time flag,
never taken, was measured to slow the closed loop by 0.8 µs/step:
:func:`palpate.sim.ftsensor.measure_into`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numba.core.extending import overload

from palpate._jit import OVERLOAD_OPTIONS


class NoStage(NamedTuple):
    """An absent optional stage, and its absent work and state."""


NO_STAGE = NoStage()

# the hooks compile the kernels the registry lists (imported when numba types a hook, since
# the registry imports this module): a cached caller is stale when any of them changes
_CACHE_DEPENDS = ("palpate.control.registry",)


def _kernel(stage_type: type | None, name: str, default: Callable | None):
    """The kernel of hook ``name`` registered for ``stage_type``, else ``default``."""
    from palpate.control.registry import STAGES  # the registry imports the stages' modules

    entry = STAGES.get(stage_type)
    return default if entry is None else entry.hooks.get(name, default)


def hook(default: Callable | None = None) -> Callable[[Callable], Callable]:
    """Make the decorated stub a hook point named as the stub (see the module docstring):
    ``default`` runs for a stage that does not fill it (None: nothing, returning None)."""

    def make(stub: Callable) -> Callable:
        name = stub.__name__

        def run(S, P, W, B, t, y, m, n):
            kernel = _kernel(type(S), name, default)
            return None if kernel is None else kernel(S, P, W, B, t, y, m, n)

        @overload(run, inline="always", jit_options=OVERLOAD_OPTIONS)
        def _compiled(S, P, W, B, t, y, m, n):
            kernel = _kernel(getattr(S, "instance_class", None), name, default)
            if kernel is None:
                def impl(S, P, W, B, t, y, m, n):
                    pass
            else:
                def impl(S, P, W, B, t, y, m, n):
                    return kernel(S, P, W, B, t, y, m, n)
            return impl

        run.__name__ = run.__qualname__ = name
        run.__doc__ = stub.__doc__
        run.__module__ = stub.__module__
        return run

    return make


def _made(S, part: str, *args) -> Any:
    """The stage ``S``'s ``part`` (``"work"`` or ``"state"``) made from ``args``, or
    :data:`NO_STAGE` for a stage without one."""
    from palpate.control.registry import STAGES

    entry = STAGES.get(type(S))
    make = None if entry is None else getattr(entry, part)
    return NO_STAGE if make is None else make(S, *args)


def work(S, n: int) -> Any:
    """A fresh work of the stage ``S`` for ``n`` joints (:data:`NO_STAGE` without one)."""
    return _made(S, "work", n)


def state(S, robot, q0) -> Any:
    """The state of the stage ``S`` at the start pose ``q0`` of the controller's model
    ``robot`` (:data:`NO_STAGE` without one)."""
    return _made(S, "state", robot, q0)


def estimate_reader(state_type: type, field: str, doc: str) -> Callable[[Any], float]:
    """A reader ``read(S)`` of the estimate ``S.<field>[0]`` held in a stage's state of type
    ``state_type`` (NaN for another stage's, or :data:`NO_STAGE`), from Python and from
    compiled code (chosen by the type of ``S``: no code for an absent stage)."""
    index = state_type._fields.index(field)

    def read(S):
        return float(S[index][0]) if isinstance(S, state_type) else float("nan")

    @overload(read, inline="always", jit_options=OVERLOAD_OPTIONS)
    def _compiled(S):
        if getattr(S, "instance_class", None) is state_type:
            return lambda S: S[index][0]
        return lambda S: np.nan

    read.__doc__ = doc
    return read
