"""The ``palpate explore SCENARIO`` command: explore, map, write the outputs."""

from __future__ import annotations

from pathlib import Path

OUTPUT_KEYS = ("map_rms_distance_m", "rms_map_normal_angle_error_deg", "map_calibration",
               "map_coverage", "explore_probes", "explore_simulated_time_s",
               "explore_end_reason", "explore_mean_band_m")


def write_outputs(out: Path, result, mapped, figures: bool) -> dict:
    """``metrics.json`` (the map's, ``map_coverage`` and the exploration's numbers),
    ``probes.json``, ``timeseries.nc`` (the probes' logs, one after the other), ``map.nc``,
    ``surface.ply`` (and ``map.png``)."""
    from palpate.explore import driver
    from palpate.mapping import pipeline
    from palpate.report import write_netcdf_atomic
    from palpate.run import RunResult, write_json_atomic
    from palpate.status import Status

    metrics = {**driver.explore_metrics(result), **mapped.metrics}
    write_json_atomic(out / "metrics.json", metrics)
    write_json_atomic(out / "probes.json", [p.summary() for p in result.probes])
    first = result.probes[0]
    run = RunResult(first.built, driver.concatenated_log(result.probes), Status.OK,
                    f"explored: {result.reason}")
    write_netcdf_atomic(run, out / "timeseries.nc")
    pipeline.write_outputs(out, mapped, figures)
    return metrics


def cmd_explore(args) -> int:
    """Explore a scenario's object (``[explore]``) and write its map."""
    from threadpoolctl import threadpool_limits

    from palpate.commands import EXIT_SAFE_STOP, free_dir, make_dir
    from palpate.explore import driver
    from palpate.mapping.pipeline import require_map_extra
    from palpate.scenarios import load_scenario

    require_map_extra()
    sc = load_scenario(args.scenario, list(args.set or []))
    driver.explorable(sc)
    out = free_dir(Path(args.out) if args.out else Path("palpate-out") / f"explore-{sc.name}")
    with threadpool_limits(1):
        result = driver.explore(sc, progress=None if args.quiet else print)
        mapped = driver.evaluate(result)
    make_dir(out)
    metrics = write_outputs(out, result, mapped, not args.no_figures)
    print(", ".join(f"{k} = {_short(metrics.get(k))}" for k in OUTPUT_KEYS))
    print(f"wrote {out}/metrics.json, probes.json, timeseries.nc, map.nc, surface.ply")
    return EXIT_SAFE_STOP if metrics["explore_safe_stops"] else 0


def _short(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)
