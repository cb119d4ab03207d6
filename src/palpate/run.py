"""Running a scenario: the closed loop, the result object, metrics, atomic output."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from palpate import compile_notice, loop
from palpate.atomic import atomic_output
from palpate.metrics import compute_metrics
from palpate.scenarios.build import Built, build
from palpate.scenarios.schema import Scenario
from palpate.status import Status


@dataclass
class RunResult:
    """The outcome of one closed-loop run.

    Attributes
    ----------
    built : Built
        The scenario and every derived parameter.
    log : loop.Log
        Time series truncated to the samples that were run.
    status : Status
        ``Status.OK`` or the reason the run stopped early.
    message : str
        Human-readable status with the time it happened.
    metrics : dict
        The metrics of :func:`palpate.metrics.compute_metrics`.
    """

    built: Built
    log: loop.Log
    status: Status
    message: str
    metrics: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when the run reached its end."""
        return self.status == Status.OK

    def to_dataset(self):
        """The time series as an ``xarray.Dataset`` with units and the resolved scenario."""
        from palpate.report import to_dataset

        return to_dataset(self)

    def plot(self, out_dir) -> list[Path]:
        """Write the figures (equivalents of the paper's) into ``out_dir``."""
        from palpate.report import plot_all

        return plot_all(self, Path(out_dir))


def simulate(built: Built, plant: str | None = None, parallel_compile: bool = False,
             on_compile: Callable[[bool], None] | None = None) -> RunResult:
    """Run the closed loop of a built scenario on its plant (or the one named); with
    ``parallel_compile``, a cold loop compiles on two cores
    (:func:`palpate.loop.compile_on_two_cores`); ``on_compile`` is told when a cold loop
    compiles (:func:`palpate.compile_notice.runner`)."""
    kind = plant or built.scenario.plant.type
    start = time.perf_counter()
    runner = None if on_compile is None else compile_notice.runner(kind, on_compile,
                                                                   parallel_compile)
    status, log = loop.simulate(built, kind, runner, parallel_compile=parallel_compile)
    wall = time.perf_counter() - start
    message = status.message
    if status != Status.OK:
        message = f"stopped at t = {log.t[-1]:.4f} s: {message}"
    result = RunResult(built, log, status, message)
    result.metrics = compute_metrics(result, wall_time_s=wall, plant=kind)
    return result


def run_scenario(sc: Scenario, plant: str | None = None, parallel_compile: bool = False,
                 on_compile: Callable[[bool], None] | None = None) -> RunResult:
    """Build and simulate a scenario (``parallel_compile``, ``on_compile``: see
    :func:`simulate`)."""
    return simulate(build(sc), plant, parallel_compile, on_compile)


def write_json_atomic(path: Path, payload) -> None:
    """Write JSON via a temporary file and an atomic rename (never a half-written file)."""
    with atomic_output(path) as tmp, open(tmp, "w") as fh:
        json.dump(payload, fh, indent=2, default=_json_default)
        fh.flush()
        os.fsync(fh.fileno())


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj)}")
