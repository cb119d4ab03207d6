"""Identification on paper-experiment over seeds: the force errors with and without it.

For every seed (each draws its own ±10 % model error of the controller), ``palpate
identify`` on the scenario's MuJoCo plant, then the scenario run twice: with the nominal
(perturbed) model and with the identified one (``controller.model_file``). Writes
``summary.json`` and each seed's model and report into ``--out``, prints the table of
docs/identification.md::

    python examples/identification_study.py --out palpate-out/identification-study
    python examples/identification_study.py --seeds 1 --duration 3 --task-duration 3  # CI
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from palpate.identify import DEFAULT_DURATION_S, identify, write_results
from palpate.run import run_scenario, write_json_atomic
from palpate.scenarios import load_scenario

SCENARIO = "paper-experiment"
LAMBDA_D = 1.0  # N, the scenario's desired force
KEYS = ("rms_force_error_N", "rms_force_estimation_error_N")


def study_seed(seed: int, duration: float, task: list[str], out: Path) -> dict:
    """Identify and run one seed; its row of the summary."""
    sc = load_scenario(SCENARIO, [f"seed={seed}", *task])
    ident = identify(sc, duration=duration)
    model, _ = write_results(ident, out / f"seed-{seed}")
    nominal = run_scenario(sc).metrics
    identified = run_scenario(load_scenario(
        SCENARIO, [f"seed={seed}", *task, f"controller.model_file='{model}'"])).metrics
    report = ident.report
    return {"seed": seed,
            **{f"{key}_nominal": nominal[key] for key in KEYS},
            **{f"{key}_identified": identified[key] for key in KEYS},
            "gravity_error_rel_nominal": max(report["nominal"]["gravity_torque_error_rel"]),
            "gravity_error_rel_identified": max(
                report["identified"]["gravity_torque_error_rel"]),
            "mass_matrix_error_rel_nominal": report["nominal"]["mass_matrix_error_rel"],
            "mass_matrix_error_rel_identified": report["identified"]["mass_matrix_error_rel"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8, help="seeds 0 .. N-1 (default 8)")
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION_S,
                        help="excitation length [s]")
    parser.add_argument("--task-duration", type=float, default=None,
                        help="shorten the scenario's runs to this many seconds")
    parser.add_argument("--out", type=Path, default=Path("palpate-out/identification-study"))
    args = parser.parse_args()
    task = []
    if args.task_duration is not None:
        settle = min(2.0, 0.5 * args.task_duration)
        task = [f"task.duration={args.task_duration}", f"settle_time_s={settle}"]
    rows = [study_seed(seed, args.duration, task, args.out) for seed in range(args.seeds)]
    mean = {key: float(np.mean([row[key] for row in rows])) for key in rows[0] if key != "seed"}
    write_json_atomic(args.out / "summary.json", {"rows": rows, "mean": mean})
    print(f"{'seed':>4} {'force err nom / id [% of λ_d]':>30} {'estimation err nom / id':>26}")
    for row in [*rows, {"seed": "mean", **mean}]:
        print(f"{row['seed']:>4} {100 * row['rms_force_error_N_nominal'] / LAMBDA_D:14.2f} / "
              f"{100 * row['rms_force_error_N_identified'] / LAMBDA_D:5.2f} "
              f"{100 * row['rms_force_estimation_error_N_nominal'] / LAMBDA_D:17.2f} / "
              f"{100 * row['rms_force_estimation_error_N_identified'] / LAMBDA_D:5.2f}")


if __name__ == "__main__":
    main()
