"""``palpate map RUN_DIR`` and ``palpate run --map``: the map, its surface, its metrics.

Writes into the run's folder ``map.nc`` (the samples and their covariances), ``surface.ply``
(the fitted mesh, trimesh), ``map.png`` (:mod:`palpate.mapping.plots`) and the metrics of
:mod:`palpate.mapping.evaluate` merged into ``metrics.json`` (atomically), with
``map_time_s`` the wall time of the map, the fit and the mesh (not the evaluation).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from palpate.errors import InputError
from palpate.mapping import evaluate, gpis, mesh
from palpate.mapping.samples import ContactMap, MapOptions, RunSignals, build_map, position_rows

REQUIRED = ("y", "J_hat", "lam_hat", "lam_d", "x", "lam")


def require_map_extra():
    """Import the optional packages of the map; one line naming the extra when missing."""
    try:
        import plotly  # noqa: F401
        import skimage  # noqa: F401
        import threadpoolctl  # noqa: F401
        import trimesh  # noqa: F401
    except ImportError as err:
        raise InputError(f"palpate map needs the extra 'map' (pip install 'palpate[map]'): "
                         f"{err.name} is missing") from None


@dataclass
class MapResult:
    """A map, its fit and mesh, and the metrics."""

    cmap: ContactMap
    fit: gpis.ImplicitSurface
    vertices: np.ndarray
    faces: np.ndarray
    truth_points: np.ndarray
    metrics: dict
    surface: object = None  # the true surface (the figure's outline only)


def load_run(folder: Path):
    """``(built, signals, true contact path)`` of a run folder's ``timeseries.nc``."""
    import h5netcdf

    from palpate.scenarios.build import build
    from palpate.scenarios.schema import Scenario

    path = Path(folder) / "timeseries.nc"
    if not path.is_file():
        raise InputError(f"palpate map: {folder} holds no timeseries.nc (a palpate run "
                         "folder)")
    with h5netcdf.File(path, "r") as nc:
        missing = [k for k in REQUIRED if k not in nc.variables]
        if missing:
            raise InputError(f"palpate map: {path} lacks {', '.join(missing)}")
        v = {k: np.asarray(nc.variables[k][...]) for k in nc.variables}
        scenario = Scenario.model_validate_json(nc.attrs["scenario_json"])
    built = build(scenario)
    if "phase" in v:
        phase = v["phase"]
    else:  # files written before the phase was logged: contact by the force estimate
        from palpate.control import phases

        phase = np.where(v["lam_hat"] > float(built.core.phases.detect), phases.CONTACT, -1)
    mu = v.get("mu_hat")
    sig = RunSignals(v["time"], v["y"], v["J_hat"], v["lam_hat"], v["lam_d"], phase,
                     mu if mu is not None and np.any(np.isfinite(mu)) else None)
    return built, sig, true_contact_path(built, v["x"], v["lam"])


def true_contact_path(built, x: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The true tool points in contact (λ > 0): ground truth, for the metrics only."""
    from palpate.mapping.samples import embed_positions

    with np.errstate(invalid="ignore"):
        return embed_positions(built.robot, x[lam > 0.0])


def make_map(built, sig: RunSignals, true_path: np.ndarray,
             options: MapOptions | None = None) -> MapResult:
    """Map, fit, mesh (timed) and evaluate against the true surface, with BLAS on one
    thread: its small factorizations are not worth a second one, and OpenBLAS's threads
    spinning on a busy machine made a 240 x 240 Cholesky factorization take 0.17 s of CPU
    instead of 0.9 ms (measured on the 2-core VM)."""
    require_map_extra()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _make_map(built, sig, true_path, options)


def _make_map(built, sig, true_path, options) -> MapResult:
    start = time.perf_counter()
    cmap = build_map(built, sig, options)
    planar = len(position_rows(built.robot)) == 2  # the arm's plane is xy: z = 0
    return fit_and_evaluate(cmap, built.surface, true_path, planar, start)


def fit_and_evaluate(cmap: ContactMap, surface, true_path: np.ndarray, planar: bool = False,
                     start: float | None = None) -> MapResult:
    """Fit, mesh (timed from ``start``, default now) and evaluate a map against the true
    ``surface`` over the touched area of ``true_path``."""
    start = time.perf_counter() if start is None else start
    fit = gpis.fit(cmap)
    try:
        vertices, faces = mesh.mesh_surface(fit, cmap.points)
    except ValueError:  # no zero crossing in the box: no mesh
        vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    elapsed = time.perf_counter() - start
    truth = evaluate.touched_area(surface, true_path,
                                  plane_normal=(0.0, 0.0, 1.0) if planar else None)
    metrics = evaluate.map_metrics(surface, fit, truth)
    metrics.update({"map_time_s": elapsed, "map_samples": len(cmap),
                    "map_length_scale_m": fit.ell, "map_prior_scale_m": float(np.sqrt(fit.s2)),
                    "map_nugget_m": fit.nugget, "map_discrepancy_m": fit.discrepancy,
                    "map_path_curvature_per_m": fit.curvature,
                    "map_normal_nugget_rad": fit.normal_nugget,
                    "map_friction_measured": _finite_or_none(cmap.friction_measured)})
    return MapResult(cmap, fit, vertices, faces, truth, metrics, surface)


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def write_map_nc(cmap: ContactMap, path: Path) -> None:
    """The map's samples as netCDF-4 (h5netcdf, units in the attributes), atomically."""
    import h5netcdf

    from palpate.atomic import atomic_output

    data = {
        "time": (("sample",), cmap.t, "s", "sample time"),
        "point": (("sample", "xyz"), cmap.points, "m", "tool point from the joint readings"),
        "normal": (("sample", "xyz"), cmap.normals, "1", "estimated unit normal"),
        "force": (("sample",), cmap.force, "N", "estimated force (23)"),
        "force_std": (("sample",), cmap.force_std, "N", "force standard deviation"),
        "phase": (("sample",), cmap.phase, "1", "contact phase code"),
        "speed": (("sample",), cmap.speed, "m/s", "tool speed"),
        "point_cov": (("sample", "xyz", "xyz2"), cmap.point_cov, "m2", "point covariance"),
        "normal_cov": (("sample", "xyz", "xyz2"), cmap.normal_cov, "1",
                       "unit normal covariance (tangent plane)"),
    }
    with atomic_output(path) as tmp, h5netcdf.File(tmp, "w") as nc:
        nc.dimensions = {"sample": len(cmap), "xyz": 3, "xyz2": 3}
        for name, (dims, values, unit, long_name) in data.items():
            var = nc.create_variable(name, dims, dtype=np.asarray(values).dtype)
            var[...] = values
            var.attrs.update({"units": unit, "long_name": long_name})
        nc.attrs.update({"normal_correlation_time_s": cmap.tau_s,
                         "method": "palpate.mapping (docs/mapping.md)"})


def write_ply(vertices: np.ndarray, faces: np.ndarray, path: Path) -> None:
    """The mesh as binary PLY (trimesh), atomically."""
    import trimesh

    from palpate.atomic import atomic_output

    with atomic_output(path, suffix=".ply") as tmp:
        trimesh.Trimesh(vertices, faces, process=False).export(tmp, file_type="ply")


def update_metrics_json(path: Path, extra: dict) -> None:
    """Merge ``extra`` into ``metrics.json`` (rewritten atomically)."""
    from palpate.run import write_json_atomic

    metrics = json.loads(path.read_text()) if path.is_file() else {}
    metrics.update(extra)
    write_json_atomic(path, metrics)


def write_outputs(folder: Path, result: MapResult, figures: bool = True) -> list[Path]:
    """``map.nc``, ``surface.ply``, ``map.png`` (and the plotly view's data) and the
    metrics into ``folder``."""
    folder = Path(folder)
    write_map_nc(result.cmap, folder / "map.nc")
    paths = [folder / "map.nc"]
    if len(result.faces):
        write_ply(result.vertices, result.faces, folder / "surface.ply")
        paths.append(folder / "surface.ply")
    update_metrics_json(folder / "metrics.json", result.metrics)
    if figures:
        from palpate.mapping.plots import plot_map

        paths.append(plot_map(result, folder))
    return paths


def map_folder(folder: Path, options: MapOptions | None = None,
               figures: bool = True) -> MapResult:
    """``palpate map RUN_DIR``: the map of a written run."""
    built, sig, path = load_run(Path(folder))
    result = make_map(built, sig, path, options)
    write_outputs(Path(folder), result, figures)
    return result


def map_result(run, folder: Path, figures: bool = True) -> MapResult:
    """``palpate run --map``: the map of an in-memory :class:`palpate.run.RunResult`."""
    from palpate.mapping.samples import signals_from_log

    built = run.built
    result = make_map(built, signals_from_log(run.log),
                      true_contact_path(built, run.log.x, run.log.lam))
    write_outputs(Path(folder), result, figures)
    return result
