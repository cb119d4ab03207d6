"""``palpate.Controller`` in an outside loop: its start, warm-up, readout, statuses and
torque interface (issue 21, item 4).

One configuration serves every test that steps a controller with the new features, so that
its kernel compiles once: paper-simulation with the robust start-up (a start from the first
reading) behind Franka's torque interface, driven from a Python loop around the rigid plant.
"""

from __future__ import annotations

import timeit

import numpy as np
import pytest

import palpate
from palpate.control import phases
from palpate.errors import InputError
from palpate.robots import chain
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import rigid, sensor
from palpate.sim.drive import FRANKA, from_drive
from palpate.sim.inputs import allocate_input
from palpate.sim.truth import allocate_truth
from palpate.status import Status

ROBUST = ["controller.startup=robust", "plant.drive=franka", "plant.on_separation=free",
          "task.duration=1.0", "settle_time_s=0"]


def _scenario(*extra: str):
    return load_scenario("paper-simulation", [*ROBUST, *extra])


@pytest.fixture(scope="module")
def robust():
    """A compiled controller of :data:`ROBUST` (construction warms it up)."""
    return palpate.Controller(_scenario())


def _fresh(sc=None) -> palpate.Controller:
    return palpate.Controller(_scenario() if sc is None else sc)


def _outside_loop(sc, seconds: float, *, armature: bool = True):
    """``seconds`` of ``sc`` with the Controller in a Python loop around the rigid plant
    (through Franka's interface: the robot adds its own gravity); the plant without its
    rotor inertia when ``armature`` is False. Returns the controller, the plant's data and
    the phases entered ``[(t, name), ...]``."""
    built = build(sc)
    ctrl = palpate.Controller(sc)
    model, plant = rigid.make(built)
    if not armature:
        model = model._replace(robot=model.robot._replace(armature=np.zeros(built.robot.n)))
    state, truth = built.sensor_state, allocate_truth(built.robot.n)
    u = allocate_input(built.robot.n)
    seen = [(0.0, ctrl.readout.phase)]
    for k in range(round(seconds / sc.controller.T)):
        t = k * sc.controller.T
        state, y = sensor.sense(built.sensor, state, plant.q, np.zeros(built.robot.n))
        command = ctrl.step(t, y)
        u.tau[:] = from_drive(FRANKA, built.robot.gravity(plant.q), command)
        if ctrl.readout.phase != seen[-1][1]:
            seen.append((t, ctrl.readout.phase))
        if ctrl.brake:
            break
        assert rigid.advance(model, plant, u, truth) == Status.OK
    return ctrl, plant, seen


def test_the_start_pose_is_exposed_and_where_it_starts_from_follows_the_start_up(robust):
    paper = palpate.Controller("paper-simulation")
    np.testing.assert_array_equal(paper.start_pose, build(load_scenario(
        "paper-simulation")).q0)
    assert (paper.start_from, paper.drive) == ("plan", "direct")
    assert (robust.start_from, robust.drive) == ("reading", "franka")
    sc = _scenario("controller.start_from=plan")
    assert build(sc).supervisor.start.kind == 0


def test_a_start_offset_into_the_surface_or_of_the_wrong_size_is_an_input_error():
    # joint 3 turned by -0.1 rad puts the CRS arm's tool 2.7 mm into the surface
    with pytest.raises(InputError, match=r"plant.start_offset_rad .* inside the surface"):
        build(_scenario("plant.start_offset_rad=[0,0,-0.1]"))
    with pytest.raises(InputError, match=r"plant\.start_offset_rad must hold 3 values"):
        build(_scenario("plant.start_offset_rad=[0,0.1]"))
    built = build(_scenario("plant.start_offset_rad=0.01"))
    np.testing.assert_allclose(built.q_start - built.q0, 0.01)


def test_the_warm_up_leaves_the_state_and_the_first_step_meets_a_1_ms_deadline():
    ctrl = _fresh()
    before = ctrl.state
    assert ctrl.warmup() < 60.0  # compiled already: the copies' steps only
    for a, b in zip(ctrl.state, before, strict=True):
        for u, v in zip(a, b, strict=True) if isinstance(a, tuple) else [(a, b)]:
            np.testing.assert_array_equal(u, v)
    assert ctrl.estimates is None and ctrl.readout.phase == "warmup"
    y = ctrl.start_pose + 0.01  # off the start pose: the first step also re-bases
    first = timeit.timeit(lambda: ctrl.step(0.0, y), number=1)
    np.testing.assert_array_equal(ctrl.state.q_d, y)  # re-based on the first reading
    np.testing.assert_array_equal(ctrl.state.xhat[0], y)
    # the best of three fresh controllers: a shared machine may preempt any one call
    for _ in range(2):
        other = _fresh()
        first = min(first, timeit.timeit(lambda c=other: c.step(0.0, y), number=1))
    assert first <= 1e-3, f"first step {first * 1e6:.0f} µs"


def test_the_readout_is_views_on_the_buffers_and_cheap_to_read():
    ctrl = _fresh()
    y = ctrl.start_pose
    for k in range(300):  # into contact after the 0.2 s warm-up
        ctrl.step(k * 1e-3, y)
    r, B = ctrl.readout, ctrl._buffers
    assert r.phase == "contact" and r.status == Status.OK
    assert float(r.lam_hat) == B.lam_hat[0] != 0.0
    np.testing.assert_array_equal(r.force, float(r.lam_hat) * r.normal)
    for view, buffer in ((r.velocity, B.xhat[1]), (r.normal, B.J_hat)):
        assert np.shares_memory(view, buffer) and not view.flags.writeable
    est = ctrl.estimates
    assert est.phase == phases.CONTACT and est.lam_hat == float(r.lam_hat)

    def read():
        return r.force, r.lam_hat, r.normal, r.velocity, r.phase, r.status

    cost = min(timeit.repeat(read, number=2000, repeat=5)) / 2000
    assert cost <= 1e-6, f"reading the readout costs {cost * 1e9:.0f} ns"


def test_franka_s_interface_takes_the_torque_less_the_model_s_gravity():
    ctrl = _fresh()
    y = ctrl.start_pose
    for k in range(5):
        command = ctrl.step(k * 1e-3, y)
    tau = ctrl.plant_input.tau
    gravity = chain.gravity_torque(ctrl.params.robot, y)
    assert np.max(np.abs(gravity)) > 1.0
    np.testing.assert_allclose(command, tau - gravity, rtol=0, atol=1e-12)


def test_a_start_off_the_start_pose_is_safe():
    """The wrist 0.1 rad off the planned start (the tool lifted off the surface): the
    controller warms up where the arm is, approaches, touches and ramps to λ_d."""
    sc = _scenario("plant.start_offset_rad=[0,0,0.1]", "task.duration=1.2")
    ctrl, plant, seen = _outside_loop(sc, 1.2)
    assert [name for _, name in seen] == ["warmup", "approach", "contact"], seen
    assert ctrl.status == Status.OK and not ctrl.brake, ctrl.message
    assert abs(plant.lam[0] - 10.0) < 5.0  # λ_d = 10 N, still ramping in


def test_a_plant_without_its_rotor_inertia_is_a_runaway_not_a_sensor_fault():
    """The CRS arm's rotor inertia is most of its own (the wrist's 0.1 of 0.101 kg m²):
    without it the arm is up to 100 times lighter than the controller's model and runs
    away within milliseconds; the jump gate holds every reading, and the watchdog's stop
    says it was a motion, each reading farther off than the last."""
    ctrl, _, _ = _outside_loop(_scenario(), 0.5, armature=False)
    assert ctrl.status == Status.SAFE_STOP_RUNAWAY == ctrl.stop_reason
    assert ctrl.brake
    assert "model mismatch" in ctrl.message and "joint" in ctrl.message, ctrl.message


def _feed(ctrl, readings) -> None:
    for k, y in enumerate(readings):
        ctrl.step(k * 1e-3, y)
        if ctrl.brake:
            return


def test_every_safe_stop_names_its_cause():
    S = _fresh().supervisor
    q = _fresh().start_pose
    n = q.size
    gate = S.jump_per_sample  # a valid reading's largest motion per sample
    # a spike that stays (a broken encoder): held readings that do not move away
    ctrl = _fresh()
    _feed(ctrl, [q] * 10 + [q + np.r_[0.0, 0.0, 0.5]] * 100)
    assert ctrl.status == Status.SAFE_STOP_SENSOR and "joint5_wrist" in ctrl.message
    # no readings at all
    ctrl = _fresh()
    _feed(ctrl, [q] * 10 + [None] * 100)
    assert ctrl.status == Status.SAFE_STOP_SENSOR and "missing" in ctrl.message
    # readings that run away faster than the gate, farther each sample
    ctrl = _fresh()
    _feed(ctrl, [q] * 10 + [q + np.r_[3.0 * k * gate[0], 0.0, 0.0] for k in range(1, 100)])
    assert ctrl.status == Status.SAFE_STOP_RUNAWAY, ctrl.message
    assert "joint2_shoulder" in ctrl.message  # the CRS arm's joints, by name
    # a motion within the gate at 1.5 times the velocity limit: the PID's push against it
    # saturates after 0.1 s; with more time the observer's velocity estimate stops it (and
    # with the force limit raised: the estimate reads the unexplained acceleration)
    ctrl = _fresh()
    limit = S.velocity_limit[1]
    moving = [q] * 10 + [q + np.r_[0.0, 1.5 * limit * 1e-3 * k, 0.0] for k in range(400)]
    _feed(ctrl, moving)
    assert ctrl.status in (Status.SAFE_STOP_FORCE, Status.SAFE_STOP_TORQUE), ctrl.message
    ctrl = _fresh(_scenario("supervisor.max_force_N=1e6", "supervisor.max_saturation_s=1"))
    _feed(ctrl, moving)
    assert ctrl.status == Status.SAFE_STOP_VELOCITY, ctrl.message
    assert "joint joint3_elbow: estimated velocity" in ctrl.message
    assert f"limit {limit:.4g} rad/s" in ctrl.message
    assert ctrl.message.startswith("t = ") and n == 3


def test_an_ik_failure_and_a_lost_contact_are_reported():
    ctrl = _fresh()
    q = ctrl.start_pose
    lost = ctrl.state
    lost.phase.phase[0] = phases.REAPPROACH
    ctrl.state = lost
    ctrl.step(0.0, q)
    assert ctrl.status == Status.LOST_CONTACT and ctrl.readout.phase == "reapproach"
    assert "re-approaching" in ctrl.message
    ctrl = _fresh()
    far = ctrl.state
    far.phase.line0[:2] += 5.0  # the warm-up holds a tool pose 5 m out of reach
    ctrl.state = far
    ctrl.step(0.0, q)
    assert ctrl.status == Status.IK_FAILED and "residual" in ctrl.message, ctrl.message
