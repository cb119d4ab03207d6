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
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.atomic import atomic_output
from palpate.errors import InputError

if TYPE_CHECKING:
    import optuna

    from palpate.scenarios.schema import Scenario
    from palpate.sweep import LocalPool

__all__ = [
    "DEFAULT_DURATION_S",
    "DEFAULT_SAMPLES",
    "DEFAULT_TRIALS",
    "HOLDOUT_SEED_OFFSET",
    "PENALTY",
    "POSITION_SCALE_M",
    "STAGES",
    "Evaluation",
    "Holdout",
    "Knob",
    "Stage",
    "TuneResult",
    "TuneSpec",
    "cmd_tune",
    "evaluate",
    "holdout",
    "make_spec",
    "run_objective",
    "split_trials",
    "summarize",
    "tune",
]

POSITION_SCALE_M = 1e-3
"""The position error is counted in units of 1 mm in the objective."""
PENALTY = 1000.0
"""Objective of a trial with a run that did not end ``ok`` (stopped or failed): far above
any run that reaches its end (the paper's gains score about 2 on ``paper-experiment``)."""
DEFAULT_TRIALS = 50
DEFAULT_DURATION_S = 10.0
DEFAULT_SAMPLES = 4
HOLDOUT_SEED_OFFSET = 1_000_003
"""The held-out runs are the runs of a sweep with seed ``seed + HOLDOUT_SEED_OFFSET``: their
63-bit scenario seeds are not the tuning runs' (tuning uses the sweep seed ``seed``)."""
MAX_SAMPLES = 10_000
STUDY_FILE = "study.log"
"""The Optuna study (every stage), an Optuna journal file in the output directory."""


# --- what is searched -------------------------------------------------------------------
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


# --- the objective and the constraints --------------------------------------------------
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
        return sum(s != "ok" or t is None for s, t in zip(self.statuses, self.terms,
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


# --- the tune's arguments ---------------------------------------------------------------
@dataclass(frozen=True)
class TuneSpec:
    """A validated tune: what ``DIR/tune.json`` pins.

    Attributes
    ----------
    scenario : str
        A built-in scenario name or an absolute scenario TOML path.
    overrides : tuple of str
        ``dotted.key=value`` applied to the scenario first (kept in ``tuned.toml``).
    trials : int
        Evaluated trials in total (:func:`split_trials` over the stages).
    duration : float
        ``task.duration`` of every tuning run [s].
    samples : int
        Runs (seeds) per trial.
    seed : int
        The seed of the sampler and of the tuning runs' sweep.
    """

    scenario: str
    overrides: tuple[str, ...]
    trials: int
    duration: float
    samples: int
    seed: int

    @property
    def split(self) -> tuple[int, ...]:
        """Trials per stage."""
        return split_trials(self.trials)

    def to_json(self) -> dict[str, Any]:
        """The content of ``tune.json`` (without the version)."""
        return {"scenario": self.scenario, "overrides": list(self.overrides),
                "trials": self.trials, "duration": self.duration, "samples": self.samples,
                "seed": self.seed, "split": dict(zip((s.name for s in STAGES), self.split,
                                                     strict=True))}


def make_spec(scenario: str, *, trials: int = DEFAULT_TRIALS,
              duration: float = DEFAULT_DURATION_S, samples: int = DEFAULT_SAMPLES,
              seed: int = 0, overrides: Sequence[str] = ()) -> tuple[TuneSpec, Scenario]:
    """Validate a tune's arguments (at the edge, before anything runs).

    Parameters
    ----------
    scenario : str
        Built-in scenario name or scenario TOML path.
    trials, duration, samples, seed, overrides
        As :class:`TuneSpec`.

    Returns
    -------
    spec : TuneSpec
    base : Scenario
        The scenario with ``overrides`` and ``task.duration = duration``: the centre of the
        search.

    Raises
    ------
    InputError
        An option out of range (named, with its range), a scenario that does not load, or
        a tuned gain that is not positive (the search is on a log scale around it).
    """
    from palpate.scenarios import builtin_names, load_scenario
    from palpate.scenarios.schema import MAX_SEED

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < len(STAGES):
        raise InputError(f"--trials {trials}: allowed: an integer >= {len(STAGES)} (one "
                         f"trial at least per stage: {', '.join(s.name for s in STAGES)})")
    if isinstance(samples, bool) or not isinstance(samples, int) or not (
            1 <= samples <= MAX_SAMPLES):
        raise InputError(f"--samples {samples}: allowed: an integer from 1 to {MAX_SAMPLES}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not (
            0 <= seed <= MAX_SEED - HOLDOUT_SEED_OFFSET):
        raise InputError(f"--seed {seed}: allowed: an integer from 0 to "
                         f"{MAX_SEED - HOLDOUT_SEED_OFFSET}")
    if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
        raise InputError(f"--duration {duration}: allowed: a finite number of seconds > 0")
    if scenario not in builtin_names() and Path(scenario).is_file():
        scenario = str(Path(scenario).resolve())
    overrides = tuple(overrides)
    load_scenario(scenario, list(overrides))  # names the scenario's own bad values
    try:
        base = load_scenario(scenario, [*overrides, f"task.duration={float(duration)!r}"])
    except InputError as err:
        raise InputError(f"--duration {duration}: {err}") from None
    for key in GAIN_KEYS:
        values = np.atleast_1d(np.asarray(_get(base, key), dtype=float))
        if key == "observer.poles":
            if not np.all(values < 0):
                raise InputError(f"observer.poles = {_get(base, key)}: allowed for palpate "
                                 "tune: < 0 (the search scales them on a log range)")
        elif not np.all(values > 0):
            raise InputError(f"{key} = {_get(base, key)}: allowed for palpate tune: > 0 (the "
                             "search is on a log range around the scenario's value)")
    return TuneSpec(scenario, overrides, trials, float(duration), samples, seed), base


def _get(sc: Scenario, key: str) -> Any:
    """The value of a dotted key of a scenario (tuples as lists)."""
    node: Any = sc
    for part in key.split("."):
        node = getattr(node, part)
    return list(node) if isinstance(node, tuple) else node


def base_gains(base: Scenario) -> dict[str, Any]:
    """The scenario's own values of every tuned key."""
    return {key: _get(base, key) for key in GAIN_KEYS}


# --- evaluating one gain set through the sweep engine -----------------------------------
def _override_dict(overrides: Sequence[str]) -> dict[str, Any]:
    """``["a.b=1"]`` -> ``{"a.b": 1}`` (the sweep engine's ``[overrides]`` form)."""
    from palpate.scenarios import parse_override

    out = {}
    for item in overrides:
        keys, value = parse_override(item)
        out[".".join(keys)] = value
    return out


def evaluate(spec: TuneSpec, gains: dict[str, Any], out: Path, *, samples: int,
             sweep_seed: int, pool: LocalPool | None = None, name: str = "tune"
             ) -> Evaluation:
    """Run the scenario with ``gains`` on ``samples`` seeds (one sweep) and summarize.

    Parameters
    ----------
    spec : TuneSpec
        The tune (scenario, overrides, duration).
    gains : dict
        Dotted key -> value for the tuned keys (missing keys keep the scenario's values).
    out : Path
        The sweep's directory; an interrupted evaluation resumes from its records.
    samples : int
        Runs (seeds).
    sweep_seed : int
        The sweep seed (the runs' scenario seeds derive from it, see ``docs/sweeps.md``).
    pool : LocalPool, optional
        The warmed process pool to run on (default: a pool of every core for this sweep).
    name : str
        The sweep's name.

    Returns
    -------
    Evaluation
    """
    from palpate.sweep import SweepSpec, read_records, run_sweep

    overrides = {**_override_dict(spec.overrides), "task.duration": spec.duration, **gains}
    sweep = SweepSpec(base=spec.scenario, samples=samples, seed=sweep_seed, name=name,
                      overrides=overrides)
    run_sweep(sweep, out, progress=False, figures=False, pool=pool)
    return summarize(read_records(out, samples))


# --- the staged study -------------------------------------------------------------------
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


def _best(rows: Sequence[TrialRow]) -> TrialRow | None:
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


@dataclass
class TuneResult:
    """What a tune produced.

    Attributes
    ----------
    out : Path
        The output directory.
    spec : TuneSpec
        The tune.
    rows : list of TrialRow
        Every evaluated trial, in order.
    best : TrialRow or None
        The best feasible trial (None if no trial is feasible).
    gains : dict
        The tuned gains (the scenario's own without a feasible trial).
    tuned_path, trials_path : Path
        ``tuned.toml`` and ``trials.csv``.
    figures : list of Path
        The best trial's figures (first sample).
    wall_s : float
        Wall time of this invocation [s].
    holdout : Holdout or None
        The held-out comparison, when asked for.
    """

    out: Path
    spec: TuneSpec
    rows: list[TrialRow]
    best: TrialRow | None
    gains: dict[str, Any]
    tuned_path: Path
    trials_path: Path
    figures: list[Path] = field(default_factory=list)
    wall_s: float = 0.0
    holdout: Holdout | None = None

    def lines(self) -> list[str]:
        """The printed summary."""
        spec, first = self.spec, self.rows[0]
        split = ", ".join(f"{s.name} {n}" for s, n in zip(STAGES, spec.split, strict=True))
        lines = [f"tuned {Path(spec.scenario).stem}: {len(self.rows)} trials ({split}), "
                 f"{spec.samples} samples of {spec.duration:g} s each, {self.wall_s:.0f} s",
                 f"scenario's gains (trial {first.number}): {_describe(first)}"]
        if self.best is None:
            lines.append("no feasible trial: tuned.toml holds the scenario's own gains")
        else:
            lines.append(f"best (trial {self.best.number}, {self.best.stage}): "
                         f"{_describe(self.best)}")
            for key in GAIN_KEYS:
                old, new = first.gains[key], self.gains[key]
                if old != new:
                    lines.append(f"  {key}: {_fmt(old)} -> {_fmt(new)}")
        lines.append(f"wrote {self.tuned_path}, {self.trials_path.name} and "
                     f"{len(self.figures)} figures of the best trial")
        if self.holdout is not None:
            lines.extend(self.holdout.lines())
        return lines


def _describe(row: TrialRow) -> str:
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


def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    return f"{value:.4g}"


class _Study:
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
        best = _best(self.rows)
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
        best = _best([*self.rows, row])
        tail = "" if best is None else f"; best {best.objective:.4g} (trial {best.number})"
        self.report(f"trial {row.number} ({row.number + 1}/{self.spec.trials}) {stage.name}: "
                    f"{_describe(row)}{tail}")


# --- outputs ----------------------------------------------------------------------------
def _flat(prefix: str, value: Any, row: dict[str, Any]) -> None:
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            row[f"{prefix}_{i}"] = v
    else:
        row[prefix] = value


def write_trials_csv(rows: Sequence[TrialRow], path: Path) -> Path:
    """Write ``trials.csv`` atomically: one row per evaluated trial.

    Columns: ``trial``, ``stage``, ``state``, ``objective``, ``force_term``,
    ``position_term``, ``feasible``, ``contact_losses``, ``max_torque_fraction``,
    ``not_ok_runs``, the searched scales (empty outside their stage) and the trial's gains
    (lists as ``key_0``, ``key_1``, ...).

    Parameters
    ----------
    rows : sequence of TrialRow
        The trials.
    path : Path
        The file.

    Returns
    -------
    Path
    """
    table = []
    for r in rows:
        ev = r.evaluation
        line: dict[str, Any] = {
            "trial": r.number, "stage": r.stage, "state": r.state,
            "objective": r.objective,
            "force_term": "" if ev is None else ev.force_term,
            "position_term": "" if ev is None else ev.position_term,
            "feasible": r.feasible,
            "contact_losses": "" if ev is None else sum(ev.contact_losses),
            "max_torque_fraction": "" if ev is None else ev.max_torque_fraction,
            "not_ok_runs": "" if ev is None else ev.not_ok}
        for stage in STAGES:
            for k in stage.knobs:
                line[k.param] = r.params.get(k.param, "")
        for key in GAIN_KEYS:
            _flat(key, r.gains[key], line)
        table.append(line)
    names = list(dict.fromkeys(k for line in table for k in line))
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=names)
        writer.writeheader()
        writer.writerows(table)
    return path


def _set_dotted(raw: dict[str, Any], key: str, value: Any) -> None:
    node = raw
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def scenario_raw(spec: TuneSpec, gains: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """The scenario's TOML content with the tune's overrides and ``gains`` applied.

    Parameters
    ----------
    spec : TuneSpec
        The tune.
    gains : dict
        Dotted key -> value.

    Returns
    -------
    raw : dict
        The content (its ``task.duration`` is the scenario's, not the tuning runs').
    origin : str
        The scenario's name or path.
    """
    from palpate.sweep.spec import BaseScenario

    origin = BaseScenario.load(spec.scenario, spec.overrides)
    raw = origin.raw
    for key, value in gains.items():
        _set_dotted(raw, key, value)
    return raw, origin.origin


def write_tuned(spec: TuneSpec, gains: dict[str, Any], path: Path, note: str) -> Path:
    """Write ``tuned.toml``: the scenario with ``gains``, loadable by ``palpate run``.

    Parameters
    ----------
    spec : TuneSpec
        The tune.
    gains : dict
        The tuned gains.
    path : Path
        The file (written atomically).
    note : str
        A comment line at the top (where the gains come from).

    Returns
    -------
    Path
    """
    import tomli_w

    from palpate.sweep.spec import BaseScenario

    raw, origin = scenario_raw(spec, gains)
    name = raw.get("name", Path(origin).stem)
    raw["name"] = f"{name}-tuned"
    raw["description"] = f"{raw.get('description', name)} (gains tuned by palpate tune)"
    BaseScenario(raw, origin).scenario(())  # what is written must load
    text = f"# {note}\n" + tomli_w.dumps(raw)
    with atomic_output(path) as tmp:
        tmp.write_text(text)
    return path


def best_figures(spec: TuneSpec, gains: dict[str, Any], seed: int, out: Path) -> list[Path]:
    """Rerun one tuning run of ``gains`` (scenario seed ``seed``) and draw its figures.

    Parameters
    ----------
    spec : TuneSpec
        The tune.
    gains : dict
        The gains.
    seed : int
        The run's scenario seed (the first sample's).
    out : Path
        Folder of the figures and the run's ``metrics.json``.

    Returns
    -------
    list of Path
        The figures (:func:`palpate.report.plot_all`).
    """
    from palpate.run import run_scenario, write_json_atomic
    from palpate.sweep.spec import BaseScenario

    raw, origin = scenario_raw(spec, {**gains, "task.duration": spec.duration, "seed": seed})
    result = run_scenario(BaseScenario(raw, origin).scenario(()))
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "metrics.json", result.metrics)
    return result.plot(out)


# --- held-out comparison ----------------------------------------------------------------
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


# --- the whole tune ---------------------------------------------------------------------
def _warm_scenario(spec: TuneSpec) -> Scenario | None:
    """Ten samples of the tuned scenario: what the pool's workers run once when they start,
    loading the kernels of its plant (None if so short a run does not validate)."""
    from palpate.scenarios import load_scenario

    base = load_scenario(spec.scenario, list(spec.overrides))
    try:
        return load_scenario(spec.scenario, [*spec.overrides, "settle_time_s=0.0",
                                             f"task.duration={10 * base.controller.T!r}"])
    except InputError:
        return None


def _write_outputs(spec: TuneSpec, base: Scenario, rows: list[TrialRow], out: Path,
                   figures: bool) -> tuple[TrialRow | None, dict[str, Any], TuneResult]:
    """``trials.csv``, ``tuned.toml`` and the best trial's figures."""
    best = _best(rows)
    gains = dict(best.gains) if best is not None else base_gains(base)
    trials_path = write_trials_csv(rows, out / "trials.csv")
    note = (f"palpate tune {Path(spec.scenario).stem} --trials {spec.trials}: "
            + (f"trial {best.number}, objective {best.objective:.6g}" if best is not None
               else "no feasible trial, the scenario's own gains"))
    tuned_path = write_tuned(spec, gains, out / "tuned.toml", note)
    first = rows[0].evaluation
    figs = (best_figures(spec, gains, first.seeds[0], out / "best")
            if figures and first is not None else [])
    return best, gains, TuneResult(out, spec, rows, best, gains, tuned_path, trials_path, figs)


def _optuna() -> Any:
    """The ``optuna`` module, or an :class:`InputError` saying how to install the extra."""
    try:
        import optuna
        import pyarrow  # noqa: F401  (the sweep engine's table of every trial)
    except ImportError as err:
        raise InputError(f"palpate tune needs {err.name}: pip install 'palpate[tune]'"
                         ) from None
    return optuna


def _pin(spec: TuneSpec, out: Path) -> None:
    """Write ``tune.json``, or check that ``out`` holds this very tune."""
    import palpate
    from palpate.run import write_json_atomic

    path = out / "tune.json"
    mine = spec.to_json()
    if path.exists():
        theirs = json.loads(path.read_text())
        if {k: theirs.get(k) for k in mine} != json.loads(json.dumps(mine)):
            raise InputError(f"--out {out} holds another tune ({theirs.get('scenario')}, "
                             f"{theirs.get('trials')} trials); resume it with the same "
                             "arguments, or choose another --out")
        return
    write_json_atomic(path, {**mine, "palpate_version": palpate.__version__})


def tune(scenario: str, *, trials: int = DEFAULT_TRIALS, duration: float = DEFAULT_DURATION_S,
         samples: int = DEFAULT_SAMPLES, seed: int = 0, overrides: Sequence[str] = (),
         out: str | os.PathLike | None = None, workers: int | None = None,
         holdout_seeds: int = 0, figures: bool = True,
         report: Callable[[str], None] | None = None) -> TuneResult:
    """Tune a scenario's gains (or resume a tune) and write its outputs.

    Parameters
    ----------
    scenario : str
        Built-in scenario name or scenario TOML path (simulation: rigid or MuJoCo plant).
    trials : int
        Evaluated trials in total, split over :data:`STAGES` by :func:`split_trials`.
    duration : float
        ``task.duration`` of every tuning run [s].
    samples : int
        Runs (seeds) per trial.
    seed : int
        Seed of the sampler and of the tuning runs.
    overrides : sequence of str
        ``dotted.key=value`` applied to the scenario first (kept in ``tuned.toml``).
    out : str or path, optional
        Output directory (default ``palpate-out/tune-NAME``); rerunning into it resumes.
    workers : int, optional
        Parallel runs (default: every core).
    holdout_seeds : int
        If > 0, compare the scenario's gains with the tuned ones on that many held-out
        seeds (:func:`holdout`).
    figures : bool
        Draw the best trial's figures.
    report : callable, optional
        Called with one line per finished trial (default: nothing).

    Returns
    -------
    TuneResult

    Raises
    ------
    InputError
        Bad arguments (before anything runs), or ``out`` holding another tune.
    """
    optuna = _optuna()
    from palpate.run import write_json_atomic
    from palpate.sweep import LocalPool, default_workers

    t0 = time.perf_counter()
    spec, base = make_spec(scenario, trials=trials, duration=duration, samples=samples,
                           seed=seed, overrides=overrides)
    if isinstance(holdout_seeds, bool) or not isinstance(holdout_seeds, int) or not (
            0 <= holdout_seeds <= MAX_SAMPLES):
        raise InputError(f"--holdout {holdout_seeds}: allowed: an integer from 0 to "
                         f"{MAX_SAMPLES}")
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: allowed: an integer >= 1")
    out = Path(out) if out is not None else Path("palpate-out") / f"tune-{base.name}"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"--out {str(out)!r}: cannot create the directory "
                         f"({err.strerror or err})") from None
    _pin(spec, out)
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # one line per trial is ours
    with LocalPool(workers or default_workers(), _warm_scenario(spec)) as pool:
        try:
            rows = _Study(spec, out, base, pool, report or (lambda line: None)).run()
        finally:
            optuna.logging.set_verbosity(verbosity)
        best, gains, result = _write_outputs(spec, base, rows, out, figures)
        if holdout_seeds:
            result.holdout = holdout(spec, gains, holdout_seeds,
                                     out / f"holdout-{holdout_seeds}", pool=pool)
            write_json_atomic(out / "holdout.json", result.holdout.to_json())
    result.wall_s = time.perf_counter() - t0
    write_json_atomic(out / "summary.json", {
        "best_trial": None if best is None else best.number,
        "best_objective": None if best is None else best.objective,
        "scenario_objective": rows[0].objective, "gains": gains,
        "wall_time_s": result.wall_s, **spec.to_json()})
    return result


def cmd_tune(args: argparse.Namespace) -> int:
    """``palpate tune``: tune (or resume), print the summary; 130 after Ctrl-C.

    Parameters
    ----------
    args : argparse.Namespace
        ``scenario``, ``trials``, ``duration``, ``samples``, ``seed``, ``set``, ``out``,
        ``workers``, ``holdout`` and ``no_figures`` (see :func:`palpate.cli.parser`).

    Returns
    -------
    int
        0, or 130 after Ctrl-C (the finished trials are kept).
    """
    import sys

    def report(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    try:
        result = tune(args.scenario, trials=args.trials, duration=args.duration,
                      samples=args.samples, seed=args.seed, overrides=args.set or (),
                      out=args.out, workers=args.workers, holdout_seeds=args.holdout,
                      figures=not args.no_figures, report=report)
    except KeyboardInterrupt:
        report("interrupted: finished trials are kept; rerun the same command to resume")
        return 130
    for line in result.lines():
        print(line)
    from palpate.html_report import write_report

    print(f"wrote {write_report(result.out)}")
    return 0


# --- the HTML report ------------------------------------------------------------------------
TUNE_MARKER = "tuned.toml"


def tune_report(folder: str | Path, *, command: str | None = None):
    """The :class:`palpate.html_report.Report` of a ``palpate tune`` output folder: the
    summary, the trials table, the tuned scenario and the best trial's figures."""
    from palpate.html_report import Report

    folder = Path(folder)
    try:
        summary = json.loads((folder / "summary.json").read_text())
        with open(folder / "trials.csv", newline="") as handle:
            trials = list(csv.reader(handle))
    except (OSError, ValueError) as err:
        raise InputError(f"{folder}: not the output of palpate tune "
                         f"({' '.join(str(err).split())})") from None
    report = Report(f"palpate tune: {summary.get('scenario', folder.name)}",
                    seed=summary.get("seed"), command=command)
    for key in ("best_trial", "best_objective", "scenario_objective", "wall_time_s"):
        report.add_meta(key, summary.get(key))
    report.section("Tuned gains").add_table(
        ["gain", "value"], [(k, v) for k, v in (summary.get("gains") or {}).items()])
    if trials:
        report.section("Trials").add_table(trials[0], trials[1:])
    report.section("Tuned scenario").add_code((folder / TUNE_MARKER).read_text())
    report.section("The best trial's figures")
    for path in sorted((folder / "best").glob("*.png")):
        report.add_figure(path, path.stem)
    return report


def _register_report() -> None:
    from palpate.html_report import register_folder_kind

    register_folder_kind(TUNE_MARKER, tune_report)


_register_report()
