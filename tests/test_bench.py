"""``palpate bench --quick``: runs and writes every measurement (no timing assertions).

The quick benchmark's cold start (``palpate run`` on an empty numba cache) is stubbed
here: it compiles every kernel again in a fresh interpreter (a minute or two).
"""

from __future__ import annotations

import json
import math

import pytest

from palpate import bench, cli


@pytest.mark.slow
def test_bench_quick_writes_every_key(tmp_path, monkeypatch, capsys):
    """``palpate bench --quick --json`` in this process, its cold starts stubbed: each is a
    fresh interpreter compiling on an empty cache (about a minute on CI's two cores), timed
    by hand with ``palpate bench`` (README, Performance), not here."""
    monkeypatch.setattr(bench, "_cold_start", lambda duration, env, workdir, tag: 1.0)
    monkeypatch.setenv("COLUMNS", "240")  # the printed table unwrapped
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--quick", "--json", str(out)]) == 0
    stdout = capsys.readouterr().out
    report = json.loads(out.read_text())
    results = report["results"]
    # the Panda's closed loop waits for its scenario (bench.PANDA_SCENARIO), with a note
    assert set(results) | set(report["skipped"]) == set(bench.UNITS)
    assert set(report["skipped"]) <= {"panda.rollout_us_per_step",
                                      "rollout_over_mujoco.panda_contact",
                                      "panda.mujoco_contact_us_per_step"}
    if report["skipped"]:
        assert report["notes"]["panda_rollout"].startswith("skipped: ")
    for key, value in results.items():
        assert isinstance(value, float | int), key
        assert math.isfinite(value) and value > 0, (key, value)
    assert set(report["units"]) == set(results)
    assert report["meta"]["quick"] is True
    assert "speedup_vs_reference" in stdout  # the printed table
    meta = report["meta"]
    assert meta["host"]["cores"] >= 1 and len(meta["load_after"]) == 3
    assert "reference mj_step" in stdout and meta["host"]["cpu_model"] in stdout


def test_the_report_carries_the_machine_its_load_and_a_speed_reference():
    m = bench.machine()
    assert m["cpu_model"] and m["cores"] >= m["usable_cores"] >= 1
    us = bench.mj_step_reference_us(steps=200, repeats=3)
    assert 0.1 < us < 1e4  # one step of a 4-joint arm and a box: microseconds
    meta = {"host": m, "load_before": [1.0, 2.0, 3.0], "load_after": [1.5, 2.0, 3.0],
            "mj_step_us_before": us, "mj_step_us_after": 2 * us}
    line = bench.machine_line(meta)
    assert m["cpu_model"] in line and "[1.5, 2.0, 3.0] after" in line and f"{us:.3g} µs" in line


def test_measure_returns_one_time_per_repeat():
    calls = []
    times = bench.measure(lambda: calls.append(1), warmup=2, repeats=3)
    assert len(calls) == 5
    assert times.shape == (3,)
    assert (times >= 0).all()


def test_only_picks_sections_in_their_order_and_names_the_allowed_ones():
    from palpate.errors import InputError

    picked = bench.sections_named("cold-start, controller")
    assert picked == (bench.bench_controller, bench.bench_cold_start)
    assert bench.sections_named(None) == bench.SECTIONS
    with pytest.raises(InputError, match=r"--only: unknown section rollouts; allowed: .*rollout"):
        bench.sections_named("rollouts,controller")
