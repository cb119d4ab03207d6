"""``palpate compare``: the paper's controller and its baselines on one scenario, same seeds.

Every controller of :data:`CONTROLLERS` is the scenario with a few overrides: the paper's
(none), the paper's without adaptation (``controller.gamma = 0``) or with Remark 3.1's
estimator (``controller.estimator = "lowpass"``), and the baselines of
:mod:`palpate.control.baselines` (``controller.kind``). Each runs on the seeds
``0 .. K−1`` (the scenario's ``seed`` replaced), through the path of ``palpate run``
(:func:`palpate.run.run_scenario`, on the sweep engine's local process pool), and the
output folder gets:

* ``compare.json`` — the scenario, plant, seeds and duration, each controller's overrides,
  every run's status and metrics, and per metric and controller the mean, standard
  deviation (``ddof = 1``; 0 for one seed) and count over the seeds;
* ``compare_force.png``, ``compare_normal_angle.png``, ``compare_position_error.png`` — the
  true contact force, the angle between the normal the controller uses and the true one,
  and the position error over time for every controller, seed 0, overlaid;
* ``report.html`` — the same in one self-contained page (:mod:`palpate.html_report`; the
  folder kind is registered, so ``palpate report DIR`` rewrites it).

Every file is written atomically. The printed table has one row per metric and one column
per controller, each cell ``mean ± std`` over the seeds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from palpate.atomic import atomic_output
from palpate.errors import InputError
from palpate.html_report import Report, metric_unit, register_folder_kind
from palpate.status import Outcome

CONTROLLERS: dict[str, tuple[str, ...]] = {
    "paper": (),
    "paper-no-adaptation": ("controller.gamma=0.0",),
    "paper-lowpass": ('controller.estimator="lowpass"',),
    "oracle": ('controller.kind="oracle"',),
    "momentum": ('controller.kind="momentum"',),
    "admittance": ('controller.kind="admittance"',),
}
"""The controllers ``palpate compare`` runs: name -> the overrides that make it."""

MAX_SEEDS = 1000
MARKER = "compare.json"
FIGURES = {
    "compare_force.png": "True contact force of every controller (seed 0), and the desired",
    "compare_normal_angle.png": "Angle between the normal each controller uses and the true "
                                "normal (seed 0)",
    "compare_position_error.png": "Position error |x − x_d| over time (seed 0)",
}
#: the metrics shown first, in this order (the others follow in the order of metrics.json)
FIRST = ("rms_force_error_N", "rms_force_estimation_error_N", "rms_position_error_m",
         "max_position_error_m", "final_normal_angle_error_deg",
         "max_normal_angle_error_deg", "contact_losses", "lost_contact",
         "min_contact_force_N", "rms_velocity_estimation_error")
#: run settings and texts, not results of the controller (wall_time_s measures the machine
#: and the first run of a worker includes the compilation of its controller's kernels)
SKIP = {"wall_time_s", "status", "message", "settle_time_s", "control_period_s", "sim_time_s",
        "plant", "robot", "surface", "seed", "palpate_version", "friction_coefficient",
        "model_error", "stop_reason", "phase_transitions", "phase_time_s",
        "joints_outside_published_limits", "mean_desired_force_N"}


def parse_names(text: str | None) -> list[str]:
    """The controllers of ``--with NAMES`` (comma-separated; None: all of them).

    Raises
    ------
    InputError
        An unknown or repeated name, or none.
    """
    if text is None:
        return list(CONTROLLERS)
    names = [n.strip() for n in text.split(",") if n.strip()]
    allowed = ", ".join(CONTROLLERS)
    if not names:
        raise InputError(f"--with {text!r}: no controller named; allowed: {allowed}")
    for name in names:
        if name not in CONTROLLERS:
            raise InputError(f"--with: unknown controller {name!r}; allowed: {allowed}")
        if names.count(name) > 1:
            raise InputError(f"--with: {name!r} is named twice; allowed: each of {allowed} "
                             "at most once")
    return names


def check_seeds(seeds: int) -> int:
    """``--seeds K`` checked: 1 to :data:`MAX_SEEDS`."""
    if not 1 <= seeds <= MAX_SEEDS:
        raise InputError(f"--seeds {seeds}: allowed: 1 to {MAX_SEEDS}")
    return seeds


def run_overrides(duration: float | None, settle: float, plant: str | None) -> list[str]:
    """The overrides every run shares: ``--duration`` (with ``settle_time_s`` moved to half
    of it when the scenario's would leave no sample to measure) and ``--plant``."""
    out = []
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise InputError(f"--duration {duration}: allowed: a finite duration > 0 s")
        out.append(f"task.duration={duration!r}")
        if settle >= duration:
            out.append(f"settle_time_s={0.5 * duration!r}")
    if plant:
        out.append(f'plant.type="{plant}"')
    return out


@dataclass
class Comparison:
    """The runs of one comparison and their summary (what ``compare.json`` holds)."""

    scenario: str
    plant: str
    seeds: list[int]
    duration_s: float
    controllers: list[str]
    overrides: dict[str, list[str]]
    runs: list[dict[str, Any]] = field(default_factory=list)

    def records(self, name: str) -> list[dict[str, Any]]:
        """The runs of controller ``name``, by seed."""
        return sorted((r for r in self.runs if r["controller"] == name), key=lambda r: r["seed"])

    def metric_names(self) -> list[str]:
        """The metrics of the table: :data:`FIRST`, then every other numeric metric (a list
        of per-joint values as its largest), in the order of ``metrics.json``."""
        seen: dict[str, None] = dict.fromkeys(FIRST)
        for run in self.runs:
            for key, value in run["metrics"].items():
                if key not in SKIP and _scalar(value) is not _NOT_SCALAR:
                    seen.setdefault(key, None)
        present = {k for r in self.runs for k in r["metrics"]}
        return [k for k in seen if k in present]

    def summary(self) -> dict[str, dict[str, dict[str, float | int | None]]]:
        """Per metric and controller: ``mean``, ``std`` (``ddof = 1``, 0 for one value) and
        ``n`` over the seeds whose value is a finite number."""
        out: dict[str, dict[str, dict[str, float | int | None]]] = {}
        for key in self.metric_names():
            out[key] = {}
            for name in self.controllers:
                values = [v for r in self.records(name)
                          if (v := _scalar(r["metrics"].get(key))) is not _NOT_SCALAR
                          and v is not None and math.isfinite(v)]
                mean = float(np.mean(values)) if values else None
                std = float(np.std(values, ddof=1)) if len(values) > 1 else (
                    0.0 if values else None)
                out[key][name] = {"mean": mean, "std": std, "n": len(values)}
        return out

    def ok_counts(self) -> dict[str, str]:
        """``"ok runs/runs"`` per controller."""
        return {name: f"{sum(r['status'] == Outcome.OK for r in self.records(name))}/"
                      f"{len(self.records(name))}" for name in self.controllers}

    def to_json(self) -> dict[str, Any]:
        """The content of ``compare.json``."""
        import palpate

        return {"scenario": self.scenario, "plant": self.plant, "seeds": self.seeds,
                "duration_s": self.duration_s, "controllers": self.controllers,
                "overrides": self.overrides, "palpate_version": palpate.__version__,
                "ok_runs": self.ok_counts(), "summary": self.summary(), "runs": self.runs}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Comparison:
        """A :class:`Comparison` from the content of ``compare.json``."""
        return cls(d["scenario"], d["plant"], list(d["seeds"]), float(d["duration_s"]),
                   list(d["controllers"]), dict(d["overrides"]), list(d["runs"]))


_NOT_SCALAR = object()


def _scalar(value: Any) -> Any:
    """A metric as one number (a bool as 0/1, a list of numbers as its largest), None for
    None, or :data:`_NOT_SCALAR`."""
    if value is None:
        return None
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, list) and value and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        return float(max(value))
    return _NOT_SCALAR


def cell(stats: dict[str, float | int | None], n_seeds: int) -> str:
    """``mean ± std`` (4 and 2 significant digits), ``—`` without a value, with ``(n=…)``
    when only some of the ``n_seeds`` seeds have one."""
    if stats["mean"] is None:
        return "—"
    text = f"{stats['mean']:.4g} ± {stats['std']:.2g}"
    return text + (f" (n={stats['n']})" if stats["n"] < n_seeds else "")


def table_rows(comp: Comparison) -> list[list[str]]:
    """The rows of the table: the runs that reached their end, then ``[metric, unit, cell
    per controller]`` for every metric of :meth:`Comparison.metric_names`."""
    rows = [["runs ok", "", *comp.ok_counts().values()]]
    for key, per in comp.summary().items():
        per_joint = any(isinstance(r["metrics"].get(key), list) for r in comp.runs)
        label = f"{key} (max over joints)" if per_joint else key
        rows.append([label, metric_unit(key),
                     *(cell(per[name], len(comp.seeds)) for name in comp.controllers)])
    return rows


# --- running ------------------------------------------------------------------------------
def plan(scenario: str, names: Sequence[str], seeds: int, shared: Sequence[str]):
    """The validated runs, seed-major (every controller of seed 0 first: the first runs on
    the pool compile different kernels), with each controller checked by a build of its
    seed-0 scenario, so that a controller the scenario cannot run is an InputError before
    anything runs.

    Returns
    -------
    (tasks, overrides, built)
        The :class:`palpate.sweep.RunTask` list, each controller's overrides, and the
        seed-0 build of the first controller.
    """
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build
    from palpate.sweep import RunTask

    overrides = {name: [*shared, *CONTROLLERS[name]] for name in names}
    built0 = None
    for name in names:
        try:
            built = build(load_scenario(scenario, overrides[name]))
        except InputError as err:
            raise InputError(f"--with {name}: {err}") from None
        built0 = built0 or built
    tasks = []
    for seed in range(seeds):
        for name in names:
            items = (*overrides[name], f"seed={seed}")
            tasks.append(RunTask(run_id=len(tasks), scenario=load_scenario(scenario, items),
                                 parameters={"controller": name}, seed=seed, overrides=items,
                                 timeseries=seed == 0))
    return tasks, overrides, built0


def run(scenario: str, names: Sequence[str], seeds: int, shared: Sequence[str],
        workers: int | None = None, progress=None) -> tuple[Comparison, dict[str, Any], Any]:
    """Run every controller on every seed.

    Returns
    -------
    (comparison, datasets, built)
        The :class:`Comparison`, the seed-0 time series per controller (``xarray``
        datasets; missing for a run that failed) and the seed-0 build of the first
        controller (its robot names the position rows).
    """
    from palpate.sweep import default_workers
    from palpate.sweep.backends import run_tasks

    tasks, overrides, built = plan(scenario, names, seeds, shared)
    sc = built.scenario
    comp = Comparison(sc.name, sc.plant.type, list(range(seeds)), float(sc.task.duration),
                      list(names), overrides)
    datasets: dict[str, Any] = {}

    def on_outcome(outcome) -> None:
        record = outcome.record
        name = record["parameters"]["controller"]
        comp.runs.append({"controller": name, "seed": record["seed"],
                          "status": record["status"], "message": record.get("message"),
                          "metrics": record.get("metrics", {})})
        if outcome.dataset is not None:
            datasets[name] = outcome.dataset
        if progress is not None:
            progress(len(comp.runs), len(tasks))

    run_tasks("local", tasks, min(workers or default_workers(), len(tasks)), address=None,
              on_outcome=on_outcome, on_ready=lambda: None)
    comp.runs.sort(key=lambda r: (r["seed"], names.index(r["controller"])))
    return comp, datasets, built


# --- figures --------------------------------------------------------------------------------
def _series(d, position_rows: list[int]) -> dict[str, np.ndarray]:
    """The plotted series of one time series: force, its error, normal angle, position
    error."""
    from palpate.metrics import angle_between_deg

    return {"lam": d["lam"].values, "force_error": d["lam"].values - d["lam_d"].values,
            "angle": angle_between_deg(d["J_hat"].values, d["normal"].values),
            "position": np.linalg.norm((d["x"].values - d["x_d"].values)[:, position_rows],
                                       axis=1)}


def _save_atomic(fig, path: Path) -> Path:
    fig.tight_layout()
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    return path


def plot_figures(datasets: dict[str, Any], names: Sequence[str], position_rows: list[int],
                 settle_s: float, out: Path) -> list[Path]:
    """The three overlay figures of seed 0 into ``out``, written atomically: the force (and
    below it the force error after ``settle_s``, on a scale that the first and last
    percentiles set), the normal angle error and the position error. The first controller
    is drawn on top."""
    from palpate.report import _pyplot

    plt = _pyplot()
    shown = [n for n in names if n in datasets]
    t = {n: datasets[n]["time"].values for n in shown}
    data = {n: _series(datasets[n], position_rows) for n in shown}
    style = {n: {"lw": 0.9, "label": n, "zorder": len(shown) - i} for i, n in enumerate(shown)}
    paths = []
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for n in shown:
        top.plot(t[n], data[n]["lam"], **style[n])
        late = t[n] >= settle_s
        bottom.plot(t[n][late], data[n]["force_error"][late], **style[n])
    if shown:
        top.plot(t[shown[0]], datasets[shown[0]]["lam_d"].values, "k--", lw=1.0,
                 label="desired", zorder=len(shown) + 1)
        errors = np.concatenate([data[n]["force_error"][t[n] >= settle_s] for n in shown])
        errors = errors[np.isfinite(errors)]
        if errors.size:
            lo, hi = np.percentile(errors, [1, 99])
            pad = 0.1 * (hi - lo) or 0.01
            bottom.set_ylim(lo - pad, hi + pad)
    top.set_ylabel("contact force λ [N]")
    top.legend(fontsize=8)
    top.set_title(FIGURES["compare_force.png"])
    bottom.set_ylabel(f"λ − λ_d after {settle_s:g} s [N]")
    bottom.set_xlabel("t [s]")
    paths.append(_save_atomic(fig, out / "compare_force.png"))
    plt.close(fig)
    for file, key, label, log in (
            ("compare_normal_angle.png", "angle", "normal angle error [deg]", False),
            ("compare_position_error.png", "position", "position error [m]", True)):
        fig, ax = plt.subplots(figsize=(8, 4.2))
        for n in shown:
            ax.plot(t[n], data[n][key], **style[n])
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(label)
        ax.set_title(FIGURES[file])
        ax.legend(fontsize=8)
        paths.append(_save_atomic(fig, out / file))
        plt.close(fig)
    return paths


# --- the report -----------------------------------------------------------------------------
def compare_report(folder: str | Path, *, command: str | None = None) -> Report:
    """The report of a ``palpate compare`` output folder (``compare.json`` and figures)."""
    import json

    folder = Path(folder)
    try:
        comp = Comparison.from_json(json.loads((folder / MARKER).read_text()))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{folder / MARKER}: not the output of palpate compare "
                         f"({' '.join(str(err).split())})") from None
    report = Report(f"palpate compare: {comp.scenario}", seed=None, command=command)
    report.add_meta("plant", comp.plant)
    report.add_meta("seeds", ", ".join(str(s) for s in comp.seeds))
    report.add_meta("duration [s]", comp.duration_s)
    report.add_meta("folder", folder.resolve())
    report.section("Metrics").add_table(
        ["metric", "unit", *comp.controllers], table_rows(comp),
        caption=f"mean ± std over the seeds {comp.seeds[0]}..{comp.seeds[-1]} "
                "(std with ddof = 1; n: the seeds with a value, when not all)")
    report.section("Controllers").add_table(
        ["controller", "overrides"],
        [(n, " ".join(comp.overrides[n]) or "(the scenario as it is)") for n in comp.controllers])
    stopped = [r for r in comp.runs if r["status"] != Outcome.OK]
    if stopped:
        report.section("Runs that did not reach their end").add_table(
            ["controller", "seed", "status", "message"],
            [(r["controller"], r["seed"], r["status"], r["message"]) for r in stopped])
    report.section("Figures")
    figures = [(folder / f, c) for f, c in FIGURES.items() if (folder / f).is_file()]
    for path, caption in figures:
        report.add_figure(path, caption)
    if not figures:
        report.add_text("This comparison has no figures (palpate compare --no-figures).")
    return report


register_folder_kind(MARKER, compare_report)


# --- the command ----------------------------------------------------------------------------
def cmd_compare(args) -> int:
    """``palpate compare SCENARIO [--with NAMES] [--seeds K] [--duration S] [--out DIR]
    [--plant P] [--workers N] [--no-figures]``; exit 0 when every run reached its end, 3
    when one stopped early (its metrics are in the table and in ``compare.json``)."""
    from rich.console import Console
    from rich.table import Table

    from palpate.commands import EXIT_STOPPED, command_line, free_dir, make_dir
    from palpate.run import write_json_atomic
    from palpate.scenarios import load_scenario

    names = parse_names(args.names)
    seeds = check_seeds(args.seeds)
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: allowed: 1 or more")
    base = load_scenario(args.scenario)
    shared = run_overrides(args.duration, base.settle_time_s, args.plant)
    out = free_dir(Path(args.out) if args.out else Path("palpate-out") / f"compare-{base.name}")
    console = Console(stderr=True)
    start = time.perf_counter()
    with console.status("planning") as status:
        def progress(done: int, total: int) -> None:
            status.update(f"compare {base.name}: {done}/{total} runs")

        comp, datasets, built = run(args.scenario, names, seeds, shared, args.workers,
                                    progress)
    make_dir(out)
    write_json_atomic(out / MARKER, comp.to_json())
    figures = [] if args.no_figures else plot_figures(
        datasets, names, [r for r, c in enumerate(built.robot.params.task_rows) if c < 3],
        built.scenario.settle_time_s, out)
    report = compare_report(out, command=command_line(args)).write(out / "report.html")
    table = Table(title=f"compare {comp.scenario} on {comp.plant}: mean ± std over seeds "
                        f"0..{seeds - 1}, {comp.duration_s:g} s")
    table.add_column("metric")
    table.add_column("unit")
    for name in names:
        table.add_column(name, justify="right")
    for row in table_rows(comp):
        table.add_row(*row)
    Console(width=64 + 22 * len(names)).print(table)  # wide enough for every cell
    for r in comp.runs:
        if r["status"] != Outcome.OK:
            print(f"{r['controller']} seed {r['seed']}: {r['status']}: {r['message']}")
    print(f"wrote {out}/{MARKER}, {len(figures)} figures and {report.name} "
          f"({len(comp.runs)} runs in {time.perf_counter() - start:.1f} s)")
    return 0 if all(r["status"] == Outcome.OK for r in comp.runs) else EXIT_STOPPED


__all__ = ["CONTROLLERS", "Comparison", "cell", "check_seeds", "cmd_compare",
           "compare_report", "parse_names", "plan", "plot_figures", "run", "run_overrides",
           "table_rows"]
