"""The staged study: one Optuna study per stage in ``DIR/study.log``, resumable."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.tune.objective import PENALTY, Evaluation
from palpate.tune.outputs import write_trials_csv
from palpate.tune.runs import evaluate
from palpate.tune.space import STAGES, Stage
from palpate.tune.spec import TuneSpec, base_gains

if TYPE_CHECKING:
    import optuna

    from palpate.scenarios.schema import Scenario
    from palpate.sweep import LocalPool

STUDY_FILE = "study.log"
"""The Optuna study (every stage), an Optuna journal file in the output directory."""


@dataclass
class TrialRow:
    """One evaluated trial (a row of ``trials.csv``)."""

    number: int
    stage: str
    state: str
    params: dict[str, float]
    gains: dict[str, Any]
    evaluation: Evaluation | None

    @property
    def objective(self) -> float:
        """The trial's objective (:data:`PENALTY` before it finished)."""
        return PENALTY if self.evaluation is None else self.evaluation.objective

    @property
    def feasible(self) -> bool:
        """Finished and feasible."""
        return self.evaluation is not None and self.evaluation.feasible


def best_trial(rows: Sequence[TrialRow]) -> TrialRow | None:
    """The feasible trial of lowest objective (the earliest on a tie), or None."""
    feasible = [r for r in rows if r.feasible]
    return min(feasible, key=lambda r: (r.objective, r.number)) if feasible else None


def _sampler(seed: int, stage: int, index: int, n_stage: int) -> optuna.samplers.BaseSampler:
    """TPE seeded from (seed, stage, index): the same trials whether resumed or not. The
    first third of a stage's trials is drawn at random (TPE's start-up)."""
    import optuna

    words = np.random.SeedSequence([seed, stage, index]).generate_state(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=int(words[0]), multivariate=True,
                                          n_startup_trials=1 + max(1, n_stage // 3))


def _distributions(stage: Stage) -> dict[str, optuna.distributions.BaseDistribution]:
    import optuna

    return {k.param: optuna.distributions.FloatDistribution(1.0 / k.span, k.span, log=True)
            for k in stage.knobs}


def _stage_rows(study: optuna.Study, stage: Stage) -> list[TrialRow]:
    """The evaluated trials of one stage's study (the incumbent's copy left out)."""
    rows = []
    for t in study.get_trials(deepcopy=False):
        if "tune_trial" not in t.user_attrs or t.state.name != "COMPLETE":
            continue
        ev = t.user_attrs.get("evaluation")
        rows.append(TrialRow(int(t.user_attrs["tune_trial"]), stage.name, t.state.name,
                             dict(t.params), dict(t.user_attrs["gains"]),
                             None if ev is None else Evaluation.from_json(ev)))
    return sorted(rows, key=lambda r: r.number)



def describe(row: TrialRow) -> str:
    ev = row.evaluation
    if ev is None:
        return "not finished"
    if ev.not_ok:
        return f"objective {PENALTY:g} (penalty: {ev.not_ok} run(s) not ok), infeasible"
    state = "feasible" if ev.feasible else (
        f"infeasible (contact losses {sum(ev.contact_losses)}, max torque "
        f"{ev.max_torque_fraction:.0%} of the limit)")
    return (f"objective {ev.objective:.4g} (force {ev.force_term:.4g} + position "
            f"{ev.position_term:.4g}), {state}")


class StagedStudy:
    """The staged study in ``DIR/study.log``: one Optuna study per stage."""

    def __init__(self, spec: TuneSpec, out: Path, base: Scenario, pool: LocalPool,
                 report: Callable[[str], None]) -> None:
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        self.spec, self.out, self.pool, self.report = spec, out, pool, report
        # Optuna's journal file: an append-only log, resumable like SQLite, without its
        # 4 s schema set-up and its per-commit cost (docs/tuning.md)
        self.storage = JournalStorage(JournalFileBackend(str(out / STUDY_FILE)))
        self.base = base_gains(base)
        self.rows: list[TrialRow] = []

    def run(self) -> list[TrialRow]:
        """Run (or resume) every stage; returns every evaluated trial."""
        start = 0
        for index, (stage, n_stage) in enumerate(zip(STAGES, self.spec.split, strict=True)):
            self._run_stage(index, stage, n_stage, start)
            start += n_stage
        return self.rows

    def _study(self, index: int, stage: Stage, sampler: Any = None) -> optuna.Study:
        import optuna

        return optuna.create_study(study_name=f"{index + 1}-{stage.name}", storage=self.storage,
                                   sampler=sampler, direction="minimize", load_if_exists=True)

    def _incumbent(self) -> tuple[dict[str, Any], TrialRow | None]:
        """The gains to fix: the best feasible trial's, else the scenario's own."""
        best = best_trial(self.rows)
        return (dict(best.gains), best) if best is not None else (dict(self.base), None)

    def _run_stage(self, index: int, stage: Stage, n_stage: int, start: int) -> None:
        from optuna.trial import TrialState

        study = self._study(index, stage)
        incumbent, best = self._incumbent()
        dists = _distributions(stage)
        trials = study.get_trials(deepcopy=False)
        if index == 0 and not trials:
            study.enqueue_trial({k.param: 1.0 for k in stage.knobs})  # the scenario's gains
        elif index > 0 and best is not None and not any("copy_of" in t.user_attrs
                                                        for t in trials):
            self._add_incumbent(study, stage, best)
        for t in trials:
            if t.state == TrialState.RUNNING:
                # interrupted: drop it and ask for the same scales again; its sweep directory
                # (named by the trial's number) keeps the runs that had finished
                study.tell(t.number, state=TrialState.FAIL)
                study.enqueue_trial(dict(t.params))
        done = _stage_rows(study, stage)
        self.rows.extend(done)
        for k in range(len(done), n_stage):
            study = self._study(index, stage, _sampler(self.spec.seed, index, k, n_stage))
            trial = study.ask(dists)
            params = {kn.param: float(trial.params[kn.param]) for kn in stage.knobs}
            gains = {**incumbent, **{kn.key: kn.value(self.base[kn.key], params[kn.param])
                                     for kn in stage.knobs}}
            trial.set_user_attr("tune_trial", start + k)
            trial.set_user_attr("gains", gains)
            row = TrialRow(start + k, stage.name, "RUNNING", params, gains, None)
            self._finish(study, stage, trial, row)
            self.rows.append(row)
            write_trials_csv(self.rows, self.out / "trials.csv")

    def _add_incumbent(self, study: optuna.Study, stage: Stage, best: TrialRow) -> None:
        """Give TPE the incumbent (every scale 1) as a known point, without running it."""
        import optuna

        assert best.evaluation is not None
        study.add_trial(optuna.trial.create_trial(
            params={k.param: 1.0 for k in stage.knobs}, distributions=_distributions(stage),
            value=best.objective, constraints=best.evaluation.constraints,
            user_attrs={"copy_of": best.number}))

    def _finish(self, study: optuna.Study, stage: Stage, trial: optuna.Trial,
                row: TrialRow) -> None:
        """Evaluate a trial's gains, tell Optuna, and report one line."""
        ev = evaluate(self.spec, row.gains, self.out / "trials" / f"{row.number:04d}",
                      samples=self.spec.samples, sweep_seed=self.spec.seed, pool=self.pool,
                      name=f"trial-{row.number:04d}")
        trial.set_user_attr("evaluation", ev.to_json())
        for key, value in ev.constraints.items():
            trial.set_constraint(key, value)
        study.tell(trial, ev.objective)
        row.evaluation, row.state = ev, "COMPLETE"
        best = best_trial([*self.rows, row])
        tail = "" if best is None else f"; best {best.objective:.4g} (trial {best.number})"
        self.report(f"trial {row.number} ({row.number + 1}/{self.spec.trials}) {stage.name}: "
                    f"{describe(row)}{tail}")

