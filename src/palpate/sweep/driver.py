"""The driver: one invocation of a sweep, from the sweep file to the table and figures.

:func:`run_sweep` validates the sweep (:mod:`~palpate.sweep.spec`), pins it in the output
directory and lists the runs without a record (:mod:`~palpate.sweep.plan`), validates each
run's scenario and hands the valid ones to a backend (:mod:`~palpate.sweep.backends`),
writes every outcome as it arrives (:mod:`~palpate.sweep.store`) and ends with the table,
the figures and the summary (:mod:`~palpate.sweep.report`). :func:`cmd_sweep` is
``palpate sweep``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from palpate.commands import check_dir
from palpate.errors import InputError
from palpate.status import Outcome
from palpate.sweep import backends
from palpate.sweep.backends import BACKENDS, RunOutcome, default_workers, failed_outcome
from palpate.sweep.plan import InvalidRun, RunTask, iter_runs, resume
from palpate.sweep.report import SweepSummary, count_statuses, plot_sweep
from palpate.sweep.spec import SweepSpec, check_sweep, load_sweep
from palpate.sweep.store import RunStore, write_json_atomic

__all__ = ["cmd_sweep", "run_sweep"]


def run_sweep(sweep: str | os.PathLike | dict[str, Any] | SweepSpec,
              out: str | os.PathLike | None = None, *, base: str | None = None,
              workers: int | None = None, backend: str = "local", address: str | None = None,
              timeseries: bool = False, progress: bool = True,
              figures: bool = True, pool: backends.LocalPool | None = None) -> SweepSummary:
    """Run (or resume) a sweep and write its records, table and figures.

    Parameters
    ----------
    sweep : str, path, dict or SweepSpec
        A sweep file (or its content), or a validated spec (then ``base`` may give the
        resolved base).
    out : str or path, optional
        Output directory (default ``palpate-out/sweep-NAME``). Rerunning into the same
        directory resumes.
    base : str, optional
        Resolved base scenario when ``sweep`` is a spec (default ``spec.base``).
    workers : int, optional
        Parallel runs (default: every core; with ``address``, the cluster's CPUs).
    backend : {"local", "ray"}
        A process pool on this machine, or Ray tasks.
    address : str, optional
        Ray cluster address (``ray`` backend only); default: start a local cluster bound to
        127.0.0.1 and shut it down at the end.
    timeseries : bool
        Also write ``timeseries/<run_id>.nc`` per run.
    progress : bool
        Show a progress bar with ETA (on stderr).
    figures : bool
        Write the summary figures.
    pool : LocalPool, optional
        A warmed local process pool to run on and leave running (``local`` backend; its
        worker count replaces ``workers``): for many small sweeps in a row.

    Returns
    -------
    SweepSummary
        Counts, throughput and output paths.

    Raises
    ------
    InputError
        Bad sweep file, bad options, or ``out`` holding another sweep; raised before any
        run is dispatched.
    """
    if isinstance(sweep, SweepSpec):
        spec, base = sweep, base or sweep.base
        check_sweep(spec, base, spec.name)
    else:
        spec, base = load_sweep(sweep)
    if backend not in BACKENDS:
        raise InputError(f"--backend {backend!r}: allowed: {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: must be >= 1")
    if address is not None and backend != "ray":
        raise InputError("--address needs --backend ray")
    store = RunStore(check_dir(out if out is not None else Path("palpate-out")
                               / f"sweep-{spec.name}"))
    store.create()
    left = resume(store, spec, base)
    n_workers = pool.workers if pool is not None else (
        workers or (default_workers() if address is None else 0))

    executed = 0
    counts = dict.fromkeys(Outcome, 0)
    if progress and left.skipped:  # the bar counts the failures of the resumed part too
        for r in store.records(spec.n_runs):
            counts[r["status"]] += 1
    t0 = time.perf_counter()
    t_ready = t_last = t0

    with _progress(progress, spec.n_runs, left.skipped, counts[Outcome.FAILED],
                   spec.name) as advance:
        def on_outcome(outcome: RunOutcome) -> None:
            nonlocal executed, t_last
            store.write(outcome)
            t_last = time.perf_counter()
            executed += 1
            counts[outcome.record["status"]] += 1
            advance(counts[Outcome.FAILED])

        def on_ready() -> None:
            nonlocal t_ready
            t_ready = time.perf_counter()

        def valid_tasks() -> Iterator[RunTask]:
            # each run's scenario is validated here, in the driver, as the backend asks for
            # the next task; a run that does not validate is recorded and never dispatched
            for run in iter_runs(spec, base, left.pending, timeseries=timeseries):
                if isinstance(run, InvalidRun):
                    on_outcome(failed_outcome(run, run.message))
                else:
                    yield run

        if left.pending:
            slots = min(n_workers, len(left.pending)) if backend == "local" else workers
            backends.run_tasks(backend, valid_tasks(), slots, address=address,
                               on_outcome=on_outcome, on_ready=on_ready, pool=pool)

    records = store.records(spec.n_runs)
    table = store.write_table(records, spec)
    figs = plot_sweep(records, spec, store.figures_dir) if figures else []
    execution = t_last - t_ready  # the backend's shut-down is not charged
    summary = SweepSummary(
        out=store.out, total=spec.n_runs, skipped=left.skipped, executed=executed,
        counts=count_statuses(records), backend=backend, workers=n_workers,
        startup_s=t_ready - t0, execution_s=execution,
        runs_per_s=executed / execution if executed and execution > 0 else 0.0, table=table,
        figures=figs)
    write_json_atomic(store.summary_path, summary.to_json())
    return summary


@contextlib.contextmanager
def _progress(enabled: bool, total: int, completed: int, failed: int, name: str
              ) -> Iterator[Callable[[int], None]]:
    """A rich progress bar with ETA; yields ``advance(n_failed)``."""
    if not enabled:
        yield lambda failed: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(),
               TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True)) as bar:
        task = bar.add_task(name, total=total, completed=completed, failed=failed)
        yield lambda failed: bar.update(task, advance=1, failed=failed)


def cmd_sweep(args: argparse.Namespace) -> int:
    """``palpate sweep``: run or resume a sweep, or each sweep of a ``[[cells]]`` file in turn
    (:func:`sweep_cells`, into ``OUT/<name>``); exit 0 when every run has a record.

    Parameters
    ----------
    args : argparse.Namespace
        ``sweep_file``, ``out``, ``workers``, ``backend``, ``address``, ``timeseries``,
        ``no_figures`` and ``report`` (see :func:`palpate.cli.parser`).

    Returns
    -------
    int
        0, or 130 after Ctrl-C. A bad sweep file raises :class:`InputError` (the CLI
        prints its one line and exits with 2).
    """
    from rich.console import Console

    console = Console(stderr=True)
    cells = sweep_cells(args.sweep_file)
    try:
        if cells is None:
            summaries = [run_sweep(args.sweep_file, args.out, workers=args.workers,
                                   backend=args.backend, address=args.address,
                                   timeseries=args.timeseries,
                                   figures=not getattr(args, "no_figures", False))]
        else:
            root = Path(args.out or f"palpate-out/sweep-{Path(args.sweep_file).stem}")
            summaries = []
            for name, spec, base in cells:
                summaries.append(run_sweep(spec, root / name, base=base, workers=args.workers,
                                           backend=args.backend, address=args.address,
                                           timeseries=args.timeseries,
                                           figures=not getattr(args, "no_figures", False)))
                for line in summaries[-1].lines():
                    print(f"{name}: {line}")
    except KeyboardInterrupt:
        console.print("interrupted: finished runs are kept; rerun the same command to resume")
        return 130
    if cells is None:
        for line in summaries[0].lines():
            print(line)
    if getattr(args, "report", False):
        from palpate.commands import command_line
        from palpate.html_report import write_report

        for summary in summaries:
            print(f"wrote {write_report(summary.out, command=command_line(args))}")
    return 0


def sweep_cells(path: str | os.PathLike) -> list[tuple[str, SweepSpec, str]] | None:
    """The sweeps of a file made of ``[[cells]]`` tables, validated before any runs, as
    ``(name, spec, resolved base)`` (each cell one sweep, named by its ``name`` and run into
    ``OUT/<name>``); None for a file that is one sweep.

    Raises
    ------
    InputError
        A cells file with other top-level keys, a cell without a ``name``, with a name used
        twice or not usable as a folder name, or a cell that is not a valid sweep (named
        ``FILE: cells[i]``).
    """
    import tomllib

    file = Path(path)
    try:
        raw = tomllib.loads(file.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return None  # run_sweep reports it, as for any sweep file
    if "cells" not in raw:
        return None
    extra = sorted(set(raw) - {"cells"})
    cells = raw["cells"]
    if extra or not isinstance(cells, list) or not cells:
        raise InputError(f"{file}: a file of [[cells]] holds only [[cells]] tables (each a "
                         f"sweep); found {', '.join(extra) or 'no cell'}")
    out = []
    for i, cell in enumerate(cells):
        name = cell.get("name") if isinstance(cell, dict) else None
        if not isinstance(name, str) or Path(name).name != name or name in ("", ".", ".."):
            raise InputError(f"{file}: cells[{i}].name must be a folder name (a non-empty "
                             f"string without '/'), got {name!r}")
        if any(name == seen for seen, _, _ in out):
            raise InputError(f"{file}: cells[{i}].name {name!r} is used twice; allowed: "
                             "one name per cell")
        spec, base = load_sweep(cell, origin=f"{file}: cells[{i}]", folder=file.parent)
        out.append((name, spec, base))
    return out
