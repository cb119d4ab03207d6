"""Gain tuning: the procedure of Remark 3.4 as a staged Optuna search over the sweep engine.

**Simulation only**: the objective needs the true contact force λ and the true tool
position, which only a simulated plant gives (they go to the metrics, never to the
controller). ``palpate tune SCENARIO --trials N`` tunes, in the order of Remark 3.4:

1. ``observer``: the observer poles of (16)-(21) (one scale on every pole);
2. ``pid``: the motion part of (29): one scale each on ``Kp``, ``Kv`` and ``Ki`` (each
   keeps its per-joint ratios);
3. ``kFi``: the force integral gain ``k_Fi`` of (29);
4. ``gamma``: the surface-estimator gain γ of (24).

Every stage searches its own scales on a log range around the scenario's values, with the
best gains of the earlier stages fixed. Every stage is evaluated on the full task (contact,
force and motion), not on free motion: the gains are judged by the objective they are
tuned for, and on a surface with friction the best motion gains are not those of free
motion (``docs/tuning.md``).

A trial runs the scenario ``samples`` times (default 4: different seeds, so different
draws of the model error and the noise; the same seeds for every trial) for ``duration``
seconds each (default 10 s), as one sweep of :mod:`palpate.sweep` (its own directory
``trials/NNNN``) on one local process pool kept warm for the whole tune. Per run, the objective is
``RMS(λ − λ_d)/λ_d + RMS(position error)/1 mm`` after the settling time (λ_d: the mean
desired force of the metric window, exact for a constant λ_d); a trial's objective is its
mean over the samples. A trial is **feasible** when every run ends ``ok``, has no contact
loss (``contact_losses = 0``) and keeps every commanded torque within its limit
(``max_torque_fraction_of_limit <= 1``); these are Optuna constraints (``<= 0`` is
feasible), so TPE ranks infeasible trials below feasible ones. A trial with a run that did
not end ``ok`` has no objective: it gets :data:`PENALTY`. The tuned gains are those of the
best feasible trial.

Resumable: the study lives in ``DIR/study.log`` (Optuna's journal file) and every run's
record in its trial's sweep directory; rerunning the same command continues where it
stopped and re-evaluates nothing that finished. The sampler of every trial is seeded from ``seed``,
the stage and the trial's index, so a resumed tune draws the same trials as one that was
never interrupted.

The package, one concern per module: :mod:`~palpate.tune.space` (the stages and their
scales), :mod:`~palpate.tune.objective` (a trial's objective and constraints),
:mod:`~palpate.tune.spec` (the validated arguments), :mod:`~palpate.tune.runs` (one gain
set through the sweep engine), :mod:`~palpate.tune.study` (the staged Optuna study),
:mod:`~palpate.tune.outputs` (``trials.csv``, ``tuned.toml``, figures),
:mod:`~palpate.tune.heldout` (the held-out comparison), :mod:`~palpate.tune.driver`
(:func:`tune`), :mod:`~palpate.tune.command` (``palpate tune``) and
:mod:`~palpate.tune.report` (the HTML report, registered on import).
"""

from __future__ import annotations

from palpate.tune.command import cmd_tune
from palpate.tune.driver import TuneResult, tune
from palpate.tune.heldout import Holdout, holdout
from palpate.tune.objective import PENALTY, POSITION_SCALE_M, Evaluation, run_objective, summarize
from palpate.tune.outputs import best_figures, scenario_raw, write_trials_csv, write_tuned
from palpate.tune.report import TUNE_MARKER, tune_report
from palpate.tune.runs import evaluate
from palpate.tune.space import GAIN_KEYS, STAGES, Knob, Stage, split_trials
from palpate.tune.spec import (
    DEFAULT_DURATION_S,
    DEFAULT_SAMPLES,
    DEFAULT_TRIALS,
    HOLDOUT_SEED_OFFSET,
    MAX_SAMPLES,
    TuneSpec,
    base_gains,
    make_spec,
)
from palpate.tune.study import STUDY_FILE, TrialRow

__all__ = [
    "DEFAULT_DURATION_S",
    "DEFAULT_SAMPLES",
    "DEFAULT_TRIALS",
    "GAIN_KEYS",
    "HOLDOUT_SEED_OFFSET",
    "MAX_SAMPLES",
    "PENALTY",
    "POSITION_SCALE_M",
    "STAGES",
    "STUDY_FILE",
    "TUNE_MARKER",
    "Evaluation",
    "Holdout",
    "Knob",
    "Stage",
    "TrialRow",
    "TuneResult",
    "TuneSpec",
    "base_gains",
    "best_figures",
    "cmd_tune",
    "evaluate",
    "holdout",
    "make_spec",
    "run_objective",
    "scenario_raw",
    "split_trials",
    "summarize",
    "tune",
    "tune_report",
    "write_trials_csv",
    "write_tuned",
]
