"""The baselines (oracle, momentum, admittance) and ``palpate compare``.

The closed-loop checks run 1-2 s of paper-simulation through the interpreted loop
(``run_samples.py_func``, the path of the MuJoCo plant, which calls the same compiled
controller): each baseline then compiles its step and the supervised step around it, not
a whole compiled loop of its own (about half the compilation). The compare CLI runs the
paper's kernel only (``paper`` and ``paper-no-adaptation`` share it).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from palpate import cli, loop, sim
from palpate.control import registry
from palpate.control.baselines import AdmittanceParams, MomentumParams, OracleParams
from palpate.control.controller import controller_step_into
from palpate.errors import InputError
from palpate.metrics import angle_between_deg
from palpate.robots import chain
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import ftsensor, sensor
from palpate.sim.truth import allocate_truth

SHORT = ["task.duration=1.5", "settle_time_s=0.5"]


def _run(kind: str, extra=()):
    """A short paper-simulation with ``controller.kind = kind`` through the interpreted
    loop; returns the build, the log and the controller's buffers at the end."""
    built = build(load_scenario("paper-simulation", [*SHORT, f'controller.kind="{kind}"',
                                                     *extra]))
    model, data = sim.plant_module("rigid").make(built)
    log = loop.allocate_log(built.n_samples, built.robot.n)
    args = loop.loop_arguments(built, model, data, log)
    status, done = loop.run_samples.py_func(*args)
    assert status == 0 and done == built.n_samples
    return built, log, args.ctrl.data.buffers


def _after(log, t0: float = 0.5) -> np.ndarray:
    return log.t >= t0


# --- the extra sensors ---------------------------------------------------------------------
def test_ft_sensor_filters_the_force_and_differences_the_encoders():
    T, res = 0.002, np.array([1e-3, 2e-3, 4e-3])
    A = ftsensor.aux_params(T, 100.0)
    S = ftsensor.aux_state(3)
    r = ftsensor.allocate_readings(3, 3)
    enc = sensor.SensorParams(res, 0, sensor.IDENTITY)
    truth = allocate_truth(3)
    truth.lam[0], truth.normal[:] = 5.0, [0.0, 0.6, 0.8]
    alpha = 1.0 - np.exp(-2.0 * np.pi * 100.0 * T)
    assert A.alpha == pytest.approx(alpha)
    q = [np.array([0.1, 0.2, 0.3]), np.array([0.10041, 0.2, 0.2979])]
    f_noise = [np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.4, -0.1])]
    errors = []
    for k in range(2):
        truth.q[:], truth.qd[:] = q[k], [1.0, -2.0, 3.0]
        ftsensor.readings_into(A, S, enc, truth, np.zeros(3), f_noise[k], r, 3)
        errors.append(np.round(q[k] / res) * res - q[k])
        if k == 0:  # the first sample: the raw force, the true velocity
            np.testing.assert_allclose(r.force, 5.0 * truth.normal + f_noise[0])
            np.testing.assert_array_equal(r.qd, truth.qd)
    raw = 5.0 * truth.normal + f_noise[1]
    first = 5.0 * truth.normal + f_noise[0]
    np.testing.assert_allclose(r.force, first + alpha * (raw - first), rtol=1e-14)
    np.testing.assert_allclose(r.qd, truth.qd + (errors[1] - errors[0]) / T, rtol=1e-12)
    np.testing.assert_array_equal(r.normal, truth.normal)


def test_only_baselines_with_sensors_get_readings():
    paper = build(load_scenario("paper-simulation", SHORT))
    assert not ftsensor.enabled(paper.aux) and paper.aux_noise.shape == (0, 3)
    assert not registry.reads_sensors(paper.controller)
    # the paper's step keeps its inputs: time and joint reading
    assert registry.CONTROLLERS[type(paper.controller)].step is controller_step_into
    for kind, params, reads in (("oracle", OracleParams, True), ("momentum", MomentumParams,
                                                                  False),
                                ("admittance", AdmittanceParams, True)):
        b = build(load_scenario("paper-simulation", [*SHORT, f'controller.kind="{kind}"']))
        assert isinstance(b.controller, params) and registry.reads_sensors(b.controller) is reads
        assert ftsensor.enabled(b.aux) is reads
        # the paper's random streams are kept: the same encoder noise and model factors
        np.testing.assert_array_equal(b.noise, paper.noise)
        np.testing.assert_array_equal(b.model_factors, paper.model_factors)
        if reads:  # 0.2 N per position row on the CRS arm, none on the angle row
            assert b.aux_noise.shape == (b.n_samples, 3)
            assert np.std(b.aux_noise[:, :2]) == pytest.approx(0.2, rel=0.05)
            assert not b.aux_noise[:, 2].any()


# --- the baselines in closed loop ----------------------------------------------------------
def test_oracle_estimates_the_force_to_its_sensor_noise():
    built, log, _ = _run("oracle")
    after = _after(log)
    alpha = built.aux.alpha
    # 0.2 N per axis through the 100 Hz first-order filter: σ √(α / (2 − α)) along the normal
    sigma = 0.2 * np.sqrt(alpha / (2.0 - alpha))
    err = log.lam_hat[after] - log.lam[after]
    print(f"\noracle: force estimation error {np.std(err):.4f} N rms, filtered noise "
          f"{sigma:.4f} N; force error {np.sqrt(np.mean((log.lam - log.lam_d)[after]**2)):.4f}")
    assert np.sqrt(np.mean(err**2)) == pytest.approx(sigma, rel=0.15)
    np.testing.assert_allclose(log.J_hat, log.normal, rtol=0, atol=1e-15)  # the true normal
    np.testing.assert_array_equal(log.qd_hat, log.qd)  # ideal encoders: exact velocity
    assert np.sqrt(np.mean((log.lam - log.lam_d)[after] ** 2)) < 0.1


def test_momentum_observer_recovers_the_contact_torque():
    built, log, B = _run("momentum")
    T = built.scenario.controller.T
    # the finite-difference velocity of the readings
    np.testing.assert_allclose(log.qd_hat[1:], np.diff(log.y, axis=0) / T, rtol=0, atol=1e-12)
    # noise-free rigid plant: the residual r = K_O I is the true contact torque J_φᵀ λ
    # (lagged by 1/K_O = 20 ms behind a torque that changes by < 0.1 % over that time)
    r = built.controller.gain * B.xhat[2]
    true = chain.jacobian(built.robot.params, log.q[-1]).T @ log.normal[-1] * log.lam[-1]
    rel = np.linalg.norm(r - true) / np.linalg.norm(true)
    after = _after(log)
    err = np.sqrt(np.mean((log.lam_hat - log.lam)[after] ** 2))
    print(f"\nmomentum: |r − J_φᵀλ| / |J_φᵀλ| = {rel:.2e} at {log.t[-1]:.3f} s, force "
          f"estimation error {err:.2e} N rms")
    assert rel < 1e-3
    assert err < 0.01  # of λ_d = 10 N
    # the normal estimator (24) runs on it and turns toward the true normal
    angle = angle_between_deg(log.J_hat, log.normal)
    assert angle[-1] < angle[0] - 5.0


def test_admittance_keeps_contact_and_the_force():
    _, log, _ = _run("admittance")
    after = _after(log)
    force_err = np.sqrt(np.mean((log.lam - log.lam_d)[after] ** 2))
    angle = angle_between_deg(log.J_hat, log.normal)[after]
    print(f"\nadmittance: force error {force_err:.4f} N rms, min force "
          f"{log.lam[after].min():.3f} N, normal angle {angle.max():.3f} deg max")
    assert log.lam.min() > 5.0  # never near a separation (λ_d = 10 N)
    assert force_err < 0.15
    assert angle.max() < 1.0  # the filtered force direction is the normal


def test_baseline_choices_are_checked():
    with pytest.raises(InputError, match=r"controller\.kind"):
        load_scenario("paper-simulation", ['controller.kind="pid"'])
    with pytest.raises(InputError, match=r"controller\.kind = 'admittance'.*startup"):
        build(load_scenario("approach-and-slide", ['controller.kind="admittance"']))
    with pytest.raises(InputError, match=r"baseline\.ft_cutoff_hz"):
        load_scenario("paper-simulation", ["baseline.ft_cutoff_hz=0"])


def test_realtime_controller_takes_readings_only_where_they_are_read():
    import palpate

    sc = load_scenario("paper-simulation", SHORT)
    plain, given = palpate.Controller(sc), palpate.Controller(sc)
    y = plain.state.xhat[0]
    readings = ftsensor.Readings(np.full(3, 5.0), np.ones(3), np.array([1.0, 0.0, 0.0]))
    for k in range(3):  # the paper's controller ignores them
        np.testing.assert_array_equal(plain.step(k * 1e-3, y), given.step(k * 1e-3, y,
                                                                           readings))
    bad = ftsensor.Readings(np.zeros(2), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError, match=r"readings\.force must have shape \(3,\), got \(2,\)"):
        given.step(0.003, y, bad)
    given._needs_readings = True  # as for an oracle or an admittance (reads_sensors)
    with pytest.raises(InputError, match="readings: this controller"):
        given.step(0.003, y)


# --- palpate compare -----------------------------------------------------------------------
def test_compare_prints_one_table_and_writes_its_folder(tmp_path, capsys):
    out = tmp_path / "cmp"
    code = cli.main(["compare", "paper-simulation", "--with", "paper,paper-no-adaptation",
                     "--seeds", "2", "--duration", "1", "--out", str(out), "--workers", "1"])
    printed = capsys.readouterr().out
    assert code == 0
    assert "paper-no-adaptation" in printed and "rms_force_error_N" in printed
    assert "±" in printed
    data = json.loads((out / "compare.json").read_text())
    assert data["controllers"] == ["paper", "paper-no-adaptation"] and data["seeds"] == [0, 1]
    assert data["overrides"]["paper-no-adaptation"][-1] == "controller.gamma=0.0"
    assert [(r["controller"], r["seed"]) for r in data["runs"]] == [
        ("paper", 0), ("paper-no-adaptation", 0), ("paper", 1), ("paper-no-adaptation", 1)]
    assert all(r["status"] == "ok" and r["metrics"]["steps"] == 1000 for r in data["runs"])
    summary = data["summary"]
    for key in ("rms_force_error_N", "rms_force_estimation_error_N", "rms_position_error_m",
                "final_normal_angle_error_deg", "max_normal_angle_error_deg",
                "contact_losses"):
        assert summary[key]["paper"]["n"] == 2
    # paper-simulation has no random element: the seeds agree
    assert summary["rms_force_error_N"]["paper"]["std"] == 0.0
    # without adaptation (γ = 0) the normal stays at its 30° guess; (24) turns it
    final = summary["final_normal_angle_error_deg"]
    assert final["paper-no-adaptation"]["mean"] == pytest.approx(30.0, abs=1.0)
    assert final["paper"]["mean"] < 20.0
    for name in ("compare_force.png", "compare_normal_angle.png",
                 "compare_position_error.png", "report.html"):
        assert (out / name).stat().st_size > 1000, name
    (out / "report.html").unlink()
    assert cli.main(["report", str(out)]) == 0  # the folder kind is registered
    page = (out / "report.html").read_text()
    assert "palpate compare: paper-simulation" in page and "paper-no-adaptation" in page


@pytest.mark.parametrize(("args", "message"), [
    (["--with", "paper,foo"], "--with: unknown controller 'foo'; allowed: paper, "),
    (["--with", "oracle,oracle"], "--with: 'oracle' is named twice"),
    (["--seeds", "0"], "--seeds 0: allowed: 1 to 1000"),
    (["--duration", "-1"], "--duration -1.0: allowed"),
])
def test_compare_rejects_bad_arguments_in_one_line(args, message, capsys, tmp_path):
    code = cli.main(["compare", "paper-simulation", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"palpate: error: {message}") and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_report_of_a_broken_compare_folder_is_one_line(tmp_path, capsys):
    (tmp_path / "compare.json").write_text("{not json")
    assert cli.main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "compare.json: not the output of palpate compare" in err and err.count("\n") == 1
