"""The friction-aware observer (``observer.friction``, :mod:`palpate.control.friction`,
``docs/friction.md``): the friction cone's split of the estimated force, μ̂'s least squares,
joint Coulomb friction in the observer's model, a short MuJoCo run and the option's
validation."""

from __future__ import annotations

import numpy as np
import pytest

import palpate
from palpate import cli
from palpate.control.controller import ControllerParams
from palpate.control.friction import (
    MIN_SLIDING_S,
    SPAN_COS,
    STICK_MU,
    FrictionModel,
    chord_into,
    contact_friction_into,
    decompose,
    initial_friction,
    integral_factor,
    joint_friction_into,
    unfrictioned_into,
)
from palpate.control.spatial import PoseParams
from palpate.control.stages import NoStage
from palpate.errors import InputError
from palpate.robots.modelfile import write_model_file
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.scenarios.build import CHORD_QUANTA, build, tip_quantum

RNG = np.random.default_rng(13)
T = 0.002


def _frame():
    """A random unit normal ``n`` and a unit tangent ``t ⊥ n``."""
    n = RNG.normal(size=3)
    n /= np.linalg.norm(n)
    t = np.cross(n, RNG.normal(size=3))
    return n, t / np.linalg.norm(t)


def _model(**changes) -> FrictionModel:
    base = FrictionModel(position_rows=np.ones(3), speed=1e-3, velocity_rate=50.0,
                         memory_rate=0.1, sine_max=1.0 / np.sqrt(2.0), rest_rate=0.2,
                         learn_after=0.0, joint_coulomb=np.zeros(3), coulomb_speed=0.01)
    return base._replace(**changes)


@pytest.mark.parametrize("mu", [0.0, 0.2, 0.7])
def test_decompose_gives_back_force_normal_and_friction(mu):
    n, t = _frame()
    lam, normal, friction = decompose(2.5 * n - mu * 2.5 * t, t)
    assert lam == pytest.approx(2.5, rel=1e-12)
    np.testing.assert_allclose(normal, n, atol=1e-12)
    assert friction == pytest.approx(mu, abs=1e-12)


def test_the_cone_split_ignores_the_velocitys_normal_error():
    # the compiled split turns f̂ back by atan μ toward the sliding side: a sliding
    # direction with any component along the normal (velocity noise) gives λ n exactly
    n, t = _frame()
    mu, lam = 0.3, 1.7
    f = lam * n - mu * lam * t
    for leak in (0.0, 0.4, -0.6):
        out = f.copy()
        unfrictioned_into(out, (t + leak * n) * 5.0, mu, np.linalg.norm(f), 3)
        np.testing.assert_allclose(out, lam * n, atol=1e-12)
    along = f.copy()  # a direction along f̂ (or a zero force) has no sliding side: unchanged
    unfrictioned_into(along, f, mu, np.linalg.norm(f), 3)
    np.testing.assert_array_equal(along, f)


def test_contact_friction_learns_mu_holds_at_rest_and_decays():
    n, t = _frame()
    mu, lam, speed = 0.25, 1.0, 0.01
    F, S = _model(), initial_friction(3, 0.0)
    J = np.eye(3)
    f_n = np.empty(3)
    for k in range(int(2.0 / T)):
        # the sliding direction turns in the plane; f̂ carries noise, q̂2 a normal error
        c, s = np.cos(0.5 * k * T), np.sin(0.5 * k * T)
        t_k = c * t + s * np.cross(n, t)
        qd = speed * t_k + 1e-3 * RNG.normal() * n
        f_n[:] = lam * n - mu * lam * t_k + 0.02 * RNG.normal(size=3)
        contact_friction_into(F, S, J, qd, T, True, f_n, 3, 3)
        if k * T < MIN_SLIDING_S * 0.9:
            assert S.mu[0] == 0.0  # too little sliding seen yet: μ̂ stays at its start
    assert S.mu[0] == pytest.approx(mu, rel=0.05)  # the noise: ±3 % over seeds
    f_slide = lam * n - mu * lam * t_k
    f_n[:] = f_slide
    contact_friction_into(F, S, J, speed * t_k, T, True, f_n, 3, 3)
    assert np.degrees(np.arccos(f_n @ n / np.linalg.norm(f_n))) < 1.0  # raw: atan μ = 14°
    assert np.linalg.norm(f_n) == pytest.approx(lam, rel=0.01)
    # at rest (once the filtered speed fell below v_s): μ̂ holds, the friction term decays
    # with the rest rate (e^-1 after 1/rate)
    for _ in range(50):
        f_n[:] = f_slide
        contact_friction_into(F, S, J, np.zeros(3), T, True, f_n, 3, 3)
    mu_end, hold = S.mu[0], S.hold[0]
    for _ in range(round(1.0 / F.rest_rate / T)):
        f_n[:] = f_slide
        contact_friction_into(F, S, J, np.zeros(3), T, True, f_n, 3, 3)
    assert S.mu[0] == pytest.approx(mu_end, rel=1e-12)  # its sums only forget, alike
    assert S.hold[0] == pytest.approx(hold * np.exp(-1.0), rel=0.01)


def test_no_learning_leaves_the_force_alone():
    n, t = _frame()
    F, S = _model(), initial_friction(3, 0.0)
    f = n - 0.2 * t
    out = f.copy()
    for _ in range(500):
        out[:] = f
        contact_friction_into(F, S, np.eye(3), 0.01 * t, T, False, out, 3, 3)
    assert S.mu[0] == 0.0 and S.den[0] == 0.0
    np.testing.assert_array_equal(out, f)


def test_joint_coulomb_friction_enters_the_observers_model():
    F = _model(joint_coulomb=np.array([0.01, 0.02, 0.0]), coulomb_speed=0.01)
    N = np.array([1.0, 2.0, 3.0])
    joint_friction_into(F, np.array([1.0, -0.005, 0.3]), N, 3)
    np.testing.assert_allclose(N, [1.0 + 0.01 * np.tanh(100.0), 2.0 - 0.02 * np.tanh(0.5),
                                   3.0])


def test_the_position_integral_stops_at_rest_once_friction_is_known():
    # sliding, or nothing learned yet: the paper's ∫e1; at rest on a learned friction that
    # can hold the tool: frozen (the wind-up that breaks it free in micro-slips); on a
    # frictionless surface (μ̂ ≈ 0) the paper's, blended by the sliding weight between
    assert integral_factor(1.0, 0.4, True) == 1.0
    assert integral_factor(0.0, 0.4, False) == 1.0
    assert integral_factor(0.0, 0.2, True) == 0.0
    assert integral_factor(0.0, STICK_MU, True) == 0.0
    assert integral_factor(0.0, 0.0, True) == 1.0
    assert integral_factor(0.0, 0.25 * STICK_MU, True) == pytest.approx(0.75)
    assert integral_factor(0.3, 0.2, True) == pytest.approx(0.3)


def test_the_motions_chord_on_quantized_readings_stays_in_the_plane():
    # a tool sliding slowly along a line in the plane z = const (its height wobbling by
    # 0.2 q, so that the readings' z flickers between two steps), read through a grid of
    # step q: the step-to-step rate is the grid's steps, up to 45° out of the plane; each
    # chord of length L is within 2 q / L of the line, and out of the plane by ≤ q / L
    q, L = 5e-5, 40 * 5e-5
    rows = np.ones(3)
    anchor, chord, older = np.zeros(3), np.zeros(3), np.zeros(3)
    line = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    turns, worst, out = 0, 0.0, 0.0
    for k in range(4000):
        true = 1e-6 * k * line + [0.0, 0.0, (0.5 + 0.2 * np.sin(0.02 * k)) * q]
        x = np.round(true / q) * q
        if k == 0:
            anchor[:] = x
        before = chord.copy()
        chord_into(anchor, chord, older, x, rows, L, 3)
        if not np.array_equal(before, chord):
            turns += 1
            assert np.linalg.norm(chord) == pytest.approx(1.0, rel=1e-12)
            worst = max(worst, np.arccos(min(1.0, chord @ line)))
            out = max(out, abs(chord[2]))
    assert turns == pytest.approx(4000 * 1e-6 / L, abs=2)  # one chord per L travelled
    assert worst < 2.0 * q / L
    assert 0.0 < out <= q / L + 1e-12
    assert abs(older @ chord) > np.cos(2.0 * q / L)  # a straight slide: the first chord


def test_the_older_chord_spans_the_plane_on_a_turning_slide():
    # a circle (radius 25 mm, chords of 3 mm: 6.9° of turn each) in the plane z = 0: the
    # older chord is renewed once the motion has turned 60° past it, so its line and the
    # last chord's are never more than 60° + one chord's turn apart, at least 20° apart on
    # most of the circle (the part the stage reads), and both lie in the plane
    R, L = 0.025, 0.003
    rows = np.ones(3)
    anchor, chord, older = np.zeros(3), np.zeros(3), np.zeros(3)
    apart, spans = [], 0
    for k, a in enumerate(np.linspace(0.0, 2 * np.pi, 20000)):
        x = np.array([R * np.cos(a), R * np.sin(a), 0.0])
        if k == 0:
            anchor[:] = x
        before = chord.copy()
        chord_into(anchor, chord, older, x, rows, L, 3)
        if not np.array_equal(before, chord):
            apart.append(np.degrees(np.arccos(min(1.0, abs(older @ chord)))))
            spans += abs(older @ chord) < SPAN_COS
            assert older[2] == 0.0 and chord[2] == 0.0
    turn = np.degrees(L / R)
    assert max(apart) <= 60.0 + turn + 1e-9
    assert spans >= 0.6 * len(apart)


def test_the_chord_is_the_encoders_tip_step_times_its_quanta():
    touch = build(load_scenario("paper-experiment", ["observer.friction=true"]))
    step = tip_quantum(touch.scenario, touch.robot, touch.controller_state.q_d)
    # 0.055 mm on the waist's 0.2 m lever; the openhaptics elbow reads the shoulder too
    assert 5.5e-5 <= step < 1.2e-4
    assert touch.controller.friction.chord == pytest.approx(CHORD_QUANTA * step, rel=1e-3)
    plain = build(load_scenario("ur5-polish", ["observer.friction=true"]))
    assert plain.controller.friction.chord == 0.0  # unquantized: the low-passed rate


SHORT = ["model_error.scale=0.0", "task.duration=8.0", "controller.gamma=0.2",
         "task.initial_normal=[0.0, 0.0, 1.0]"]


def test_friction_aware_observer_removes_the_friction_tilt_on_mujoco():
    # paper-experiment at μ = 0.2 started on the true normal, 5 s of circle, γ = 0.2 so that
    # the friction tilt shows within the run; the stick before the tool breaks free
    # (t < 5 s) tilts both alike (docs/friction.md: not observable at rest)
    off = run_scenario(load_scenario("paper-experiment", SHORT))
    on = run_scenario(load_scenario("paper-experiment", [*SHORT, "observer.friction=true"]))
    assert off.ok and on.ok
    tilt_off = off.metrics["final_normal_angle_error_deg"]
    tilt_on = on.metrics["final_normal_angle_error_deg"]
    assert tilt_off > 3.5  # measured 4.55°
    assert tilt_on < 0.5 * tilt_off  # measured 1.57°
    assert on.metrics["final_friction_estimate"] == pytest.approx(0.2, abs=0.03)
    assert "mu_hat" in on.to_dataset() and "mu_hat" not in off.to_dataset()
    assert np.all(np.isnan(off.log.mu_hat))


def test_the_option_picks_the_controller_and_the_real_time_class_holds_its_state():
    plain = build(load_scenario("paper-experiment"))
    assert type(plain.controller) is ControllerParams
    # the option off: no friction stage and no state of it (the paper's kernel)
    assert type(plain.controller.friction) is NoStage
    assert type(plain.controller_state.friction) is NoStage
    built = build(load_scenario("paper-experiment", [
        "observer.friction=true", "observer.joint_coulomb=[0.001, 0.002, 0.003]",
        "observer.joint_viscous=0.01"]))
    assert type(built.controller) is ControllerParams  # the paper's, with the stage
    assert type(built.controller.friction) is FrictionModel
    np.testing.assert_array_equal(built.controller.friction.joint_coulomb,
                                  [0.001, 0.002, 0.003])
    np.testing.assert_allclose(built.core.robot.damping, plain.core.robot.damping + 0.01)
    spatial = build(load_scenario("ur5-polish", ["observer.friction=true"]))
    # spatial × friction composes: both stages in the one parameter type
    assert type(spatial.controller) is ControllerParams
    assert type(spatial.controller.pose) is PoseParams
    assert type(spatial.controller.friction) is FrictionModel
    # the real-time class carries the friction state (its step is the loop's supervised
    # step, run by the MuJoCo test above; not compiled again here for the handle)
    ctrl = palpate.Controller.from_params(built.controller, built.controller_state,
                                          built.supervisor)
    state = ctrl.state
    assert state.friction.mu[0] == 0.0  # nothing learned yet
    state.friction.mu[0] = 0.3
    ctrl.state = state
    assert ctrl.state.friction.mu[0] == 0.3


def test_joint_coulomb_comes_from_the_model_file_unless_given(tmp_path):
    sc = load_scenario("paper-experiment")
    robot = build(sc).robot
    path = tmp_path / "model.json"
    write_model_file(path, robot, robot.params, np.array([0.004, 0.005, 0.006]), {})
    file = [f"controller.model_file='{path}'", "observer.friction=true"]
    F = build(load_scenario("paper-experiment", file)).controller.friction
    np.testing.assert_array_equal(F.joint_coulomb, [0.004, 0.005, 0.006])
    given = build(load_scenario("paper-experiment", [*file, "observer.joint_coulomb=0.0"]))
    np.testing.assert_array_equal(given.controller.friction.joint_coulomb, np.zeros(3))


@pytest.mark.parametrize(("override", "text"), [
    ("observer.friction_speed=0.002", r"observer: friction_speed set with friction = false; "
                                      r"allowed: these keys only with observer.friction"),
    ("observer.joint_coulomb=0.01", r"observer: joint_coulomb set with friction = false"),
    ("observer.friction_mu_max=3.0", r"observer\.friction_mu_max: Input should be less than "
                                     r"or equal to 2"),
    ("observer.friction_memory_s=0.0", r"observer\.friction_memory_s: Input should be greater "
                                       r"than 0"),
])
def test_schema_refuses_friction_settings(override, text):
    with pytest.raises(InputError, match=text) as info:
        load_scenario("paper-experiment", [override])
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("override", "text"), [
    ("observer.friction_rest_s=0.001", r"observer\.friction_rest_s = 0\.001 s; allowed: >= "
                                       r"controller\.T = 0\.002 s"),
    ("observer.joint_coulomb=[0.1, 0.1]", r"observer\.joint_coulomb must hold 3 values"),
    ('controller.kind="momentum"', r"observer\.friction = true with controller\.kind = "
                                   r"'momentum'.*allowed: controller\.kind = 'paper'"),
])
def test_build_refuses_friction_settings(override, text):
    with pytest.raises(InputError, match=text):
        build(load_scenario("paper-experiment", ["observer.friction=true", override]))


def test_cli_friction_error_is_one_line_exit_2(capsys, tmp_path):
    code = cli.main(["run", "paper-experiment", "--out", str(tmp_path / "o"), "--set",
                     "observer.friction=true", "--set", "observer.friction_filter_s=1e-4"])
    err = capsys.readouterr().err
    assert code == cli.EXIT_USAGE
    assert "observer.friction_filter_s = 0.0001 s; allowed: >= controller.T" in err
    assert len(err.splitlines()) == 1


def test_the_robust_start_up_turns_the_observer_on_unless_told(monkeypatch):
    """``observer.friction`` unset: off while FRICTION_WITH_ROBUST_START is; with it, on
    with the robust start-up and the paper's controller, off with the paper's start-up
    (the golden scenarios) and the baselines."""
    from palpate.scenarios import schema

    assert not load_scenario("ur5-polish").friction_observer
    monkeypatch.setattr(schema, "FRICTION_WITH_ROBUST_START", True)
    assert not load_scenario("paper-experiment").friction_observer
    assert load_scenario("paper-experiment", ['controller.startup="robust"']).friction_observer
    assert load_scenario("ur5-polish").friction_observer
    assert not load_scenario("ur5-polish", ["observer.friction=false"]).friction_observer
    assert not load_scenario("ur5-polish", ['controller.kind="momentum"']).friction_observer
    assert load_scenario("ur5-polish", ["observer.friction_speed=0.002"]).friction_observer
    with pytest.raises(InputError, match=r"observer: friction_speed set with friction = "
                                         r"false; allowed: these keys only with"):
        load_scenario("ur5-polish", ["observer.friction=false", "observer.friction_speed=2e-3"])
