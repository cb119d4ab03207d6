"""The output directory: atomic per-run records, the resumable store, the Parquet table.

Layout::

    DIR/sweep.json              the sweep (to refuse resuming a different one)
    DIR/runs/<run_id>.json      one record per run, written atomically when the run ends
    DIR/timeseries/<run_id>.nc  optional time series (``--timeseries``)
    DIR/results.parquet         one row per run, written at the end
    DIR/summary.json            counts and throughput of the last invocation
    DIR/figures/*.png           the summary figures (:mod:`palpate.sweep.report`)

Every file goes through :func:`palpate.atomic.atomic_output` (a temporary file and an
atomic rename), and a run's time series is in place before its record: a record always
means a complete run, so the runs with a record are exactly the runs that are done.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from palpate.atomic import atomic_output
from palpate.commands import make_dir
from palpate.status import Outcome

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from palpate.sweep.backends import RunOutcome
    from palpate.sweep.spec import SweepSpec

__all__ = [
    "NONDETERMINISTIC_METRICS",
    "RUN_ID_WIDTH",
    "STATUSES",
    "STATUS_FAILED",
    "STATUS_OK",
    "STATUS_STOPPED",
    "RunStore",
    "build_table",
    "load_results",
    "read_records",
    "table_rows",
    "write_json_atomic",
    "write_table",
]

# a record's ``status``: an Outcome's value, the plain string that the files hold
STATUS_OK = Outcome.OK.value
STATUS_STOPPED = Outcome.STOPPED.value
STATUS_FAILED = Outcome.FAILED.value
STATUSES = tuple(o.value for o in Outcome)
#: record fields that legitimately differ between two executions of the same run
NONDETERMINISTIC_METRICS = ("wall_time_s",)
#: metric keys that repeat a record column (left out of the table)
_DUPLICATE_METRICS = ("status", "message", "seed")
RUN_ID_WIDTH = 6


def write_json_atomic(path: Path, payload: Any) -> None:
    """Write JSON (indented by 2) via a temporary file, an fsync and an atomic rename.

    Parameters
    ----------
    path : Path
        The final file; its folder is created if missing.
    payload : Any
        JSON-ready content (NumPy arrays and scalars are converted).
    """
    with atomic_output(path) as tmp, open(tmp, "w") as fh:
        json.dump(payload, fh, indent=2, default=_json_default)
        fh.flush()
        os.fsync(fh.fileno())


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj)}")


class RunStore:
    """A sweep's output directory, written only by the driver.

    Parameters
    ----------
    out : str or path
        The directory (created by :meth:`create`).
    """

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)

    @property
    def runs_dir(self) -> Path:
        """``DIR/runs``."""
        return self.out / "runs"

    @property
    def manifest_path(self) -> Path:
        """``DIR/sweep.json``."""
        return self.out / "sweep.json"

    @property
    def table_path(self) -> Path:
        """``DIR/results.parquet``."""
        return self.out / "results.parquet"

    @property
    def summary_path(self) -> Path:
        """``DIR/summary.json``."""
        return self.out / "summary.json"

    @property
    def figures_dir(self) -> Path:
        """``DIR/figures``."""
        return self.out / "figures"

    def record_path(self, run_id: int) -> Path:
        """``DIR/runs/<run_id>.json`` (zero-padded to :data:`RUN_ID_WIDTH` digits)."""
        return self.runs_dir / f"{run_id:0{RUN_ID_WIDTH}d}.json"

    def timeseries_path(self, run_id: int) -> Path:
        """``DIR/timeseries/<run_id>.nc``."""
        return self.out / "timeseries" / f"{run_id:0{RUN_ID_WIDTH}d}.nc"

    def create(self) -> None:
        """Make the directory (and its parents) if missing (an :class:`InputError` naming
        ``--out`` when that fails)."""
        make_dir(self.out)

    def read_manifest(self) -> dict[str, Any] | None:
        """The content of ``sweep.json``, or None in a directory that holds no sweep yet."""
        if not self.manifest_path.exists():
            return None
        return json.loads(self.manifest_path.read_text())

    def write_manifest(self, content: dict[str, Any]) -> None:
        """Write ``sweep.json`` atomically."""
        write_json_atomic(self.manifest_path, content)

    def done_run_ids(self) -> set[int]:
        """Run ids that have a record; removes the temporary files a killed writer left."""
        if not self.runs_dir.is_dir():
            return set()
        done = set()
        for p in self.runs_dir.iterdir():
            if p.name.startswith("."):  # a temporary file left by a killed writer
                with contextlib.suppress(OSError):
                    p.unlink()
            elif p.suffix == ".json" and p.stem.isdigit():
                done.add(int(p.stem))
        return done

    def write(self, outcome: RunOutcome) -> None:
        """Store one run: its time series first, then its record (both atomically)."""
        run_id = outcome.record["run_id"]
        if outcome.dataset is not None:
            with atomic_output(self.timeseries_path(run_id)) as tmp:
                outcome.dataset.to_netcdf(tmp, engine="h5netcdf")
        write_json_atomic(self.record_path(run_id), outcome.record)

    def records(self, n_runs: int | None = None) -> list[dict[str, Any]]:
        """The run records, in run-id order (see :func:`read_records`)."""
        return read_records(self.out, n_runs)

    def write_table(self, records: Sequence[dict[str, Any]], spec: SweepSpec | None = None
                    ) -> Path:
        """Write ``results.parquet`` from ``records``; returns its path."""
        write_table(build_table(records, spec), self.table_path)
        return self.table_path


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
    """One flat row per record: run_id, seed, status, message, parameters, metrics.

    Parameters
    ----------
    records : iterable of dict
        Run records.

    Returns
    -------
    list of dict
        Lists expanded as ``name_0``, ``name_1``, …; a parameter named like a metric or a
        record column becomes ``param.<key>``.
    """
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


def build_table(records: Sequence[dict[str, Any]], spec: SweepSpec | None = None) -> pa.Table:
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


def write_table(table: pa.Table, path: Path) -> None:
    """Write a Parquet file through a temporary file and an atomic rename.

    Parameters
    ----------
    table : pyarrow.Table
        The table (:func:`build_table`).
    path : Path
        The final file.
    """
    import pyarrow.parquet as pq

    with atomic_output(path) as tmp:
        pq.write_table(table, tmp)


def load_results(out: str | os.PathLike) -> pd.DataFrame:
    """``DIR/results.parquet`` as a ``pandas.DataFrame``.

    Parameters
    ----------
    out : str or path
        The sweep's output directory.

    Returns
    -------
    pandas.DataFrame
        One row per run (the columns of :func:`build_table`).
    """
    import pandas as pd

    return pd.read_parquet(Path(out) / "results.parquet")
