"""Parameter sweeps: many closed-loop runs of one scenario, resumable, on a process pool or Ray.

A sweep file (TOML, validated by pydantic, unknown keys rejected) names a ``base`` scenario,
fixed ``[overrides]`` and ``[[parameters]]`` with a distribution each::

    base = "paper-simulation"        # built-in name or a path (relative to the sweep file)
    samples = 200                    # random draws per grid point
    seed = 7                         # the sweep seed: every run's seed derives from it

    [overrides]                      # fixed for every run (dotted or nested keys)
    "task.duration" = 5.0

    [[parameters]]
    key = "model_error.scale"
    distribution = "uniform"         # uniform(low, high) | normal(mean, std)
    low = 0.0                        # | choice(values) | grid(values)
    high = 0.3

Grid parameters form a Cartesian product; every grid point is run ``samples`` times with
the other parameters drawn afresh. Run ``i`` (``i = grid_index * samples + sample``) draws
its random parameters and its scenario seed from ``SeedSequence(seed).spawn(...)[i]``, so a
run's result depends only on the sweep file and ``i``, never on the number of workers or the
backend.

Validation happens once, at the edge, in the driver process: the sweep file and its fixed
values when it is loaded (a mistake is an :class:`~palpate.errors.InputError` naming the
field, before anything runs), and each run's
:class:`~palpate.scenarios.schema.Scenario` before that run is dispatched. Workers receive
the validated ``Scenario``, never TOML text; a run whose drawn values are out of range is
recorded as failed without reaching a worker.

Rerunning the same sweep into the same directory skips the runs whose record exists: an
interrupted sweep (Ctrl-C, SIGKILL, a lost node) loses only the runs in flight and
duplicates none. A run that raises or whose worker process dies is recorded with
``status = "failed"`` and the error message; it never stops the sweep.

Modules:

* :mod:`~palpate.sweep.spec`: the sweep file's models, loading and validation;
* :mod:`~palpate.sweep.plan`: the runs (ids, seeds, parameters, validated scenarios) and
  what is left to run in an output directory;
* :mod:`~palpate.sweep.backends`: the worker function :func:`execute`, the local process
  pool and Ray;
* :mod:`~palpate.sweep.store`: the output directory (atomic records, the resumable store,
  the Parquet table);
* :mod:`~palpate.sweep.report`: the summary of an invocation and the figures;
* :mod:`~palpate.sweep.driver`: :func:`run_sweep` and ``palpate sweep``
  (:func:`cmd_sweep`).
"""

from __future__ import annotations

from palpate.sweep.backends import (
    BACKENDS,
    IN_FLIGHT_PER_WORKER,
    LOOPBACK_SWITCH,
    LocalPool,
    RunOutcome,
    default_workers,
    execute,
    warm_up,
)
from palpate.sweep.driver import cmd_sweep, run_sweep
from palpate.sweep.plan import InvalidRun, RunTask, iter_runs, plan_runs, run_seed_sequence
from palpate.sweep.report import MAIN_METRICS, SweepSummary, plot_sweep
from palpate.sweep.spec import Choice, Grid, Normal, SweepSpec, Uniform, load_sweep
from palpate.sweep.store import (
    NONDETERMINISTIC_METRICS,
    RUN_ID_WIDTH,
    STATUS_FAILED,
    STATUS_OK,
    STATUS_STOPPED,
    build_table,
    load_results,
    read_records,
    table_rows,
    write_table,
)

__all__ = [
    "BACKENDS",
    "IN_FLIGHT_PER_WORKER",
    "LOOPBACK_SWITCH",
    "MAIN_METRICS",
    "NONDETERMINISTIC_METRICS",
    "RUN_ID_WIDTH",
    "STATUS_FAILED",
    "STATUS_OK",
    "STATUS_STOPPED",
    "Choice",
    "Grid",
    "InvalidRun",
    "LocalPool",
    "Normal",
    "RunOutcome",
    "RunTask",
    "SweepSpec",
    "SweepSummary",
    "Uniform",
    "build_table",
    "cmd_sweep",
    "default_workers",
    "execute",
    "iter_runs",
    "load_results",
    "load_sweep",
    "plan_runs",
    "plot_sweep",
    "read_records",
    "run_seed_sequence",
    "run_sweep",
    "table_rows",
    "warm_up",
    "write_table",
]
