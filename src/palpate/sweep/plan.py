"""Planning: the runs of a sweep, their ids, seeds and validated scenarios, and what is left.

Run ``i`` (``i = grid_index * samples + sample``) draws its random parameters and its
scenario seed from ``SeedSequence(seed).spawn(...)[i]``, so a run depends only on the sweep
file and ``i``, never on the number of workers, the backend or an earlier interruption.
Every run's :class:`~palpate.scenarios.schema.Scenario` is validated here, in the driver,
before the run is dispatched: a run whose values do not validate becomes an
:class:`InvalidRun`, recorded as failed without reaching a worker.

The resumability bookkeeping lives here too: :func:`resume` refuses an output directory
that holds another sweep and lists the run ids that have no record yet.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.errors import InputError
from palpate.sweep.spec import (
    BaseScenario,
    Grid,
    Normal,
    SweepSpec,
    Uniform,
    _override_strings,
    _python_value,
)

if TYPE_CHECKING:
    from palpate.scenarios.schema import Scenario
    from palpate.sweep.store import RunStore

__all__ = [
    "InvalidRun",
    "Resume",
    "RunTask",
    "iter_runs",
    "manifest",
    "plan_runs",
    "resume",
    "run_seed_sequence",
]


def run_seed_sequence(sweep_seed: int, run_id: int) -> np.random.SeedSequence:
    """The seed sequence of run ``run_id``: ``SeedSequence(sweep_seed).spawn(n)[run_id]``.

    Built directly from its spawn key, so planning run ``i`` costs O(1) for any ``i``.

    Parameters
    ----------
    sweep_seed : int
        The sweep's ``seed``.
    run_id : int
        Index of the run.

    Returns
    -------
    numpy.random.SeedSequence
        The run's sequence (split in two by :func:`_run_streams`).
    """
    return np.random.SeedSequence(sweep_seed, spawn_key=(run_id,))


def _run_streams(sweep_seed: int, run_id: int) -> tuple[int, np.random.Generator]:
    """The scenario seed (63 bits) and the parameter-draw generator of one run."""
    seed_seq, draw_seq = run_seed_sequence(sweep_seed, run_id).spawn(2)
    words = seed_seq.generate_state(2, dtype=np.uint32)
    seed = (int(words[0]) << 31) ^ int(words[1])  # < 2**63: fits a signed 64-bit column
    return seed, np.random.default_rng(draw_seq)


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs to execute one run (small and picklable).

    Attributes
    ----------
    run_id : int
        Index of the run in the sweep.
    scenario : Scenario
        The run's scenario, validated in the driver: base, fixed overrides, this run's
        parameters and its seed. The worker runs it as it is.
    parameters : dict
        The swept values of this run.
    seed : int
        The run's scenario seed (``scenario.seed``).
    overrides : tuple of str
        ``dotted.key=value`` overrides that made ``scenario`` from the base: fixed ones,
        parameters and the derived seed (provenance; a worker never parses them).
    timeseries : bool
        Also return the time series as an ``xarray.Dataset``.
    """

    run_id: int
    scenario: Scenario
    parameters: dict[str, Any]
    seed: int
    overrides: tuple[str, ...]
    timeseries: bool = False


@dataclass(frozen=True)
class InvalidRun:
    """A planned run whose scenario does not validate: recorded as failed, never dispatched.

    Attributes
    ----------
    run_id : int
        Index of the run in the sweep.
    parameters : dict
        The swept values of this run.
    seed : int
        The run's scenario seed.
    overrides : tuple of str
        The overrides that were applied to the base.
    message : str
        ``"InputError: ..."``, naming the field that is out of range.
    """

    run_id: int
    parameters: dict[str, Any]
    seed: int
    overrides: tuple[str, ...]
    message: str


def _draw(spec: SweepSpec, run_id: int, points: list[tuple[Any, ...]]
          ) -> tuple[int, dict[str, Any]]:
    """The scenario seed and the parameter values of run ``run_id``."""
    grid = spec.grid
    seed, rng = _run_streams(spec.seed, run_id)
    grid_values = dict(zip((p.key for p in grid), points[run_id // spec.samples], strict=True))
    params: dict[str, Any] = {}
    for p in spec.parameters:
        if isinstance(p, Grid):
            params[p.key] = grid_values[p.key]
        elif isinstance(p, Uniform):
            params[p.key] = float(rng.uniform(p.low, p.high))
        elif isinstance(p, Normal):
            params[p.key] = float(rng.normal(p.mean, p.std))
        else:
            params[p.key] = _python_value(p.values[int(rng.integers(len(p.values)))])
    return seed, params


def iter_runs(spec: SweepSpec, base: str, run_ids: Iterable[int] | None = None, *,
              timeseries: bool = False) -> Iterator[RunTask | InvalidRun]:
    """The runs of a sweep, one at a time, each with its scenario validated.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario (second value of :func:`~palpate.sweep.load_sweep`).
    run_ids : iterable of int, optional
        The runs to plan, in this order (default: every run, in run-id order).
    timeseries : bool
        Ask the workers for the time series.

    Yields
    ------
    RunTask or InvalidRun
        A task for a worker, or a run whose values do not validate (its message names the
        field). Run ``i`` is the same whichever other runs are planned.

    Raises
    ------
    InputError
        ``base`` does not load (:func:`~palpate.sweep.load_sweep` has checked it already).
    """
    fixed = tuple(_override_strings(spec.overrides))
    origin = BaseScenario.load(base, fixed)
    grid = spec.grid
    points = list(itertools.product(*(p.values for p in grid))) if grid else [()]
    for run_id in (range(spec.n_runs) if run_ids is None else run_ids):
        if not 0 <= run_id < spec.n_runs:
            raise IndexError(f"run {run_id} is not in the sweep (0 <= run id < {spec.n_runs})")
        seed, params = _draw(spec, run_id, points)
        mine = (*_override_strings(params), f"seed={seed}")
        try:
            scenario = origin.scenario(mine)
        except InputError as err:
            yield InvalidRun(run_id, params, seed, (*fixed, *mine), f"InputError: {err}")
        else:
            yield RunTask(run_id, scenario, params, seed, (*fixed, *mine), timeseries)


def plan_runs(spec: SweepSpec, base: str, *, timeseries: bool = False
              ) -> list[RunTask | InvalidRun]:
    """Every run of a sweep, in run-id order (grid point major, sample minor).

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario (second value of :func:`~palpate.sweep.load_sweep`).
    timeseries : bool
        Ask the workers for the time series.

    Returns
    -------
    list of RunTask or InvalidRun
        ``spec.n_runs`` runs; the same for any number of workers and any backend. A run
        whose values do not validate is an :class:`InvalidRun`.
    """
    return list(iter_runs(spec, base, timeseries=timeseries))


def manifest(spec: SweepSpec, base: str) -> dict[str, Any]:
    """What ``DIR/sweep.json`` pins: the sweep, its base, its size and the palpate version.

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario.

    Returns
    -------
    dict
        JSON-ready content of ``sweep.json``.
    """
    import palpate

    content = {"spec": spec.model_dump(mode="json"), "base": base, "n_runs": spec.n_runs,
               "palpate_version": palpate.__version__}
    return json.loads(json.dumps(content))


@dataclass(frozen=True)
class Resume:
    """Where a sweep stands in its output directory.

    Attributes
    ----------
    pending : list of int
        Run ids without a record, in run-id order.
    skipped : int
        Runs that already have a record.
    """

    pending: list[int]
    skipped: int


def resume(store: RunStore, spec: SweepSpec, base: str) -> Resume:
    """Pin the sweep in ``store`` (or check it is the one pinned) and list what is left.

    Parameters
    ----------
    store : RunStore
        The sweep's output directory.
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario.

    Returns
    -------
    Resume
        The runs without a record.

    Raises
    ------
    InputError
        The directory holds the results of a different sweep.
    """
    mine = manifest(spec, base)
    theirs = store.read_manifest()
    if theirs is None:
        store.write_manifest(mine)
    elif theirs.get("spec") != mine["spec"] or theirs.get("n_runs") != mine["n_runs"]:
        raise InputError(f"--out {store.out} holds the results of a different sweep "
                         f"({theirs.get('spec', {}).get('name')!r}); resume only with the "
                         "same sweep file, or choose another --out")
    done = store.done_run_ids()
    pending = [i for i in range(spec.n_runs) if i not in done]
    return Resume(pending, spec.n_runs - len(pending))
