"""Controller blocks: observer gains and convergence, estimators, planner, law, closed loop."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys

import numpy as np
import pytest

import palpate
from palpate import functional
from palpate.control import estimators, law, observer, planner
from palpate.control.controller import (
    ControllerBuffers,
    ControllerWork,
    controller_buffers,
    controller_step_into,
    controller_work,
)
from palpate.errors import InputError
from palpate.robots.chain import ChainParams
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build


def test_gains_from_poles_match_the_paper():
    np.testing.assert_allclose(observer.gains_from_poles(-50.0, 2), [6.25e6, 5e5, 1.5e4, 200])
    np.testing.assert_allclose(observer.gains_from_poles(-120.0, 2),
                               [2.0736e8, 6.912e6, 8.64e4, 480])


@pytest.mark.parametrize("p", [1, 2, 3, 5])
def test_gains_place_the_roots_of_44(p):
    poles = -np.linspace(20.0, 80.0, p + 2)
    gains = observer.gains_from_poles(poles, p)
    roots = np.roots(np.concatenate([[1.0], gains[::-1]]))
    np.testing.assert_allclose(np.sort(roots.real), np.sort(poles), rtol=1e-6)


@pytest.mark.parametrize(("poles", "p", "text"), [
    (-50.0, 0, "p must be an integer >= 1"),
    (5.0, 2, "left half plane"),
    ([-1.0, -2.0], 2, r"p \+ 2 = 4"),
    ([-1 + 1j, -1 + 1j, -2, -3], 2, "conjugate"),
])
def test_gains_bad_input(poles, p, text):
    with pytest.raises(InputError, match=text):
        observer.gains_from_poles(poles, p)


def _linear_joint() -> ChainParams:
    """One revolute joint about z, no gravity: q̈ = (τ − d q̇)/h + z1 is linear."""
    return ChainParams(
        joint_xyz=np.zeros((1, 3)), joint_rot=np.eye(3)[None], joint_axis=np.array([[0, 0, 1.0]]),
        mass=np.array([1.0]), com=np.array([[0.2, 0.0, 0.0]]), inertia=np.zeros((1, 3, 3)),
        armature=np.array([0.06]), damping=np.array([0.3]), gravity=np.zeros(3),
        tip_xyz=np.array([0.4, 0.0, 0.0]), tip_rot=np.eye(3),
        task_rows=np.array([5], dtype=np.int64), angle_offset=np.zeros(1),
        angle_sign=np.ones((1, 1)), joint_ids=(0,))


@pytest.mark.parametrize("p", [1, 2, 3])
def test_observer_converges_on_a_known_linear_system(p):
    """z1 a polynomial of degree p − 1 is in the internal model: the errors vanish."""
    robot = _linear_joint()
    h, d = 0.1, 0.3  # armature + m c² ; damping
    gains = observer.gains_from_poles(-40.0, p)
    T = 1e-4
    coeffs = [0.5, -0.8, 0.6][:p]
    z1 = lambda t: sum(c * t**i for i, c in enumerate(coeffs))  # noqa: E731
    tau = lambda t: 0.2 * np.sin(3 * t)  # noqa: E731
    q, qd = 0.1, 0.0
    xhat = observer.initial_observer_state(np.array([q]), p)
    sub = 10
    errs = []
    for k in range(int(3.0 / T)):
        t = k * T
        xhat = observer.observer_step(robot, gains, T, xhat, np.array([q]), np.array([tau(t - T)]))
        errs.append((abs(xhat[1, 0] - qd), abs(xhat[2, 0] - z1(t))))
        for j in range(sub):  # the true system by fine RK2
            s = t + j * T / sub
            a = (tau(s) - d * qd) / h + z1(s)
            vm = qd + 0.5 * T / sub * a
            am = (tau(s) - d * vm) / h + z1(s + 0.5 * T / sub)
            q, qd = q + T / sub * vm, qd + T / sub * am
    errs = np.array(errs)
    late = errs[int(2.0 / T):]
    assert late[:, 0].max() < 1e-3 and late[:, 1].max() < 2e-2 * max(1.0, abs(z1(3.0)))
    # the error really decays from its start-up value
    assert late[:, 1].max() < 1e-2 * errs[:, 1].max()


def test_normal_rate_is_tangent_so_the_norm_is_invariant():
    """Eq. (25): Ĵ_φx · d/dt Ĵ_φxᵀ = 0, so ‖Ĵ_φx‖ stays 1."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        J = rng.normal(size=3)
        J /= np.linalg.norm(J)
        f = rng.normal(size=3) * 10
        lam = estimators.force_estimate(f, J, False, 3)
        rate = estimators.normal_rate(f, lam, J, 0.6, 1e-4, estimators.PROJECTED)
        assert abs(J @ rate) < 1e-12 * np.linalg.norm(rate)
        J_next = estimators.normal_step(J, rate, 1e-3)
        assert np.linalg.norm(J_next) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("variant", [estimators.PROJECTED, estimators.LOWPASS])
def test_normal_estimate_converges_to_the_force_direction(variant):
    n = np.array([0.0, 0.0, 1.0])
    J = np.array([np.sqrt(0.1), -np.sqrt(0.1), np.sqrt(0.8)])
    theta0 = np.degrees(np.arccos(J @ n))
    gamma, T = 0.5, 1e-3
    for _ in range(int(5.0 / T)):
        f = 2.0 * n
        rate = estimators.normal_rate(f, estimators.force_estimate(f, J, False, 3), J, gamma, 1e-4,
                                      variant)
        J = estimators.normal_step(J, rate, T)
    angle = np.degrees(np.arccos(np.clip(J @ n, -1, 1)))
    if variant == estimators.PROJECTED:
        # the scalar model of (24): θ(t) = 2 atan(tan(θ0/2) e^{−γ t λ/(λ+ε)})
        expected = np.degrees(2 * np.arctan(np.tan(np.radians(theta0) / 2) * np.exp(-gamma * 5.0)))
        assert angle == pytest.approx(expected, rel=5e-3)
    assert angle < 0.1 * theta0


def test_signed_force_estimate_sees_the_sign():
    J = np.array([0.0, 1.0, 0.0])
    assert estimators.force_estimate(-3.0 * J, J, True, 3) == pytest.approx(-3.0)
    assert estimators.force_estimate(-3.0 * J, J, False, 3) == pytest.approx(3.0)


def test_quintic_profile_and_its_rate():
    segs, counts = planner.pack_profiles([[(1.0, 3.0, 0.2, 0.5), (4.0, 5.0, 0.5, 0.1)]])
    for t in np.linspace(0.0, 6.0, 61):
        _, r = planner.profile_value(segs, counts, 0, t)
        e = 1e-6
        num = (planner.profile_value(segs, counts, 0, t + e)[0]
               - planner.profile_value(segs, counts, 0, t - e)[0]) / (2 * e)
        assert r == pytest.approx(num, abs=1e-6)
    assert planner.profile_value(segs, counts, 0, 0.5)[0] == 0.2
    assert planner.profile_value(segs, counts, 0, 3.5)[0] == pytest.approx(0.5)
    assert planner.profile_value(segs, counts, 0, 9.0)[0] == pytest.approx(0.1)


def test_tangent_plane_solution_and_its_analytic_rate():
    built = build(load_scenario("paper-simulation"))
    P = built.controller.planner
    rng = np.random.default_rng(2)
    J = rng.normal(size=3)
    J /= np.linalg.norm(J)
    Jr = rng.normal(size=3) * 0.1
    x_a = built.x0 + rng.normal(size=3) * 1e-3
    xa_rate = rng.normal(size=3) * 1e-2

    def solved(t):
        Jt = J + Jr * t
        x_d, xd_d = planner.offline_rows(P, 5.0 + t, Jt, Jr)
        planner.solve_tangent_plane(P, x_d, xd_d, x_a + xa_rate * t, xa_rate, Jt, Jr, 3)  # in place
        return x_d, xd_d

    x_d, xd_d = solved(0.0)
    assert J @ (x_d - x_a) == pytest.approx(0.0, abs=1e-15)  # eq. (28)
    e = 1e-6
    num = (solved(e)[0] - solved(-e)[0]) / (2 * e)
    np.testing.assert_allclose(xd_d, num, atol=1e-7)


def test_free_motion_law_is_a_pid_and_hybrid_projection():
    rng = np.random.default_rng(4)
    J = rng.normal(size=(3, 3))
    Jh = np.array([0.6, 0.8, 0.0])
    e1, qdh, qdd, ie = rng.normal(size=(4, 3))
    Kp, Kv, Ki = np.array([40.0, 30, 2]), np.array([4.0, 3, 1]), np.array([1.0, 2, 3])
    tau = law.hybrid_torque(J, Jh, e1, qdh, qdd, ie, 0.0, 0.0, Kp, Kv, Ki, 0.0, True)
    np.testing.assert_allclose(tau, -Kp * e1 - Kv * (qdh - qdd) - Ki * ie)
    # hybrid: the integral acts only in the estimated tangent subspace, the force along Ĵ_φ
    base = law.hybrid_torque(J, Jh, e1, qdh, qdd, np.zeros(3), 0.0, 0.0, Kp, Kv, Ki, 0.0, False)
    with_int = law.hybrid_torque(J, Jh, e1, qdh, qdd, ie, 0.0, 0.0, Kp, Kv, Ki, 0.0, False)
    J_phi = J.T @ Jh
    assert J_phi @ (with_int - base) == pytest.approx(0.0, abs=1e-12)
    push = law.hybrid_torque(J, Jh, e1, qdh, qdd, np.zeros(3), 5.0, 0.0, Kp, Kv, Ki, 0.0, False)
    np.testing.assert_allclose(push - base, -J_phi * 5.0, atol=1e-12)


def test_controller_sees_only_time_and_reading():
    # its parameters, its scratch and its own buffers, then the time and the reading
    assert list(inspect.signature(controller_step_into.py_func).parameters) == [
        "P", "W", "B", "t", "y"]
    for kind in (ControllerBuffers, ControllerWork):
        assert not set(kind._fields) & {"qd", "lam", "normal", "contact"}, kind.__name__


def test_realtime_api_matches_the_pure_step():
    ctrl = palpate.Controller("paper-simulation")
    built = build(load_scenario("paper-simulation"))
    state = built.controller_state
    W = controller_work(built.robot.n, state.xhat.shape[0] - 2)
    B = controller_buffers(state)
    step = functional.pure(controller_step_into)
    y = built.q0
    buf = ctrl.tau
    for k in range(5):
        out = ctrl.step(k * 1e-3, y)
        _, (W, B, _, _) = step(built.controller, W, B, k * 1e-3, y)
        assert out is buf
        np.testing.assert_array_equal(out, B.tau)
    for a, b in zip(ctrl.state, B, strict=True):
        for u, v in zip(a, b, strict=True) if isinstance(a, tuple) else [(a, b)]:
            np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize(("override", "text"), [
    ("controller.Kp=[4000.0, -1.0, 200.0]", "greater than 0"),
    ("observer.poles=5.0", "left half plane"),
    ("observer.p=0", "greater than or equal to 1"),
    ("plant.substeps=2.5", "substeps"),
    ("task.force=[[0.0, 10.0, 10.0, 0.0]]", "reaches 0 N; allowed with controller.startup"),
    ("task.project_start=false", "off the surface"),
    ("controller.Kv=[1.0, 2.0]", "3 values"),
    ("robot.name='puma'", "unknown robot"),
    ("bogus.key=1", "bogus"),
    ("task.rows.x.segments=[[0.0, 20.0, 0.1934, 0.9]]", "not feasible at t = "),
])
def test_bad_scenarios_name_the_field(override, text):
    with pytest.raises(InputError, match=text):
        build(load_scenario("paper-simulation", [override]))


def test_cli_bad_input_exits_2_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "palpate.cli", "run", "paper-simulation", "--out", str(tmp_path),
         "--set", "observer.poles=3.0"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("palpate: error:") and "poles" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def paper_run():
    return run_scenario(load_scenario("paper-simulation"))


@pytest.mark.slow
def test_paper_simulation_reproduces_sec_4_1(paper_run):
    m = paper_run.metrics
    assert paper_run.ok, paper_run.message
    lam_d = m["mean_desired_force_N"]
    assert m["rms_force_error_N"] <= 0.01 * lam_d
    assert m["rms_force_estimation_error_N"] <= 0.01 * lam_d
    assert m["final_normal_angle_error_deg"] <= 0.5
    assert m["max_normal_angle_error_deg"] < 12.0
    assert m["rms_position_error_m"] <= 0.5e-3
    assert not m["lost_contact"]
    assert m["initial_normal_angle_error_deg"] == pytest.approx(30.0, abs=1e-9)
    assert m["max_constraint_violation_m"] < 1e-9
    assert m["joints_outside_published_limits"] == ["joint3_elbow"]
    assert all(f < 1.0 for f in m["max_torque_fraction_of_limit"])


@pytest.mark.slow
def test_without_adaptation_the_normal_estimate_stays_put():
    r = run_scenario(load_scenario("paper-simulation", ["controller.gamma=0.0"]))
    assert r.ok
    assert r.metrics["final_normal_angle_error_deg"] > 20.0
    np.testing.assert_allclose(r.log.J_hat[-1], r.log.J_hat[0], atol=1e-12)


@pytest.mark.slow
def test_slow_observer_ends_in_a_divergence_report():
    r = run_scenario(load_scenario("paper-simulation", ["observer.poles=-5.0"]))
    assert not r.ok
    assert r.message.startswith("stopped at t = ")
    assert np.all(np.isfinite(r.log.q)) and np.all(np.isfinite(r.log.tau))
    assert len(r.log.t) < 25000


@pytest.mark.slow
def test_force_estimation_error_shrinks_as_the_poles_move_left():
    """Theorem 3.1's ultimate bound shrinks with faster poles (noise-free).

    Run at T = 0.25 ms over the first 8 s: at T = 1 ms the forward-Euler observer has an
    error floor of about 3e-5 x λ_d while sliding, which hides the −100 -> −150 gain.
    """
    errors = []
    for pole in (-50.0, -100.0, -150.0):
        r = run_scenario(load_scenario("paper-simulation", [
            f"observer.poles={pole}", "controller.T=0.00025", "task.duration=8.0"]))
        assert r.ok
        errors.append(r.metrics["rms_force_estimation_error_N"])
    assert errors[0] > errors[1] > errors[2], errors


def test_cli_diverging_run_reports_writes_and_never_overwrites(tmp_path):
    out = tmp_path / "div"
    cmd = [sys.executable, "-m", "palpate.cli", "run", "paper-simulation", "--out", str(out),
           "--set", "observer.poles=-5.0", "--no-figures"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 3, first.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "stopped" and metrics["message"].startswith("stopped at t = ")
    assert (out / "timeseries.nc").stat().st_size > 0
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert second.returncode == 3
    assert (tmp_path / "div-2" / "metrics.json").exists()
    assert json.loads((out / "metrics.json").read_text()) == metrics


def test_orientation_aligned_with_the_estimated_normal():
    """``rows.rz.type = "normal"``: the tool angle turns exactly as −Ĵ_φx turns."""
    # (from a 30° wrong guess the fast initial turn of the wrist knocks the tool off the arc)
    r = run_scenario(load_scenario("paper-simulation", ['task.rows.rz.type="normal"',
                                                        "task.initial_normal_rotation_deg=0.0",
                                                        "task.duration=6.0"]))
    assert r.ok, r.message
    J = r.log.J_hat
    turn = np.unwrap(np.arctan2(-J[:, 1], -J[:, 0]))
    np.testing.assert_allclose(r.log.x_d[:, 2] - r.log.x_d[0, 2], turn - turn[0], atol=1e-12)
    assert abs(turn[-1] - turn[0]) > np.radians(3.0)  # the estimate really turned


@pytest.mark.parametrize("option", ['controller.estimator="lowpass"',
                                    "controller.signed_force=true"])
def test_estimator_options_close_the_loop(option):
    """The Remark 3.1 low-pass estimator and the signed force estimate both work in the loop."""
    r = run_scenario(load_scenario("paper-simulation", [option, "task.duration=8.0"]))
    assert r.ok, r.message
    assert r.metrics["rms_force_error_N"] < 0.01 * 10.0
    assert r.metrics["final_normal_angle_error_deg"] < 10.0  # down from 30°
