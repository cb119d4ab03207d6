"""The controller's optional stages (``control/stages.py``): a stage type registered in
``registry.STAGES`` fills the step's hooks, compiled by its type; an absent stage
(``NoStage``) is the hook's default, the paper's block or nothing."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from palpate.control import controller, registry
from palpate.control.registry import Stage
from palpate.control.stages import NO_STAGE, NoStage, state, work


class Scale(NamedTuple):
    """A toy stage: scales the force vector (the ``force_correction_into`` hook)."""

    k: float


class ScaleState(NamedTuple):
    calls: np.ndarray  # (1,) how often the hook ran


class Scratch(NamedTuple):
    f_hat: np.ndarray


class Buffers(NamedTuple):
    friction: ScaleState


@njit
def _scale_into(S, P, W, B, t, y, m, n):
    for i in range(m):
        W.f_hat[i] *= S.k
    B.friction.calls[0] += 1


@njit
def _correct(S, W, B, y):
    controller.force_correction_into(S, None, W, B, 0.0, y, 3, 3)


def test_a_registered_stage_fills_its_hook_and_an_absent_one_is_nothing(monkeypatch):
    monkeypatch.setitem(registry.STAGES, Scale, Stage(
        {"force_correction_into": _scale_into},
        state=lambda S, robot, q0: ScaleState(np.zeros(1))))
    y = np.zeros(3)
    B = Buffers(state(Scale(2.0), None, y))
    assert B.friction.calls.shape == (1,)
    for hook in (_correct, _correct.py_func):  # compiled by type, and from Python
        W = Scratch(np.array([1.0, -2.0, 0.5]))
        hook(Scale(2.0), W, B, y)
        np.testing.assert_array_equal(W.f_hat, [2.0, -4.0, 1.0])
        hook(NO_STAGE, W, B, y)  # absent: no code, nothing changes
        np.testing.assert_array_equal(W.f_hat, [2.0, -4.0, 1.0])
    assert B.friction.calls[0] == 2
    # an absent stage has no state and no work of its own
    assert state(NO_STAGE, None, y) is NO_STAGE and work(NO_STAGE, 3) is NO_STAGE
    assert type(work(Scale(1.0), 3)) is NoStage  # registered without a work allocator
