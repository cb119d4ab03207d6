"""``palpate tune``: the trial split, the objective and its constraints, validation at the
edge, the staged search (incumbents, feasibility, resuming after an interruption) on a fast
stand-in for the simulation, and one reduced tune of ``paper-experiment`` end to end
(4 trials, one 1.5 s run each, one held-out seed).
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
import pytest

from palpate import sweep
from palpate import tune as tn
from palpate.cli import main
from palpate.errors import InputError
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.sweep import backends

SHORT = ["settle_time_s=0.5"]


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# --- the split, the objective, the constraints ------------------------------------------
def test_split_gives_every_stage_its_share():
    assert tn.split_trials(50) == (10, 20, 10, 10)
    assert tn.split_trials(4) == (1, 1, 1, 1)
    assert tn.split_trials(9) == (1, 6, 1, 1)
    for n in range(4, 300):
        counts = tn.split_trials(n)
        assert sum(counts) == n and min(counts) >= 1
        assert counts[1] >= counts[0] == counts[2] == counts[3]


def test_run_objective_is_relative_force_error_plus_position_error_in_mm():
    m = {"rms_force_error_N": 0.1, "mean_desired_force_N": 2.0, "rms_position_error_m": 3e-3}
    force, position = tn.run_objective(m)
    assert force == pytest.approx(0.05) and position == pytest.approx(3.0)
    assert tn.run_objective({**m, "rms_force_error_N": None}) is None  # a stopped run
    assert tn.run_objective({**m, "mean_desired_force_N": 0.0}) is None
    assert tn.run_objective({}) is None


def _record(seed, status="ok", force=0.1, position=2e-3, losses=0, torque=(0.3, 0.5)):
    metrics = {} if status == "failed" else {
        "rms_force_error_N": None if status == "stopped" else force,
        "mean_desired_force_N": 1.0,
        "rms_position_error_m": None if status == "stopped" else position,
        "contact_losses": losses, "max_torque_fraction_of_limit": list(torque)}
    return {"run_id": 0, "seed": seed, "status": status, "metrics": metrics}


def test_evaluation_means_the_samples_and_flags_each_constraint():
    ok = tn.summarize([_record(1, force=0.1, position=1e-3), _record(2, force=0.3,
                                                                    position=3e-3)])
    assert ok.objective == pytest.approx(0.2 + 2.0)
    assert ok.force_term == pytest.approx(0.2) and ok.position_term == pytest.approx(2.0)
    assert ok.feasible and ok.constraints == {"contact_losses": 0.0, "torque": -0.5,
                                              "not_ok": 0.0}
    lost = tn.summarize([_record(1), _record(2, losses=2)])
    assert not lost.feasible and lost.constraints["contact_losses"] == 2.0
    assert math.isfinite(lost.objective) and lost.objective < tn.PENALTY  # ranked, but out
    hot = tn.summarize([_record(1, torque=(1.2, 0.1))])
    assert not hot.feasible and hot.constraints["torque"] == pytest.approx(0.2)
    for bad in ("stopped", "failed"):
        ev = tn.summarize([_record(1), _record(2, status=bad)])
        assert ev.objective == tn.PENALTY and ev.not_ok == 1 and not ev.feasible
        assert math.isnan(ev.force_term)
    assert tn.Evaluation.from_json(ok.to_json()) == ok


# --- validation at the edge --------------------------------------------------------------
@pytest.mark.parametrize(("kwargs", "text"), [
    ({"trials": 3}, "--trials 3: allowed: an integer >= 4"),
    ({"samples": 0}, "--samples 0: allowed: an integer from 1"),
    ({"duration": -1.0}, "--duration -1.0: allowed: a finite number of seconds > 0"),
    ({"duration": float("nan")}, "--duration nan: allowed"),
    ({"duration": 1.0}, "--duration 1.0: paper-experiment: settle_time_s = 2.0 s leaves no"),
    ({"seed": -1}, "--seed -1: allowed: an integer from 0"),
    ({"overrides": ["controller.kFi=0.0"]}, "controller.kFi = 0.0: allowed for palpate tune"),
    ({"overrides": ["controller.gama=1.0"]}, "controller.gama: Extra inputs are not permitted"),
])
def test_bad_arguments_are_input_errors_naming_the_option(kwargs, text):
    with pytest.raises(InputError) as err:
        tn.make_spec("paper-experiment", **kwargs)
    assert text in str(err.value)


def test_cli_bad_trials_is_one_line_exit_2(capsys, tmp_path):
    code = main(["tune", "paper-experiment", "--trials", "2", "--out", str(tmp_path / "t")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("palpate: error: --trials 2: allowed: an integer >= 4")
    assert not (tmp_path / "t").exists()  # nothing ran, nothing was written


def test_held_out_seeds_are_not_tuning_seeds():
    from palpate.sweep import SweepSpec, iter_runs

    def seeds(sweep_seed, n):
        spec = SweepSpec(base="paper-experiment", samples=n, seed=sweep_seed)
        return {run.seed for run in iter_runs(spec, "paper-experiment")}

    for seed in (0, 1, 7):
        tuning, held_out = seeds(seed, 4), seeds(seed + tn.HOLDOUT_SEED_OFFSET, 8)
        assert len(tuning) == 4 and len(held_out) == 8 and not tuning & held_out


# --- the kept process pool of the sweep engine -------------------------------------------
def _pid(task: sweep.RunTask) -> sweep.RunOutcome:
    return sweep.RunOutcome({"run_id": task.run_id, "status": "ok", "pid": os.getpid()})


def _die_on_run_1(task: sweep.RunTask) -> sweep.RunOutcome:
    if task.run_id == 1:
        os._exit(17)
    return _pid(task)


def test_a_kept_pool_serves_several_sweeps_and_survives_a_dying_worker():
    spec, base = sweep.load_sweep({"base": "paper-simulation", "samples": 3, "overrides": {
        "task.duration": 0.2, "settle_time_s": 0.05}})
    tasks = sweep.plan_runs(spec, base)

    def run(fn):
        outcomes = []
        backends._run_local(tasks, 2, outcomes.append, fn=fn, shared=pool)
        return {o.record["run_id"]: o.record for o in outcomes}

    with sweep.LocalPool(2) as pool:
        first, second = run(_pid), run(_pid)
        pids = {r["pid"] for r in (*first.values(), *second.values())}
        assert sorted(first) == sorted(second) == [0, 1, 2] and len(pids) <= 2  # reused
        died = run(_die_on_run_1)
        assert sorted(died) == [0, 1, 2] and died[1]["status"] == "failed"
        assert "worker process died" in died[1]["message"]
        after = run(_pid)  # on a fresh pool
        assert sorted(after) == [0, 1, 2] and not {r["pid"] for r in after.values()} & pids


# --- the staged search on a stand-in for the simulation ----------------------------------
class _Bowl:
    """A fast stand-in for :func:`palpate.tune.evaluate`: a bowl in the log-scales of the
    gains with its minimum away from the scenario's values, infeasible (a contact loss)
    for k_Fi above 1.5x the scenario's; it can be told to stop the tune at its n-th call."""

    def __init__(self, base, interrupt_at=None):
        self.base, self.calls, self.interrupt_at = base, 0, interrupt_at

    def __call__(self, spec, gains, out, *, samples, sweep_seed, pool=None, name="tune"):
        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt
        g = {**self.base, **gains}
        s = {k: np.log(np.mean(np.asarray(g[k], float) / np.asarray(self.base[k], float)))
             for k in tn.GAIN_KEYS}
        position = 1.0 + (s["controller.Kp"] - 0.7) ** 2 + (s["observer.poles"] - 0.2) ** 2
        force = 0.1 + (s["controller.gamma"] - 0.5) ** 2 + 0.1 * s["controller.Kv"] ** 2
        losses = int(s["controller.kFi"] > np.log(1.5))
        return tn.Evaluation((11,), ("ok",), ((force, position),), (losses,), 0.5)


def _fake_tune(monkeypatch, out, bowl, trials=12):
    monkeypatch.setattr(tn.study, "evaluate", bowl)  # what the staged study calls
    return tn.tune("paper-experiment", trials=trials, out=out, figures=False, seed=3)


def test_stages_fix_the_best_so_far_and_the_best_is_feasible(monkeypatch, tmp_path):
    _, base = tn.make_spec("paper-experiment")
    bowl = _Bowl(tn.base_gains(base))
    result = _fake_tune(monkeypatch, tmp_path / "a", bowl)
    assert bowl.calls == 12  # the incumbent copies at the stage starts are not rerun
    rows = result.rows
    assert [r.stage for r in rows] == ["observer"] * 2 + ["pid"] * 6 + ["kFi"] * 2 + ["gamma"] * 2
    assert rows[0].gains == tn.base_gains(base)  # trial 0: the scenario's own gains
    best_so_far = rows[0]
    for r in rows:
        if r.stage != rows[r.number - 1].stage:  # a new stage fixes the best so far
            own = {k.key for s in tn.STAGES if s.name == r.stage for k in s.knobs}
            assert {k: v for k, v in r.gains.items() if k not in own} == {
                k: v for k, v in best_so_far.gains.items() if k not in own}
        if r.feasible and r.objective < best_so_far.objective:
            best_so_far = r
    assert result.best is best_so_far and result.best.feasible
    assert result.best.objective < rows[0].objective
    assert result.gains == result.best.gains
    tuned = load_scenario(str(result.tuned_path))
    assert tuned.controller.gamma == result.gains["controller.gamma"]
    assert list(tuned.controller.Kp) == result.gains["controller.Kp"]
    assert tuned.task.duration == 45.0 and tuned.name == "paper-experiment-tuned"
    table = _read_csv(result.trials_path)
    assert [int(r["trial"]) for r in table] == list(range(12))
    assert float(table[0]["objective"]) == pytest.approx(rows[0].objective)


def test_an_interrupted_tune_resumes_to_the_same_trials(monkeypatch, tmp_path):
    _, base = tn.make_spec("paper-experiment")
    gains = tn.base_gains(base)
    whole = _fake_tune(monkeypatch, tmp_path / "whole", _Bowl(gains))
    with pytest.raises(KeyboardInterrupt):  # in the middle of the PID stage
        _fake_tune(monkeypatch, tmp_path / "cut", _Bowl(gains, interrupt_at=6))
    again = _Bowl(gains)
    resumed = _fake_tune(monkeypatch, tmp_path / "cut", again)
    assert again.calls == 12 - 5  # the five finished trials are not rerun
    assert [(r.number, r.params, r.gains) for r in resumed.rows] == [
        (r.number, r.params, r.gains) for r in whole.rows]
    with pytest.raises(InputError, match="holds another tune"):
        _fake_tune(monkeypatch, tmp_path / "cut", _Bowl(gains), trials=13)


# --- one reduced tune of paper-experiment, end to end ------------------------------------
def test_reduced_tune_of_paper_experiment(tmp_path, capsys):
    out = tmp_path / "tune"
    code = main(["tune", "paper-experiment", "--trials", "4", "--duration", "1.5",
                 "--samples", "1", "--set", SHORT[0], "--out", str(out), "--holdout", "1"])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "held-out (1 seeds not used in tuning)" in printed.out
    assert len([line for line in printed.err.splitlines() if line.startswith("trial ")]) == 4
    for name in ("tune.json", "study.log", "trials.csv", "tuned.toml", "summary.json",
                 "holdout.json", "best/metrics.json", "best/force.png", "best/path.png",
                 "report.html"):
        assert (out / name).is_file(), name
    page = (out / "report.html").read_text()
    assert "palpate tune: paper-experiment" in page and page.count("<img") >= 2
    table = _read_csv(out / "trials.csv")
    assert [r["stage"] for r in table] == ["observer", "pid", "kFi", "gamma"]
    objectives = [float(r["objective"]) for r in table]
    best = min(o for o, r in zip(objectives, table, strict=True) if r["feasible"] == "True")
    assert best <= objectives[0]
    assert table[0]["controller.kFi"] == "2.0" and table[0]["observer.poles"] == "-120.0"
    # the tuned scenario loads and runs (shortened, as any scenario)
    tuned = load_scenario(str(out / "tuned.toml"), ["task.duration=1.0"])
    assert tuned.plant.type == "mujoco" and tuned.settle_time_s == 0.5
    assert run_scenario(tuned).ok
    # resuming a finished tune reruns nothing and gives the same table
    before = {p: p.stat().st_mtime_ns for p in (out / "trials").rglob("*.json")}
    again = tn.tune("paper-experiment", trials=4, duration=1.5, samples=1, overrides=SHORT,
                    out=out, figures=False)
    assert {p: p.stat().st_mtime_ns for p in (out / "trials").rglob("*.json")} == before
    assert _read_csv(again.trials_path) == table
