"""The ``palpate`` command line.

User mistakes (bad scenario values, unknown names, unreachable targets: every
:class:`palpate.errors.InputError`) print one line ``palpate: error: ...`` and exit with
code 2, without a traceback; ``PALPATE_DEBUG=1`` re-raises them. Any other exception is a
bug and shows its traceback. A run that stops early (divergence, lost contact) still
writes what it computed and exits with code 3; a run that ends in a safe stop of the
supervisor (``palpate.control.supervisor``: brakes engaged, ``stop_reason`` in the metrics)
writes it as well and exits with code 4. ``--report`` (``run``, ``sweep``) and
``palpate report DIR`` write the folder's self-contained ``report.html``
(:mod:`palpate.html_report`).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from palpate.commands import (
    EXIT_BROKEN_PIPE,
    EXIT_SAFE_STOP,
    EXIT_STOPPED,
    EXIT_USAGE,
    command_line,
    free_dir,
    make_dir,
)
from palpate.errors import InputError


def cmd_run(args) -> int:
    """Run a scenario, print a summary table, write metrics, time series and figures."""
    from rich.console import Console
    from rich.table import Table

    from palpate.compile_notice import StatusLine
    from palpate.report import write_netcdf_atomic
    from palpate.run import run_scenario, write_json_atomic
    from palpate.scenarios import load_scenario

    overrides = list(args.set or [])
    if args.plant:
        overrides.append(f'plant.type="{args.plant}"')
    sc = load_scenario(args.scenario, overrides)
    if args.map:  # before the run: a robot the map cannot take is refused up front
        from palpate.mapping.samples import check_mappable

        check_mappable(sc)
    out = free_dir(Path(args.out) if args.out else Path("palpate-out") / sc.name)
    with StatusLine(f"running {sc.name} on the {sc.plant.type} plant") as status:
        result = run_scenario(sc, parallel_compile=True, on_compile=status.compiling)
    make_dir(out)
    write_json_atomic(out / "metrics.json", result.metrics)
    write_netcdf_atomic(result, out / "timeseries.nc")
    figures = [] if args.no_figures else result.plot(out)
    if args.animate:
        from palpate.animate import animate

        figures.append(animate(result, out / "animation.gif"))
    table = Table(title=f"{sc.name}: {result.message}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key in ("rms_position_error_m", "rms_force_error_N", "rms_force_estimation_error_N",
                "final_normal_angle_error_deg", "max_normal_angle_error_deg",
                "rms_velocity_estimation_error", "min_contact_force_N", "lost_contact",
                "stop_reason", "wall_time_s"):
        value = result.metrics.get(key)
        table.add_row(key, f"{value:.4g}" if isinstance(value, float) else str(value))
    Console().print(table)
    print(f"wrote {out}/metrics.json, timeseries.nc and {len(figures)} figures")
    if args.map:
        from palpate.mapping.pipeline import map_result

        _print_map(map_result(result, out, figures=not args.no_figures).metrics, out)
    if args.report:
        from palpate.html_report import write_report

        print(f"wrote {write_report(out, command=command_line(args))}")
    if result.ok:
        return 0
    return EXIT_SAFE_STOP if result.status.is_safe_stop else EXIT_STOPPED


def _print_map(metrics: dict, out: Path) -> None:
    keys = ("map_rms_distance_m", "rms_map_normal_angle_error_deg", "map_calibration",
            "map_samples", "map_time_s")
    print("map: " + ", ".join(f"{k} = {_short(metrics.get(k))}" for k in keys))
    print(f"wrote {out}/map.nc, surface.ply and the map metrics into metrics.json")


def _short(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def cmd_map(args) -> int:
    """Map a written run: ``map.nc``, ``surface.ply``, ``map.png``, metrics."""
    from palpate.mapping.pipeline import map_folder

    folder = Path(args.folder)
    _print_map(map_folder(folder, figures=not args.no_figures).metrics, folder)
    return 0


def cmd_report(args) -> int:
    """Write ``report.html`` for an existing run, sweep or compare folder."""
    import palpate.compare
    import palpate.identify
    import palpate.tune  # noqa: F401
    from palpate.html_report import write_report

    print(f"wrote {write_report(args.folder, command=command_line(args))}")
    return 0


def cmd_scenarios(args) -> int:
    """List the built-in scenarios."""
    from palpate.scenarios import builtin_names, load_scenario

    for name in builtin_names():
        print(f"{name:24s} {load_scenario(name).description}")
    return 0


def cmd_robot(args) -> int:
    """``robot info NAME`` and ``robot export NAME --urdf FILE --mjcf FILE``."""
    import numpy as np

    from palpate.robots import load

    robot = load(args.name)
    if args.action == "info":
        np.set_printoptions(precision=6, suppress=True)
        task = ", ".join(robot.task_names) or "none (dynamics, tool frame, 6xn Jacobian)"
        print(f"{robot.name}: n = {robot.n}, task = {task}")
        print(f"joints: {', '.join(robot.joint_names)}")
        print(f"home [rad]: {robot.home}; tool point at home [m]: "
              f"{robot.tip_position(robot.home)}")
        print(f"masses [kg]: {robot.params.mass}")
        print(f"armature [kg m^2]: {robot.armature}")
        print(f"damping [N m s/rad]: {robot.damping}")
        print(f"gravity [m/s^2]: {robot.gravity_vector}")
        print(f"position limits [rad]: {robot.position_limits.tolist()}")
        if robot.export_limits is not None:
            print(f"URDF export limits [rad]: {robot.export_limits.tolist()}")
        print(f"velocity limits [rad/s]: {robot.velocity_limits}")
        print(f"torque limits [N m]: {robot.torque_limits}")
        print(f"H(home):\n{robot.mass_matrix(robot.home)}")
        for key, text in robot.provenance.items():
            print(f"  {key}: {text}")
        return 0
    if not (args.urdf or args.mjcf):
        raise InputError("robot export: give --urdf FILE and/or --mjcf FILE")
    for option, path, text in (("--urdf", args.urdf, robot.to_urdf),
                               ("--mjcf", args.mjcf, robot.to_mjcf)):
        if path:
            try:
                Path(path).write_text(text())
            except OSError as err:
                raise InputError(f"{option} {path!r}: cannot write ({err.strerror or err})"
                                 ) from None
    if args.urdf:
        from palpate.robots.export import urdf_warnings

        for line in urdf_warnings(robot):
            print(f"warning: {line}", file=sys.stderr)
    return 0


def cmd_identify(args) -> int:
    """Identify the controller's model of a scenario: print the errors, write the model
    file and the report."""
    from rich.console import Console

    from palpate.compile_notice import StatusLine
    from palpate.identify import identify, summary_table, write_results
    from palpate.scenarios import load_scenario

    sc = load_scenario(args.scenario, list(args.set or []))
    out = free_dir(Path(args.out) if args.out else Path("palpate-out") / f"identify-{sc.name}")
    with StatusLine(f"identifying {sc.name} on the {sc.plant.type} plant") as status:
        options = {key: getattr(args, key) for key in ("duration", "amplitude",
                                                       "start_distance")}
        ident = identify(sc, **{k: v for k, v in options.items() if v is not None},
                         on_compile=status.compiling)
    make_dir(out)
    model, report = write_results(ident, out)
    Console().print(summary_table(ident))
    from palpate.html_report import write_report

    page = write_report(out, command=command_line(args))
    print(f"wrote {report}, {page} and {model}; use it with "
          f"--set controller.model_file='{model}'")
    return 0


def parser() -> argparse.ArgumentParser:
    """The argument parser of the ``palpate`` command."""
    p = argparse.ArgumentParser(prog="palpate", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario (built-in name or TOML file)")
    run.add_argument("scenario", nargs="?", default="paper-simulation")
    run.add_argument("--out", help="output directory (default palpate-out/NAME/)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a scenario value, e.g. controller.gamma=0.3")
    run.add_argument("--plant", help="override plant.type (a plant of palpate.sim.PLANTS: "
                     "rigid, mujoco)")
    run.add_argument("--no-figures", action="store_true", help="skip the figures")
    run.add_argument("--animate", action="store_true", help="also write an animation")
    run.add_argument("--report", action="store_true",
                     help="also write report.html (self-contained HTML report)")
    run.add_argument("--map", action="store_true",
                     help="also map the touched surface (palpate map; docs/mapping.md)")
    run.set_defaults(func=cmd_run)
    mp = sub.add_parser("map", help="map the surface a run touched: map.nc, surface.ply "
                        "(docs/mapping.md)")
    mp.add_argument("folder", help="an output folder of palpate run")
    mp.add_argument("--no-figures", action="store_true", help="skip map.png")
    mp.set_defaults(func=cmd_map)
    ex = sub.add_parser("explore", help="explore a scenario's unknown object by touch and "
                        "map it ([explore] table; docs/mapping.md)")
    ex.add_argument("scenario", help="built-in scenario name or TOML file")
    ex.add_argument("--out", help="output directory (default palpate-out/explore-NAME/)")
    ex.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a scenario value, e.g. seed=3")
    ex.add_argument("--no-figures", action="store_true", help="skip map.png")
    ex.add_argument("--quiet", action="store_true", help="no line per probe")
    ex.set_defaults(func=lambda a: __import__("palpate.explore.command").explore.command
                    .cmd_explore(a))
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=cmd_scenarios)
    rb = sub.add_parser("robot", help="robot model information and export")
    rb.add_argument("action", choices=["info", "export"])
    rb.add_argument("name")
    rb.add_argument("--urdf")
    rb.add_argument("--mjcf")
    rb.set_defaults(func=cmd_robot)
    sw = sub.add_parser("sweep", help="run or resume a parameter sweep (TOML sweep file)")
    sw.add_argument("sweep_file", help="sweep TOML file (see docs/sweeps.md)")
    sw.add_argument("--out", help="output directory (default palpate-out/sweep-NAME/); "
                    "rerunning into it resumes")
    sw.add_argument("--workers", type=int, help="parallel runs (default: every core)")
    sw.add_argument("--backend", choices=["local", "ray"], default="local")
    sw.add_argument("--address", help="Ray cluster address (default: a local cluster)")
    sw.add_argument("--timeseries", action="store_true", help="also write NetCDF per run")
    sw.add_argument("--no-figures", action="store_true", help="skip the summary figures")
    sw.add_argument("--report", action="store_true",
                    help="also write report.html (self-contained HTML report)")
    sw.set_defaults(func=lambda a: __import__("palpate.sweep").sweep.cmd_sweep(a))
    ident = sub.add_parser("identify", help="identify the controller's model from a "
                           "free-motion excitation (joint readings and torques only)")
    ident.add_argument("scenario", help="built-in name or TOML file")
    ident.add_argument("--out", help="output directory (default palpate-out/identify-NAME/)")
    ident.add_argument("--duration", type=float, help="excitation length [s] (default 20)")
    ident.add_argument("--amplitude", type=float,
                       help="largest joint excursion of the excitation [rad] (default 0.25)")
    ident.add_argument("--start-distance", type=float,
                       help="distance of the excitation from the surface [m] (default 0.06)")
    ident.add_argument("--set", action="append", metavar="KEY=VALUE",
                       help="override a scenario value, e.g. seed=3")
    ident.set_defaults(func=cmd_identify)
    tn = sub.add_parser("tune", help="tune a scenario's gains with Optuna (simulation only; "
                        "docs/tuning.md)")
    tn.add_argument("scenario", help="built-in scenario name or TOML file")
    tn.add_argument("--trials", type=int, default=50, help="trials in total (default 50)")
    tn.add_argument("--duration", type=float, default=10.0,
                    help="task.duration of every tuning run [s] (default 10)")
    tn.add_argument("--samples", type=int, default=4,
                    help="runs (model-error seeds) per trial (default 4)")
    tn.add_argument("--seed", type=int, default=0, help="seed of the sampler and the runs")
    tn.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="override a scenario value before tuning (kept in tuned.toml)")
    tn.add_argument("--out", help="output directory (default palpate-out/tune-NAME/); "
                    "rerunning into it resumes")
    tn.add_argument("--workers", type=int, help="parallel runs (default: every core)")
    tn.add_argument("--holdout", type=int, default=0, metavar="N",
                    help="compare with the scenario's gains on N held-out seeds")
    tn.add_argument("--no-figures", action="store_true", help="skip the best trial's figures")
    tn.set_defaults(func=lambda a: __import__("palpate.tune").tune.cmd_tune(a))
    bn = sub.add_parser("bench", help="benchmark the kernels, the controller and start-up")
    bn.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    bn.add_argument("--quick", action="store_true", help="short horizons (CI)")
    bn.add_argument("--only", metavar="SECTIONS",
                    help="comma-separated sections to run (default all): rollout, mujoco, "
                    "panda, controller, real-time-factor, cold-start")
    bn.set_defaults(func=lambda a: __import__("palpate.bench").bench.cmd_bench(a))
    cp = sub.add_parser("compare", help="the paper's controller and its baselines on one "
                        "scenario, same seeds (docs/baselines.md)")
    cp.add_argument("scenario", help="built-in scenario name or TOML file")
    cp.add_argument("--with", dest="names", metavar="NAMES",
                    help="comma-separated controllers (default all: paper, "
                    "paper-no-adaptation, paper-lowpass, oracle, momentum, admittance)")
    cp.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 (default 3)")
    cp.add_argument("--duration", type=float, help="task.duration of every run [s]")
    cp.add_argument("--out", help="output directory (default palpate-out/compare-NAME/)")
    cp.add_argument("--plant", help="override plant.type (rigid, mujoco)")
    cp.add_argument("--workers", type=int, help="parallel runs (default: every core)")
    cp.add_argument("--no-figures", action="store_true", help="skip the overlay figures")
    cp.set_defaults(func=lambda a: __import__("palpate.compare").compare.cmd_compare(a))
    rp = sub.add_parser("report", help="write report.html for a run, sweep or compare folder")
    rp.add_argument("folder", help="an output folder of palpate run, sweep or compare")
    rp.set_defaults(func=cmd_report)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``palpate`` console script."""
    args = parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return args.func(args)
    except InputError as err:  # a user mistake; anything else is a bug (traceback)
        if os.environ.get("PALPATE_DEBUG", "") not in ("", "0"):
            raise
        print(f"palpate: error: {_one_line(str(err))}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader of our output went away (palpate ... | head): stop quietly, and keep
        # Python from reporting the pipe again when it flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


def _one_line(text: str) -> str:
    """``text`` with its line breaks and runs of whitespace folded into single spaces."""
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
