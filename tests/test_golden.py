"""The two paper scenarios reproduce the committed metrics (tests/golden/*.json).

The golden files were written by the code before the one-loop rewrite (issue 10); the
rigid paper-simulation must match them to 1e-6 relative, the MuJoCo paper-experiment
(quantized readings, sensitive to round-off) to 1 %.

One metric of the rigid plant is round-off itself: ``max_constraint_violation_m``, the
largest ``|φ|`` after the plant's projection onto the surface, 1.5e-16 m in the golden file
(11 units in the last place of a 0.1 m radius). Any change in the order of the plant's
floating-point operations moves it by a few units (the planar arm's kernels, session 9:
1.5e-16 to 1.2e-16 m), so it is held to round-off, ``ROUND_OFF_M``, instead of to its digits;
the projection's job is to keep it there.
"""

import json
from pathlib import Path

import pytest

from palpate.run import run_scenario
from palpate.scenarios import load_scenario

GOLDEN = Path(__file__).parent / "golden"
SKIP = {"wall_time_s", "palpate_version"}
ROUND_OFF = "max_constraint_violation_m"
ROUND_OFF_M = 1e-15  # |φ| [m] that is round-off for the paper's workspace (≈ 70 ulp of 0.1 m)


def _compare(metrics: dict, golden: dict, rtol: float) -> list[str]:
    bad = []
    for key, want in golden.items():
        got = metrics.get(key)
        if key == ROUND_OFF and want < ROUND_OFF_M:
            if not (isinstance(got, float) and 0.0 <= got < ROUND_OFF_M):
                bad.append(f"{key}: {got} is not round-off (< {ROUND_OFF_M:g} m)")
        elif isinstance(want, float):
            if not (isinstance(got, float) and abs(got - want) <= rtol * max(abs(want), 1e-12)):
                bad.append(f"{key}: {got} != {want}")
        elif isinstance(want, list) and want and isinstance(want[0], float):
            if not (len(got) == len(want)
                    and all(abs(g - w) <= rtol * max(abs(w), 1e-12)
                            for g, w in zip(got, want, strict=True))):
                bad.append(f"{key}: {got} != {want}")
        elif got != want:
            bad.append(f"{key}: {got!r} != {want!r}")
    return bad


@pytest.mark.parametrize(("name", "rtol"), [("paper-simulation", 1e-6),
                                            ("paper-experiment", 1e-2)])
def test_paper_scenarios_match_their_golden_metrics(name, rtol):
    golden = json.loads((GOLDEN / f"{name}.json").read_text())
    metrics = run_scenario(load_scenario(name)).metrics
    assert set(golden) <= set(metrics) - SKIP
    assert _compare(metrics, golden, rtol) == []
