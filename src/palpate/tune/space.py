"""What is searched: the stages of Remark 3.4 and their scales (:data:`STAGES`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Knob:
    """One searched scale: the scenario's value of ``key`` times a log-uniform factor.

    Attributes
    ----------
    param : str
        The Optuna parameter (the scale), e.g. ``"Kp_scale"``.
    key : str
        The dotted scenario key it scales, e.g. ``"controller.Kp"``.
    span : float
        The scale is searched on ``[1/span, span]``, log-uniform.
    """

    param: str
    key: str
    span: float

    def value(self, base: Any, scale: float) -> Any:
        """The scenario value for ``scale``: ``base × scale`` (per element for a list)."""
        if isinstance(base, list | tuple):
            return [float(b) * scale for b in base]
        return float(base) * scale


@dataclass(frozen=True)
class Stage:
    """One step of Remark 3.4.

    Attributes
    ----------
    name : str
        Short name (the Optuna study is ``"<index>-<name>"``).
    what : str
        What it tunes, with the equations.
    knobs : tuple of Knob
        Its searched scales.
    weight : int
        Its share of the trials (:func:`split_trials`).
    """

    name: str
    what: str
    knobs: tuple[Knob, ...]
    weight: int


STAGES = (
    Stage("observer", "observer poles of (16)-(21)", (Knob("pole_scale", "observer.poles", 2.0),),
          1),
    Stage("pid", "motion PID of (29)", (Knob("Kp_scale", "controller.Kp", 4.0),
                                        Knob("Kv_scale", "controller.Kv", 4.0),
                                        Knob("Ki_scale", "controller.Ki", 4.0)), 2),
    Stage("kFi", "force integral gain k_Fi of (29)",
          (Knob("kFi_scale", "controller.kFi", 4.0),), 1),
    Stage("gamma", "surface-estimator gain γ of (24)",
          (Knob("gamma_scale", "controller.gamma", 4.0),), 1),
)
"""The stages, in the order of Remark 3.4 (steps 1-4; step 5, η = 1/T, is not searched)."""
GAIN_KEYS = tuple(k.key for s in STAGES for k in s.knobs)


def split_trials(n: int) -> tuple[int, ...]:
    """The trials of each stage: ``n // 5`` (at least 1) for the one-parameter stages, the
    rest for the three-parameter PID stage (50 -> 10, 20, 10, 10).

    Parameters
    ----------
    n : int
        Total trials, at least ``len(STAGES)``.

    Returns
    -------
    tuple of int
        One count per stage of :data:`STAGES`, summing to ``n``.
    """
    total = sum(s.weight for s in STAGES)
    unit = max(1, n // total)
    counts = [unit * s.weight for s in STAGES]
    widest = max(range(len(STAGES)), key=lambda i: STAGES[i].weight)
    counts[widest] = n - (sum(counts) - counts[widest])
    return tuple(counts)

