"""The tune's files: ``trials.csv``, ``tuned.toml`` and the best trial's figures."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from palpate.atomic import atomic_output
from palpate.tune.space import GAIN_KEYS, STAGES
from palpate.tune.spec import TuneSpec

if TYPE_CHECKING:
    from palpate.tune.study import TrialRow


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

