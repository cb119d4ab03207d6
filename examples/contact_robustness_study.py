"""Contact robustness study: the robust start-up against the paper's (docs/contact.md).

Runs every ``[[cells]]`` sweep of ``examples/contact_robustness_sweep.toml`` (each into
``OUT/<cell>``, resumable), then prints and writes (``OUT/summary.json``,
``OUT/contact_robustness.png``):

* per cell: runs, runs rejected at build (with their reasons), runs that keep contact
  (acquired, status ok and ``contact_losses`` = 0), runs that never acquire, runs whose
  losses all end within 1 s;
* on the rigid plant without model error, over the runs that acquired the surface: the
  worst RMS of λ − λ_d after ``time_to_force_settle_s``, relative to λ_d, and the runs
  over 2 % (a run that never settles counts as over);
* the fraction of runs keeping contact per value of every swept factor, for both start-ups
  on the cells they share (in contact at t0).

Usage::

    python examples/contact_robustness_study.py --out palpate-out/contact-robustness
    python examples/contact_robustness_study.py --values 1 --duration 3 --out /tmp/quick
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from palpate.sweep import run_sweep
from palpate.sweep.store import load_results

HERE = Path(__file__).resolve().parent
SWEEP_FILE = HERE / "contact_robustness_sweep.toml"
RECOVERY_S = 1.0


def cells(values: int | None, duration: float | None,
          overrides: dict[str, object] | None = None, path: Path = SWEEP_FILE) -> list[dict]:
    """The sweep file's cells, each grid cut to its first ``values`` values and the runs
    to ``duration`` seconds when asked (a reduced study, e.g. for CI), with the scenario
    ``overrides`` added to every cell (a variant of the study)."""
    out = []
    for cell in tomllib.loads(path.read_text())["cells"]:
        cell = dict(cell)
        cell["overrides"] = {**cell["overrides"], **(overrides or {})}
        if values is not None:
            cell["parameters"] = [{**p, "values": p["values"][:values]}
                                  for p in cell["parameters"]]
        if duration is not None:
            cell["overrides"] = {**cell["overrides"], "task.duration": duration,
                                 "settle_time_s": duration / 4}
        out.append(cell)
    return out


def _column(table: pd.DataFrame, name: str) -> pd.Series:
    """A swept surface field: ``param.surface.*`` where the runs' metrics also have a
    ``surface``, ``surface.*`` for the runs rejected at build (no metrics)."""
    both = [table[c] for c in (f"param.{name}", name) if c in table]
    out = pd.Series(np.nan, index=table.index, dtype=object)
    for column in both:
        out = out.where(out.notna(), column)
    return out


def _surface_labels(table: pd.DataFrame) -> pd.Series:
    """``circle``, ``plane 0°``, ``plane 30°``, ``sine_wave``, ``sphere`` per run."""
    kind = _column(table, "surface.type").astype(str)
    nx = _column(table, "surface.normal_0").astype(float).fillna(0.0).to_numpy()
    ny = _column(table, "surface.normal_1").astype(float).fillna(1.0).to_numpy()
    nz = _column(table, "surface.normal_2").astype(float).fillna(0.0).to_numpy()
    tilt = np.degrees(np.arctan2(np.abs(nx), np.maximum(np.abs(ny), np.abs(nz)))).round()
    return kind.where(kind != "plane", "plane " + pd.Series(tilt, index=table.index)
                      .astype(int).astype(str) + "°")


def factor_columns(cell: dict, table: pd.DataFrame) -> list[str]:
    """The table's columns of the swept factors (a surface table becomes its type)."""
    names = []
    for p in cell["parameters"]:
        key = p["key"]
        if key == "surface":  # a surface table: its kind, a plane's tilt from vertical
            table["surface_kind"] = _surface_labels(table)
            names.append("surface_kind")
        elif key in table:
            names.append(key)
        elif key == "task.force" and "task.force_0_2" in table:  # a constant λ_d [N]
            table["lambda_d_N"] = table["task.force_0_2"]
            names.append("lambda_d_N")
        else:  # a list value is expanded as key_0, key_1, ...
            parts = [c for c in table.columns if c.startswith(f"{key}_")]
            if parts:
                table[key] = table[parts].round(3).astype(str).agg(", ".join, axis=1)
                names.append(key)
    return names


def kept(table: pd.DataFrame) -> pd.Series:
    """Runs that acquired the surface and reached their end without an unplanned contact
    loss."""
    losses = table.get("contact_losses", pd.Series(np.nan, index=table.index))
    acquired = table.get("acquisitions", pd.Series(np.nan, index=table.index))
    return (table["status"] == "ok") & (losses.fillna(1) == 0) & (acquired.fillna(0) >= 1)


def summarize(cell: dict, table: pd.DataFrame) -> dict:
    """The counts of one cell (see the module docstring)."""
    rejected = table["status"] == "failed"
    ran = table[~rejected]
    ok = kept(ran)
    lost = ran[(ran["status"] == "ok") & (ran.get("contact_losses", 0) > 0)]
    longest = lost.get("longest_contact_loss_s", pd.Series(dtype=float))
    recovered = int((longest.fillna(np.inf) <= RECOVERY_S).sum())
    summary = {"runs": len(table), "rejected": int(rejected.sum()),
               "rejected_reasons": sorted(set(table.loc[rejected, "message"].astype(str))),
               "ran": len(ran), "kept_contact": int(ok.sum()),
               "never_acquired": int((ran.get("acquisitions", 0) == 0).sum()),
               "kept_fraction": float(ok.mean()) if len(ran) else float("nan"),
               "lost_and_recovered_within_1s": recovered,
               "lost_not_recovered": int(len(lost) - recovered),
               "stopped": int((ran["status"] == "stopped").sum())}
    rigid = ran[(ran.get("plant") == "rigid") & (ran.get("model_error.scale", 0.0) == 0.0)
                & (ran.get("acquisitions", 0) >= 1)]
    if len(rigid) and "rms_force_error_after_settle_rel" in rigid:
        rel = rigid["rms_force_error_after_settle_rel"].to_numpy(float)
        summary["worst_rms_force_error_after_settle_rel"] = float(np.nanmax(rel)) \
            if np.isfinite(rel).any() else None
        # of the runs that acquired the surface; a run that never settles counts as over
        summary["runs_over_2pct_after_settle"] = int(np.sum(~(rel <= 0.02)))
        summary["runs_never_settled"] = int(np.sum(np.isnan(rel)))
    return summary


def plot(tables: dict[str, pd.DataFrame], factors: dict[str, list[str]], out: Path) -> Path:
    """Fraction of the runs (rejected ones left out) keeping contact per factor value, both
    start-ups side by side on the in-contact runs, and the robust one per start distance."""
    pairs = [("crs-robust", "crs-paper"), ("touch-robust", "touch-paper")]
    rows = [(r, p) for r, p in pairs if r in tables and p in tables]
    width = max(len(factors[r]) for r, _ in rows) if rows else 1
    fig, axes = plt.subplots(max(len(rows), 1), width, figsize=(3.4 * width, 3.0 * len(rows)),
                             squeeze=False)
    ran = {name: table[table["status"] != "failed"] for name, table in tables.items()}
    for i, (robust, paper) in enumerate(rows):
        in_contact = ran[robust]
        if "task.start_distance" in in_contact:
            in_contact = in_contact[in_contact["task.start_distance"] == 0.0]
        for j, column in enumerate(factors[robust]):
            ax = axes[i][j]
            if column == "task.start_distance":
                frac = kept(ran[robust]).groupby(ran[robust][column]).mean()
                ax.bar(np.arange(len(frac)), frac.to_numpy(), color="tab:blue",
                       label="robust")
                ax.set_xticks(np.arange(len(frac)), [str(v) for v in frac.index], fontsize=7)
            else:
                for k, (name, table, color) in enumerate(
                        [("robust", in_contact, "tab:blue"),
                         ("paper", ran[paper], "tab:orange")]):
                    frac = kept(table).groupby(table[column]).mean()
                    x = np.arange(len(frac))
                    ax.bar(x + 0.4 * k - 0.2, frac.to_numpy(), 0.4, color=color, label=name)
                    ax.set_xticks(x, [str(v)[:14] for v in frac.index], fontsize=7,
                                  rotation=20)
            ax.set_ylim(0, 1.05)
            ax.set_title(f"{robust.split('-')[0]}: {column}", fontsize=8)
            ax.set_ylabel("kept contact")
            ax.legend(fontsize=6)
        for j in range(len(factors[robust]), width):
            axes[i][j].set_visible(False)
    fig.tight_layout()
    path = out / "contact_robustness.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("palpate-out/contact-robustness"))
    parser.add_argument("--values", type=int, default=None,
                        help="keep the first VALUES values of every grid (reduced study)")
    parser.add_argument("--duration", type=float, default=None, help="seconds per run")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--cells", nargs="*", default=None, help="only these cells")
    parser.add_argument("--file", type=Path, default=SWEEP_FILE,
                        help="the sweep file (contact_robustness_sweep_friction.toml: mu 0.2)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a scenario override added to every cell (TOML value)")
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key.strip()] = tomllib.loads(f"v = {value}")["v"]
    args.out.mkdir(parents=True, exist_ok=True)
    tables, factors, summary = {}, {}, {}
    for cell in cells(args.values, args.duration, overrides, args.file):
        name = cell["name"]
        if args.cells is not None and name not in args.cells:
            continue
        base = cell["base"]
        run_sweep({k: v for k, v in cell.items()}, args.out / name, base=base,
                  workers=args.workers, progress=False, figures=False)
        table = load_results(args.out / name)
        factors[name] = factor_columns(cell, table)
        tables[name] = table
        summary[name] = summarize(cell, table)
        print(f"{name}: {json.dumps(summary[name])}")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    if any(p in tables for p in ("crs-paper", "touch-paper")):  # the figure pairs start-ups
        print(f"figure: {plot(tables, factors, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
