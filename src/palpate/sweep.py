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

Output directory::

    DIR/sweep.json              the sweep (to refuse resuming a different one)
    DIR/runs/<run_id>.json      one record per run, written atomically when the run ends
    DIR/timeseries/<run_id>.nc  optional time series (``--timeseries``)
    DIR/results.parquet         one row per run, written at the end
    DIR/summary.json            counts and throughput of the last invocation
    DIR/figures/*.png           histograms and metric-vs-parameter plots

Rerunning the same sweep into the same directory skips the runs whose record exists: an
interrupted sweep (Ctrl-C, SIGKILL, a lost node) loses only the runs in flight and
duplicates none. A run that raises or whose worker process dies is recorded with
``status = "failed"`` and the error message; it never stops the sweep.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from palpate.atomic import atomic_output
from palpate.errors import InputError

__all__ = [
    "MAIN_METRICS",
    "RunTask",
    "SweepSpec",
    "SweepSummary",
    "build_table",
    "execute",
    "load_results",
    "load_sweep",
    "plan_runs",
    "plot_sweep",
    "read_records",
    "run_seed_sequence",
    "run_sweep",
]

STATUS_OK = "ok"
STATUS_STOPPED = "stopped"
STATUS_FAILED = "failed"
#: metrics shown in the summary figures (when present and finite)
MAIN_METRICS = (
    "rms_position_error_m",
    "rms_force_error_N",
    "rms_force_estimation_error_N",
    "final_normal_angle_error_deg",
    "max_normal_angle_error_deg",
    "rms_velocity_estimation_error",
    "min_contact_force_N",
)
#: record fields that legitimately differ between two executions of the same run
NONDETERMINISTIC_METRICS = ("wall_time_s",)
#: metric keys that repeat a record column (left out of the table)
_DUPLICATE_METRICS = ("status", "message", "seed")
RUN_ID_WIDTH = 6
IN_FLIGHT_PER_WORKER = 2
BACKENDS = ("local", "ray")


# --- the sweep file ----------------------------------------------------------------------
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Parameter(_Strict):
    key: str = Field(min_length=1)

    @field_validator("key")
    @classmethod
    def _dotted(cls, key: str) -> str:
        if any(not part.strip() for part in key.split(".")):
            raise ValueError(f"{key!r} is not a dotted scenario key like 'model_error.scale'")
        return key


class Uniform(_Parameter):
    """``low + (high - low) · U(0, 1)`` per run."""

    distribution: Literal["uniform"]
    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self):
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or self.high < self.low:
            raise ValueError(f"need finite low <= high, got low = {self.low}, high = {self.high}")
        return self


class Normal(_Parameter):
    """``mean + std · N(0, 1)`` per run."""

    distribution: Literal["normal"]
    mean: float
    std: Annotated[float, Field(ge=0)]


class Choice(_Parameter):
    """One of ``values``, uniformly at random per run."""

    distribution: Literal["choice"]
    values: list[Any] = Field(min_length=1)


class Grid(_Parameter):
    """Every one of ``values``: grids form a Cartesian product."""

    distribution: Literal["grid"]
    values: list[Any] = Field(min_length=1)


Parameter = Annotated[Union[Uniform, Normal, Choice, Grid], Field(discriminator="distribution")]  # noqa: UP007


class SweepSpec(_Strict):
    """A validated sweep file.

    Attributes
    ----------
    base : str
        Built-in scenario name or scenario TOML path.
    samples : int
        Runs per grid point (with random parameters drawn afresh for each).
    seed : int
        The sweep seed; run ``i`` gets ``SeedSequence(seed).spawn(...)[i]``.
    name, description : str
        Free text (the name defaults to the sweep file's stem).
    overrides : dict
        Fixed ``dotted.key -> value`` applied to every run (nested tables are flattened).
    parameters : list
        The swept parameters (:class:`Uniform`, :class:`Normal`, :class:`Choice`,
        :class:`Grid`).
    """

    base: str = Field(min_length=1)
    samples: Annotated[int, Field(ge=1)] = 1
    seed: Annotated[int, Field(ge=0)] = 0
    name: str = "sweep"
    description: str = ""
    overrides: dict[str, Any] = Field(default_factory=dict)
    parameters: list[Parameter] = Field(default_factory=list)

    @field_validator("overrides", mode="before")
    @classmethod
    def _flatten(cls, value):
        return _flatten_tables(value) if isinstance(value, dict) else value

    @model_validator(mode="after")
    def _distinct_keys(self):
        seen: set[str] = set()
        for i, p in enumerate(self.parameters):
            if p.key in seen:
                raise ValueError(f"parameters[{i}].key: {p.key!r} is swept twice")
            if p.key in self.overrides:
                raise ValueError(f"parameters[{i}].key: {p.key!r} is also fixed in [overrides]")
            if p.key == "seed":
                raise ValueError(f"parameters[{i}].key: 'seed' is derived per run from the "
                                 "sweep seed, it cannot be swept")
            seen.add(p.key)
        if "seed" in self.overrides:
            raise ValueError("overrides: 'seed' is derived per run from the sweep seed; set the "
                             "sweep's top-level seed instead")
        return self

    @property
    def grid(self) -> list[Grid]:
        """The grid parameters, in file order."""
        return [p for p in self.parameters if isinstance(p, Grid)]

    @property
    def n_grid_points(self) -> int:
        """Size of the Cartesian product of the grids (1 without grids)."""
        return math.prod(len(p.values) for p in self.grid)

    @property
    def n_runs(self) -> int:
        """Total number of runs: grid points × samples."""
        return self.n_grid_points * self.samples


def _flatten_tables(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"task": {"duration": 1}}`` and ``{"task.duration": 1}`` -> ``{"task.duration": 1}``."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten_tables(v, f"{key}."))
        else:
            out[key] = v
    return out


def _format_validation(err: ValidationError, origin: str) -> str:
    lines = []
    for e in err.errors():
        where = ".".join(str(p) for p in e["loc"]) or "sweep"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{origin}: {where}: {msg}")
    return "; ".join(lines)


def _scenario_field_type(key: str) -> None:
    """Raise :class:`InputError` unless ``key`` names a field of :class:`Scenario`."""
    from palpate.scenarios.schema import Scenario

    parts = key.split(".")
    node: Any = Scenario
    for i, part in enumerate(parts):
        where = ".".join(parts[:i]) or "the scenario"
        if node is Any:
            return
        if isinstance(node, tuple):  # alternative tables (the surface kinds): one must have it
            having = [m for m in node if part in m.model_fields]
            if not having:
                allowed = ", ".join(dict.fromkeys(f for m in node for f in m.model_fields))
                raise InputError(f"unknown scenario key {key!r}: {where} has no field "
                                 f"{part!r} (allowed: {allowed})")
            node = _unwrap(having[0].model_fields[part].annotation)
        elif isinstance(node, type) and issubclass(node, BaseModel):
            if part not in node.model_fields:
                allowed = ", ".join(node.model_fields)
                raise InputError(f"unknown scenario key {key!r}: {where} has no field "
                                 f"{part!r} (allowed: {allowed})")
            node = _unwrap(node.model_fields[part].annotation)
        elif get_origin(node) is dict:
            node = _unwrap(get_args(node)[1])
        else:
            raise InputError(f"unknown scenario key {key!r}: {where} is a value, not a table")


def _unwrap(annotation: Any) -> Any:
    """The table type inside ``Annotated``/``Optional``/unions, or the leaf annotation.

    A union of several tables (the surface's spec models) gives the tuple of them.
    """
    while get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    args = get_args(annotation)
    if args and get_origin(annotation) is not dict:
        tables = [a for a in map(_unwrap, args)
                  if isinstance(a, type) and issubclass(a, BaseModel)]
        if len(tables) > 1:
            return tuple(tables)
        for a in args:
            a = _unwrap(a)
            if (isinstance(a, type) and issubclass(a, BaseModel)) or get_origin(a) is dict:
                return a
    if annotation is dict:
        return dict[str, Any]
    return annotation


def _resolve_base(base: str, relative_to: Path | None) -> str:
    from palpate.scenarios import builtin_names

    if base in builtin_names() or relative_to is None:
        return base
    candidate = relative_to / base
    return str(candidate.resolve()) if candidate.is_file() else base


def load_sweep(source: str | os.PathLike | dict[str, Any],
               origin: str | None = None) -> tuple[SweepSpec, str]:
    """Read and validate a sweep file (or a dict with its content).

    Parameters
    ----------
    source : str, path or dict
        A TOML file, or the already-parsed content.
    origin : str, optional
        Name used in error messages (default: the file name, or ``"sweep"``).

    Returns
    -------
    spec : SweepSpec
        The validated sweep.
    base : str
        The base scenario as :func:`palpate.scenarios.load_scenario` takes it (a relative
        path is resolved against the sweep file's folder).

    Raises
    ------
    InputError
        Bad TOML, an unknown or invalid field (named in the message), an unknown scenario
        key, or a base scenario that does not load with the fixed overrides.
    """
    import tomllib

    from palpate.scenarios import load_scenario

    folder = None
    if isinstance(source, dict):
        raw = source
        origin = origin or "sweep"
    else:
        path = Path(source)
        origin = origin or str(path)
        if not path.is_file():
            raise InputError(f"sweep file {str(path)!r} does not exist")
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise InputError(f"{origin}: not valid TOML: {err}") from None
        folder = path.parent
        raw = {"name": path.stem, **raw}
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as err:
        raise InputError(_format_validation(err, origin)) from None
    for key in spec.overrides:
        try:
            _scenario_field_type(key)
        except InputError as err:
            raise InputError(f"{origin}: overrides: {err}") from None
    for i, p in enumerate(spec.parameters):
        try:
            _scenario_field_type(p.key)
        except InputError as err:
            raise InputError(f"{origin}: parameters[{i}].key: {err}") from None
    base = _resolve_base(spec.base, folder)
    try:
        load_scenario(base, _override_strings(spec.overrides))
    except InputError as err:
        raise InputError(f"{origin}: base {spec.base!r} with the [overrides]: {err}") from None
    return spec, base


# --- planning ----------------------------------------------------------------------------
def run_seed_sequence(sweep_seed: int, run_id: int) -> np.random.SeedSequence:
    """The seed sequence of run ``run_id``: ``SeedSequence(sweep_seed).spawn(n)[run_id]``.

    Built directly from its spawn key, so planning run ``i`` costs O(1) for any ``i``.
    """
    return np.random.SeedSequence(sweep_seed, spawn_key=(run_id,))


def _run_streams(sweep_seed: int, run_id: int) -> tuple[int, np.random.Generator]:
    """The scenario seed (63 bits) and the parameter-draw generator of one run."""
    seed_seq, draw_seq = run_seed_sequence(sweep_seed, run_id).spawn(2)
    words = seed_seq.generate_state(2, dtype=np.uint32)
    seed = (int(words[0]) << 31) ^ int(words[1])  # < 2**63: fits a signed 64-bit column
    return seed, np.random.default_rng(draw_seq)


def _python_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs to execute one run (small and picklable).

    Attributes
    ----------
    run_id : int
        Index of the run in the sweep.
    base : str
        Base scenario (built-in name or path).
    overrides : tuple of str
        ``dotted.key=value`` overrides: fixed ones, parameters and the derived seed.
    parameters : dict
        The swept values of this run.
    seed : int
        The run's scenario seed.
    timeseries : bool
        Also return the time series as an ``xarray.Dataset``.
    """

    run_id: int
    base: str
    overrides: tuple[str, ...]
    parameters: dict[str, Any]
    seed: int
    timeseries: bool = False


def plan_runs(spec: SweepSpec, base: str, *, timeseries: bool = False) -> list[RunTask]:
    """Every run of a sweep, in run-id order (grid point major, sample minor).

    Parameters
    ----------
    spec : SweepSpec
        The sweep.
    base : str
        The resolved base scenario (second value of :func:`load_sweep`).
    timeseries : bool
        Ask the workers for the time series.

    Returns
    -------
    list of RunTask
        ``spec.n_runs`` tasks; the same for any number of workers and any backend.
    """
    fixed = _override_strings(spec.overrides)
    grid = spec.grid
    points = list(itertools.product(*(p.values for p in grid))) if grid else [()]
    tasks = []
    for run_id in range(spec.n_runs):
        g = run_id // spec.samples
        seed, rng = _run_streams(spec.seed, run_id)
        grid_values = dict(zip((p.key for p in grid), points[g], strict=True))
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
        overrides = (*fixed, *_override_strings(params), f"seed={seed}")
        tasks.append(RunTask(run_id, base, overrides, params, seed, timeseries))
    return tasks


def _toml_value(value: Any) -> str:
    """A TOML literal for a Python value (so that ``--set``-style parsing reads it back)."""
    value = _python_value(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else
                                                          ("inf" if value > 0 else "-inf"))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = ", ".join(f"{json.dumps(str(k))} = {_toml_value(v)}" for k, v in value.items())
        return "{" + items + "}"
    raise InputError(f"value {value!r} of type {type(value).__name__} cannot be a scenario value")


def _override_strings(values: dict[str, Any]) -> list[str]:
    return [f"{k}={_toml_value(v)}" for k, v in values.items()]


# --- one run (the task function of both backends) ---------------------------------------
@dataclass
class RunOutcome:
    """What a worker sends back: the record and, if asked, the time series."""

    record: dict[str, Any]
    dataset: Any = None


def execute(task: RunTask) -> RunOutcome:
    """Run one sweep task; never raises for a failing run.

    Parameters
    ----------
    task : RunTask
        The run.

    Returns
    -------
    RunOutcome
        ``record`` holds ``run_id``, ``parameters``, ``seed``, ``status`` (``"ok"``,
        ``"stopped"`` when the closed loop stopped early, ``"failed"`` when the run raised),
        ``message`` and ``metrics`` (every metric of
        :func:`palpate.metrics.compute_metrics`; empty for a failed run).
    """
    record: dict[str, Any] = {
        "run_id": task.run_id,
        "parameters": dict(task.parameters),
        "seed": task.seed,
    }
    dataset = None
    try:
        from palpate.run import run_scenario
        from palpate.scenarios import load_scenario

        sc = load_scenario(task.base, list(task.overrides))
        result = run_scenario(sc)
        record["status"] = STATUS_OK if result.ok else STATUS_STOPPED
        record["message"] = result.message
        record["metrics"] = _plain(result.metrics)
        if task.timeseries:
            dataset = result.to_dataset()
    except Exception as err:  # a failing run is a result, never the end of the sweep
        record["status"] = STATUS_FAILED
        record["message"] = f"{type(err).__name__}: {err}"
        record["metrics"] = {}
        if not isinstance(err, InputError):
            record["traceback"] = traceback.format_exc(limit=-8)
    return RunOutcome(record, dataset)


def _plain(value: Any) -> Any:
    """JSON-ready copy (NumPy scalars and arrays to Python)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def warm_up() -> int:
    """Prepare a worker: import the run path and load the compiled closed loop from the JIT
    cache, so that start-up is not charged to the first runs. Returns the process id."""
    from palpate.run import run_scenario
    from palpate.scenarios import load_scenario

    with contextlib.suppress(Exception):
        run_scenario(load_scenario("paper-simulation", ["task.duration=0.002",
                                                        "settle_time_s=0.0"]))
    return os.getpid()


def _crash_outcome(task: RunTask, why: str) -> RunOutcome:
    return RunOutcome({"run_id": task.run_id, "parameters": dict(task.parameters),
                       "seed": task.seed, "status": STATUS_FAILED, "message": why,
                       "metrics": {}})


# --- backends ----------------------------------------------------------------------------
def default_workers() -> int:
    """Number of usable cores."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _mp_context():
    import multiprocessing as mp

    if sys.platform.startswith("linux"):
        ctx = mp.get_context("forkserver")
        # workers fork from a server that has palpate imported: start-up in milliseconds
        ctx.set_forkserver_preload(["palpate.sweep", "palpate.run", "palpate.scenarios"])
        return ctx
    return mp.get_context("spawn")


def _run_local(tasks: Sequence[RunTask], workers: int,
               on_outcome: Callable[[RunOutcome], None],
               fn: Callable[[RunTask], RunOutcome] = execute,
               on_ready: Callable[[], None] | None = None) -> None:
    """Run ``fn`` over ``tasks`` on a process pool, calling ``on_outcome`` in the parent.

    At most ``IN_FLIGHT_PER_WORKER * workers`` tasks are queued at a time. When a worker
    dies (segfault, out of memory, killed), the pool breaks and every run in flight is lost:
    those runs are then executed again one at a time in a fresh process, so that only the
    run that kills its worker is recorded as failed, and the pool is restarted.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = _mp_context()
    queue = deque(tasks)
    suspects: deque[RunTask] = deque()
    while queue or suspects:
        if suspects:
            # rerun each run that was in flight when a worker died, alone: only the culprit
            # is recorded as failed
            task = suspects.popleft()
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as solo:
                try:
                    outcome = solo.submit(fn, task).result()
                except BrokenProcessPool:
                    outcome = _crash_outcome(task, "the worker process died during the run "
                                                   "(crash, out of memory or killed)")
            on_outcome(outcome)
            continue
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        inflight: dict[Any, RunTask] = {}

        def submit(task: RunTask, pool=pool, inflight=inflight) -> bool:
            try:
                inflight[pool.submit(fn, task)] = task
            except BrokenProcessPool:
                queue.appendleft(task)
                return False
            return True

        try:
            if on_ready is not None:
                warm = [pool.submit(warm_up) for _ in range(workers)]
                wait(warm)
                on_ready()
                on_ready = None
                if any(f.exception() is not None for f in warm):
                    continue  # the pool broke while starting: the next one is not warmed
            broken = False
            while queue and len(inflight) < IN_FLIGHT_PER_WORKER * workers and not broken:
                broken = not submit(queue.popleft())
            while inflight:
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = inflight.pop(fut)
                    try:
                        outcome = fut.result()
                    except BrokenProcessPool:
                        suspects.append(task)
                        broken = True
                        continue
                    on_outcome(outcome)
                    if queue and not broken:
                        broken = not submit(queue.popleft())
                if broken:
                    suspects.extend(inflight.values())
                    inflight.clear()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


LOOPBACK_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextlib.contextmanager
def _loopback_only():
    """Make a Ray cluster started inside this block listen on 127.0.0.1 only.

    Ray 2.61 resolves ``_node_ip_address="127.0.0.1"`` to the machine's routable address
    unless its cluster mode is off (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read by the
    Ray processes at start-up and by the driver at import). With it off, GCS, raylet,
    workers and agents all bind to loopback. Both are restored on exit.
    """
    from ray._private import ray_constants

    old_env = os.environ.get(LOOPBACK_SWITCH)
    old_flag = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    os.environ[LOOPBACK_SWITCH] = "0"
    if old_flag is not None:
        ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if old_env is None:
            os.environ.pop(LOOPBACK_SWITCH, None)
        else:
            os.environ[LOOPBACK_SWITCH] = old_env
        if old_flag is not None:
            ray_constants.ENABLE_RAY_CLUSTER = old_flag


@contextlib.contextmanager
def _ray_session(workers: int | None, address: str | None):
    """Connect to ``address`` or start a local cluster bound to loopback; shut it down after.

    A Ray session that the caller already opened is used as it is and left open.
    """
    try:
        import ray
    except ImportError:
        raise InputError("--backend ray needs Ray: pip install 'palpate[sweep]'") from None
    if ray.is_initialized():
        yield ray
        return
    import logging

    common = {"logging_level": logging.WARNING, "log_to_driver": False}
    if address is not None:
        ray.init(address=address, **common)
    else:
        with _loopback_only():
            ray.init(num_cpus=workers or default_workers(), include_dashboard=False,
                     _node_ip_address="127.0.0.1", **common)
    try:
        yield ray
    finally:
        ray.shutdown()


def _run_ray(tasks: Sequence[RunTask], workers: int | None, address: str | None,
             on_outcome: Callable[[RunOutcome], None], on_ready: Callable[[], None]) -> None:
    """The same :func:`execute` as a Ray task; a crashed task is recorded as failed."""
    with _ray_session(workers, address) as ray:
        # a task whose worker or node dies is retried once (like the local rerun-alone),
        # then recorded as failed
        remote = ray.remote(num_cpus=1, max_retries=1)(execute)
        slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        warm = ray.remote(num_cpus=1, max_retries=0)(warm_up)
        with contextlib.suppress(ray.exceptions.RayError):
            ray.get([warm.remote() for _ in range(slots)])
        on_ready()
        queue = deque(tasks)
        inflight: dict[Any, RunTask] = {}
        while queue or inflight:
            while queue and len(inflight) < IN_FLIGHT_PER_WORKER * slots:
                task = queue.popleft()
                inflight[remote.remote(task)] = task
            done, _ = ray.wait(list(inflight), num_returns=1)
            for ref in done:
                task = inflight.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as err:
                    outcome = _crash_outcome(task, f"Ray task failed: {type(err).__name__}: "
                                                   f"{str(err).splitlines()[0]}")
                on_outcome(outcome)


# --- the driver --------------------------------------------------------------------------
@dataclass
class SweepSummary:
    """What one invocation of :func:`run_sweep` did.

    Attributes
    ----------
    out : Path
        The output directory.
    total : int
        Runs in the sweep.
    skipped : int
        Runs whose record already existed (resumed).
    executed : int
        Runs executed by this invocation.
    counts : dict
        Records per status (``ok``, ``stopped``, ``failed``) over the whole sweep.
    startup_s : float
        Backend start-up: starting the pool or the Ray cluster (or connecting to it) and
        warming every worker up (imports, JIT cache), before the first run is submitted.
    execution_s : float
        Wall time from the first submission to the last record (steady-state throughput).
    runs_per_s : float
        ``executed / execution_s``.
    table : Path or None
        ``results.parquet``.
    figures : list of Path
        The summary figures.
    """

    out: Path
    total: int
    skipped: int
    executed: int
    counts: dict[str, int]
    backend: str
    workers: int
    startup_s: float
    execution_s: float
    runs_per_s: float
    table: Path | None = None
    figures: list[Path] = field(default_factory=list)


def _record_path(out: Path, run_id: int) -> Path:
    return out / "runs" / f"{run_id:0{RUN_ID_WIDTH}d}.json"


def _timeseries_path(out: Path, run_id: int) -> Path:
    return out / "timeseries" / f"{run_id:0{RUN_ID_WIDTH}d}.nc"


def _manifest(spec: SweepSpec, base: str) -> dict[str, Any]:
    import palpate

    return {"spec": spec.model_dump(mode="json"), "base": base, "n_runs": spec.n_runs,
            "palpate_version": palpate.__version__}


def _check_manifest(out: Path, spec: SweepSpec, base: str) -> None:
    """Refuse to resume into a directory that holds another sweep."""
    from palpate.run import write_json_atomic

    path = out / "sweep.json"
    mine = json.loads(json.dumps(_manifest(spec, base)))
    if path.exists():
        theirs = json.loads(path.read_text())
        if theirs.get("spec") != mine["spec"] or theirs.get("n_runs") != mine["n_runs"]:
            raise InputError(f"--out {out} holds the results of a different sweep "
                             f"({theirs.get('spec', {}).get('name')!r}); resume only with the "
                             "same sweep file, or choose another --out")
        return
    write_json_atomic(path, mine)


def _existing_run_ids(out: Path) -> set[int]:
    runs = out / "runs"
    if not runs.is_dir():
        return set()
    done = set()
    for p in runs.iterdir():
        if p.name.startswith("."):  # a temporary file left by a killed writer
            with contextlib.suppress(OSError):
                p.unlink()
        elif p.suffix == ".json" and p.stem.isdigit():
            done.add(int(p.stem))
    return done


def _write_outcome(out: Path, outcome: RunOutcome) -> None:
    """Time series first, then the record: a record always means a complete run."""
    from palpate.run import write_json_atomic

    run_id = outcome.record["run_id"]
    if outcome.dataset is not None:
        with atomic_output(_timeseries_path(out, run_id)) as tmp:
            outcome.dataset.to_netcdf(tmp, engine="h5netcdf")
    write_json_atomic(_record_path(out, run_id), outcome.record)


def run_sweep(sweep: str | os.PathLike | SweepSpec, out: str | os.PathLike | None = None, *,
              base: str | None = None, workers: int | None = None, backend: str = "local",
              address: str | None = None, timeseries: bool = False, progress: bool = True,
              figures: bool = True) -> SweepSummary:
    """Run (or resume) a sweep and write its records, table and figures.

    Parameters
    ----------
    sweep : str, path or SweepSpec
        A sweep file, or a validated spec (then ``base`` may give the resolved base).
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

    Returns
    -------
    SweepSummary
        Counts, throughput and output paths.

    Raises
    ------
    InputError
        Bad sweep file, bad options, or ``out`` holding another sweep.
    """
    if isinstance(sweep, SweepSpec):
        spec, base = sweep, base or sweep.base
    else:
        spec, base = load_sweep(sweep)
    if backend not in BACKENDS:
        raise InputError(f"--backend {backend!r}: allowed: {', '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: must be >= 1")
    if address is not None and backend != "ray":
        raise InputError("--address needs --backend ray")
    out = Path(out) if out is not None else Path("palpate-out") / f"sweep-{spec.name}"
    out.mkdir(parents=True, exist_ok=True)
    _check_manifest(out, spec, base)

    tasks = plan_runs(spec, base, timeseries=timeseries)
    done = _existing_run_ids(out)
    pending = [t for t in tasks if t.run_id not in done]
    skipped = len(tasks) - len(pending)
    n_workers = workers or (default_workers() if address is None else 0)

    executed = 0
    counts = {STATUS_OK: 0, STATUS_STOPPED: 0, STATUS_FAILED: 0}
    if progress and skipped:  # the bar counts the failures of the resumed part too
        for r in read_records(out, len(tasks)):
            counts[r["status"]] += 1
    t0 = time.perf_counter()
    t_ready = [t0]
    t_last = [t0]

    with _progress(progress, len(tasks), skipped, counts[STATUS_FAILED], spec.name) as advance:
        def on_outcome(outcome: RunOutcome) -> None:
            nonlocal executed
            _write_outcome(out, outcome)
            t_last[0] = time.perf_counter()
            executed += 1
            counts[outcome.record["status"]] += 1
            advance(counts[STATUS_FAILED])

        def on_ready() -> None:
            t_ready[0] = time.perf_counter()

        if pending:
            if backend == "local":
                _run_local(pending, min(n_workers, len(pending)), on_outcome,
                           on_ready=on_ready)
            else:
                _run_ray(pending, workers, address, on_outcome, on_ready)

    records = read_records(out, len(tasks))
    counts = {s: sum(r["status"] == s for r in records)
              for s in (STATUS_OK, STATUS_STOPPED, STATUS_FAILED)}
    table = out / "results.parquet"
    write_table(build_table(records, spec), table)
    figs = plot_sweep(records, spec, out / "figures") if figures else []
    execution = t_last[0] - t_ready[0]  # the backend's shut-down is not charged
    summary = SweepSummary(
        out=out, total=len(tasks), skipped=skipped, executed=executed, counts=counts,
        backend=backend, workers=n_workers, startup_s=t_ready[0] - t0, execution_s=execution,
        runs_per_s=executed / execution if executed and execution > 0 else 0.0, table=table,
        figures=figs)
    from palpate.run import write_json_atomic

    write_json_atomic(out / "summary.json", {
        "total": summary.total, "skipped": skipped, "executed": executed, "counts": counts,
        "backend": backend, "workers": n_workers, "startup_s": summary.startup_s,
        "execution_s": execution, "runs_per_s": summary.runs_per_s})
    return summary


@contextlib.contextmanager
def _progress(enabled: bool, total: int, completed: int, failed: int, name: str):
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


# --- results -----------------------------------------------------------------------------
def read_records(out: str | os.PathLike, n_runs: int | None = None) -> list[dict[str, Any]]:
    """The run records of a sweep directory, in run-id order.

    Parameters
    ----------
    out : str or path
        The sweep's output directory.
    n_runs : int, optional
        Keep only run ids below this.

    Returns
    -------
    list of dict
        The parsed ``runs/*.json``.
    """
    runs = Path(out) / "runs"
    paths = sorted(p for p in runs.glob("*.json") if p.stem.isdigit()) if runs.is_dir() else []
    records = [json.loads(p.read_text()) for p in paths]
    if n_runs is not None:
        records = [r for r in records if r["run_id"] < n_runs]
    return records


def _expand(prefix: str, value: Any, row: dict[str, Any]) -> None:
    """Scalars as they are, lists as ``prefix_0``, ``prefix_1``, … (nested lists recursively)."""
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _expand(f"{prefix}_{i}", v, row)
    elif isinstance(value, dict):
        for k, v in value.items():
            _expand(f"{prefix}.{k}", v, row)
    else:
        row[prefix] = value


def table_rows(records: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per record: run_id, seed, status, message, parameters, metrics."""
    rows = []
    for r in records:
        row: dict[str, Any] = {"run_id": r["run_id"], "seed": r["seed"], "status": r["status"],
                               "message": r["message"]}
        metrics = {k: v for k, v in r.get("metrics", {}).items() if k not in _DUPLICATE_METRICS}
        for key, value in r["parameters"].items():
            name = f"param.{key}" if key in metrics or key in row else key
            _expand(name, value, row)
        for key, value in metrics.items():
            _expand(key, value, row)
        rows.append(row)
    return rows


def build_table(records: Sequence[dict[str, Any]], spec: SweepSpec | None = None):
    """The results as a ``pyarrow.Table`` (a row per run, nulls where a run has no value).

    Parameters
    ----------
    records : sequence of dict
        Run records (:func:`read_records`).
    spec : SweepSpec, optional
        Stored in the table's metadata.

    Returns
    -------
    pyarrow.Table
        Columns ``run_id``, ``seed``, ``status``, ``message``, one per parameter (dotted
        key; lists expanded as ``key_0``, …) and one per scalar metric (lists expanded as
        ``name_0``, ``name_1``, …). A column of mixed types is stored as strings.
    """
    import pyarrow as pa

    rows = table_rows(records)
    names: dict[str, None] = {k: None for k in ("run_id", "seed", "status", "message")}
    for row in rows:
        names.update(dict.fromkeys(row))
    columns = {}
    for name in names:
        values = [row.get(name) for row in rows]
        try:
            columns[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, OverflowError):
            columns[name] = pa.array([None if v is None else str(v) for v in values],
                                     type=pa.string())
    if not rows:
        columns = {n: pa.array([], type=pa.int64() if n in ("run_id", "seed") else pa.string())
                   for n in names}
    metadata = {"palpate.sweep": spec.model_dump_json()} if spec is not None else None
    return pa.table(columns, metadata=metadata)


def write_table(table, path: Path) -> None:
    """Write a Parquet file through a temporary file and an atomic rename."""
    import pyarrow.parquet as pq

    with atomic_output(path) as tmp:
        pq.write_table(table, tmp)


def load_results(out: str | os.PathLike):
    """``DIR/results.parquet`` as a ``pandas.DataFrame``."""
    import pandas as pd

    return pd.read_parquet(Path(out) / "results.parquet")


# --- figures -----------------------------------------------------------------------------
def _finite(values: Sequence[Any]) -> np.ndarray:
    arr = np.array([np.nan if v is None else v for v in values], dtype=float)
    return arr[np.isfinite(arr)]


def _label(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def plot_sweep(records: Sequence[dict[str, Any]], spec: SweepSpec, out_dir: Path) -> list[Path]:
    """Summary figures of a sweep.

    Parameters
    ----------
    records : sequence of dict
        Run records.
    spec : SweepSpec
        The sweep (its parameters and their distributions).
    out_dir : Path
        Folder for the PNG files.

    Returns
    -------
    list of Path
        ``status.png``; ``histograms.png`` of the :data:`MAIN_METRICS`; per parameter
        ``vs_<key>.png`` with the metrics against it: a scatter for a continuous parameter
        (uniform, normal), a box plot per value for ``choice`` and ``grid``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    ran = [r for r in records if r["status"] != STATUS_FAILED]
    metrics = [m for m in MAIN_METRICS
               if _finite([r["metrics"].get(m) for r in ran]).size]

    fig, ax = plt.subplots(figsize=(5, 3))
    statuses = (STATUS_OK, STATUS_STOPPED, STATUS_FAILED)
    n = [sum(r["status"] == s for r in records) for s in statuses]
    ax.bar(statuses, n, color=["tab:green", "tab:orange", "tab:red"])
    ax.set_ylabel("runs")
    ax.set_title(f"{spec.name}: {len(records)} runs")
    paths.append(_save(fig, out_dir / "status.png"))

    if not metrics:
        return paths
    cols = min(3, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, m in zip(axes.flat, metrics, strict=False):
        values = _finite([r["metrics"].get(m) for r in ran])
        ax.hist(values, bins=min(50, max(5, int(np.sqrt(values.size)))), color="tab:blue")
        ax.set_xlabel(m)
        ax.set_ylabel("runs")
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f"{spec.name}: {len(ran)} runs that ran ({n[1]} stopped early)")
    paths.append(_save(fig, out_dir / "histograms.png"))

    for p in spec.parameters:
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
        for ax, m in zip(axes.flat, metrics, strict=False):
            pairs = [(r["parameters"][p.key], r["metrics"].get(m), r["status"]) for r in ran
                     if r["metrics"].get(m) is not None]
            if isinstance(p, (Uniform, Normal)):
                for status, marker, color in ((STATUS_OK, "o", "tab:blue"),
                                              (STATUS_STOPPED, "x", "tab:orange")):
                    xs = [a for a, _, s in pairs if s == status]
                    ys = [b for _, b, s in pairs if s == status]
                    if xs:
                        ax.scatter(xs, ys, s=8, marker=marker, color=color, alpha=0.6,
                                   label=status)
                if any(s == STATUS_STOPPED for _, _, s in pairs):
                    ax.legend(fontsize=7)
            else:
                labels = [_label(v) for v in p.values]
                groups = [[b for a, b, _ in pairs if _label(a) == lab] for lab in labels]
                ax.boxplot([g if g else [np.nan] for g in groups], tick_labels=labels)
            ax.set_xlabel(p.key)
            ax.set_ylabel(m)
        for ax in list(axes.flat)[len(metrics):]:
            ax.set_visible(False)
        safe = p.key.replace(".", "_").replace("/", "_")
        paths.append(_save(fig, out_dir / f"vs_{safe}.png"))
    return paths


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --- command line ------------------------------------------------------------------------
def cmd_sweep(args) -> int:
    """``palpate sweep``: run or resume a sweep; exit 0 when every run has a record."""
    from rich.console import Console

    console = Console(stderr=True)
    try:
        summary = run_sweep(args.sweep_file, args.out, workers=args.workers,
                            backend=args.backend, address=args.address,
                            timeseries=args.timeseries,
                            figures=not getattr(args, "no_figures", False))
    except KeyboardInterrupt:
        console.print("interrupted: finished runs are kept; rerun the same command to resume")
        return 130
    c = summary.counts
    resumed = f", {summary.skipped} already done" if summary.skipped else ""
    print(f"{summary.total} runs ({summary.executed} executed{resumed}): {c['ok']} ok, "
          f"{c['stopped']} stopped early, {c['failed']} failed")
    if summary.executed:
        print(f"{summary.runs_per_s:.2f} runs/s on {summary.backend} "
              f"({summary.workers or 'cluster'} workers; start-up {summary.startup_s:.1f} s)")
    print(f"wrote {summary.out}/runs/, {summary.table.name} and {len(summary.figures)} figures")
    return 0
