"""Exploration (palpate.explore): the next-probe choice and the coverage on synthetic maps,
the [explore] table's input errors, and one short ``palpate explore``.

Everything but the last test is pure NumPy on known surfaces (no run). The end-to-end test
reuses the compiled loop of tests/test_mapping.py's ur5-tilted-plane run (UR5, rigid
plant, the pose stage, no friction): no new compilation.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from palpate import cli
from palpate.errors import InputError
from palpate.explore import driver, planning
from palpate.explore.planning import Region
from palpate.explore.truth import target_points
from palpate.scenarios import load_scenario
from palpate.surfaces import Sphere

C = np.array([0.5, 0.1, 0.3])
R = 0.05


def sphere_mean(x):
    return np.linalg.norm(x - C, axis=1) - R


def sphere_gradient(x):
    d = x - C
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def region(**kw) -> Region:
    base = dict(box_min=C + np.array([-0.1, -0.1, 0.07]),
                box_max=C + np.array([0.1, 0.1, 0.15]),
                target_min=C + np.array([-0.06, -0.06, 0.0]),
                target_max=C + np.array([0.06, 0.06, 0.06]),
                up=np.array([0.0, 0.0, 1.0]), min_cos=0.0)
    base.update(kw)
    return Region(**{k: np.asarray(v, float) if k != "min_cos" else v for k, v in base.items()})


def test_first_crossings_interpolates_the_first_free_to_inside_change():
    h = np.array([0.3, 0.2, 0.1, 0.0])
    values = np.array([[1.0, 0.5, -0.5, -1.0],    # crossing halfway between 0.2 and 0.1
                       [1.0, 1.0, 1.0, 1.0],      # none
                       [-1.0, 1.0, -3.0, 1.0]])   # the first from free to inside: 0.2 -> 0.1
    out = planning.first_crossings(values, h)
    np.testing.assert_allclose(out[[0, 2]], [0.15, 0.2 - 0.1 * 0.25])
    assert np.isnan(out[1])


def test_candidates_of_a_sphere_lie_on_its_upper_half():
    reg = region()
    P, N = planning.surface_candidates(sphere_mean, sphere_gradient, reg, 0.005, 0.001)
    assert len(P) > 200
    # linear interpolation of a distance along a line: within a few µm except at grazing
    assert np.median(np.abs(sphere_mean(P))) < 1e-5
    assert np.all(N @ reg.up >= 0.0) and np.all(P[:, 2] >= C[2] - 1e-9)
    np.testing.assert_allclose(N, sphere_gradient(P), atol=1e-12)
    # min_cos cuts the cap: normals within 60 deg of up
    P2, N2 = planning.surface_candidates(sphere_mean, sphere_gradient,
                                         region(min_cos=0.5), 0.005, 0.001)
    assert 0 < len(P2) < len(P) and np.all(N2[:, 2] >= 0.5)


def test_choose_probe_takes_the_widest_band_near_the_samples_and_not_excluded():
    P = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.05, 0, 0], [0.015, 0, 0]])
    band = np.array([1e-3, 2e-3, 9e-3, 3e-3])
    samples = np.array([[0.0, 0, 0]])
    # P[2] has the widest band but is 5 cm from every sample: the prior there, not the map
    assert planning.choose_probe(P, band, samples, 0.02, np.zeros((0, 3)), 0.01) == 3
    assert planning.choose_probe(P, band, samples, 0.02, np.array([[0.016, 0, 0]]),
                                 0.003) == 1
    assert planning.choose_probe(P, band, samples, 0.02, np.array([[0.0, 0, 0]]),
                                 0.1) is None


def test_a_probe_that_touched_nothing_excludes_its_candidate_not_only_its_aim():
    """A long raster's aim can lie beyond the exclusion radius of the candidate it was
    planned for: excluding the aim alone left the candidate the widest band again (seed 4
    ran the same untouched probe ten times)."""
    P = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.005, 0, 0]])
    band = np.array([1e-3, 5e-3, 2e-3])
    samples = np.array([[0.0, 0, 0]])
    candidate = P[planning.choose_probe(P, band, samples, 0.02, np.zeros((0, 3)), 0.003)]
    aim = candidate + np.array([0.0, 0.03, 0.0])  # its raster's start, 3 cm away
    only_aim = np.array([aim])
    assert planning.choose_probe(P, band, samples, 0.02, only_aim, 0.003) == 1  # again
    both = np.array(driver.unreached(aim, candidate))
    assert planning.choose_probe(P, band, samples, 0.02, both, 0.003) == 2


def test_slide_frame_points_the_raster_at_the_uncertain_side():
    p, n = np.zeros(3), np.array([0.0, 0.0, 1.0])
    # uncertain candidates along −y, certain ones elsewhere
    grid = np.stack(np.meshgrid(np.linspace(-0.06, 0.06, 25), np.linspace(-0.06, 0.06, 25),
                                [0.0], indexing="ij"), -1).reshape(-1, 3)
    band = np.where((grid[:, 1] < -0.01) & (np.abs(grid[:, 0]) < 0.01), 5e-3, 1e-4)
    t1, t2 = planning.slide_frame(p, n, grid, band, 0.05, 0.01)
    assert abs(t1 @ n) < 1e-12 and abs(t2 @ n) < 1e-12 and abs(t1 @ t2) < 1e-12
    assert t1 @ np.array([0.0, -1.0, 0.0]) > 0.99
    # on a slope (45 deg): the lines along the level line, stepping uphill
    m = np.array([0.0, -1.0, 1.0]) / np.sqrt(2.0)
    u1, u2 = planning.slide_frame(p, m, grid, band, 0.05, 0.01, level=n)
    assert abs(u1 @ n) < 1e-12 and abs(u1 @ m) < 1e-12 and u2 @ n > 0.7
    W = planning.raster(t1, t2, 0.05, 3, 0.005)
    assert W.shape == (6, 3)
    np.testing.assert_allclose(W[-1], 0.05 * t1 + 0.01 * t2, atol=1e-15)
    assert planning.path_length(W) == pytest.approx(0.16)


def test_transit_goes_through_the_box_and_stops_where_the_map_is_not_known_free():
    reg = region()
    here = C + np.array([0.0, 0.0, R + 0.015])
    goal = C + np.array([R + 0.01, 0.0, 0.0])  # beside the sphere, below the box
    path = planning.transit_path(here, goal, reg)
    np.testing.assert_allclose(path[1], [here[0], here[1], reg.box_min[2]])
    assert np.all(reg.in_box(path[1:3]))
    pts = planning.sample_path(path, 0.005)
    assert np.max(np.linalg.norm(np.diff(pts, axis=0), axis=1)) <= 0.005 + 1e-12
    # known free: the exact distance minus a 4 mm band
    free = planning.known_free(pts, lambda x: sphere_mean(x) - 0.004, reg, 0.005)
    assert free.all()  # the vertical leg beside the sphere stays 1 cm off it
    tight = planning.known_free(pts, lambda x: sphere_mean(x) - 0.004, reg, 0.008)
    last = planning.last_free_index(tight)
    assert 0 <= last < len(pts) - 1 and tight[:last + 1].all() and not tight[last + 1]
    assert planning.last_free_index(np.array([False, True])) == -1


def test_coverage_of_a_strip():
    x = np.linspace(0.0, 0.1, 101)
    target = np.stack(np.meshgrid(x, x, [0.0], indexing="ij"), -1).reshape(-1, 3)
    line = np.stack([x, np.full_like(x, 0.0505), np.zeros_like(x)], axis=1)
    # within 3 mm of the line y = 0.0505: the 6 rows y = 0.048 .. 0.053 of 101
    assert planning.coverage(target, line) == pytest.approx(6 / 101)
    assert planning.coverage(target, np.zeros((0, 3))) == 0.0
    assert planning.coverage(np.zeros((0, 3)), line) == 1.0


def test_target_points_measure_the_true_upper_half_by_area():
    sphere = Sphere(tuple(C), R)
    P = target_points(sphere, region(), spacing=0.003)
    assert np.max(np.abs(np.linalg.norm(P - C, axis=1) - R)) < 1e-9
    assert np.all(P[:, 2] >= C[2] - 1e-9)
    # one point per 3 mm cube that the surface crosses: about area / spacing² (the cubes'
    # orientation spreads it by up to ~1.5)
    ratio = len(P) / (2.0 * np.pi * R**2 / 0.003**2)
    assert 0.9 < ratio < 1.8


def test_merge_maps_offsets_time_and_keeps_every_row():
    from palpate.mapping.samples import ContactMap

    def cm(k, t0):
        return ContactMap(t=t0 + np.arange(k, dtype=float), points=np.zeros((k, 3)),
                          normals=np.tile([0.0, 0, 1], (k, 1)), force=np.ones(k),
                          phase=np.zeros(k, dtype=np.int64), speed=np.zeros(k),
                          point_cov=np.zeros((k, 3, 3)), normal_cov=np.zeros((k, 3, 3)),
                          force_std=np.zeros(k), tau_s=0.5, path=np.zeros((k, 3)))

    m = driver.merge_maps([cm(3, 5.0), None, cm(2, 0.0)])
    assert len(m) == 5 and len(m.path) == 5
    assert m.t[3] - m.t[2] >= 1e3 * 0.5 and np.all(np.diff(m.t) > 0)
    assert driver.merge_maps([None]) is None


def test_probe_scenario_plans_the_raster_on_the_rows_beside_the_normal():
    sc = load_scenario("unknown-object")
    n = np.array([0.0, 0.6, 0.8])
    W = planning.raster(np.array([1.0, 0, 0]), np.array([0, 0.8, -0.6]), 0.04, 2, 0.005)
    start = np.array([0.45, 0.1, 0.4])
    psc = driver.probe_scenario(sc, start, n, -n, 0.03, W)
    rows = psc.task.rows
    assert rows["z"].type == "solved" and rows["x"].type == rows["y"].type == "quintic"
    x = rows["x"].segments
    assert x[0][2] == pytest.approx(0.45) and x[-1][3] == pytest.approx(0.45)
    assert x[0][0] == pytest.approx(sc.contact.ramp_time_s)
    assert psc.contact.approach_direction == pytest.approx(tuple(-n))
    assert psc.contact.approach_max_distance == 0.03
    # the push held to the slide's end (the lift-off is the transit's), then the run ends
    assert psc.task.force == ((0.0, pytest.approx(x[-1][1] + 0.1), 10.0, 10.0),)
    assert psc.task.duration >= psc.task.force[-1][1]
    slow = driver.probe_scenario(sc, start, n, -n, 0.03, W, speed=0.01)
    assert slow.task.rows["x"].segments[0][1] - slow.task.rows["x"].segments[0][0] \
        == pytest.approx(4.0)  # 4 cm at 1 cm/s


@pytest.mark.parametrize("name", ["unknown-object", "pipe-inspection"])
def test_probes_keep_the_scenarios_pinned_start_up(name):
    """The exploring scenarios pin the start-up before issue 23's defaults (docs/mapping.md:
    with hold_push / 0.1 s / 0.75 s seed 0 covered 0.755, with this one 0.878): each probe
    keeps it, and its slide starts when the 0.5 s ramp ends."""
    from palpate.control import phases
    from palpate.scenarios.build import load_robot, phase_params

    sc = load_scenario(name)
    n = np.array([0.0, 0.0, 1.0])
    W = planning.raster(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.04, 2, 0.005)
    psc = driver.probe_scenario(sc, np.array([0.45, 0.1, 0.4]), n, -n, 0.03, W)
    k = psc.contact
    assert (k.ramp_from, k.impact_hold_s, k.ramp_time_s) == ("estimate", 0.5, 0.5)
    assert psc.task.rows["x"].segments[0][0] == pytest.approx(0.5)
    P = phase_params(psc, load_robot(psc.robot), -n)
    assert P.ramp_from == phases.RAMP_ESTIMATE
    assert P.impact_hold == pytest.approx(0.5) and P.ramp_time == pytest.approx(0.5)


def test_slides_stop_where_the_normal_turns_and_slow_down_on_curvature():
    n = np.array([0.0, 0.0, 1.0])
    p = C + R * n
    W = planning.raster(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.04, 1, 0.005)
    # on the sphere (r = 5 cm) the normal turns 20 deg within 5 cm·0.349 = 1.75 cm
    cut = planning.truncate_raster(W, p, n, sphere_gradient, 20.0, step=0.0005)
    assert planning.path_length(cut) == pytest.approx(R * np.tan(np.radians(20.0)), abs=1e-3)
    assert planning.truncate_raster(W, p, n, lambda x: np.tile(n, (len(x), 1)), 20.0) is W
    assert planning.max_curvature(W, p, sphere_gradient) == pytest.approx(1 / R, rel=0.05)
    # the estimate turns at γ sin(lag): 10 deg of lag at κ = 20 /m and γ = 2: 1.74 cm/s
    assert driver.slide_speed(0.04, 2.0, 20.0) == pytest.approx(2 * np.sin(np.radians(10)) / 20)
    assert driver.slide_speed(0.04, 2.0, 0.0) == 0.04
    assert driver.slide_speed(0.04, 2.0, 1e4) == driver.MIN_SLIDE_SPEED


def test_observed_curvature_is_that_of_the_samples_near_the_point():
    a = np.linspace(0, 0.5, 20)
    arc = C + R * np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], 1)  # κ = 20 /m
    line = np.stack([np.linspace(1.0, 1.05, 20), np.zeros(20), np.zeros(20)], 1)
    P = np.vstack([arc, line])
    N = np.vstack([(arc - C) / R, np.tile([0.0, 0, 1], (20, 1))])
    t = np.r_[np.arange(20) * 0.01, 100 + np.arange(20) * 0.01]  # two probes
    assert planning.observed_curvature(P, N, t, at=arc[5]) == pytest.approx(1 / R, rel=0.01)
    assert planning.observed_curvature(P, N, t, at=line[5]) == pytest.approx(0.0, abs=1e-9)
    # where the map has not been: the prior with ``sparse``, else the whole map's quantile
    far = np.array([2.0, 0.0, 0.0])
    assert planning.observed_curvature(P, N, t, at=far, sparse=25.0) == 25.0
    assert planning.observed_curvature(P, N, t, at=far) < 25.0
    assert planning.observed_curvature(P, N, t, at=arc[5], sparse=25.0) == pytest.approx(
        1 / R, rel=0.01)
    reg = region()
    d = planning.exit_distance(0.5 * (reg.box_min + reg.box_max), np.array([0, 0, -1.0]), reg)
    assert d == pytest.approx(0.04)


def test_true_scenario_moves_the_ellipsoid_by_the_seed_only():
    sc = load_scenario("unknown-object")
    a, b = driver.true_scenario(sc), driver.true_scenario(sc)
    c = driver.true_scenario(load_scenario("unknown-object", ["seed=1"]))
    assert a.surface == b.surface != c.surface
    d = np.asarray(a.surface.center) - np.asarray(sc.surface.center)
    assert np.all(np.abs(d) <= 0.02) and abs(a.surface.rpy_deg[2]) <= 30.0
    with pytest.raises(InputError, match=r"explore\.center_jitter_m"):
        driver.true_scenario(load_scenario("pipe-inspection", ["explore.center_jitter_m=0.01"]))


@pytest.mark.parametrize("override, match", [
    ("explore.box_max=[0.3, 0.3, 0.3]", r"explore: box_max = .* must exceed box_min"),
    ("explore.tolerance_m=0", r"explore.tolerance_m: Input should be greater than 0"),
    ("explore.time_budget_s=-1", r"explore.time_budget_s: Input should be greater than 0"),
    ("explore.target_min_cos=2", r"explore.target_min_cos: Input should be less than or equal"),
    ("explore.slide_lines=0", r"explore.slide_lines: Input should be greater than or equal"),
    ("explore.volume=1", r"explore.volume: Extra inputs are not permitted"),
])
def test_explore_table_input_errors_name_the_field_and_range(override, match):
    with pytest.raises(InputError, match=match):
        load_scenario("unknown-object", [override])


def test_explore_command_refuses_a_scenario_without_the_table(capsys):
    assert cli.main(["explore", "ur5-polish"]) == 2
    err = capsys.readouterr().err
    assert "has no [explore] table" in err and len(err.strip().splitlines()) == 1


def test_explore_runs_two_probes_and_writes_the_map(tmp_path):
    out = tmp_path / "ex"
    code = cli.main(["explore", "unknown-object", "--out", str(out), "--no-figures", "--quiet",
                     "--set", "explore.max_probes=2", "--set", "explore.slide_lines=1",
                     "--set", "explore.slide_length_m=0.03",
                     "--set", "explore.raster_reach_m=0.01"])  # a short long raster
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["explore_probes"] == 2 and m["explore_end_reason"] == "max probes"
    assert m["explore_touches"] >= 1 and m["explore_safe_stops"] == 0
    assert 0.0 < m["map_coverage"] < 0.5  # two short slides cover a small part
    assert m["map_rms_distance_m"] < 1e-3
    for name in ("timeseries.nc", "map.nc", "surface.ply", "probes.json"):
        assert (out / name).is_file()


def test_long_raster_rows_cover_the_valid_grid_and_alternate():
    # a 5 mm grid on a disc of radius 2 cm (plus a detached cell): the rows through p's
    g = np.arange(-0.03, 0.0301, 0.005)
    X, Y = np.meshgrid(g, g, indexing="ij")
    P = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    valid = np.hypot(P[:, 0], P[:, 1]) <= 0.02 + 1e-9
    valid |= np.isclose(P[:, 1], 0.03) & np.isclose(P[:, 0], 0.0)  # beyond an empty row
    ex, ey = np.eye(3)[0], np.eye(3)[1]
    rows = planning.grid_rows(P, valid, np.zeros(3), ex, ey, 0.005)
    assert [r[0] for r in rows] == pytest.approx(np.arange(-0.02, 0.0201, 0.005))
    mid = rows[4]
    assert mid[1:] == pytest.approx((-0.02, 0.02))
    assert rows[0][1:] == pytest.approx((0.0, 0.0))  # the disc's edge row: one cell
    assert planning.grid_rows(P, valid, np.array([0.0, 0.5, 0]), ex, ey, 0.005) == []
    W = planning.row_raster(rows[3:6], ex, ey)
    np.testing.assert_allclose(W[0], 0.0)
    # row 3 (y = -5 mm, x in +-1.5 cm... +-2 cm on the grid) left to right, then back
    x3 = rows[3][1:]
    np.testing.assert_allclose(W[1], [x3[1] - x3[0], 0, 0], atol=1e-12)
    np.testing.assert_allclose(W[2] - W[1], [mid[2] - x3[1], 0.005, 0], atol=1e-12)
    np.testing.assert_allclose(W[3] - W[2], [mid[1] - mid[2], 0, 0], atol=1e-12)
    assert len(W) == 6
    Wr = planning.row_raster(rows[3:6], ex, ey, reverse=True)
    assert Wr[1][0] < 0  # from the row's far end back


def test_row_curvatures_follow_the_normal_turn_along_each_row():
    # a cylinder of radius 5 cm along x seen from above: the normal turns at 20 /m along y,
    # not at all along x
    g = np.arange(-0.02, 0.0201, 0.005)
    X, Y = np.meshgrid(g, g, indexing="ij")
    Z = np.sqrt(R**2 - Y**2)
    P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    N = np.stack([np.zeros(X.size), Y.ravel() / R, Z.ravel() / R], 1)
    valid = np.ones(len(P), bool)
    ex, ey = np.eye(3)[0], np.eye(3)[1]
    p = P[np.argmin(np.linalg.norm(P[:, :2], axis=1))]
    along_x = planning.grid_rows(P, valid, p, ex, ey, 0.005)
    along_y = planning.grid_rows(P, valid, p, ey, ex, 0.005)
    assert len(along_x) == len(along_y) == 9
    np.testing.assert_allclose(planning.row_curvatures(P, N, valid, p, ex, ey, 0.005,
                                                       along_x), 0.0, atol=1e-12)
    k = planning.row_curvatures(P, N, valid, p, ey, ex, 0.005, along_y)
    # the chord of the normal over Δy: ‖Δn‖/Δy ≥ 1/R, within 15 % at |y| ≤ 2 cm
    assert np.all(k > 1 / R) and np.all(k < 1.15 / R)


def test_long_raster_rows_are_spaced_along_the_surface_not_the_world_axis():
    # a cylinder of radius 5 cm along x seen from above (solved z), the rows along x
    # stepping in y: on its flank (n_z = 0.6) a world step dy leaves dy/0.6 of surface
    g = np.arange(-0.04, 0.0401, 0.001)
    X, Y = np.meshgrid(np.arange(-0.02, 0.0201, 0.005), g, indexing="ij")
    Z = np.sqrt(R**2 - Y**2)
    P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    N = np.stack([np.zeros(X.size), Y.ravel() / R, Z.ravel() / R], 1)
    valid = N[:, 2] >= 0.6 - 1e-9
    ex, ey, ez = np.eye(3)
    f = planning.arc_factors(N, ez, ey)
    np.testing.assert_allclose(f, 1.0 / N[:, 2])  # √(1 + (n_y/n_z)²) = 1/n_z
    p = np.array([0.0, 0.0, R])
    rows = planning.grid_rows(P, valid, p, ex, ey, 0.005, N, ez, 0.001)
    v = np.array([r[0] for r in rows])
    # the arc length between neighbouring rows on the cylinder: R Δ(asin(y/R))
    arc = np.diff(R * np.arcsin(v / R))
    assert np.all(arc <= 0.005 + 1e-9) and np.all(arc > 0.0035)
    # the rows reach the flank (|y| = 4 cm, within a step) and are denser there than on the
    # crown
    assert v.min() < -0.035 and v.max() > 0.035
    assert np.diff(v)[len(v) // 2] > 1.4 * np.diff(v)[0]
    flat = planning.grid_rows(P, valid, p, ex, ey, 0.005)  # world steps: fewer rows
    assert len(flat) < len(rows)


def test_the_long_raster_normal_guess_solves_the_row_it_was_planned_for():
    n = np.array([0.02, 0.711, 0.703])
    n /= np.linalg.norm(n)
    m = driver.solved_along(n, 2)
    assert int(np.argmax(np.abs(m))) == 2 and np.isclose(np.linalg.norm(m), 1.0)
    assert abs(m[2]) - abs(m[1]) >= 0.01 and np.degrees(np.arccos(m @ n)) < 3.0
    clear = np.array([0.1, 0.9, 0.3]) / np.linalg.norm([0.1, 0.9, 0.3])
    np.testing.assert_array_equal(driver.solved_along(clear, 1), clear)  # y leads: as is
    assert driver.solved_along(-n, 2)[2] < 0  # the sign kept


def test_the_stopping_rule_needs_the_predicted_coverage_and_a_narrow_band_there():
    P = np.zeros((10, 3))
    band = np.full(10, 1e-4)
    band[8:] = 0.05  # beyond the touched path: wide, and not counted in the mean
    covered = np.arange(10) < 8
    b = driver.Belief(None, P, P, band, covered)
    assert b.predicted_coverage == pytest.approx(0.8)
    assert b.done(0.8, 1e-3) and not b.done(0.9, 1e-3)
    assert not b.done(0.8, 5e-5)  # the band over the covered part: 0.1 mm
    assert not driver.Belief(None, P, P, band).done(0.1, 1.0)  # nothing known covered
