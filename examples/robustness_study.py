"""Robustness study: model error and initial normal error on the rigid plant, surface friction
on the MuJoCo plant, with summary figures.

1. ``examples/robustness_sweep.toml`` on ``paper-simulation`` (rigid plant): controller model
   error 0-30 % and initial normal error 0-60 deg.
2. If the built-in ``paper-experiment`` exists (MuJoCo plant): Coulomb friction of the
   surface 0-1 with the scenario's own model error (skipped with a note otherwise).
3. ``OUT/robustness.png``: the force and normal-estimation errors against each factor, with
   binned medians; each sweep also writes its own figures in ``OUT/<sweep>/figures``.

Usage::

    python examples/robustness_study.py                     # the file's N, full durations
    python examples/robustness_study.py --samples 4 --duration 0.3 --mujoco-duration 0.2

Rerunning with the same options resumes.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from palpate.scenarios import builtin_names
from palpate.sweep import load_sweep, run_sweep

HERE = Path(__file__).resolve().parent
SWEEP_FILE = HERE / "robustness_sweep.toml"
MUJOCO_BASE = "paper-experiment"
MUJOCO_DURATION_S = 21.0  # the hold and the first circle of the experiment
FRICTION_RANGE = (0.0, 1.0)


def short_overrides(duration: float | None, settle_s: float = 2.0) -> dict[str, float]:
    """``task.duration`` (and a settle time inside it) when a duration is asked for."""
    if duration is None:
        return {}
    return {"task.duration": duration, "settle_time_s": min(settle_s, duration / 4)}


def rigid_sweep(samples: int | None, duration: float | None) -> dict:
    """The sweep file's content with the command-line changes."""
    raw = tomllib.loads(SWEEP_FILE.read_text())
    if samples is not None:
        raw["samples"] = samples
    raw["overrides"] = {**raw.get("overrides", {}), **short_overrides(duration)}
    return raw


def friction_sweep(samples: int, duration: float) -> dict:
    """Surface friction on the MuJoCo plant (the experiment's other realism knobs kept)."""
    return {
        "name": "friction",
        "description": f"{MUJOCO_BASE}: surface friction {FRICTION_RANGE[0]}-{FRICTION_RANGE[1]}",
        "base": MUJOCO_BASE,
        "samples": samples,
        "seed": 2025,
        "overrides": short_overrides(duration),
        "parameters": [{"key": "plant.mujoco.friction", "distribution": "uniform",
                        "low": FRICTION_RANGE[0], "high": FRICTION_RANGE[1]}],
    }


def binned_median(x: np.ndarray, y: np.ndarray, bins: int = 8):
    """Bin centres and the median of ``y`` per bin of ``x`` (empty bins left out)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size == 0:
        return np.zeros(0), np.zeros(0)
    edges = np.linspace(x.min(), x.max() + 1e-12, bins + 1)
    idx = np.digitize(x, edges) - 1
    centres, medians = [], []
    for b in range(bins):
        sel = idx == b
        if sel.any():
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            medians.append(np.median(y[sel]))
    return np.array(centres), np.array(medians)


def plot_study(tables: dict[str, pd.DataFrame], out: Path) -> Path:
    """One figure: the two main errors against every swept factor."""
    panels = [("rigid", "model_error.scale", 100.0, "controller model error [%]"),
              ("rigid", "task.initial_normal_rotation_deg", 1.0, "initial normal error [deg]")]
    if "friction" in tables:
        panels.append(("friction", "plant.mujoco.friction", 1.0, "surface friction μ"))
    metrics = [("rms_force_error_N", "RMS force error [N]"),
               ("final_normal_angle_error_deg", "final normal error [deg]")]
    fig, axes = plt.subplots(len(metrics), len(panels), figsize=(4.2 * len(panels), 6.4),
                             squeeze=False)
    for j, (sweep, column, scale, label) in enumerate(panels):
        df = tables[sweep]
        ran = df[df["status"] != "failed"]
        for i, (metric, ylabel) in enumerate(metrics):
            ax = axes[i][j]
            if metric not in ran or column not in ran:
                ax.set_visible(False)
                continue
            x = ran[column].to_numpy(float) * scale
            y = ran[metric].to_numpy(float)
            stopped = (ran["status"] == "stopped").to_numpy()
            ax.scatter(x[~stopped], y[~stopped], s=6, alpha=0.5, label="ok")
            if stopped.any():
                ax.scatter(x[stopped], y[stopped], s=10, marker="x", color="tab:red",
                           label="stopped early")
            cx, my = binned_median(x, y)
            ax.plot(cx, my, color="black", lw=1.5, label="binned median")
            ax.set_xlabel(label)
            ax.set_ylabel(ylabel)
            ax.legend(fontsize=7)
    fig.suptitle("palpate robustness study")
    fig.tight_layout()
    path = out / "robustness.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def describe(name: str, df: pd.DataFrame) -> None:
    """Print the status counts and the quantiles of the main errors."""
    counts = df["status"].value_counts().to_dict()
    print(f"{name}: {len(df)} runs, {counts}")
    for metric in ("rms_force_error_N", "final_normal_angle_error_deg"):
        if metric in df:
            v = df[metric].dropna()
            if len(v):
                q = np.quantile(v, [0.5, 0.9, 1.0])
                print(f"  {metric}: median {q[0]:.4g}, 90 % {q[1]:.4g}, max {q[2]:.4g}")


def main(argv: list[str] | None = None) -> int:
    """Run the study; returns the exit code."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, help="runs of the rigid sweep (default: the file's)")
    p.add_argument("--duration", type=float, help="task.duration of the rigid runs [s]")
    p.add_argument("--mujoco-samples", type=int,
                   help="runs of the friction sweep (default: samples / 10, at least 2)")
    p.add_argument("--mujoco-duration", type=float, default=MUJOCO_DURATION_S,
                   help=f"task.duration of the MuJoCo runs [s] (default {MUJOCO_DURATION_S})")
    p.add_argument("--out", default="palpate-out/robustness-study", help="output folder")
    p.add_argument("--workers", type=int, help="parallel runs (default: every core)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    rigid_raw = rigid_sweep(args.samples, args.duration)
    spec, base = load_sweep(rigid_raw, origin=str(SWEEP_FILE))
    summary = run_sweep(spec, out / "rigid", base=base, workers=args.workers,
                        backend=args.backend)
    tables = {"rigid": pd.read_parquet(summary.table)}
    describe("rigid", tables["rigid"])

    if MUJOCO_BASE in builtin_names():
        n = args.mujoco_samples or max(2, math.ceil(spec.samples / 10))
        fspec, fbase = load_sweep(friction_sweep(n, args.mujoco_duration), origin="friction")
        fsummary = run_sweep(fspec, out / "friction", base=fbase, workers=args.workers,
                             backend=args.backend)
        tables["friction"] = pd.read_parquet(fsummary.table)
        describe("friction", tables["friction"])
    else:
        print(f"skipped the friction sweep: no built-in {MUJOCO_BASE!r} scenario "
              f"(available: {', '.join(builtin_names())})")
    print(f"wrote {plot_study(tables, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
