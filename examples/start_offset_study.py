"""A start off the planned pose, not told to the controller: issue 21's check, in one table.

For each scenario, the normal start (the plant at ``start_pose``), the fixed offset of the
issue (0.3 rad on the last joint of ur5-polish and panda-sphere, 0.1 rad on the last joint,
the third, of approach-and-slide) and ``--draws`` seeded draws of up to ``--max-rad`` per
joint (``plant.start_offset_rad``). A draw that puts the tool inside the surface is an input
error of the scenario; it is drawn again (counted in ``redrawn``). Every run passes when
``contact_losses`` = 0, ``stop_reason`` is null and ``rms_force_error_after_settle_rel``
is within ``--tolerance`` of the normal start's. Writes ``summary.json`` into ``--out``::

    python examples/start_offset_study.py --out palpate-out/start-offset-study
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from palpate.errors import InputError
from palpate.run import run_scenario, write_json_atomic
from palpate.scenarios import load_scenario

FIXED = {"ur5-polish": (5, 0.3), "panda-sphere": (6, 0.3), "approach-and-slide": (2, 0.1)}
"""Per scenario: its last joint and the offset [rad] of the issue's fixed case."""

KEY = "rms_force_error_after_settle_rel"


def _row(name: str, label: str, offset: list[float], metrics: dict, base: float | None,
         tolerance: float) -> dict:
    rms = metrics[KEY]
    ok = (metrics["contact_losses"] == 0 and metrics["stop_reason"] is None
          and base is not None and rms is not None and abs(rms - base) <= tolerance)
    return {"scenario": name, "case": label, "offset_rad": offset, KEY: rms,
            "contact_losses": metrics["contact_losses"], "stop_reason": metrics["stop_reason"],
            "passed": bool(ok)}


def study(name: str, n_draws: int, max_rad: float, tolerance: float, seed: int) -> list[dict]:
    """The rows of one scenario: normal start, fixed offset, then the draws."""
    normal = run_scenario(load_scenario(name)).metrics
    base = normal[KEY]
    rows = [_row(name, "normal", [], normal, base, tolerance)]
    joint, value = FIXED[name]  # the last joint: joint + 1 joints in all
    fixed = [0.0] * (joint + 1)
    fixed[joint] = value
    rows.append(_row(name, "fixed", fixed,
                     run_scenario(load_scenario(name, [f"plant.start_offset_rad={fixed}"])).metrics,
                     base, tolerance))
    rng = np.random.default_rng(seed)
    drawn = redrawn = 0
    while drawn < n_draws:
        offset = [round(float(v), 4) for v in rng.uniform(-max_rad, max_rad, joint + 1)]
        try:
            sc = load_scenario(name, [f"plant.start_offset_rad={offset}"])
            metrics = run_scenario(sc).metrics
        except InputError:
            redrawn += 1
            continue
        rows.append(_row(name, f"draw {drawn}", offset, metrics, base, tolerance))
        drawn += 1
    rows[0]["redrawn"] = redrawn
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(FIXED), choices=list(FIXED))
    parser.add_argument("--draws", type=int, default=10, help="seeded draws per scenario")
    parser.add_argument("--max-rad", type=float, default=0.05, help="largest offset per joint")
    parser.add_argument("--tolerance", type=float, default=0.005,
                        help=f"allowed change of {KEY} against the normal start")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("palpate-out/start-offset-study"))
    args = parser.parse_args()
    rows = []
    for name in args.scenarios:
        rows += study(name, args.draws, args.max_rad, args.tolerance, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "summary.json", {"rows": rows})
    print(f"{'scenario':20s} {'case':8s} {KEY:>34s} losses stop  passed  offset [rad]")
    for r in rows:
        rms = "-" if r[KEY] is None else f"{r[KEY]:.4f}"
        print(f"{r['scenario']:20s} {r['case']:8s} {rms:>34s} {r['contact_losses']:6d} "
              f"{r['stop_reason']!s:5s} {r['passed']!s:6s}  {r['offset_rad']}")
    failed = [r for r in rows if not r["passed"]]
    print(f"{len(rows) - len(failed)} of {len(rows)} runs passed")


if __name__ == "__main__":
    main()
