"""Identification from joint positions only (palpate.identify, ``palpate identify``).

The plant's truth is known here: the rigid plant runs the robot's own model, the controller
a model off by ±10 %. Identification sees the readings and the torques only, and must
recover what the plant is (the base parameters, the gravity torque, the mass matrix, the
damping) to the tolerances below, with noise-free readings (tight) and quantized ones
(looser). CI runs it in reduced form (6 s excitations on the rigid CRS arm).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from palpate import identify as ident_module
from palpate.control import planner
from palpate.errors import InputError
from palpate.identify import (
    base_map,
    consistent,
    identify,
    parameter_vector,
    pinocchio_model,
    regressor,
    write_results,
)
from palpate.robots import chain, load
from palpate.robots.modelfile import read_model_file, write_model_file
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build

ERROR = ["model_error.scale=0.1"]
QUANTIZED = [*ERROR, "sensor.resolution=2e-4"]
EXCITATION_S = 6.0


@pytest.fixture(scope="module")
def noise_free():
    return identify(load_scenario("paper-simulation", ERROR), duration=EXCITATION_S)


@pytest.fixture(scope="module")
def quantized():
    return identify(load_scenario("paper-simulation", QUANTIZED), duration=EXCITATION_S)


@pytest.mark.parametrize(("name", "rank"), [("crs-a465-planar", 14), ("geomagic-touch", 19)])
def test_regressor_is_the_chain_dynamics_and_the_base_parameters_regroup_it(name, rank):
    robot = load(name)
    params = robot.params._replace(damping=robot.params.damping + 0.1)
    model = pinocchio_model(robot, params)  # checks Pinocchio's RNEA against the chain's
    data = model.createData()
    base = base_map(model, robot, False, np.random.default_rng(0))
    assert base.K.shape[0] == rank == len(base.names)
    pi = parameter_vector(params, None)
    rng = np.random.default_rng(3)
    for q, v, a in rng.uniform(-1.0, 1.0, size=(5, 3, robot.n)):
        W = regressor(model, data, q, v, a, False)
        torque = chain.inverse_dynamics(params, q, v, a) + params.damping * v
        np.testing.assert_allclose(W @ pi, torque, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(W[:, base.columns] @ (base.K @ pi), torque, rtol=1e-9,
                                   atol=1e-12)


def test_sines_rows_and_no_solved_row():
    sines = np.array([[[0.1, 2.0, 0.3], [0.02, 5.0, -1.0]], [[0.05, 1.0, 0.0], [0.0, 0.0, 0.0]]])
    P = planner.PlannerParams(
        eta=0.0, solve_row=0, row_kind=np.full(2, planner.SINES, dtype=np.int64),
        row_profile=-np.ones(2, dtype=np.int64), row_center=np.array([1.0, -2.0]),
        row_radius=np.zeros(2), plane_rows=np.zeros(2, dtype=np.int64), normal_angle0=0.0,
        orientation0=0.0, profiles=np.zeros((1, 1, 4)), n_segments=np.ones(1, np.int64),
        force_profile=0, sines=sines)
    t = 0.7
    x_d, xd_d = planner.offline_rows(P, t, np.array([1.0, 0.0]), np.zeros(2))
    want = [1.0 + 0.1 * np.sin(1.4 + 0.3) + 0.02 * np.sin(3.5 - 1.0), -2.0 + 0.05 * np.sin(0.7)]
    rate = [0.2 * np.cos(1.7) + 0.1 * np.cos(2.5), 0.05 * np.cos(0.7)]
    np.testing.assert_allclose(x_d, want, rtol=1e-14)
    np.testing.assert_allclose(xd_d, rate, rtol=1e-14)
    before = (x_d.copy(), xd_d.copy())
    planner.solve_tangent_plane(P, x_d, xd_d, np.zeros(2), np.zeros(2), np.array([1.0, 0.0]),
                                np.zeros(2), 2)  # no SOLVED row: (28) is left out
    np.testing.assert_array_equal(x_d, before[0])
    np.testing.assert_array_equal(xd_d, before[1])


def _base_errors(ident) -> np.ndarray:
    """Relative error of each base parameter of the identified model against the truth,
    for the parameters that carry at least 1e-3 of the largest torque contribution."""
    rows = ident.report["base_parameters"]
    true = np.array([b["true"] for b in rows])
    got = np.array([b["identified"] for b in rows])
    cols = ident.samples.W[:, :, ident.base.columns]
    weight = np.abs(true) * np.sqrt(np.mean(cols**2, axis=(0, 1)))
    big = weight > 1e-3 * weight.max()
    return np.abs(got - true)[big] / np.abs(true)[big]


def test_noise_free_identification_recovers_the_plant(noise_free):
    r = noise_free.report
    nominal, identified = r["nominal"], r["identified"]
    # the controller's model starts ±10 % off
    assert max(nominal["gravity_torque_error_rel"]) > 0.02
    assert nominal["mass_matrix_error_rel"] > 0.02
    # identified: what the plant is, tightly
    assert max(identified["gravity_torque_error_rel"]) < 0.005
    assert identified["mass_matrix_error_rel"] < 0.01
    assert max(abs(e) for e in identified["damping_error_rel"]) < 0.02
    assert np.max(_base_errors(noise_free)) < 0.02
    assert max(r["fit"]["torque_residual_rel"]["identified"]) < 0.01
    assert max(r["fit"]["torque_residual_rel"]["nominal"]) > 0.02
    assert consistent(noise_free.fit.pi, noise_free.built.robot.n)
    # the identified gravity torque is at least 10x better than the nominal one
    assert (max(identified["gravity_torque_error_Nm"])
            < 0.1 * max(nominal["gravity_torque_error_Nm"]))


def test_quantized_identification_recovers_the_plant_more_loosely(quantized):
    identified = quantized.report["identified"]
    assert max(identified["gravity_torque_error_rel"]) < 0.01
    assert identified["mass_matrix_error_rel"] < 0.02
    assert max(abs(e) for e in identified["damping_error_rel"]) < 0.05
    assert np.max(_base_errors(quantized)) < 0.05


def test_replayed_observer_is_the_controller_s(noise_free):
    log = noise_free.log
    qd_hat, _ = ident_module.observer_replay(noise_free.built.controller, log.y, log.tau)
    np.testing.assert_allclose(qd_hat, log.qd_hat, rtol=0.0, atol=1e-12)
    assert not np.any(log.lam > 0.0)  # free motion throughout


def test_model_file_round_trips_and_the_controller_uses_it(noise_free, tmp_path):
    model, report = write_results(noise_free, tmp_path)
    assert json.loads(report.read_text())["scenario"] == "paper-simulation"
    robot = noise_free.built.robot
    params, coulomb = read_model_file(model, robot, "controller.model_file")
    for key in ("mass", "com", "inertia", "armature", "damping"):
        np.testing.assert_array_equal(getattr(params, key), getattr(noise_free.params, key))
    np.testing.assert_array_equal(coulomb, noise_free.coulomb)
    built = build(load_scenario("paper-simulation",
                                [*ERROR, f"controller.model_file='{model}'"]))
    np.testing.assert_array_equal(built.controller.robot.mass, noise_free.params.mass)


def _write(path, robot, **changes):
    params = robot.params._replace(**{k: v for k, v in changes.items() if k != "coulomb"})
    write_model_file(path, robot, params, changes.get("coulomb", np.zeros(robot.n)), {})
    return path


@pytest.mark.parametrize(("make", "text"), [
    (lambda p, r: p / "absent.json", r"the file does not exist"),
    (lambda p, r: (p / "bad.json").write_text("{") and p / "bad.json",
     r"not a readable JSON model file"),
    (lambda p, r: _write(p / "touch.json", load("geomagic-touch")),
     r"a model of 'geomagic-touch'; allowed: a model of the scenario's robot 'crs-a465-planar'"),
    (lambda p, r: _write(p / "neg.json", r, mass=-r.params.mass), r"mass of link 1 .* > 0"),
    (lambda p, r: _write(p / "coul.json", r, coulomb=-np.ones(3)), r"'coulomb' .* >= 0"),
])
def test_bad_model_files_name_the_key(tmp_path, make, text):
    path = make(tmp_path, load("crs-a465-planar"))
    with pytest.raises(InputError, match=rf"^controller\.model_file = .*{text}"):
        build(load_scenario("paper-simulation", [f"controller.model_file='{path}'"]))


def test_model_file_with_the_wrong_joint_count(tmp_path):
    robot = load("crs-a465-planar")
    path = _write(tmp_path / "m.json", robot)
    data = json.loads(path.read_text())
    data["mass"] = data["mass"][:2]
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"^controller\.model_file = .*'mass' has shape \(2,\) "
                       r"\(2 joints\); allowed: \(3,\), one entry per joint"):
        build(load_scenario("paper-simulation", [f"controller.model_file='{path}'"]))


@pytest.mark.parametrize(("options", "text"), [
    ({"duration": 1.0}, r"--duration = 1 s; allowed: > 1\.25 s"),
    ({"duration": 3.0005}, r"--duration = 3\.0005 s; allowed: a whole number of samples"),
    ({"amplitude": 0.0}, r"--amplitude = 0 rad; allowed: \(0, 1\.571\]"),
    ({"start_distance": 0.01}, r"--start-distance = 0\.01 m; allowed: > 0\.015 m"),
])
def test_bad_options_are_input_errors(options, text):
    with pytest.raises(InputError, match=text):
        identify(load_scenario("paper-simulation"), **options)


def test_cli_identify_reduced(tmp_path):
    """The command as a user runs it (a short excitation), then a bad option."""
    out = tmp_path / "id"
    proc = subprocess.run([sys.executable, "-m", "palpate.cli", "identify", "paper-simulation",
                           "--duration", "4", "--set", "model_error.scale=0.1", "--out",
                           str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "mass matrix" in proc.stdout and "controller.model_file=" in proc.stdout
    report = json.loads((out / "identification.json").read_text())
    assert max(report["identified"]["gravity_torque_error_rel"]) < 0.01
    page = (out / "report.html").read_text()
    assert "palpate identify: paper-simulation" in page and "gravity_torque_error_rel" in page
    bad = subprocess.run([sys.executable, "-m", "palpate.cli", "identify", "paper-simulation",
                          "--duration", "0.5"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "palpate: error: --duration = 0.5 s; allowed: > 1.25 s"]


def test_model_file_rejects_an_inertia_that_is_not_positive_semi_definite(tmp_path):
    robot = load("crs-a465-planar")
    inertia = robot.params.inertia.copy()
    inertia[1] = np.diag([-1e-3, 1e-2, 1e-2])
    path = _write(tmp_path / "m.json", robot, inertia=inertia)
    with pytest.raises(InputError, match=r"inertia of link 2 \(joint3_elbow\) must be "
                       r"symmetric positive semi-definite"):
        read_model_file(path, robot, "controller.model_file")


def test_spatial_arms_are_not_identified_yet():
    with pytest.raises(InputError, match=r"identify: ur5 is a spatial arm \(3 task coordinates, "
                       r"6 joints\); allowed: a robot with one task coordinate per joint"):
        identify(load_scenario("ur5-polish"), duration=2.0)
