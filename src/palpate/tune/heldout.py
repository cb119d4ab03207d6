"""The held-out comparison: the scenario's gains against the tuned ones on unseen seeds."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from palpate.errors import InputError
from palpate.tune.objective import Evaluation
from palpate.tune.runs import evaluate
from palpate.tune.spec import HOLDOUT_SEED_OFFSET, TuneSpec

if TYPE_CHECKING:
    from palpate.sweep import LocalPool


@dataclass(frozen=True)
class Holdout:
    """The scenario's gains against the tuned ones on seeds not used in tuning.

    Attributes
    ----------
    scenario, tuned : Evaluation
        The two gain sets on the same held-out seeds.
    """

    scenario: Evaluation
    tuned: Evaluation

    def lines(self) -> list[str]:
        """The printed comparison."""
        n = len(self.scenario.seeds)
        return [f"held-out ({n} seeds not used in tuning), mean objective: scenario's gains "
                f"{_mean_text(self.scenario)}, tuned {_mean_text(self.tuned)}"]

    def to_json(self) -> dict[str, Any]:
        """The content of ``holdout.json``."""
        return {name: {"mean_objective": ev.objective, "objectives": ev.objectives,
                       "feasible": ev.feasible, **ev.to_json()}
                for name, ev in (("scenario", self.scenario), ("tuned", self.tuned))}


def _mean_text(ev: Evaluation) -> str:
    losses = sum(ev.contact_losses)
    extra = f", {ev.not_ok} run(s) not ok" if ev.not_ok else ""
    return f"{ev.objective:.4g} (contact losses {losses}{extra})"


def holdout(spec: TuneSpec, gains: dict[str, Any], n: int, out: Path, *,
            duration: float | None = None, pool: LocalPool | None = None) -> Holdout:
    """Compare the scenario's gains with ``gains`` on ``n`` held-out seeds.

    The held-out runs are a sweep with seed ``spec.seed + HOLDOUT_SEED_OFFSET``: other
    scenario seeds (model-error draws, noise) than the tuning runs'.

    Parameters
    ----------
    spec : TuneSpec
        The tune.
    gains : dict
        The tuned gains.
    n : int
        Held-out seeds (>= 1).
    out : Path
        Folder of the two sweeps (``scenario/``, ``tuned/``); resumable.
    duration : float, optional
        ``task.duration`` of the held-out runs (default: the tuning runs').
    pool : LocalPool, optional
        The process pool (default: one of every core per sweep).

    Returns
    -------
    Holdout
    """
    if n < 1:
        raise InputError(f"--holdout {n}: allowed: an integer >= 1")
    run_spec = spec if duration is None else TuneSpec(
        spec.scenario, spec.overrides, spec.trials, float(duration), spec.samples, spec.seed)
    seed = spec.seed + HOLDOUT_SEED_OFFSET
    mine = evaluate(run_spec, {}, out / "scenario", samples=n, sweep_seed=seed, pool=pool,
                    name="holdout-scenario")
    tuned = evaluate(run_spec, gains, out / "tuned", samples=n, sweep_seed=seed, pool=pool,
                     name="holdout-tuned")
    return Holdout(mine, tuned)

