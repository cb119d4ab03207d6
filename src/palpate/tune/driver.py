"""The whole tune: arguments, the pinned folder, the staged study on one warm pool, the
outputs and the held-out comparison (:func:`tune`)."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from palpate.commands import check_dir, make_dir
from palpate.errors import InputError
from palpate.tune.heldout import Holdout, holdout
from palpate.tune.outputs import best_figures, write_trials_csv, write_tuned
from palpate.tune.space import GAIN_KEYS, STAGES
from palpate.tune.spec import (
    DEFAULT_DURATION_S,
    DEFAULT_SAMPLES,
    DEFAULT_TRIALS,
    MAX_SAMPLES,
    TuneSpec,
    base_gains,
    make_spec,
)
from palpate.tune.study import StagedStudy, TrialRow, best_trial, describe

if TYPE_CHECKING:
    from palpate.scenarios.schema import Scenario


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
                 f"scenario's gains (trial {first.number}): {describe(first)}"]
        if self.best is None:
            lines.append("no feasible trial: tuned.toml holds the scenario's own gains")
        else:
            lines.append(f"best (trial {self.best.number}, {self.best.stage}): "
                         f"{describe(self.best)}")
            for key in GAIN_KEYS:
                old, new = first.gains[key], self.gains[key]
                if old != new:
                    lines.append(f"  {key}: {_fmt(old)} -> {_fmt(new)}")
        lines.append(f"wrote {self.tuned_path}, {self.trials_path.name} and "
                     f"{len(self.figures)} figures of the best trial")
        if self.holdout is not None:
            lines.extend(self.holdout.lines())
        return lines



def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    return f"{value:.4g}"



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
    best = best_trial(rows)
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
    out = make_dir(check_dir(Path(out) if out is not None
                             else Path("palpate-out") / f"tune-{base.name}"))
    _pin(spec, out)
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # one line per trial is ours
    with LocalPool(workers or default_workers(), _warm_scenario(spec)) as pool:
        try:
            rows = StagedStudy(spec, out, base, pool, report or (lambda line: None)).run()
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

