"""Sweeps: planning and seeds, validation in the driver (workers get Scenario objects),
resumability after SIGKILL, failure isolation, the Parquet table, both backends giving
identical records, and the robustness example.

Every sweep here runs a SHORT paper-simulation (``task.duration`` 0.2-0.3 s).
"""

from __future__ import annotations

import datetime
import json
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from palpate import sweep
from palpate.cli import main
from palpate.errors import InputError
from palpate.scenarios import parse_override
from palpate.scenarios.schema import Scenario
from palpate.sweep import backends as sweep_backends
from palpate.sweep import spec as sweep_spec

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"task.duration": 0.2, "settle_time_s": 0.05}


def sweep_dict(**changes) -> dict:
    """A small sweep over model error (uniform) and the initial normal error (grid)."""
    raw = {
        "name": "t",
        "base": "paper-simulation",
        "samples": 2,
        "seed": 11,
        "overrides": dict(SHORT),
        "parameters": [
            {"key": "model_error.scale", "distribution": "uniform", "low": 0.0, "high": 0.3},
            {"key": "task.initial_normal_rotation_deg", "distribution": "grid",
             "values": [10.0, 40.0]},
        ],
    }
    raw.update(changes)
    return raw


def write_sweep(path: Path, raw: dict) -> Path:
    """``raw`` as a TOML sweep file."""
    import tomli_w

    path.write_text(tomli_w.dumps(raw))
    return path


def deterministic(record: dict) -> dict:
    """A record without the fields that depend on the machine's load (wall time)."""
    out = json.loads(json.dumps(record))
    for key in sweep.NONDETERMINISTIC_METRICS:
        out.get("metrics", {}).pop(key, None)
    return out


@pytest.fixture(scope="module")
def reference_sweep(tmp_path_factory) -> tuple[Path, list[dict]]:
    """The small sweep run once on the local backend with one worker."""
    folder = tmp_path_factory.mktemp("reference")
    file = write_sweep(folder / "t.toml", sweep_dict())
    summary = sweep.run_sweep(file, folder / "out", workers=1, progress=False, figures=False)
    assert summary.executed == summary.total == 4
    return file, [deterministic(r) for r in sweep.read_records(folder / "out")]


# --- planning ----------------------------------------------------------------------------
def test_run_seed_sequence_is_the_spawned_child():
    children = np.random.SeedSequence(123).spawn(9)
    for i in (0, 4, 8):
        assert np.array_equal(sweep.run_seed_sequence(123, i).generate_state(4),
                              children[i].generate_state(4))


def test_plan_grid_product_samples_and_seeds():
    raw = sweep_dict(samples=3, parameters=[
        {"key": "model_error.scale", "distribution": "uniform", "low": 0.1, "high": 0.2},
        {"key": "controller.gamma", "distribution": "normal", "mean": 0.6, "std": 0.1},
        {"key": "controller.kFi", "distribution": "choice", "values": [1.0, 2.0, 3.0]},
        {"key": "task.initial_normal_rotation_deg", "distribution": "grid",
         "values": [0.0, 30.0]},
        {"key": "observer.p", "distribution": "grid", "values": [2, 3, 4]},
    ])
    spec, base = sweep.load_sweep(raw)
    tasks = sweep.plan_runs(spec, base)
    assert spec.n_runs == len(tasks) == 2 * 3 * 3
    assert [t.run_id for t in tasks] == list(range(18))
    # grid point major, sample minor; the last grid varies fastest
    grid = [(t.parameters["task.initial_normal_rotation_deg"], t.parameters["observer.p"])
            for t in tasks[::3]]
    assert grid == [(0.0, 2), (0.0, 3), (0.0, 4), (30.0, 2), (30.0, 3), (30.0, 4)]
    assert all(0.1 <= t.parameters["model_error.scale"] <= 0.2 for t in tasks)
    assert {t.parameters["controller.kFi"] for t in tasks} <= {1.0, 2.0, 3.0}
    assert len({t.seed for t in tasks}) == 18
    assert all(0 <= t.seed < 2**63 for t in tasks)
    assert all(f"seed={t.seed}" in t.overrides for t in tasks)
    # planning is a pure function of the sweep: the same values, and run 5 of a bigger
    # sweep draws what run 5 of this one draws for the same parameters
    assert sweep.plan_runs(spec, base) == tasks
    bigger = sweep.plan_runs(*sweep.load_sweep({**raw, "samples": 30}))
    assert bigger[5].seed == tasks[5].seed


def test_toml_values_read_back_as_written():
    for value in (0.1, 1e-5, -3, True, "mujoco", [1.0, 2.0], [[0.0, 1.0, 2.0, 3.0]],
                  {"type": "circle", "radius": 0.1}, float("inf")):
        keys, back = parse_override(f"a.b={sweep_spec._toml_value(value)}")
        assert keys == ["a", "b"]
        assert back == value


def test_nested_and_dotted_overrides_are_the_same():
    a, _ = sweep.load_sweep(sweep_dict(overrides={"task": {"duration": 0.2},
                                                  "settle_time_s": 0.05}))
    b, _ = sweep.load_sweep(sweep_dict())
    assert a.overrides == b.overrides == SHORT


@pytest.mark.parametrize(("change", "named"), [
    ({"sample": 3}, "sample: unknown key"),
    ({"samples": 0}, "samples"),
    ({"parameters": [{"key": "controller.gamma", "distribution": "beta"}]}, "parameters.0"),
    ({"parameters": [{"key": "controller.gamma", "distribution": "uniform", "low": 1.0,
                      "high": 0.0}]}, "low <= high"),
    ({"parameters": [{"key": "controller.gamma", "distribution": "uniform", "low": 0.0,
                      "high": 1.0, "size": 3}]}, "size: unknown key"),
    ({"parameters": [{"key": "controller.gama", "distribution": "grid", "values": [1.0]}]},
     "parameters[0].key: unknown scenario key 'controller.gama'"),
    ({"parameters": [{"key": "surface.radiuss", "distribution": "grid", "values": [1.0]}]},
     "parameters[0].key: unknown scenario key 'surface.radiuss'"),
    ({"parameters": [{"key": "seed", "distribution": "grid", "values": [1]}]}, "'seed'"),
    ({"parameters": [{"key": "settle_time_s", "distribution": "grid", "values": [1.0]}]},
     "also fixed in [overrides]"),
    ({"overrides": {"controller.gamma": -1.0}}, "controller.gamma"),
    ({"base": "no-such-scenario"}, "no-such-scenario"),
])
def test_bad_sweep_file_names_the_field(tmp_path, change, named):
    file = write_sweep(tmp_path / "bad.toml", sweep_dict(**change))
    with pytest.raises(InputError) as err:
        sweep.load_sweep(file)
    assert named in str(err.value)


def test_surface_keys_of_any_surface_type_are_scenario_keys():
    for key in ("surface.type", "surface.radius", "surface.normal", "surface.wave_vector",
                "surface.text"):
        sweep_spec._scenario_field_type(key)
    with pytest.raises(InputError, match="is a value, not a table"):
        sweep_spec._scenario_field_type("surface.radius.x")


def test_bad_sweep_file_exits_2(tmp_path, capsys):
    file = write_sweep(tmp_path / "bad.toml", sweep_dict(samplez=1))
    assert main(["sweep", str(file), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "samplez: unknown key" in err
    assert "Traceback" not in err


def test_a_file_of_cells_is_one_sweep_per_cell_checked_before_any_run(tmp_path, capsys):
    from palpate.sweep.driver import sweep_cells

    assert sweep_cells(ROOT / "examples" / "contact_robustness_sweep.toml")
    cells = sweep_cells(ROOT / "examples" / "contact_robustness_sweep_friction.toml")
    assert [name for name, _, _ in cells] == ["crs-robust", "crs-paper", "touch-robust",
                                              "touch-paper"]
    assert all(spec.overrides["plant.friction"] == 0.2 for _, spec, _ in cells)
    assert sweep_cells(write_sweep(tmp_path / "one.toml", sweep_dict())) is None
    bad = {"cells": [sweep_dict(name="a"), sweep_dict(name="b", samplez=1)]}
    assert main(["sweep", str(write_sweep(tmp_path / "bad.toml", bad)), "--out",
                 str(tmp_path / "o")]) == 2
    assert "cells[1]: samplez: unknown key" in capsys.readouterr().err
    twice = {"cells": [sweep_dict(name="a"), sweep_dict(name="a")]}
    with pytest.raises(InputError, match=r"cells\[1\]\.name 'a' is used twice"):
        sweep_cells(write_sweep(tmp_path / "twice.toml", twice))
    assert not (tmp_path / "o").exists()


def test_out_holding_another_sweep_is_refused(tmp_path, reference_sweep):
    file, _ = reference_sweep
    other = write_sweep(tmp_path / "other.toml", sweep_dict(seed=12))
    with pytest.raises(InputError, match="different sweep"):
        sweep.run_sweep(other, file.parent / "out", workers=1, progress=False)


# --- validation at the edge --------------------------------------------------------------
def _no_dispatch(*args, **kwargs):
    raise AssertionError("a run was dispatched although the sweep file is bad")


@pytest.mark.parametrize(("change", "named"), [
    ({"overrides": {**SHORT, "controller.gamma": -1.0}}, "controller.gamma"),
    ({"overrides": {**SHORT, "task.duration": "long"}}, "task.duration"),
    ({"parameters": [{"key": "controller.estimator", "distribution": "choice",
                      "values": ["projected", datetime.date(2024, 1, 1)]}]},
     "parameters[0].values[1]"),
])
def test_bad_value_fails_before_any_run_starts(tmp_path, monkeypatch, capsys, change, named):
    """A bad value in the sweep file: one InputError line naming the field, from the API and
    from the CLI (exit 2), with no backend started and nothing written."""
    monkeypatch.setattr(sweep_backends, "run_tasks", _no_dispatch)
    monkeypatch.setattr(sweep_backends, "execute", _no_dispatch)
    file = write_sweep(tmp_path / "bad.toml", sweep_dict(**change))
    out = tmp_path / "out"
    with pytest.raises(InputError) as err:
        sweep.run_sweep(file, out, workers=1, progress=False, figures=False)
    assert named in str(err.value)
    assert "\n" not in str(err.value)
    assert not out.exists()
    assert main(["sweep", str(file), "--out", str(out), "--workers", "1"]) == 2
    stderr = capsys.readouterr().err
    assert stderr.startswith("palpate: error: ")
    assert stderr.count("\n") == 1
    assert named in stderr
    assert not out.exists()


def test_a_spec_with_a_bad_value_fails_before_any_run_starts(tmp_path, monkeypatch):
    """A SweepSpec built in Python (not through load_sweep) gets the same checks."""
    monkeypatch.setattr(sweep_backends, "run_tasks", _no_dispatch)
    spec = sweep.SweepSpec.model_validate(
        sweep_dict(overrides={**SHORT, "controller.gamma": -1.0}))
    with pytest.raises(InputError, match=r"controller\.gamma"):
        sweep.run_sweep(spec, tmp_path / "out", workers=1, progress=False, figures=False)
    assert not (tmp_path / "out").exists()


def _ok_outcome(task: sweep.RunTask) -> sweep.RunOutcome:
    """A record for ``task`` without running it."""
    return sweep.RunOutcome({"run_id": task.run_id, "parameters": dict(task.parameters),
                             "seed": task.seed, "status": "ok", "message": "ok",
                             "metrics": {}})


def test_invalid_runs_are_recorded_by_the_driver_and_never_dispatched(tmp_path, monkeypatch):
    """Every run's scenario is validated in the driver: the backend gets only RunTasks
    holding a Scenario; the runs whose drawn value is out of range are recorded as failed
    (the InputError naming the field) without reaching it."""
    dispatched: list = []

    def fake_run_tasks(backend, tasks, workers, *, address, on_outcome, on_ready, pool=None):
        on_ready()
        for task in tasks:
            dispatched.append(task)
            on_outcome(_ok_outcome(task))

    monkeypatch.setattr(sweep_backends, "run_tasks", fake_run_tasks)
    raw = sweep_dict(parameters=[
        {"key": "controller.gamma", "distribution": "grid", "values": [-0.2, 0.6]},
        {"key": "model_error.scale", "distribution": "uniform", "low": 0.0, "high": 0.2},
    ])
    out = tmp_path / "out"
    summary = sweep.run_sweep(raw, out, workers=2, progress=False, figures=False)
    assert (summary.executed, summary.counts["failed"], summary.counts["ok"]) == (4, 2, 2)
    assert [t.run_id for t in dispatched] == [2, 3]
    for task in dispatched:
        assert isinstance(task, sweep.RunTask)
        assert isinstance(task.scenario, Scenario)
        assert task.scenario.controller.gamma == 0.6
        assert task.scenario.model_error.scale == task.parameters["model_error.scale"]
        assert task.scenario.seed == task.seed
        assert task.scenario.task.duration == SHORT["task.duration"]
    records = sweep.read_records(out)
    for r in records[:2]:
        assert r["status"] == "failed"
        assert r["parameters"]["controller.gamma"] == -0.2
        assert r["message"].startswith("InputError: paper-simulation: controller.gamma: ")
        assert r["metrics"] == {}
    planned = sweep.plan_runs(*sweep.load_sweep(raw))
    assert [type(t).__name__ for t in planned] == ["InvalidRun", "InvalidRun", "RunTask",
                                                    "RunTask"]
    assert [r["seed"] for r in records] == [t.seed for t in planned]


# --- execution ---------------------------------------------------------------------------
def test_records_do_not_depend_on_workers(tmp_path, reference_sweep):
    file, expected = reference_sweep
    summary = sweep.run_sweep(file, tmp_path / "out", workers=2, progress=False, figures=False)
    assert summary.executed == 4
    got = [deterministic(r) for r in sweep.read_records(tmp_path / "out")]
    assert got == expected
    assert {r["status"] for r in got} <= {"ok", "stopped"}
    assert all(r["metrics"]["seed"] == r["seed"] for r in got)


def test_ray_backend_gives_the_same_records(tmp_path, reference_sweep):
    pytest.importorskip("ray")
    file, expected = reference_sweep
    summary = sweep.run_sweep(file, tmp_path / "out", workers=2, backend="ray",
                              progress=False, figures=False)
    assert summary.executed == 4
    got = [deterministic(r) for r in sweep.read_records(tmp_path / "out")]
    assert got == expected
    import ray

    assert not ray.is_initialized()  # the local cluster was shut down


def test_local_ray_cluster_listens_on_loopback_only():
    ray = pytest.importorskip("ray")
    switch = os.environ.get(sweep.LOOPBACK_SWITCH)
    with sweep_backends._ray_session(1, None):
        assert ray.util.get_node_ip_address() == "127.0.0.1"
        gcs = ray.get_runtime_context().gcs_address
        assert gcs.startswith("127.0.0.1:"), gcs
    assert not ray.is_initialized()
    assert os.environ.get(sweep.LOOPBACK_SWITCH) == switch  # restored


def test_failures_are_recorded_and_the_sweep_finishes(tmp_path):
    """Negative gamma is invalid: those runs fail with the message, the others run; the
    CLI writes the table, the time series and the figures and exits 0."""
    raw = sweep_dict(parameters=[
        {"key": "controller.gamma", "distribution": "grid", "values": [-0.2, 0.6]},
        {"key": "model_error.scale", "distribution": "uniform", "low": 0.0, "high": 0.2},
        {"key": "controller.estimator", "distribution": "choice",
         "values": ["projected", "lowpass"]},
    ])
    file = write_sweep(tmp_path / "fail.toml", raw)
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out), "--workers", "2",
                 "--timeseries"]) == 0
    records = sweep.read_records(out)
    assert [r["run_id"] for r in records] == [0, 1, 2, 3]
    failed = [r for r in records if r["status"] == "failed"]
    assert [r["run_id"] for r in failed] == [0, 1]
    for r in failed:
        assert r["parameters"]["controller.gamma"] == -0.2
        assert "controller.gamma" in r["message"]
        assert r["message"].startswith("InputError")
        assert r["metrics"] == {}
    ran = [r for r in records if r["status"] != "failed"]
    assert len(ran) == 2
    assert all(r["metrics"]["steps"] > 0 for r in ran)

    # the Parquet table: a row per run, parameters, seed, status, message, every metric
    df = pd.read_parquet(out / "results.parquet")
    assert list(df["run_id"]) == [0, 1, 2, 3]
    assert list(df.columns[:4]) == ["run_id", "seed", "status", "message"]
    for key in ("controller.gamma", "model_error.scale", "controller.estimator"):
        assert key in df.columns
    assert list(df["status"]) == [r["status"] for r in records]
    assert list(df["seed"]) == [r["seed"] for r in records]
    assert list(df["message"]) == [r["message"] for r in records]
    expected_columns = set()
    for r in ran:
        for name, value in r["metrics"].items():
            if name in ("status", "message", "seed"):
                continue
            if isinstance(value, list):
                expected_columns |= {f"{name}_{i}" for i in range(len(value))}
            elif isinstance(value, dict):
                expected_columns |= {f"{name}.{key}" for key in value}
            else:
                expected_columns.add(name)
    assert expected_columns <= set(df.columns)
    assert {"max_abs_torque_Nm_0", "max_abs_torque_Nm_1", "max_abs_torque_Nm_2"} <= set(df)
    for r in ran:
        row = df[df["run_id"] == r["run_id"]].iloc[0]
        assert row["rms_force_error_N"] == r["metrics"]["rms_force_error_N"]
        assert row["max_abs_torque_Nm_2"] == r["metrics"]["max_abs_torque_Nm"][2]
        assert row["steps"] == r["metrics"]["steps"]
        assert row["model_error.scale"] == r["parameters"]["model_error.scale"]
    assert df.loc[df["status"] == "failed", "rms_force_error_N"].isna().all()

    # time series of the runs that ran, and figures
    import xarray as xr

    for r in ran:
        with xr.open_dataset(out / "timeseries" / f"{r['run_id']:06d}.nc",
                             engine="h5netcdf") as ds:
            assert ds.sizes["time"] == r["metrics"]["steps"]
    figures = {p.name for p in (out / "figures").iterdir()}
    assert {"status.png", "histograms.png", "vs_controller_gamma.png",
            "vs_model_error_scale.png", "vs_controller_estimator.png"} <= figures
    assert not [p for p in out.rglob(".*") if p.is_file()]  # no temporary files left


def _crash_run_1(task: sweep.RunTask) -> sweep.RunOutcome:
    """Kills its worker process on run 1, runs the others normally."""
    if task.run_id == 1:
        os._exit(17)
    return sweep.execute(task)


def test_a_dying_worker_fails_only_its_run():
    spec, base = sweep.load_sweep(sweep_dict())
    outcomes: list[sweep.RunOutcome] = []
    sweep_backends._run_local(sweep.plan_runs(spec, base), 2, outcomes.append, fn=_crash_run_1)
    by_id = {o.record["run_id"]: o.record for o in outcomes}
    assert sorted(by_id) == [0, 1, 2, 3]
    assert len(outcomes) == 4
    assert by_id[1]["status"] == "failed"
    assert "worker process died" in by_id[1]["message"]
    assert all(by_id[i]["status"] != "failed" for i in (0, 2, 3))


def _describe_task(task: sweep.RunTask) -> sweep.RunOutcome:
    """What the worker process received, instead of running it."""
    sc = task.scenario
    return sweep.RunOutcome({"run_id": task.run_id,
                             "type": f"{type(sc).__module__}.{type(sc).__qualname__}",
                             "seed": sc.seed, "duration": sc.task.duration,
                             "scale": sc.model_error.scale})


def test_the_worker_function_is_called_with_scenario_objects():
    """In a real process pool, the worker function's task holds a Scenario (pickled in the
    driver, no TOML to read), the one planned for that run."""
    spec, base = sweep.load_sweep(sweep_dict())
    tasks = sweep.plan_runs(spec, base)
    outcomes: list[sweep.RunOutcome] = []
    sweep_backends._run_local(tasks, 2, outcomes.append, fn=_describe_task)
    got = sorted((o.record for o in outcomes), key=lambda r: r["run_id"])
    assert [r["run_id"] for r in got] == [0, 1, 2, 3]
    for r, task in zip(got, tasks, strict=True):
        assert r["type"] == "palpate.scenarios.schema.Scenario"
        assert r["seed"] == task.seed == task.scenario.seed
        assert r["duration"] == SHORT["task.duration"]
        assert r["scale"] == task.parameters["model_error.scale"]


def test_execute_runs_the_task_scenario_as_it_is(monkeypatch):
    """``execute`` hands ``task.scenario`` itself to ``run_scenario`` and loads nothing."""
    import palpate.run
    import palpate.scenarios

    seen: list = []

    class FakeResult:
        ok = True
        message = "ok"
        metrics = {"steps": np.int64(3)}  # noqa: RUF012

    def fake_run_scenario(sc, plant=None):
        seen.append(sc)
        return FakeResult()

    def no_load(*args, **kwargs):
        raise AssertionError("the worker loaded a scenario")

    spec, base = sweep.load_sweep(sweep_dict())
    task = sweep.plan_runs(spec, base)[3]
    monkeypatch.setattr(palpate.run, "run_scenario", fake_run_scenario)
    monkeypatch.setattr(palpate.scenarios, "load_scenario", no_load)
    record = sweep.execute(task).record
    assert len(seen) == 1
    assert seen[0] is task.scenario
    assert isinstance(seen[0], Scenario)
    assert record["status"] == "ok"
    assert record["metrics"] == {"steps": 3}
    assert pickle.loads(pickle.dumps(task)) == task  # what crosses to a worker


def test_resume_after_sigkill_loses_and_duplicates_nothing(tmp_path):
    n = 60
    raw = sweep_dict(samples=n // 2)
    file = write_sweep(tmp_path / "kill.toml", raw)
    out = tmp_path / "out"
    runs = out / "runs"
    cmd = [sys.executable, "-m", "palpate.cli", "sweep", str(file), "--out", str(out),
           "--workers", "2", "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if runs.is_dir() and len(list(runs.glob("*.json"))) >= 3:
                break
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers, mid-sweep
        proc.wait()
    before = {p.name: p.read_bytes() for p in runs.glob("*.json")}
    assert 3 <= len(before) < n, "the sweep finished before it could be killed"
    assert not (out / "results.parquet").exists()

    summary = sweep.run_sweep(file, out, workers=2, progress=False, figures=False)
    assert summary.skipped == len(before)
    assert summary.executed == n - len(before)
    after = {p.name: p.read_bytes() for p in runs.glob("*.json")}
    assert sorted(after) == [f"{i:06d}.json" for i in range(n)]
    assert all(after[name] == data for name, data in before.items())  # untouched
    assert not [p for p in runs.iterdir() if p.name.startswith(".")]
    df = pd.read_parquet(out / "results.parquet")
    assert list(df["run_id"]) == list(range(n))
    # a rerun of a finished sweep executes nothing
    again = sweep.run_sweep(file, out, workers=2, progress=False, figures=False)
    assert (again.executed, again.skipped) == (0, n)
    # and the resumed values are those of an uninterrupted execution of the same runs
    spec, base = sweep.load_sweep(file)
    tasks = sweep.plan_runs(spec, base)
    for name in sorted(before)[:2]:
        run_id = int(name[:-5])
        fresh = sweep.execute(tasks[run_id]).record
        assert deterministic(fresh) == deterministic(json.loads(after[name]))


# --- the example -------------------------------------------------------------------------
def test_robustness_example_runs_at_small_n(tmp_path):
    script = ROOT / "examples" / "robustness_study.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--samples", "4", "--duration", "0.3",
         "--mujoco-duration", "0.2", "--out", str(tmp_path), "--workers", "2"],
        capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    rigid = pd.read_parquet(tmp_path / "rigid" / "results.parquet")
    assert len(rigid) == 4
    assert {"model_error.scale", "task.initial_normal_rotation_deg"} <= set(rigid.columns)
    assert (tmp_path / "rigid" / "figures" / "histograms.png").exists()
    assert (tmp_path / "robustness.png").exists()
    from palpate.scenarios import builtin_names

    if "paper-experiment" in builtin_names():
        friction = pd.read_parquet(tmp_path / "friction" / "results.parquet")
        assert len(friction) >= 1
        assert "plant.mujoco.friction" in friction.columns
