"""The surface map (palpate.mapping): samples, covariances, the implicit-surface fit, the
mesh and files, the metrics, and one short ``palpate run --map``.

The fit's tests use synthetic maps of known surfaces (no run); the end-to-end test one
short spatial run.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from palpate import cli
from palpate.errors import InputError
from palpate.mapping import evaluate, gpis, mesh, pipeline
from palpate.mapping.samples import ContactMap, position_rows, thin_by_arc_length
from palpate.surfaces import Plane, Sphere


def synthetic_map(surface, points, normal_std=1e-3, point_std=1e-5, tilt=None,
                  speed=0.05) -> ContactMap:
    """A map of ``points`` on ``surface``: the true normals (turned by ``tilt`` rad about
    the path direction if given), isotropic covariances."""
    P = np.array([surface.project(p) for p in points])
    N = np.array([surface.normal(p) for p in P])
    if tilt is not None:
        t = np.gradient(P, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(N, t)
        tilt = np.reshape(tilt, (-1, 1))  # one angle, or one per point
        N = np.cos(tilt) * N + np.sin(tilt) * b
    proj = np.eye(3)[None] - N[:, :, None] * N[:, None, :]
    K = len(P)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))))
    return ContactMap(t=s / speed, points=P, normals=N, force=np.full(K, 10.0),
                      phase=np.zeros(K, dtype=np.int64), speed=np.full(K, speed),
                      point_cov=np.repeat(point_std**2 * np.eye(3)[None], K, axis=0),
                      normal_cov=normal_std**2 * proj, force_std=np.zeros(K), tau_s=0.05,
                      path=P)


def zigzag(z: float, rows: int = 3) -> np.ndarray:
    """Passes of 10 cm along x, 2 cm apart along y, at height ``z`` (3 mm apart)."""
    x = np.arange(0.40, 0.50, 0.003)
    passes = [np.c_[x if r % 2 == 0 else x[::-1], np.full_like(x, 0.02 * r),
                    np.full_like(x, z)] for r in range(rows)]
    return np.concatenate(passes)


def arc_points(radius=0.15, centre=(0.5, 0.0, 0.2), half_angle_deg=40.0) -> np.ndarray:
    half_angle = np.radians(half_angle_deg)
    a = np.linspace(-half_angle, half_angle, 80)
    c = np.asarray(centre)
    return c + radius * np.c_[np.sin(a), np.zeros_like(a), np.cos(a)]


def test_thinning_keeps_one_sample_per_spacing_of_arc_length():
    P = np.c_[np.linspace(0, 0.1, 1001), np.zeros(1001), np.zeros(1001)]  # 0.1 mm steps
    kept = thin_by_arc_length(P, 0.003)
    assert kept[0] == 0
    assert np.allclose(np.diff(P[kept, 0]), 0.003, atol=1e-4)
    assert len(kept) == 34


def test_joint_kernel_matches_finite_differences_of_the_kernel():
    rng = np.random.default_rng(0)
    X = rng.normal(scale=0.05, size=(4, 3))
    ell, s2, h = 0.07, 0.3, 1e-6
    K = gpis.joint_kernel(X, ell, s2)
    k = lambda a, b: s2 * np.exp(-0.5 * np.sum((a - b) ** 2) / ell**2)  # noqa: E731
    e = np.eye(3)
    for i in range(4):
        for j in range(4):
            for b in range(3):  # Cov(f(x_i), ∂_b f(x_j))
                fd = (k(X[i], X[j] + h * e[b]) - k(X[i], X[j] - h * e[b])) / (2 * h)
                assert K[i, 4 + 3 * j + b] == pytest.approx(fd, rel=1e-6, abs=1e-9)
                for a in range(3):  # Cov(∂_a f(x_i), ∂_b f(x_j))
                    fd2 = (k(X[i] + h * e[a], X[j] + h * e[b]) - k(X[i] + h * e[a], X[j] - h * e[b])
                           - k(X[i] - h * e[a], X[j] + h * e[b])
                           + k(X[i] - h * e[a], X[j] - h * e[b])) / (4 * h * h)
                    assert K[4 + 3 * i + a, 4 + 3 * j + b] == pytest.approx(fd2, rel=1e-4,
                                                                            abs=1e-3)
    assert np.allclose(K, K.T)


def test_fit_of_a_sphere_arc_recovers_its_points_normals_and_gradient():
    sphere = Sphere(center=(0.5, 0.0, 0.2), radius=0.15)
    cmap = synthetic_map(sphere, arc_points())
    fit = gpis.fit(cmap)
    P = cmap.points
    assert np.max(np.abs(fit.mean(P))) < 2e-5
    g = fit.gradient(P)
    assert np.degrees(np.max(np.arccos(np.clip(np.sum(g / np.linalg.norm(g, axis=1)[:, None]
                                                      * cmap.normals, 1), -1, 1)))) < 0.5
    # the analytic gradient of μ against its finite differences
    x = P[10] + np.array([0.002, 0.003, -0.001])
    h = 1e-6
    fd = [(fit.mean(x + h * e)[0] - fit.mean(x - h * e)[0]) / (2 * h) for e in np.eye(3)]
    assert np.allclose(fit.gradient(x)[0], fd, atol=1e-6)
    # free space outside: μ > 0 above the surface, < 0 below
    top = P[40] + 0.003 * cmap.normals[40]
    assert fit.mean(top)[0] > 0 > fit.mean(P[40] - 0.003 * cmap.normals[40])[0]
    # the uncertainty grows away from the data
    assert fit.std(top + np.array([0.0, 0.03, 0.0]))[0] > 3 * fit.std(P[40])[0]


def test_a_tilted_normal_tilts_the_map_across_a_single_pass_and_the_metrics_see_it():
    plane = Plane(normal=(0.0, 0.0, 1.0), point=(0.0, 0.0, 0.43))
    line = zigzag(0.43, rows=1)
    tilt = np.radians(2.0)
    cmap = synthetic_map(plane, line, tilt=tilt, normal_std=np.radians(2.0))
    fit = gpis.fit(cmap)
    truth = evaluate.touched_area(plane, line)
    m = evaluate.map_metrics(plane, fit, truth)
    # across the pass only the normals say where the surface goes: about 2 deg off
    assert 1.0 < m["rms_map_normal_angle_error_deg"] < 2.5
    # 2 deg over at most 5 mm: at most 0.17 mm, RMS of a uniform spread about 0.1 mm
    assert 4e-5 < m["map_rms_distance_m"] < 1.5e-4
    exact = evaluate.map_metrics(plane, gpis.fit(synthetic_map(plane, line)), truth)
    assert exact["map_rms_distance_m"] < 5e-6
    assert exact["rms_map_normal_angle_error_deg"] < 0.1


def test_touched_area_is_on_the_surface_and_within_5_mm_of_the_path():
    sphere = Sphere(center=(0.5, 0.0, 0.2), radius=0.15)
    path = arc_points()
    T = evaluate.touched_area(sphere, path)
    assert len(T) > 500
    assert np.max(np.abs([sphere.value(p) for p in T])) < 1e-12
    from scipy.spatial import cKDTree

    d = cKDTree(path).query(T)[0]
    assert d.max() <= 0.005 + 1e-9 and d.max() > 0.004  # the whole band, not the path only


def test_mesh_nc_and_ply_files(tmp_path):
    import h5netcdf
    import trimesh

    plane = Plane(normal=(0.0, 0.0, 1.0), point=(0.0, 0.0, 0.43))
    cmap = synthetic_map(plane, zigzag(0.43))
    fit = gpis.fit(cmap)
    v, f = mesh.mesh_surface(fit, cmap.points)
    assert len(f) > 100 and np.max(np.abs(v[:, 2] - 0.43)) < 1e-4
    pipeline.write_map_nc(cmap, tmp_path / "map.nc")
    pipeline.write_ply(v, f, tmp_path / "surface.ply")
    with h5netcdf.File(tmp_path / "map.nc", "r") as nc:
        assert np.array_equal(nc.variables["point"][...], cmap.points)
        assert nc.variables["point_cov"].attrs["units"] == "m2"
        assert nc.variables["point_cov"].shape == (len(cmap), 3, 3)
    loaded = trimesh.load(tmp_path / "surface.ply", process=False)
    assert loaded.faces.shape == f.shape and np.allclose(loaded.vertices, v)
    (tmp_path / "metrics.json").write_text(json.dumps({"status": "ok"}))
    pipeline.update_metrics_json(tmp_path / "metrics.json", {"map_calibration": 0.9})
    assert json.loads((tmp_path / "metrics.json").read_text()) == {
        "status": "ok", "map_calibration": 0.9}


def map_folder_of(tmp_path: Path) -> Path:
    """A folder with the files of a map of a plane (synthetic; for the report)."""
    plane = Plane(normal=(0.0, 0.0, 1.0), point=(0.0, 0.0, 0.43))
    cmap = synthetic_map(plane, zigzag(0.43))
    fit = gpis.fit(cmap)
    v, f = mesh.mesh_surface(fit, cmap.points)
    folder = tmp_path / "mapped"
    folder.mkdir()
    (folder / "metrics.json").write_text(json.dumps({"status": "ok", "seed": 0}))
    pipeline.write_outputs(folder, pipeline.MapResult(cmap, fit, v, f, np.zeros((0, 3)),
                                                      {"map_calibration": 0.9}),
                           figures=False)
    return folder


def test_run_map_end_to_end_on_a_short_spatial_run(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", "ur5-tilted-plane", "--out", str(out), "--no-figures", "--map",
                     "--set", "task.duration=4", "--set", "settle_time_s=2",
                     "--set", "model_error.scale=0"]) == 0
    assert "map: map_rms_distance_m = " in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["map_samples"] > 10
    assert metrics["map_rms_distance_m"] < 5e-4
    assert metrics["rms_map_normal_angle_error_deg"] < 2.0
    assert {"map.nc", "surface.ply"} <= {p.name for p in out.iterdir()}
    # palpate map on the written folder reads the same samples back from timeseries.nc
    assert cli.main(["map", str(out), "--no-figures"]) == 0
    again = json.loads((out / "metrics.json").read_text())
    assert again["map_samples"] == metrics["map_samples"]
    assert again["map_rms_distance_m"] == pytest.approx(metrics["map_rms_distance_m"],
                                                        rel=1e-6)


def test_map_of_a_folder_without_a_run_is_an_input_error(tmp_path, capsys):
    assert cli.main(["map", str(tmp_path)]) == 2
    assert "timeseries.nc" in capsys.readouterr().err


def test_discrepancy_is_the_fits_misfit_at_its_samples_and_widens_the_band():
    # points that disagree with their normals (every other one 20 µm low on a plane whose
    # normals say flat): the fit cannot pass through them, its misfit enters σ
    plane = Plane(normal=(0.0, 0.0, 1.0), point=(0.0, 0.0, 0.43))
    cmap = synthetic_map(plane, zigzag(0.43, rows=1), point_std=1e-6)
    cmap.points[::2, 2] -= 2e-5
    fit = gpis.fit(cmap, ell=0.1, s=0.01)
    r = fit.mean(cmap.points) / np.linalg.norm(fit.gradient(cmap.points), axis=1)
    assert fit.discrepancy == pytest.approx(np.sqrt(np.mean(r**2)))
    assert 5e-6 < fit.discrepancy < 1.5e-5
    x = cmap.points[5:8]
    assert np.allclose(fit.std(x)**2, fit.posterior_std(x)**2 + fit.discrepancy**2)


def test_run_map_on_the_planar_arm_maps_its_curve(tmp_path, capsys):
    # the planar arm's surface is a curve in its plane: embedded at z = 0, evaluated
    # along the curve only
    out = tmp_path / "crs"
    assert cli.main(["run", "approach-and-slide", "--map", "--out", str(out), "--no-figures",
                     "--set", "task.duration=12", "--set", "settle_time_s=1",
                     "--set", "model_error.scale=0"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["map_samples"] >= 3
    assert metrics["map_rms_distance_m"] < 5e-4
    assert metrics["rms_map_normal_angle_error_deg"] < 2.0
    assert metrics["map_eval_points"] > 0
    assert "surface.ply" in {p.name for p in out.iterdir()}


def test_map_refuses_a_robot_without_x_and_y():
    robot = SimpleNamespace(name="yz-arm", params=SimpleNamespace(task_rows=np.array([1, 2])))
    with pytest.raises(InputError, match="position task coordinates"):
        position_rows(robot)


def test_normal_nugget_is_fitted_where_the_normals_err_more_than_their_model_says():
    # a pass over a sphere whose normals carry a slow, unmodelled tilt across the path
    # (1° RMS, as the observer's error on MuJoCo) while their model says 0.06°,
    # independent between samples: the likelihood picks a normal nugget of that order;
    # with exact normals none
    sphere = Sphere(center=(0.5, 0.0, 0.2), radius=0.15)
    exact = synthetic_map(sphere, arc_points())
    rng = np.random.default_rng(1)
    tilt = np.convolve(rng.normal(size=len(exact) + 9), np.ones(10) / np.sqrt(10), "valid")
    noisy = synthetic_map(sphere, arc_points(), tilt=np.radians(1.0) * tilt)
    noisy.tau_s = exact.tau_s = 0.01
    assert 0.003 <= gpis.fit(noisy).normal_nugget <= 0.03
    assert gpis.fit(exact).normal_nugget == 0.0


def test_path_friction_reads_the_tilt_of_the_normals_against_the_sliding():
    from palpate.mapping.samples import MapOptions, path_friction

    rng = np.random.default_rng(2)
    K = 40
    v = np.tile([0.05, 0.0, 0.0], (K, 1)) * rng.choice([-1.0, 1.0], size=(K, 1))
    speed = np.linalg.norm(v, axis=1)
    mu = 0.2
    n = np.array([0.0, 0.0, 1.0]) - mu * v / speed[:, None]  # f̂ ∝ n − μ v̂
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lag = np.zeros((K, 3))
    assert path_friction(n, lag, v, speed, MapOptions()) == pytest.approx(mu, rel=1e-9)
    # the lag toward f̂ is taken out: Ĵ halfway there, its rate says where it goes
    half = np.array([0.0, 0.0, 1.0]) + 0.5 * (n - [0.0, 0.0, 1.0])
    assert path_friction(half, n - half, v, speed, MapOptions()) == pytest.approx(mu, rel=0.02)
    assert path_friction(n, lag, v, np.full(K, 1e-3), MapOptions()) is None  # at rest


def test_path_consistent_normals_take_the_tilt_along_the_path_out():
    from palpate.mapping.samples import MapOptions, _path_chord, _path_consistent

    # a pass along x and back over the plane z = 0.43, 0.1 mm apart
    x = np.r_[np.arange(0.40, 0.45, 1e-4), np.arange(0.45, 0.40, -1e-4)]
    path = np.c_[x, np.zeros_like(x), np.full_like(x, 0.43)]
    pos = np.array([100, 499, 700])  # going +x, at the turnaround, going −x
    chord = _path_chord(path, pos, 0.003)
    assert np.allclose(chord[0], [1, 0, 0]) and np.allclose(chord[2], [-1, 0, 0])
    assert np.all(chord[1] == 0.0)  # the path turns back within the chord: none
    # every normal tilted 10° backward (lag and friction), and 1° across
    back, across = np.radians(10.0), np.radians(1.0)
    v = np.array([[0.05, 0, 0], [0.05, 0, 0], [-0.05, 0, 0]])
    n = (np.array([0.0, 0.0, 1.0]) - np.tan(back) * v / 0.05 + [0.0, np.tan(across), 0.0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    cov0 = np.repeat(0.1**2 * np.eye(3)[None], 3, axis=0)
    point_cov = np.repeat(1e-12 * np.eye(3)[None], 3, axis=0)
    opt = MapOptions()
    out, cov = _path_consistent(n, cov0, chord, np.full(3, 0.05), v, np.zeros((3, 3)),
                                point_cov, opt)
    for k in (0, 2):  # sliding: the tilt along the path gone, the one across kept
        assert out[k] @ chord[k] == pytest.approx(0.0, abs=1e-12)
        assert np.degrees(np.arctan2(out[k][1], out[k][2])) == pytest.approx(1.0)
        # along the chord what is left is its slope error, 2 σ_p² / spacing², and the floor
        assert chord[k] @ cov[k] @ chord[k] == pytest.approx(
            2e-12 / 0.003**2 + opt.normal_floor_rad**2, rel=1e-6)
    assert np.array_equal(out[1], n[1]) and np.array_equal(cov[1], cov0[1])  # turnaround
    # a press into the surface (the chord along the normal) is not a slide: kept
    press = np.array([[0.0, 0.0, -1.0]])
    out, cov = _path_consistent(n[:1], cov0[:1], press, np.full(1, 0.05), 0.05 * press,
                                np.zeros((1, 3)), point_cov[:1], opt)
    assert np.array_equal(out, n[:1]) and np.array_equal(cov, cov0[:1])
