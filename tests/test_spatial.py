"""Spatial arms (``docs/spatial.md``): pose kernels against SciPy, the exact left-inverse
wrench, the DLS reference rate, and the closed loop of ur5-polish and panda-sphere."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from palpate.control import spatial
from palpate.robots import chain, load, pose
from palpate.run import run_scenario
from palpate.scenarios import load_scenario


@pytest.fixture(scope="module", params=["ur5", "panda"])
def arm(request):
    return load(request.param)


def _random_q(arm, rng):
    return arm.home + rng.uniform(-0.3, 0.3, arm.n)


def test_rotation_error_is_the_log_map() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = Rotation.random(random_state=rng)
        turn = Rotation.from_rotvec(rng.uniform(-1.2, 1.2, 3))
        e = np.array(pose.rotation_error((turn * R).as_matrix(), R.as_matrix()))
        np.testing.assert_allclose(e, turn.as_rotvec(), atol=1e-12)


def test_rotate_by_is_the_exponential_map() -> None:
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=rng).as_matrix()
    v = rng.normal(size=3)
    out = R.copy()
    pose.rotate_by(*v, out)
    np.testing.assert_allclose(out, Rotation.from_rotvec(v).as_matrix() @ R, atol=1e-14)


def test_wrench_force_is_exact(arm) -> None:
    """``(J Jᵀ)⁻¹ J H ẑ1`` returns the force of a contact torque ``J_pᵀ f`` exactly."""
    rng = np.random.default_rng(2)
    n = arm.n
    for _ in range(5):
        q = _random_q(arm, rng)
        f = rng.normal(size=3) * 10.0
        H = arm.mass_matrix(q)
        z1 = np.linalg.solve(H, arm.jacobian(q).T @ f)
        out = np.empty(3)
        spatial.wrench_force_into(H, arm.geometric_jacobian(q), z1, np.empty((6, 6)),
                                  np.empty((6, 6)), np.empty(6), out, n)
        np.testing.assert_allclose(out, f, rtol=1e-10, atol=1e-10)


def test_dls_rate_tracks_the_twist_and_moves_in_the_null_space(arm) -> None:
    rng = np.random.default_rng(3)
    q = _random_q(arm, rng)
    J = arm.geometric_jacobian(q)
    G, L = np.empty((6, 6)), np.empty((6, 6))
    pose.damped_gram_into(J, 0.05, 1e-3, G, L, arm.n)
    twist = rng.normal(size=6)
    posture = rng.normal(size=arm.n)
    qd = np.empty(arm.n)
    pose.dls_rate_into(J, L, twist.copy(), np.empty(6), posture, qd, arm.n)
    np.testing.assert_allclose(J @ qd, twist, atol=1e-10)
    minimum_norm = np.linalg.pinv(J) @ twist
    null = qd - minimum_norm
    np.testing.assert_allclose(J @ null, 0.0, atol=1e-10)
    assert (np.linalg.norm(null) > 1e-3) == (arm.n > 6)


def test_pose_ik_converges_from_a_nearby_hint(arm) -> None:
    rng = np.random.default_rng(4)
    q_true = _random_q(arm, rng)
    p = chain.tip_position(arm.params, q_true)
    R = chain.tip_rotation(arm.params, q_true)
    q, res, w = pose.pose_ik(arm.params, p, R, q_true + rng.uniform(-0.05, 0.05, arm.n))
    assert res < 1e-12 and w > 1e-3
    np.testing.assert_allclose(arm.tip_position(q), p, atol=1e-12)
    np.testing.assert_allclose(arm.tip_rotation(q), R, atol=1e-12)


@pytest.mark.parametrize("name", ["ur5-polish", "ur5-tilted-plane", "panda-sphere"])
def test_spatial_scenario_keeps_contact_force_and_tool_normal(name) -> None:
    """The issue's rigid-plant targets, after settling: force ≤ 2 % of λ_d, final normal
    ≤ 1°, final tool axis ≤ 2°, position ≤ 1 mm, no contact loss (whole runs: 0.3-0.7 s
    each once compiled)."""
    sc = load_scenario(name)
    m = run_scenario(sc).metrics
    assert m["status"] == "ok", m["message"]
    assert m["acquisitions"] == 1 and m["contact_losses"] == 0
    assert m["rms_force_error_N"] <= 0.02 * m["mean_desired_force_N"]
    assert m["final_normal_angle_error_deg"] <= 1.0
    assert m["tool_axis_angle_error_deg"] <= 2.0
    assert m["rms_position_error_m"] <= 1e-3


def test_the_turn_is_ramped_in_with_the_force_after_a_touch() -> None:
    """``ω_n`` of the tool's turn: 0 at the switch into contact, the force ramp's quintic
    over ``ramp_time``, the full rate after it, out of contact and without the phases."""
    from palpate.control import phases
    from palpate.control.planner import quintic

    Q = spatial.PoseParams(spatial.NORMAL, np.array([0.0, 0.0, 1.0]), 10.0, np.zeros(6), 0.0,
                           0.0, 0.0)
    K = phases.disabled(3)._replace(enabled=True, ramp_time=0.75)
    S = phases.initial_buffers(phases.CONTACT, np.zeros(3), np.zeros(3))
    rate = spatial.turn_rate.py_func
    for since, want in [(0.0, 0.0), (0.3, 10.0 * quintic(0.3, 0.0, 0.75, 0.0, 1.0)[0]),
                        (0.75, 10.0), (2.0, 10.0)]:
        S.since[0] = since
        assert rate(Q, K, S) == pytest.approx(want, abs=1e-12)
    S.since[0], S.phase[0] = 0.0, phases.APPROACH
    assert rate(Q, K, S) == 10.0
    S.phase[0] = phases.CONTACT
    assert rate(Q, K._replace(enabled=False), S) == 10.0


def test_ur5_polish_keeps_the_touch_from_a_start_just_above_the_table() -> None:
    """Issue 21's draw 8 of ur5-polish: the start 0.26 mm above the table, the touch at
    5 mm/s during the approach's speed ramp, 1.5 N at its detection; the tool's turn to the
    push's direction (7.8°) at full rate then lifted the tool off for 29 ms. With the turn
    ramped in with the force, the force stays above 1 N after the switch (1.53 N measured,
    0 before)."""
    offset = [0.0302, 0.0424, -0.0234, 0.0039, -0.0057, 0.0431]
    result = run_scenario(load_scenario("ur5-polish", [
        f"plant.start_offset_rad={offset}", "task.duration=0.8", "settle_time_s=0.5"]))
    m, log = result.metrics, result.log
    assert result.ok and m["contact_losses"] == 0 and m["acquisitions"] == 1
    switch = int(np.flatnonzero(log.phase == 0)[0])
    assert 0.35 < log.t[switch] < 0.40  # 0.375 s: 0.175 s into the approach line
    assert log.lam[switch:switch + 300].min() > 1.0


def test_realtime_controller_replays_the_closed_loop() -> None:
    """``palpate.Controller`` on a spatial arm, fed the loop's readings, commands what the
    closed loop sent (the same registered step, through the supervisor)."""
    import palpate
    from palpate import loop
    from palpate.scenarios.build import build

    sc = load_scenario("ur5-polish", ["task.duration=1.5", "settle_time_s=1.0"])
    _, log = loop.simulate(build(sc), "rigid")
    ctrl = palpate.Controller(sc)
    for k in range(len(log.t)):
        tau = ctrl.step(log.t[k], log.y[k])
        np.testing.assert_allclose(tau, log.tau[k], rtol=1e-12, atol=1e-12)
    assert ctrl.estimates.phase == log.phase[-1]
