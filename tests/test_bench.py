"""``palpate bench --quick``: runs and writes every measurement (no timing assertions).

The quick benchmark includes one cold start of ``palpate run`` with an empty numba cache,
which compiles every kernel (about a minute or two), hence the ``slow`` mark.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from palpate import bench


@pytest.mark.slow
def test_bench_quick_writes_every_key(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "palpate.cli", "bench", "--quick", "--json",
                           str(out)], capture_output=True, text=True, timeout=1200, check=False)
    assert proc.returncode == 0, proc.stderr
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
    assert "speedup_vs_reference" in proc.stdout  # the printed table


def test_measure_returns_one_time_per_repeat():
    calls = []
    times = bench.measure(lambda: calls.append(1), warmup=2, repeats=3)
    assert len(calls) == 5
    assert times.shape == (3,)
    assert (times >= 0).all()
