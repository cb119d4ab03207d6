"""Reporting: what an invocation did (the summary and its table of counts) and the figures.

:class:`SweepSummary` is what :func:`~palpate.sweep.run_sweep` returns; it is written to
``DIR/summary.json`` (:meth:`SweepSummary.to_json`) and printed by ``palpate sweep``
(:meth:`SweepSummary.lines`). :func:`plot_sweep` draws ``DIR/figures/*.png`` from the run
records.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.status import Outcome
from palpate.sweep.spec import Normal, SweepSpec, Uniform

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["MAIN_METRICS", "SweepSummary", "count_statuses", "plot_sweep"]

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


@dataclass
class SweepSummary:
    """What one invocation of :func:`~palpate.sweep.run_sweep` did.

    Attributes
    ----------
    out : Path
        The output directory.
    total : int
        Runs in the sweep.
    skipped : int
        Runs whose record already existed (resumed).
    executed : int
        Runs recorded by this invocation (including the runs recorded as failed because
        their scenario did not validate, which never reach a worker).
    counts : dict
        Records per status (``ok``, ``stopped``, ``failed``) over the whole sweep.
    backend : str
        ``"local"`` or ``"ray"``.
    workers : int
        Parallel runs (0: as many as the Ray cluster has CPUs).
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

    def to_json(self) -> dict[str, Any]:
        """The content of ``DIR/summary.json``: counts and throughput."""
        return {"total": self.total, "skipped": self.skipped, "executed": self.executed,
                "counts": self.counts, "backend": self.backend, "workers": self.workers,
                "startup_s": self.startup_s, "execution_s": self.execution_s,
                "runs_per_s": self.runs_per_s}

    def lines(self) -> list[str]:
        """What ``palpate sweep`` prints at the end: counts, throughput, written files."""
        c = self.counts
        resumed = f", {self.skipped} already done" if self.skipped else ""
        out = [f"{self.total} runs ({self.executed} executed{resumed}): {c[Outcome.OK]} ok, "
               f"{c[Outcome.STOPPED]} stopped early, {c[Outcome.FAILED]} failed"]
        if self.executed:
            out.append(f"{self.runs_per_s:.2f} runs/s on {self.backend} "
                       f"({self.workers or 'cluster'} workers; start-up {self.startup_s:.1f} s)")
        table = self.table.name if self.table is not None else "no table"
        out.append(f"wrote {self.out}/runs/, {table} and {len(self.figures)} figures")
        return out


def count_statuses(records: Sequence[dict[str, Any]]) -> dict[str, int]:
    """Records per status, every status present (``{"ok": n, "stopped": n, "failed": n}``).

    Parameters
    ----------
    records : sequence of dict
        Run records.

    Returns
    -------
    dict
        The counts.
    """
    return {s.value: sum(r["status"] == s for r in records) for s in Outcome}


def _finite(values: Sequence[Any]) -> np.ndarray:
    """The finite values as floats (None and NaN left out)."""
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
    ran = [r for r in records if r["status"] != Outcome.FAILED]
    metrics = [m for m in MAIN_METRICS
               if _finite([r["metrics"].get(m) for r in ran]).size]

    fig, ax = plt.subplots(figsize=(5, 3))
    n = [sum(r["status"] == s for r in records) for s in Outcome]
    ax.bar([s.value for s in Outcome], n, color=["tab:green", "tab:orange", "tab:red"])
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
                for status, marker, color in ((Outcome.OK, "o", "tab:blue"),
                                              (Outcome.STOPPED, "x", "tab:orange")):
                    xs = [a for a, _, s in pairs if s == status]
                    ys = [b for _, b, s in pairs if s == status]
                    if xs:
                        ax.scatter(xs, ys, s=8, marker=marker, color=color, alpha=0.6,
                                   label=status)
                if any(s == Outcome.STOPPED for _, _, s in pairs):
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


def _save(fig: Figure, path: Path) -> Path:
    """Lay out, write (100 dpi) and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
