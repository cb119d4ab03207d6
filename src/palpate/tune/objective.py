"""The objective and the constraints of a trial, from its runs' metrics."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from palpate.status import Outcome

POSITION_SCALE_M = 1e-3
"""The position error is counted in units of 1 mm in the objective."""
PENALTY = 1000.0
"""Objective of a trial with a run that did not end ``ok`` (stopped or failed): far above
any run that reaches its end (the paper's gains score about 2 on ``paper-experiment``)."""


def run_objective(metrics: dict[str, Any]) -> tuple[float, float] | None:
    """The two terms of one run's objective, or None when the run has no value for them.

    Parameters
    ----------
    metrics : dict
        The run's metrics (:func:`palpate.metrics.compute_metrics`).

    Returns
    -------
    (float, float) or None
        ``RMS(λ − λ_d)/λ_d`` (λ_d: ``mean_desired_force_N``) and
        ``RMS(position error)/POSITION_SCALE_M``; None when a metric is missing or not
        finite, or λ_d is not positive.
    """
    force = metrics.get("rms_force_error_N")
    lam_d = metrics.get("mean_desired_force_N")
    position = metrics.get("rms_position_error_m")
    if force is None or lam_d is None or position is None or not lam_d > 0:
        return None
    terms = (force / lam_d, position / POSITION_SCALE_M)
    return terms if all(math.isfinite(t) for t in terms) else None


@dataclass(frozen=True)
class Evaluation:
    """The samples of one gain set: objectives and constraints.

    Attributes
    ----------
    seeds : tuple of int
        The runs' scenario seeds.
    statuses : tuple of str
        ``"ok"``, ``"stopped"`` or ``"failed"`` per run.
    terms : tuple of (float, float) or None
        :func:`run_objective` per run.
    contact_losses : tuple of int
        ``contact_losses`` per run (0 for a failed run, which has no metrics).
    max_torque_fraction : float
        The largest ``max_torque_fraction_of_limit`` over runs and joints.
    """

    seeds: tuple[int, ...]
    statuses: tuple[str, ...]
    terms: tuple[tuple[float, float] | None, ...]
    contact_losses: tuple[int, ...]
    max_torque_fraction: float

    @property
    def not_ok(self) -> int:
        """Runs that did not reach their end (or have no objective)."""
        return sum(s != Outcome.OK or t is None for s, t in zip(self.statuses, self.terms,
                                                          strict=True))

    @property
    def objectives(self) -> list[float | None]:
        """The objective of each run (None without one)."""
        return [None if t is None else t[0] + t[1] for t in self.terms]

    @property
    def force_term(self) -> float:
        """Mean ``RMS(λ − λ_d)/λ_d`` (NaN unless every run has one)."""
        return self._mean(0)

    @property
    def position_term(self) -> float:
        """Mean ``RMS(position error)/1 mm`` (NaN unless every run has one)."""
        return self._mean(1)

    def _mean(self, i: int) -> float:
        if self.not_ok or not self.terms:
            return float("nan")
        return float(np.mean([t[i] for t in self.terms]))

    @property
    def objective(self) -> float:
        """The mean objective over the runs, or :data:`PENALTY` if a run has none."""
        if self.not_ok or not self.terms:
            return PENALTY
        return self.force_term + self.position_term

    @property
    def constraints(self) -> dict[str, float]:
        """Optuna constraints (feasible when every value is <= 0): total contact losses,
        the largest torque fraction minus 1, and the runs that did not end ``ok``."""
        return {"contact_losses": float(sum(self.contact_losses)),
                "torque": self.max_torque_fraction - 1.0,
                "not_ok": float(self.not_ok)}

    @property
    def feasible(self) -> bool:
        """Every constraint satisfied."""
        return all(v <= 0.0 for v in self.constraints.values())

    def to_json(self) -> dict[str, Any]:
        """JSON-ready content (the trial's Optuna user attribute, ``holdout.json``)."""
        return {"seeds": list(self.seeds), "statuses": list(self.statuses),
                "terms": [None if t is None else list(t) for t in self.terms],
                "contact_losses": list(self.contact_losses),
                "max_torque_fraction": self.max_torque_fraction}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Evaluation:
        """The inverse of :meth:`to_json`."""
        return cls(tuple(d["seeds"]), tuple(d["statuses"]),
                   tuple(None if t is None else (t[0], t[1]) for t in d["terms"]),
                   tuple(d["contact_losses"]), float(d["max_torque_fraction"]))


def summarize(records: Sequence[dict[str, Any]]) -> Evaluation:
    """The :class:`Evaluation` of a trial's run records (``palpate.sweep`` records).

    Parameters
    ----------
    records : sequence of dict
        One record per sample, in run-id order.

    Returns
    -------
    Evaluation
    """
    terms, losses, torque = [], [], 0.0
    for r in records:
        m = r.get("metrics") or {}
        terms.append(run_objective(m))
        losses.append(int(m.get("contact_losses") or 0))
        torque = max([torque, *(m.get("max_torque_fraction_of_limit") or [])])
    return Evaluation(tuple(int(r["seed"]) for r in records),
                      tuple(str(r["status"]) for r in records), tuple(terms), tuple(losses),
                      float(torque))

