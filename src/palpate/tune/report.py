"""The HTML report of a ``palpate tune`` folder (``palpate report DIR``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from palpate.errors import InputError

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
