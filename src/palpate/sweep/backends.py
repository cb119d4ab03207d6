"""Execution: the worker function and the two backends (a local process pool, Ray).

Both backends run the same :func:`execute` on :class:`~palpate.sweep.plan.RunTask` objects,
each holding the run's validated :class:`~palpate.scenarios.schema.Scenario`: a worker
never reads a scenario file or parses an override. The tasks are read lazily from an
iterable, and at most ``IN_FLIGHT_PER_WORKER`` tasks per worker are queued at a time, so
memory stays bounded for any sweep size. Outcomes come back to the driver, in the order the
runs finish, through an ``on_outcome`` callback; only the driver writes files.
"""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.errors import InputError
from palpate.status import Outcome

if TYPE_CHECKING:
    from multiprocessing.context import BaseContext
    from types import ModuleType

    from palpate.scenarios.schema import Scenario
    from palpate.sweep.plan import InvalidRun, RunTask

__all__ = [
    "BACKENDS",
    "IN_FLIGHT_PER_WORKER",
    "LOOPBACK_SWITCH",
    "LocalPool",
    "RunOutcome",
    "default_workers",
    "execute",
    "failed_outcome",
    "run_tasks",
    "warm_up",
]

BACKENDS = ("local", "ray")
IN_FLIGHT_PER_WORKER = 2
LOOPBACK_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
#: the run that warms a worker up (imports, compiled kernels from the JIT cache)
WARM_UP = ("paper-simulation", ("task.duration=0.002", "settle_time_s=0.0"))


# --- one run (the task function of both backends) ---------------------------------------
@dataclass
class RunOutcome:
    """What a worker sends back: the record and, if asked, the time series.

    Attributes
    ----------
    record : dict
        The run's record (``runs/<run_id>.json``).
    dataset : xarray.Dataset or None
        The time series, when the task asked for it and the run ran.
    """

    record: dict[str, Any]
    dataset: Any = None


def execute(task: RunTask) -> RunOutcome:
    """Run one sweep task; never raises for a failing run.

    Parameters
    ----------
    task : RunTask
        The run, with its validated scenario.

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

        result = run_scenario(task.scenario)
        record["status"] = Outcome.of(result.ok).value
        record["message"] = result.message
        record["metrics"] = _plain(result.metrics)
        if task.timeseries:
            dataset = result.to_dataset()
    except Exception as err:  # a failing run is a result, never the end of the sweep
        record["status"] = Outcome.FAILED.value
        record["message"] = f"{type(err).__name__}: {err}"
        record["metrics"] = {}
        if not isinstance(err, InputError):
            record["traceback"] = traceback.format_exc(limit=-8)
    return RunOutcome(record, dataset)


def failed_outcome(run: RunTask | InvalidRun, message: str) -> RunOutcome:
    """The record of a run that produced no result: its worker died, or it never ran.

    Parameters
    ----------
    run : RunTask or InvalidRun
        The run.
    message : str
        Why it failed.

    Returns
    -------
    RunOutcome
        A ``"failed"`` record with empty metrics (the keys of :func:`execute`'s records).
    """
    return RunOutcome({"run_id": run.run_id, "parameters": dict(run.parameters),
                       "seed": run.seed, "status": Outcome.FAILED.value, "message": message,
                       "metrics": {}})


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


def warm_up_scenario() -> Scenario | None:
    """The short scenario of :func:`warm_up`, validated in the driver (None if it does not
    load, then the workers only import the run path)."""
    from palpate.scenarios import load_scenario

    try:
        return load_scenario(WARM_UP[0], list(WARM_UP[1]))
    except InputError:
        return None


def warm_up(scenario: Scenario | None) -> int:
    """Prepare a worker: import the run path and load the compiled closed loop from the JIT
    cache, so that start-up is not charged to the first runs.

    Parameters
    ----------
    scenario : Scenario or None
        A very short run (:func:`warm_up_scenario`); None only imports.

    Returns
    -------
    int
        The worker's process id.
    """
    from palpate.run import run_scenario

    if scenario is not None:
        with contextlib.suppress(Exception):
            run_scenario(scenario)
    return os.getpid()


# --- backends ----------------------------------------------------------------------------
def default_workers() -> int:
    """Number of usable cores."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_tasks(backend: str, tasks: Iterable[RunTask], workers: int | None, *,
              address: str | None, on_outcome: Callable[[RunOutcome], None],
              on_ready: Callable[[], None], pool: LocalPool | None = None) -> None:
    """Execute ``tasks`` on ``backend``, calling ``on_outcome`` in the driver for each.

    Parameters
    ----------
    backend : {"local", "ray"}
        A process pool on this machine, or Ray tasks.
    tasks : iterable of RunTask
        Read lazily, as workers free up.
    workers : int, optional
        Parallel runs (default: every core; with Ray and ``address``, the cluster's CPUs).
    address : str, optional
        Ray cluster address (``ray`` only); default: a local cluster on 127.0.0.1.
    on_outcome : callable
        Called with every :class:`RunOutcome`, in the driver process.
    on_ready : callable
        Called once the workers are started and warmed up, before the first submission.
    pool : LocalPool, optional
        A warmed pool to run on and leave running (``local`` only); default: a pool of
        this call's own.

    Raises
    ------
    InputError
        Unknown backend, Ray asked for but not installed, or a ``pool`` with Ray.
    """
    if pool is not None and backend != "local":
        raise InputError(f"--backend {backend!r}: a kept local pool runs only the local backend")
    if backend == "local":
        _run_local(tasks, workers or default_workers(), on_outcome, on_ready=on_ready,
                   shared=pool)
    elif backend == "ray":
        _run_ray(tasks, workers, address, on_outcome, on_ready)
    else:
        raise InputError(f"--backend {backend!r}: allowed: {', '.join(BACKENDS)}")


class _Pending:
    """The tasks not submitted yet: pulled lazily from an iterable; put-back tasks first."""

    def __init__(self, tasks: Iterable[RunTask]) -> None:
        self._tasks: Iterator[RunTask] = iter(tasks)
        self._front: deque[RunTask] = deque()

    def __bool__(self) -> bool:
        if not self._front:
            task = next(self._tasks, None)
            if task is not None:
                self._front.append(task)
        return bool(self._front)

    def pop(self) -> RunTask:
        """The next task (raises ``IndexError`` when there is none)."""
        if not self:
            raise IndexError("no task left")
        return self._front.popleft()

    def put_back(self, task: RunTask) -> None:
        """Make ``task`` the next one again."""
        self._front.appendleft(task)


def _mp_context() -> BaseContext:
    import multiprocessing as mp

    if sys.platform.startswith("linux"):
        ctx = mp.get_context("forkserver")
        # workers fork from a server that has palpate imported: start-up in milliseconds
        ctx.set_forkserver_preload(["palpate.sweep", "palpate.run", "palpate.scenarios"])
        return ctx
    return mp.get_context("spawn")


class LocalPool:
    """A local process pool kept across sweeps: started and warmed up once, then reused by
    every :func:`~palpate.sweep.run_sweep` given it.

    ``palpate tune`` runs one small sweep per trial; a pool per sweep would load the
    compiled kernels again in every worker every time (3-4 s of CPU per worker, more than
    a trial's own runs). A pool that breaks (a worker died) is replaced by a fresh one.

    Parameters
    ----------
    workers : int
        Worker processes.
    warm : Scenario, optional
        A very short run each worker executes when the pool starts, loading the kernels
        the sweeps will need (default: only the imports).
    """

    def __init__(self, workers: int, warm: Scenario | None = None) -> None:
        self.workers = workers
        self._warm = warm
        self._executor: Any = None

    def executor(self) -> Any:
        """The running ``ProcessPoolExecutor`` (started and warmed up on first use)."""
        if self._executor is None:
            from concurrent.futures import ProcessPoolExecutor, wait

            executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=_mp_context())
            wait([executor.submit(warm_up, self._warm) for _ in range(self.workers)])
            self._executor = executor
        return self._executor

    def close(self) -> None:
        """Shut the pool down (the next :meth:`executor` starts a new one)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _run_local(tasks: Iterable[RunTask], workers: int,
               on_outcome: Callable[[RunOutcome], None],
               fn: Callable[[RunTask], RunOutcome] = execute,
               on_ready: Callable[[], None] | None = None,
               shared: LocalPool | None = None) -> None:
    """Run ``fn`` over ``tasks`` on a process pool, calling ``on_outcome`` in the parent.

    At most ``IN_FLIGHT_PER_WORKER * workers`` tasks are queued at a time. When a worker
    dies (segfault, out of memory, killed), the pool breaks and every run in flight is lost:
    those runs are then executed again one at a time in a fresh process, so that only the
    run that kills its worker is recorded as failed, and the pool is restarted. No pool is
    started when ``tasks`` is empty. With ``shared``, its pool is used (already warmed up)
    and left running, unless it broke.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = _mp_context()
    queue = _Pending(tasks)
    suspects: deque[RunTask] = deque()
    warm_scenario = warm_up_scenario() if on_ready is not None and shared is None else None
    while suspects or queue:
        if suspects:
            # rerun each run that was in flight when a worker died, alone: only the culprit
            # is recorded as failed
            task = suspects.popleft()
            with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as solo:
                try:
                    outcome = solo.submit(fn, task).result()
                except BrokenProcessPool:
                    outcome = failed_outcome(task, "the worker process died during the run "
                                                   "(crash, out of memory or killed)")
            on_outcome(outcome)
            continue
        pool = (shared.executor() if shared is not None
                else ProcessPoolExecutor(max_workers=workers, mp_context=ctx))
        inflight: dict[Any, RunTask] = {}
        broken = False

        def submit(task: RunTask, pool: ProcessPoolExecutor = pool,
                   inflight: dict[Any, RunTask] = inflight) -> bool:
            try:
                inflight[pool.submit(fn, task)] = task
            except BrokenProcessPool:
                queue.put_back(task)
                return False
            return True

        try:
            if on_ready is not None and shared is None:
                warm = [pool.submit(warm_up, warm_scenario) for _ in range(workers)]
                wait(warm)
                on_ready()
                on_ready = None
                if any(f.exception() is not None for f in warm):
                    continue  # the pool broke while starting: the next one is not warmed
            elif on_ready is not None:  # a shared pool was warmed up when it started
                on_ready()
                on_ready = None
            while not broken and len(inflight) < IN_FLIGHT_PER_WORKER * workers and queue:
                broken = not submit(queue.pop())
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
                    if not broken and queue:
                        broken = not submit(queue.pop())
                if broken:
                    suspects.extend(inflight.values())
                    inflight.clear()
        finally:
            if shared is None:
                pool.shutdown(wait=True, cancel_futures=True)
            elif broken:
                shared.close()  # the next executor() is a fresh pool


@contextlib.contextmanager
def _loopback_only() -> Iterator[None]:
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
def _ray_session(workers: int | None, address: str | None) -> Iterator[ModuleType]:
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


def _run_ray(tasks: Iterable[RunTask], workers: int | None, address: str | None,
             on_outcome: Callable[[RunOutcome], None], on_ready: Callable[[], None]) -> None:
    """The same :func:`execute` as a Ray task; a crashed task is recorded as failed. No
    cluster is started or joined when ``tasks`` is empty."""
    queue = _Pending(tasks)
    if not queue:
        return
    with _ray_session(workers, address) as ray:
        # a task whose worker or node dies is retried once (like the local rerun-alone),
        # then recorded as failed
        remote = ray.remote(num_cpus=1, max_retries=1)(execute)
        slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        warm = ray.remote(num_cpus=1, max_retries=0)(warm_up)
        warm_scenario = warm_up_scenario()
        with contextlib.suppress(ray.exceptions.RayError):
            ray.get([warm.remote(warm_scenario) for _ in range(slots)])
        on_ready()
        inflight: dict[Any, RunTask] = {}
        while True:
            while len(inflight) < IN_FLIGHT_PER_WORKER * slots and queue:
                task = queue.pop()
                inflight[remote.remote(task)] = task
            if not inflight:
                break
            done, _ = ray.wait(list(inflight), num_returns=1)
            for ref in done:
                task = inflight.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as err:
                    outcome = failed_outcome(task, f"Ray task failed: {type(err).__name__}: "
                                                   f"{str(err).splitlines()[0]}")
                on_outcome(outcome)
