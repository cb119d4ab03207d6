"""Contact phases (palpate.control.phases): the robust start-up against the paper's.

Runs on the rigid plant from the built-in paper-simulation, shortened; the numbers are
the issue's: the paper's start-up loses contact at λ_d = 5 N even with an exact normal
guess, the robust one keeps it over the initial-error grid.
"""

import numpy as np
import pytest

from palpate.control import phases
from palpate.errors import InputError
from palpate.metrics import compute_metrics
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.status import Status

ROBUST = ['controller.startup="robust"', 'plant.on_separation="free"']
EARLIER_START_UP = ['contact.ramp_from="estimate"', "contact.impact_hold_s=0.5",
                    "contact.ramp_time_s=0.5"]  # the robust defaults before issue 23's
RELEASE = "task.force=[[0.0,1.0,10.0,10.0],[2.0,2.5,10.0,0.0],[4.0,4.01,0.0,10.0]]"


def _run(duration: float, *sets: str):
    sc = load_scenario("paper-simulation", [f"task.duration={duration}",
                                            f"settle_time_s={min(2.0, duration / 2)}", *sets])
    result = run_scenario(sc)
    return result, compute_metrics(result, wall_time_s=0.0, plant="rigid")


def _entries(log, code):
    switches = np.flatnonzero(np.diff(log.phase)) + 1
    return [k for k in switches if log.phase[k] == code]


def test_the_paper_start_up_is_one_contact_phase():
    result, metrics = _run(1.0)
    assert np.all(result.log.phase == phases.CONTACT)
    assert metrics["acquisitions"] == 1 and metrics["phase_transitions"] == []
    assert not build(result.built.scenario).controller.phases.enabled


def test_robust_start_warms_up_then_switches_without_a_torque_step():
    result, metrics = _run(0.5, *ROBUST, "task.initial_normal_rotation_deg=60")
    log = result.log
    (k,) = _entries(log, phases.CONTACT)
    assert log.t[k] == pytest.approx(0.2)  # contact.warmup_s
    assert np.all(log.phase[:k] == phases.WARMUP)
    step = np.abs(np.diff(log.tau, axis=0)).max(axis=1)
    # without the bumpless switch (reference restarted at the measured tip, ΔF̄ at 0) the
    # step is 2.0 N m; the torques themselves are about 5 N m
    assert step[k - 1] < 0.3 and step[k] < 0.3
    assert metrics["contact_losses"] == 0 and result.ok


def test_robust_start_keeps_the_contact_the_paper_loses():
    low = "task.force=[[0.0,1.0,5.0,5.0]]"
    paper, _ = _run(1.5, low)
    assert paper.status == Status.LOST_CONTACT
    for angle in (-30, 0, 60):
        result, metrics = _run(1.5, *ROBUST, low, f"task.initial_normal_rotation_deg={angle}")
        assert result.ok, angle
        assert metrics["contact_losses"] == 0, angle
        assert np.all(result.log.lam[result.log.t > 0.2] > 0.0), angle


def test_planned_release_retreats_goes_free_and_reacquires():
    result, metrics = _run(7.0, *ROBUST, RELEASE)
    log = result.log
    names = [phases.PHASE_NAMES[int(p)] for p in dict.fromkeys(log.phase.astype(int))]
    assert names == ["warmup", "contact", "retreat", "free", "approach"]
    assert [t[1:] for t in metrics["phase_transitions"]] == [
        ["warmup", "contact"], ["contact", "retreat"], ["retreat", "free"],
        ["free", "approach"], ["approach", "contact"]]
    assert metrics["acquisitions"] == 2 and metrics["contact_losses"] == 0
    free = log.phase == phases.FREE
    # 10 mm above the last contact point's tangent plane (the circle curves toward it)
    assert 0.005 < log.phi[free].max() < 0.0105
    assert np.all(log.lam[free] == 0.0)
    # the second approach starts when the plan asks for force again: task time 4.0 s,
    # plus the warm-up and the retreat, during which the task clock stands: 10 mm at
    # 2 cm/s with 0.3 s speed ramps at either end, 0.8 s
    (k_approach,) = _entries(log, phases.APPROACH)
    assert log.t[k_approach] == pytest.approx(0.2 + 4.0 + 0.01 / 0.02 + 0.3, abs=2e-3)
    k_touch = k_approach + np.argmax(log.lam[k_approach:] > 0)
    k_contact = _entries(log, phases.CONTACT)[-1]
    assert 0 <= log.t[k_contact] - log.t[k_touch] <= 0.02  # detected within 20 ms


def test_the_normal_estimate_is_held_outside_contact():
    result, _ = _run(6.0, *ROBUST, RELEASE)
    log = result.log
    held = log.phase != phases.CONTACT
    for a, b in zip(*[np.flatnonzero(np.diff(np.r_[0, held, 0]) == e) for e in (1, -1)],
                    strict=True):
        run = log.J_hat[a:b]
        np.testing.assert_array_equal(run, np.broadcast_to(run[0], run.shape))


def test_detection_needs_the_force_for_the_persistence_time():
    n = 3
    P = _phase_params(impact_hold=0.05)
    S = phases.initial_buffers(phases.APPROACH, np.zeros(n), P.direction)
    J_hat = np.array([0.0, 1.0, 0.0])
    push = np.array([0.0, 2.0, 0.0])  # the surface pushing back against the motion
    x = np.zeros(n)
    step = phases.next_phase.py_func
    assert step(P, S, 1e-3, J_hat, x, x, push, 2.0, 10.0, n) == 0
    assert step(P, S, 1e-3, J_hat, x, x, np.zeros(n), 0.0, 10.0, n) == 0  # a blip
    assert S.persist[0] == 0.0
    sideways = np.array([2.0, 0.0, 0.0])  # a transient across the motion is no contact
    for _ in range(10):
        assert step(P, S, 1e-3, J_hat, x, x, sideways, 0.0, 10.0, n) == 0
    events = [step(P, S, 1e-3, J_hat, x, x, push, 2.0, 10.0, n) for _ in range(3)]
    assert events == [0, 0, phases.ENTERED_CONTACT]
    assert S.phase[0] == phases.CONTACT and S.lam0[0] == 2.0 and S.acquisitions[0] == 1


def test_the_ramp_starts_at_the_push_the_switch_keeps():
    """ramp_from = "push": the push that the bumpless switch put into ΔF̄ moves into the start
    of λ_d's ramp, ``λ_d − k_Fi ΔF̄/‖Ĵ_φ‖²`` (the torque of (29)) unchanged; a pull stays in
    ΔF̄ and the ramp starts at 0."""
    S = phases.initial_buffers(phases.CONTACT, np.zeros(3), np.zeros(3))
    J_phi, kFi = np.array([0.3, -1.2, 0.5]), 2.0
    norm2 = J_phi @ J_phi
    move = phases.ramp_from_push.py_func
    S.lam0[0] = 0.4
    dF = move(S, J_phi, kFi, -3.6 * norm2 / kFi, 3)  # the command pushes 3.6 N above λ̂
    assert dF == 0.0 and S.lam0[0] == pytest.approx(4.0)
    S.lam0[0] = 0.4
    dF = move(S, J_phi, kFi, 1.0 * norm2 / kFi, 3)  # 1 N less than λ̂: a pull of 0.6 N
    assert S.lam0[0] == 0.0
    assert S.lam0[0] - kFi * dF / norm2 == pytest.approx(0.4 - 1.0)
    S.lam0[0] = 0.4
    assert move(S, J_phi, 0.0, 5.0, 3) == 5.0 and S.lam0[0] == 0.4  # no force integral


def test_a_touch_detected_in_its_rebound_presses_at_the_planned_force():
    """contact.rebound_height: at the switch the tool is back out along Ĵ_φx (the impact's
    bounce, detected in its flight) above the lowest of its last readings on the line by
    more than the height: the ramp starts at the planned λ_d, the switch's push moved into
    it as with ramp_from = "push". Lower, sliding along the line, or with the catch off (no
    readings kept): no rebound."""
    n, T = 3, 1e-3
    step = phases.next_phase.py_func
    J_hat, push = np.array([0.0, 1.0, 0.0]), np.array([0.0, 2.0, 0.0])
    down = [(0.0, -1e-5 * k) for k in range(40)]  # longer than the trail
    turn = [(1e-4 * k, -3.9e-4 + 8e-6 * k / 3) for k in (1, 2, 3)]  # 2.7 mm/s out
    # a spring's turn: the speed from 10 mm/s in to 2.7 out over 6 readings (2 mm/s each)
    spring = [(0.0, -3.9e-4 - 1e-6 * (8 * k - k * k)) for k in (1, 2, 3, 4, 5, 6)]
    spring += [(0.0, spring[-1][1] + 2.7e-6 * k) for k in (1, 2, 3)]
    for end, height, rebound in ((turn, 5e-6, True), (turn, 1e-5, False),
                                 ([(3e-4 * k, -3.9e-4) for k in (1, 2, 3)], 5e-6, False),
                                 (spring, 5e-6, False), (turn, np.inf, False)):
        P = _phase_params(impact_hold=0.1, rebound_height=height)
        S = phases.initial_buffers(phases.APPROACH, np.zeros(n), P.direction)
        path = down + end
        events = [step(P, S, T, J_hat, np.array([x, y, 0.0]), np.zeros(n),
                       push if k >= len(path) - 3 else np.zeros(n), 2.0, 10.0, n)
                  for k, (x, y) in enumerate(path)]
        assert events[-1] == phases.ENTERED_CONTACT
        assert bool(phases.rebounded.py_func(P, S)) is rebound
        if end is turn and np.isfinite(height):
            assert S.rise[0] == pytest.approx(8e-6)
    J_phi, kFi = np.array([0.3, -1.2, 0.5]), 2.0
    norm2 = J_phi @ J_phi
    S.lam0[0] = 0.4
    dF = phases.catch_rebound.py_func(S, J_phi, kFi, -3.6 * norm2 / kFi, 10.0, 3)
    assert dF == 0.0 and S.lam0[0] == 10.0  # the push 4 N, raised to the plan's 10 N
    S.lam0[0] = 0.4
    phases.catch_rebound.py_func(S, J_phi, kFi, -13.6 * norm2 / kFi, 10.0, 3)
    assert S.lam0[0] == pytest.approx(14.0)  # a push above the plan is kept


def test_the_ramp_restarts_at_the_estimate_when_the_hold_ends():
    """ramp_from = "hold": at the end of the impact hold λ_d jumps to λ̂ and ΔF̄ by as much
    in push, so the torque's ``λ_d − k_Fi ΔF̄/‖Ĵ_φ‖²`` is continuous; the ramp then reaches
    the plan at its end as before. Once per touch, never after a hold of 0."""
    T, ramp, planned = 1e-3, 0.5, 10.0
    S = phases.initial_buffers(phases.CONTACT, np.zeros(3), np.zeros(3))
    J_phi, kFi = np.array([0.3, -1.2, 0.5]), 2.0
    norm2 = J_phi @ J_phi
    S.lam0[0], S.hold[0] = 0.4, 0.1
    ends = [round(k * T, 6) for k in range(300) if phases.hold_ends.py_func(
        S._replace(since=np.array([k * T])), T)]
    assert ends == [0.1]
    S.since[0] = 0.1
    before = phases.ramped_force.py_func(S, ramp, planned)
    dF0 = 0.7
    lam_d, dF = phases.rebase_ramp.py_func(S, ramp, planned, 3.9, J_phi, kFi, dF0, 3)
    assert lam_d == pytest.approx(3.9)
    assert phases.ramped_force.py_func(S, ramp, planned) == pytest.approx(3.9)
    assert lam_d - kFi * dF / norm2 == pytest.approx(before - kFi * dF0 / norm2)
    S.since[0] = ramp
    assert phases.ramped_force.py_func(S, ramp, planned) == pytest.approx(planned)
    S.since[0], S.hold[0] = 0.0, 0.0
    assert not phases.hold_ends.py_func(S, T)  # a start in contact: no hold, no restart
    S.since[0] = 0.1
    assert phases.rebase_ramp.py_func(S, ramp, planned, 3.9, J_phi, 0.0, dF0, 3)[1] == dF0


def test_the_command_push_is_the_rigid_contact_force_at_rest():
    """law.command_push: the force λ with which ``H q̈ + N = τ + Ĵ_φᵀ λ`` keeps
    ``Ĵ_φ q̈ = 0`` (a rigid contact at rest), the start of ``ramp_from = "hold_push"``."""
    from palpate.control import law

    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    H = A @ A.T + 3.0 * np.eye(3)
    J_phi, tau, N = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    push = law.command_push.py_func(J_phi, H, np.zeros((3, 3)), np.zeros(3), tau, N, 3)
    qdd = np.linalg.solve(H, tau + J_phi * push - N)
    assert J_phi @ qdd == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(("ramp_from", "code"), [
    (None, phases.RAMP_HOLD_PUSH), ("estimate", phases.RAMP_ESTIMATE),
    ("push", phases.RAMP_PUSH), ("hold", phases.RAMP_HOLD)])
def test_the_robust_start_up_restarts_its_ramp_when_the_hold_ends(ramp_from, code):
    """The default (issue 23): ΔF̄ held 0.1 s after a touch, then the 0.75 s ramp restarts
    at the command's push; the earlier ramp is ``ramp_from = "estimate"`` with
    ``impact_hold_s`` 0.5 s."""
    sets = [] if ramp_from is None else [f'contact.ramp_from="{ramp_from}"']
    Q = build(load_scenario("approach-and-slide", sets)).controller.phases
    assert Q.ramp_from == code
    assert Q.impact_hold == 0.1 and Q.ramp_time == 0.75
    assert Q.rebound_height == 5e-6 and Q.rebound_push == 1.0  # the scenario's catch
    off = build(load_scenario("approach-and-slide", ["contact.rebound_push=0"]))
    assert off.controller.phases.rebound_height == np.inf  # off: no trail kept


def _phase_params(**changes):
    base = phases.PhaseParams(True, np.array([0.0, -1.0, 0.0]), np.array([1.0, 1.0, 0.0]),
                              0.01, 0.03, 0.1, 0.1, 0.5, 0.25, 0.003, 0.003, 0.0005, 0.1,
                              0.5, 0.01, 0.1, False, 0.0, 5.0, False, False, np.inf,
                              np.zeros((0, 3)))
    return base._replace(**changes)


def test_a_lift_off_needs_the_tool_out_or_the_push_gone_for_the_timeout():
    n, T = 3, 1e-3
    P = _phase_params()
    J_hat = np.array([0.0, 1.0, 0.0])
    step = phases.next_phase.py_func

    def in_contact():
        S = phases.initial_buffers(phases.CONTACT, np.zeros(n), P.direction)
        S.since[0] = 1.0  # the ramp is over
        S.lam_prev[0] = 10.0
        return S

    # an estimate's undershoot with the tool still on the surface: no lift-off within the
    # timeout, one once the push has been gone for it
    S, x = in_contact(), np.zeros(n)
    events = [step(P, S, T, J_hat, x, x, np.zeros(n), 0.0, 10.0, n) for _ in range(103)]
    assert phases.LEFT_CONTACT not in events[:99]
    assert events.index(phases.LEFT_CONTACT) in (99, 100, 101, 102)
    # the tool moving out 1 mm per sample from where the push went: a lift-off after the
    # distance (0.5 mm) and the persistence (3 ms)
    S = in_contact()
    events = [step(P, S, T, J_hat, np.array([0.0, 1e-3 * k, 0.0]), x, np.zeros(n), 0.0, 10.0,
                   n) for k in range(5)]
    assert events.index(phases.LEFT_CONTACT) == 3 and S.phase[0] == phases.REAPPROACH
    # a push back resets both
    S = in_contact()
    for _ in range(50):
        step(P, S, T, J_hat, x, x, np.zeros(n), 0.0, 10.0, n)
    step(P, S, T, J_hat, x, x, np.array([0.0, 2.0, 0.0]), 2.0, 10.0, n)
    assert np.isnan(S.low[0]) and S.low_for[0] == 0.0 and S.phase[0] == phases.CONTACT


def test_the_force_guess_reads_the_push_without_the_lines_bias():
    J_hat = np.array([1.0, 0.0, 0.0])
    bias = np.array([0.6, 0.0, 0.0])  # a model error's share of f̂ along the line
    push = np.array([0.0, 1.0, 0.0])
    phases.set_direction_from.py_func(J_hat, bias + push, bias, np.ones(3), 3)
    np.testing.assert_allclose(J_hat, [0.0, 1.0, 0.0])


def test_a_probing_warm_up_is_not_fooled_by_the_model_errors_bias():
    # 5 % model error, 3 cm off the plane, λ_d = 2 N: at rest the bias reads 0.57 N, above
    # the 0.5 N threshold; the default warm-up takes it for contact, the probe does not
    sets = [*ROBUST, "model_error.scale=0.05", "seed=3373253528132976041",
            "task.initial_normal_rotation_deg=0",
            "task.start_distance=0.03", "task.force=[[0.0,1.0,2.0,2.0]]",
            'surface={type="plane", normal=[0.0,1.0,0.0], point=[0.1934,0.09,0.0]}']
    _, read_m = _run(0.4, *sets)
    assert read_m["phase_transitions"][0][1:] == ["warmup", "contact"]
    probed, probed_m = _run(4.5, *sets, 'contact.warmup_exit="probe"')
    assert [t[1:] for t in probed_m["phase_transitions"]][:2] == [
        ["warmup", "approach"], ["approach", "contact"]]
    assert 0.0 <= probed_m["detection_latency_s"] <= 0.02
    assert probed.ok and probed_m["contact_losses"] == 0


@pytest.mark.parametrize(("sets", "text"), [
    (["contact.liftoff_threshold_N=0.6"], "must be below contact.detect_threshold_N"),
    (["contact.approach_direction=[0.0, 0.0, 1.0]"], "no component on the position"),
    (["contact.approach_speed=0.0"], "greater than 0"),
])
def test_bad_contact_tables_name_the_field(sets, text):
    with pytest.raises(InputError, match=text):
        build(load_scenario("paper-simulation", [*ROBUST, *sets]))


@pytest.mark.parametrize(("speed", "accel", "length"), [
    (0.02, 0.3, 0.1), (0.02, 0.3, 0.005), (0.01, 0.0, 0.01)])
def test_a_line_runs_rest_to_rest_to_its_length(speed, accel, length):
    progress = phases.line_progress.py_func
    t = np.linspace(0.0, length / min(speed, length / accel if accel else speed) + accel + 0.1,
                    4001)
    s, v = np.array([progress(speed, accel, tk, length) for tk in t]).T
    assert s[0] == 0.0 and s[-1] == length and v[-1] == 0.0
    assert np.all(np.diff(s) >= 0.0) and v.max() <= speed + 1e-15
    dt = t[1] - t[0]
    if accel:  # the speed is the distance's rate, from rest to rest, continuous
        np.testing.assert_allclose(np.gradient(s, dt)[1:-1], v[1:-1], atol=speed * 0.01)
        assert v[0] == 0.0 and np.abs(np.diff(v)).max() < 2.0 * speed * dt / accel
    else:  # at speed from the start (a re-approach)
        assert v[1] == speed and s[1] == pytest.approx(speed * dt)


def test_the_force_loop_corrects_a_large_error_at_a_bounded_rate():
    P = _phase_params(error_clip=1.0)
    clip = phases.force_error.py_func
    assert clip(P, 17.0, 2.0) == 2.0 and clip(P, 0.0, 2.0) == -2.0  # ± λ_d
    assert clip(P, 2.3, 2.0) == pytest.approx(0.3)  # small errors as in (33)
    assert clip(P, 3.0, 0.1) == 0.5  # ± the detection threshold below it
    assert clip(_phase_params(error_clip=np.inf), 17.0, 2.0) == 15.0


def test_a_push_below_the_arms_weight_is_acquired_kept_and_settled():
    # λ_d = 2 N on the plane from 1 cm: at the touch the arm's weight (about 14 N at the
    # tool) lands on the surface; without the clipped integrand of (34), correcting it
    # drove λ through zero, and λ̂'s undershoots started a re-approach every 0.65 s
    sets = [*ROBUST, "task.initial_normal_rotation_deg=0", "task.start_distance=0.01",
            "task.force=[[0.0,1.0,2.0,2.0]]",
            'surface={type="plane", normal=[0.0,1.0,0.0], point=[0.1934,0.09,0.0]}']
    result, m = _run(8.0, *sets)
    assert result.ok and m["acquisitions"] == 1 and m["contact_losses"] == 0
    assert 0.0 <= m["detection_latency_s"] <= 0.02
    assert m["rms_force_error_after_settle_N"] <= 0.02 * 2.0
    # the same, over the mean λ_d of those samples (the run's own mean counts the approach)
    assert m["rms_force_error_after_settle_rel"] == pytest.approx(
        m["rms_force_error_after_settle_N"] / 2.0, rel=1e-9)
    # the earlier start-up (the ramp from λ̂ at the switch, ΔF̄ held over it) needs the clip;
    # the default one, its ramp restarted at the push when a 0.1 s hold ends, does not
    _, unclipped = _run(8.0, *sets, "contact.force_error_clip=1e9", *EARLIER_START_UP)
    assert unclipped["acquisitions"] > 1 or unclipped["contact_losses"] > 0
    _, unclipped = _run(8.0, *sets, "contact.force_error_clip=1e9")
    assert unclipped["acquisitions"] == 1 and unclipped["contact_losses"] == 0


def test_an_approach_that_misses_searches_and_finds_the_surface():
    # 3 cm off the circle with a guess 60° off: the approach line passes the circle (its
    # closest point 11.3 cm from the centre, the radius 10 cm); the search turns it 45°
    # one way, then the other, from the start
    sets = [*ROBUST, "task.initial_normal_rotation_deg=60", "task.start_distance=0.03",
            'contact.normal_guess="force"', "contact.approach_speed=0.05",
            "contact.approach_max_distance=0.05"]
    _, missed = _run(4.0, *sets)
    assert missed["acquisitions"] == 0
    result, m = _run(6.0, *sets, "contact.search_angles_deg=[45.0, -45.0]")
    assert [t[1:] for t in m["phase_transitions"]] == [
        ["warmup", "approach"], ["approach", "return"], ["return", "approach"],
        ["approach", "return"], ["return", "approach"], ["approach", "contact"]]
    assert result.ok and m["acquisitions"] == 1 and m["contact_losses"] == 0
    assert 0.0 <= m["detection_latency_s"] <= 0.02


def test_a_search_needs_a_planar_arm():
    with pytest.raises(InputError, match=r"contact\.search_angles_deg"):
        build(load_scenario("ur5-polish", ["contact.search_angles_deg=[30.0]"]))


def test_a_rebounding_touch_starts_the_latency_and_its_flight_is_a_loss():
    """metrics.phase_metrics on a synthetic log: an impact at 40 ms that rebounds (an
    impulse, λ = 0 after it), the detection at 50 ms, λ > 0 from 60 ms: the latency runs
    from the impact (it ran from the first λ > 0: −10 ms), the 19 ms flight is a loss."""
    from types import SimpleNamespace

    from palpate.metrics import phase_metrics

    T = 1e-3
    t = np.arange(100) * T
    phase = np.where(t < 0.05 - T / 2, phases.APPROACH, phases.CONTACT).astype(float)
    lam = np.where(t < 0.06 - T / 2, 0.0, 1.0)
    impulse = np.zeros(100)
    impulse[40] = 0.05
    log = SimpleNamespace(t=t, phase=phase, lam=lam, impulse=impulse,
                          lam_d=np.where(phase == phases.CONTACT, 1.0, 0.0))
    m = phase_metrics(log, T, 0.5, True)
    assert m["detection_latency_s"] == pytest.approx(0.010)
    assert m["contact_losses"] == 1 and m["longest_contact_loss_s"] == pytest.approx(0.019)
