"""Rigid-contact plant: multiplier identities, signs, drift, energy, impact, separation."""

from __future__ import annotations

import numpy as np
import pytest

from palpate import surfaces
from palpate.robots import chain, load
from palpate.sim import contact, rigid, sensor
from palpate.sim.inputs import PlantInput
from palpate.sim.truth import allocate_truth
from palpate.status import Status


def _plant(robot, surface, *, dt=1e-3, substeps=1, project=True, on_separation=rigid.STOP,
           damping=None):
    params = robot.params if damping is None else robot.params._replace(damping=damping)
    return rigid.Model(
        params, surface.params, dt, substeps, 20.0, 20.0, project, on_separation,
        np.full(robot.n, np.inf)
    )


def _contact_force(plant, q, qd, contact_mode, tau):
    """The true multiplier λ at ``(q, q̇)`` for the held torque (0 in free motion)."""
    return float(rigid.init(plant, q, qd, contact_mode, tau).lam[0])


def _input(tau, brake=0, f_ext=(0.0, 0.0, 0.0)):
    """A :class:`PlantInput` holding ``tau``, the brake flag and an external force."""
    return PlantInput(np.asarray(tau, dtype=float), np.array([brake], dtype=np.int64),
                      np.asarray(f_ext, dtype=float))


def _advance(plant, data, tau, truth=None, **inputs):
    """One control sample of the rigid plant in place; returns its status."""
    truth = allocate_truth(len(data.q)) if truth is None else truth
    return rigid.advance(plant, data, _input(tau, **inputs), truth)


def _on_surface(robot, surface, q_guess):
    """A configuration whose tip lies on the surface (tip projected, then IK)."""
    x = robot.forward_kinematics(q_guess)
    p = surface.project(robot.tip_position(q_guess))
    rows = robot.params.task_rows
    for r, code in enumerate(rows):
        if code < 3:
            x[r] = p[code]
    return robot.inverse_kinematics(x, q_guess)


def _push_torque(robot, surface, q, force):
    """Torque holding the arm still while pushing with ``force`` along −n (into the surface)."""
    _, normal, J_phi, _, _ = contact.surface_terms(robot.params, surface.params, q, np.zeros(3))
    return robot.gravity(q) - J_phi * force, normal


def test_contact_solve_identities():
    rng = np.random.default_rng(3)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        H = A @ A.T + 3 * np.eye(3)
        h, tau, J_phi = rng.normal(size=(3, 3))
        jdqd, phi, phidot = rng.normal(size=3)
        qdd, lam = contact.contact_solve(H, h, tau, J_phi, jdqd, phi, phidot, 20.0, 30.0)
        np.testing.assert_allclose(H @ qdd + h, tau + J_phi * lam, atol=1e-12)
        assert J_phi @ qdd == pytest.approx(-jdqd - 40.0 * phidot - 900.0 * phi, abs=1e-12)


CASES = [
    (
        "crs-a465-planar",
        surfaces.Plane(normal=(0, 1, 0), point=(0, 0.09, 0)),
        np.array([1.6, -2.3, -0.85]),
    ),
    (
        "crs-a465-planar",
        surfaces.Circle(center=(0.15, 0.0), radius=0.1),
        np.array([1.6, -2.3, -0.85]),
    ),
    (
        "geomagic-touch",
        surfaces.Plane(normal=(0, 0, 1), point=(0, 0, 0.06)),
        np.array([0.0, 0.35, -1.25]),
    ),
    (
        "geomagic-touch",
        surfaces.Plane(normal=(0.3, 0.2, 1.0), point=(0.2, 0, 0.07)),
        np.array([0.1, 0.35, -1.25]),
    ),
    (
        "geomagic-touch",
        surfaces.Sphere(center=(0.2, 0.0, -0.02), radius=0.09),
        np.array([0.0, 0.35, -1.25]),
    ),
    (
        "geomagic-touch",
        surfaces.Cylinder(center=(0.2, 0, -0.03), axis=(0, 1, 0), radius=0.1),
        np.array([0.0, 0.35, -1.25]),
    ),
    (
        "geomagic-touch",
        surfaces.SineWave(
            origin=(0, 0, 0.06), up=(0, 0, 1), wave_vector=(40.0, 0, 0), amplitude=0.005
        ),
        np.array([0.0, 0.35, -1.25]),
    ),
    (
        "geomagic-touch",
        surfaces.Expression("z - 0.06 - 2*(x - 0.2)**2"),
        np.array([0.0, 0.35, -1.25]),
    ),
]


@pytest.mark.parametrize(("name", "surface", "q_guess"), CASES)
def test_static_push_sign_and_value(name, surface, q_guess):
    """λ of a static push equals the pushed force; pulling gives λ < 0; n points outward."""
    robot = load(name)
    q = _on_surface(robot, surface, q_guess)
    plant = _plant(robot, surface)
    for force in (0.5, 3.0, 10.0):
        tau, normal = _push_torque(robot, surface, q, force)
        assert _contact_force(plant, q, np.zeros(3), rigid.IN_CONTACT, tau) == pytest.approx(
            force, rel=1e-9)
        pull, _ = _push_torque(robot, surface, q, -force)
        assert _contact_force(plant, q, np.zeros(3), rigid.IN_CONTACT, pull) == pytest.approx(
            -force, rel=1e-9)
        tip = robot.tip_position(q)
        assert surface.value(tip + 1e-4 * normal) > 0 > surface.value(tip - 1e-4 * normal)
        # held still: the constrained acceleration vanishes
        data = rigid.init(plant, q, np.zeros(3), rigid.IN_CONTACT, tau)
        qdd, lam = rigid.accelerations(plant, data)
        np.testing.assert_allclose(qdd, 0.0, atol=1e-9)
        assert lam == data.lam[0]  # the multiplier the evaluation holds


def _sliding_run(plant, robot, q0, seconds, project=True):
    """Push with 10 N while a sinusoidal torque slides the tool.

    Returns the largest tip excursion from the start and the largest ``|φ|``.
    """
    state = rigid.init(plant, q0, np.zeros(3), rigid.IN_CONTACT)
    worst = 0.0
    excursion = 0.0
    for k in range(round(seconds / plant.dt)):
        t = k * plant.dt
        tau, _ = _push_torque(robot, _SURFACE, state.q, 10.0)
        slide = np.array([1.0, -0.5, 0.1]) * np.sin(2 * np.pi * 0.25 * t) - 3.0 * state.qd
        status = _advance(plant, state, tau + _tangential(plant, state, slide))
        assert status == Status.OK and state.contact[0] == rigid.IN_CONTACT  # not separated
        phi, *_ = contact.surface_terms(robot.params, plant.surface, state.q, state.qd)
        worst = max(worst, abs(phi))
        excursion = max(
            excursion, np.linalg.norm(robot.tip_position(state.q) - robot.tip_position(q0))
        )
    return excursion, worst


_SURFACE = surfaces.Circle(center=(0.15, 0.0), radius=0.1)


def _tangential(plant, state, tau):
    """The part of ``τ`` that leaves λ unchanged (``J_φ H⁻¹ τ = 0``)."""
    _, _, J_phi, _, _ = contact.surface_terms(plant.robot, plant.surface, state.q, state.qd)
    Hinv = np.linalg.inv(chain.mass_matrix(plant.robot, state.q))
    return tau - J_phi * (J_phi @ Hinv @ tau) / (J_phi @ Hinv @ J_phi)


@pytest.mark.slow
def test_constraint_drift_below_1e9_over_20s():
    robot = load("crs-a465-planar")
    q0 = _on_surface(robot, _SURFACE, np.array([1.6, -2.3, -0.85]))
    excursion, worst = _sliding_run(_plant(robot, _SURFACE), robot, q0, 20.0)
    assert excursion > 0.03  # the tool really slid along the arc
    assert worst < 1e-9


def test_baumgarte_alone_keeps_drift_small():
    robot = load("crs-a465-planar")
    q0 = _on_surface(robot, _SURFACE, np.array([1.6, -2.3, -0.85]))
    _, worst = _sliding_run(_plant(robot, _SURFACE, project=False), robot, q0, 2.0)
    assert worst < 1e-8


def _energy(params, state):
    return rigid.total_energy(params, state)


# the light Touch elbow swings at ~7 rad/s: RK4 at 1 ms drifts 5e-8 (test_robots.py shows the
# h^4 scaling), so its plant runs two substeps per millisecond
@pytest.mark.parametrize(("name", "dt"), [("crs-a465-planar", 1e-3), ("geomagic-touch", 5e-4)])
def test_free_motion_energy_balance(name, dt):
    """D = 0, τ = 0, free motion for 10 s: |E − E0| ≤ 1e-8 × max kinetic energy."""
    robot = load(name)
    far = surfaces.Plane(
        normal=(0, 0, 1) if name == "geomagic-touch" else (0, 1, 0), point=(0, -10.0, -10.0)
    )
    plant = _plant(robot, far, damping=np.zeros(3), dt=dt)
    state = rigid.init(plant, robot.home.copy(), np.array([0.5, -0.3, 0.8]), rigid.FREE_MOTION)
    e0 = _energy(plant.robot, state)
    drift = 0.0
    kmax = 0.0
    for _ in range(round(10.0 / dt)):
        assert _advance(plant, state, np.zeros(3)) == Status.OK  # one substep dt
        H = chain.mass_matrix(plant.robot, state.q)
        kmax = max(kmax, 0.5 * state.qd @ H @ state.qd)
        drift = max(drift, abs(_energy(plant.robot, state) - e0))
    assert state.contact[0] == rigid.FREE_MOTION
    assert drift <= 1e-8 * kmax, f"energy drift {drift:.3e} vs kinetic {kmax:.3e}"


def test_constrained_frictionless_motion_conserves_energy():
    """The frictionless constraint does no work: kinetic energy is kept while sliding.

    No gravity, no friction, no torque; the tool slides inside a pipe, which must push it
    (λ > 0) to bend its path.
    """
    robot = load("crs-a465-planar")
    q0 = np.array([1.6, -2.3, -0.85])
    tip = robot.tip_position(q0)
    pipe = surfaces.Circle(center=(tip[0], tip[1] + 0.1), radius=0.1, side="inside")
    plant = _plant(robot, pipe, damping=np.zeros(3), project=False)
    plant = plant._replace(robot=plant.robot._replace(gravity=np.zeros(3)))
    _, _, J_phi, _, _ = contact.surface_terms(plant.robot, plant.surface, q0, np.zeros(3))
    qd0 = contact.impact_map(chain.mass_matrix(plant.robot, q0), J_phi, np.array([0.3, -0.2, 0.1]))
    state = rigid.init(plant, q0, qd0, rigid.IN_CONTACT)
    e0 = _energy(plant.robot, state)
    worst = 0.0
    for _ in range(2000):
        status = _advance(plant, state, np.zeros(3))
        assert status == Status.OK and state.contact[0] == rigid.IN_CONTACT  # not separated
        assert state.lam[0] > 0
        worst = max(worst, abs(_energy(plant.robot, state) - e0))
    assert worst < 1e-8 * e0


def test_impact_map_zeroes_normal_velocity_and_acts_along_constraint():
    robot = load("geomagic-touch")
    rng = np.random.default_rng(5)
    surface = surfaces.Plane(normal=(0, 0, 1), point=(0, 0, 0.06))
    q = _on_surface(robot, surface, robot.home)
    _, _, J_phi, _, _ = contact.surface_terms(robot.params, surface.params, q, np.zeros(3))
    H = robot.mass_matrix(q)
    for _ in range(10):
        qd = rng.normal(size=3)
        qd_plus = contact.impact_map(H, J_phi, qd)
        assert J_phi @ qd_plus == pytest.approx(0.0, abs=1e-12)
        dp = H @ (qd_plus - qd)
        # the momentum jump is parallel to J_φᵀ
        assert np.linalg.norm(np.cross(dp, J_phi)) < 1e-12 * max(1.0, np.linalg.norm(dp))


def test_separation_stop_and_free_with_recontact():
    robot = load("crs-a465-planar")
    q0 = _on_surface(robot, _SURFACE, np.array([1.6, -2.3, -0.85]))
    pull, _ = _push_torque(robot, _SURFACE, q0, -5.0)
    stop = _plant(robot, _SURFACE)
    stopped = rigid.init(stop, q0, np.zeros(3), rigid.IN_CONTACT)
    assert _advance(stop, stopped, pull) == Status.LOST_CONTACT  # separated
    # the state is left as it was, in contact; the multiplier of the pull is negative
    np.testing.assert_array_equal(stopped.q, q0)
    np.testing.assert_array_equal(stopped.qd, 0.0)
    assert stopped.contact[0] == rigid.IN_CONTACT
    assert rigid.accelerations(stop, stopped)[1] < 0

    free = _plant(robot, _SURFACE, on_separation=rigid.FREE, substeps=20)
    state = rigid.init(free, q0, np.zeros(3), rigid.IN_CONTACT)
    assert _advance(free, state, pull) == Status.OK  # FREE goes on
    assert state.contact[0] == rigid.FREE_MOTION  # separated
    assert state.lam[0] == 0.0
    assert _SURFACE.value(robot.tip_position(state.q)) > 0
    # push back toward the surface: re-contact, inelastic impact
    free = free._replace(substeps=1)
    for _ in range(400):
        push, _ = _push_torque(robot, _SURFACE, state.q, 5.0)
        assert _advance(free, state, push) == Status.OK
        if state.contact[0] == rigid.IN_CONTACT:
            break
    assert state.contact[0] == rigid.IN_CONTACT
    _, _, _, phidot, _ = contact.surface_terms(robot.params, _SURFACE.params, state.q, state.qd)
    assert abs(phidot) < 1e-10
    assert abs(_SURFACE.value(robot.tip_position(state.q))) < 1e-12


def test_torque_saturation():
    tau = np.array([5.0, -50.0, 0.1])
    limit = np.array([1.0, 10.0, 1.0])
    out = np.empty(3)
    rigid.saturate_into(tau, limit, out, 3)
    np.testing.assert_array_equal(out, [1.0, -10.0, 0.1])
    # the plant holds the saturated torque: at the start and in every sample
    robot = load("crs-a465-planar")
    q0 = _on_surface(robot, _SURFACE, np.array([1.6, -2.3, -0.85]))
    plant = _plant(robot, _SURFACE)._replace(torque_limit=limit)
    data = rigid.init(plant, q0, np.zeros(3), rigid.IN_CONTACT, tau)
    np.testing.assert_array_equal(data.tau, [1.0, -10.0, 0.1])
    rigid.load_torque(plant, data, -tau)
    np.testing.assert_array_equal(data.tau, [-1.0, 10.0, -0.1])
    _advance(plant, data, tau)
    np.testing.assert_array_equal(data.tau, [1.0, -10.0, 0.1])
    np.testing.assert_array_equal(tau, [5.0, -50.0, 0.1])  # the command is not touched


def test_sensor_quantization_delay_and_openhaptics_adapter():
    q = np.array([0.3, 0.5, -1.1])
    raw = sensor.to_driver(sensor.OPENHAPTICS, q)
    np.testing.assert_allclose(raw, [-0.3, 0.5, 0.5 - 1.1])
    np.testing.assert_allclose(sensor.from_driver(sensor.OPENHAPTICS, raw), q)
    res = np.full(3, 1e-3)
    P = sensor.SensorParams(res, 0, sensor.OPENHAPTICS)
    _, y = sensor.sense(P, sensor.SensorState(np.zeros(3)), q, np.zeros(3))
    # quantized in driver units: the relative elbow is the difference of two counts
    counts = sensor.to_driver(sensor.OPENHAPTICS, y) / 1e-3
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert np.max(np.abs(y - q)) <= 2e-3
    delayed = sensor.SensorParams(np.zeros(3), 1, sensor.IDENTITY)
    st, y1 = sensor.sense(delayed, sensor.SensorState(q.copy()), q + 1.0, np.zeros(3))
    np.testing.assert_allclose(y1, q)
    _, y2 = sensor.sense(delayed, st, q + 2.0, np.zeros(3))
    np.testing.assert_allclose(y2, q + 1.0)


# --- the plant input: brakes, external force; impacts ----------------------------------------
def _tip_jacobian_fd(robot, q, h=1e-6):
    """``J_v`` by central differences of the tool point (not the chain's Jacobian)."""
    return np.array([(robot.tip_position(q + h * e) - robot.tip_position(q - h * e)) / (2 * h)
                     for e in np.eye(robot.n)]).T


def _effective_mass(robot, surface, q):
    """``1 / (J_φ H⁻¹ J_φᵀ)`` at ``q``, from the mass matrix and the surface terms."""
    _, _, J_phi, _, _ = contact.surface_terms(robot.params, surface.params, q, np.zeros(robot.n))
    return 1.0 / (J_phi @ np.linalg.solve(robot.mass_matrix(q), J_phi))


def test_brakes_lock_every_joint_hold_the_force_and_release_from_rest():
    robot = load("crs-a465-planar")
    q0 = _on_surface(robot, _SURFACE, np.array([1.6, -2.3, -0.85]))
    plant = _plant(robot, _SURFACE, on_separation=rigid.FREE, substeps=2)
    push, _ = _push_torque(robot, _SURFACE, q0, 5.0)
    state = rigid.init(plant, q0, np.zeros(3), rigid.IN_CONTACT, push)
    for _ in range(50):  # slide, so that the lock has a velocity to stop
        tau, _ = _push_torque(robot, _SURFACE, state.q, 5.0)
        slide = _tangential(plant, state, np.array([2.0, -1.0, 0.0]))
        assert _advance(plant, state, tau + slide) == Status.OK
    assert np.abs(state.qd).max() > 1e-3 and state.contact[0] == rigid.IN_CONTACT
    q_lock, lam_lock = state.q.copy(), float(state.lam[0])
    pull, _ = _push_torque(robot, _SURFACE, q_lock, -20.0)
    truth = allocate_truth(3)
    for _ in range(20):  # a pull off the surface and a spin: nothing moves, no separation
        assert _advance(plant, state, pull + 3.0, truth, brake=1) == Status.OK
        # held, up to the round-off of the projection onto φ = 0 (see rigid.advance)
        np.testing.assert_allclose(state.q, q_lock, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(state.qd, 0.0)
        assert state.contact[0] == rigid.IN_CONTACT
        assert state.lam[0] == lam_lock and truth.impulse[0] == 0.0
    # released, the plant resumes as a plant at rest at the locked pose does
    rest = rigid.init(plant, state.q.copy(), np.zeros(3), rigid.IN_CONTACT)
    tau = push + _tangential(plant, rest, np.array([2.0, -1, 0]))
    assert _advance(plant, state, tau) == Status.OK
    assert _advance(plant, rest, tau) == Status.OK
    np.testing.assert_array_equal(state.q, rest.q)
    np.testing.assert_array_equal(state.qd, rest.qd)
    assert state.lam[0] == rest.lam[0]
    assert np.abs(state.q - q_lock).max() > 1e-9  # it moves again


def test_brakes_hold_an_arm_in_free_motion_against_gravity():
    robot = load("crs-a465-planar")
    far = surfaces.Plane(normal=(0, 1, 0), point=(0, -10.0, 0))
    plant = _plant(robot, far)
    state = rigid.init(plant, robot.home.copy(), np.array([0.4, -0.2, 0.3]), rigid.FREE_MOTION)
    for _ in range(10):
        assert _advance(plant, state, np.zeros(3), brake=1) == Status.OK
        np.testing.assert_array_equal(state.q, robot.home)
        np.testing.assert_array_equal(state.qd, 0.0)
        assert state.lam[0] == 0.0
    assert _advance(plant, state, np.zeros(3)) == Status.OK  # released: gravity takes it
    assert np.abs(state.qd).max() > 1e-3


@pytest.mark.parametrize(("name", "surface", "q_guess"), [CASES[1], CASES[3]])
def test_external_force_adds_its_jacobian_transpose_unsaturated(name, surface, q_guess):
    """``f_ext`` adds ``J_v(q)ᵀ f`` to the held torque, past the torque limits; along the
    normal it moves the multiplier by exactly its size (a pull of F: λ0 − F)."""
    robot = load(name)
    q = _on_surface(robot, surface, q_guess)
    plant = _plant(robot, surface)
    push, normal = _push_torque(robot, surface, q, 5.0)
    Jv = _tip_jacobian_fd(robot, q)
    f = np.array([1.5, -2.0, 0.7])
    # (held motors too weak to push: the tool leaves, in free motion)
    tiny = plant._replace(torque_limit=np.full(robot.n, 1e-3), on_separation=rigid.FREE)
    for P in (plant, tiny):
        state = rigid.init(P, q, np.zeros(robot.n), rigid.IN_CONTACT, push)
        assert _advance(P, state, push, f_ext=f) == Status.OK
        held = np.clip(push, -P.torque_limit, P.torque_limit)
        np.testing.assert_allclose(state.tau, held + Jv.T @ f, rtol=0, atol=1e-8)
    for F in (2.0, -3.0, 4.5):  # outward (a pull) and inward (a push)
        state = rigid.init(plant, q, np.zeros(robot.n), rigid.IN_CONTACT, push)
        assert _advance(plant, state, push, f_ext=F * normal) == Status.OK
        assert state.contact[0] == rigid.IN_CONTACT
        # the arm stays at rest: the surface takes the normal force
        assert np.abs(state.qd).max() < 1e-8
        assert state.lam[0] == pytest.approx(5.0 - F, rel=1e-8)


def test_a_pull_larger_than_the_push_separates_and_the_tool_comes_back():
    """An external pull of 8 N against a 5 N push: STOP reports the separation, FREE flies
    off (> 10 µm) and, the pull gone, meets the surface again with an impact."""
    robot = load("crs-a465-planar")
    q0 = _on_surface(robot, _SURFACE, np.array([1.6, -2.3, -0.85]))
    push, normal = _push_torque(robot, _SURFACE, q0, 5.0)
    stop = _plant(robot, _SURFACE)
    stopped = rigid.init(stop, q0, np.zeros(3), rigid.IN_CONTACT, push)
    assert _advance(stop, stopped, push, f_ext=3.0 * normal) == Status.OK  # λ = 2 N: holds
    assert _advance(stop, stopped, push, f_ext=8.0 * normal) == Status.LOST_CONTACT

    free = _plant(robot, _SURFACE, on_separation=rigid.FREE)
    state = rigid.init(free, q0, np.zeros(3), rigid.IN_CONTACT, push)
    truth = allocate_truth(3)
    for _ in range(30):
        tau, _ = _push_torque(robot, _SURFACE, state.q, 5.0)
        assert _advance(free, state, tau, truth, f_ext=8.0 * normal) == Status.OK
        assert state.contact[0] == rigid.FREE_MOTION and state.lam[0] == 0.0
        assert truth.impulse[0] == 0.0
    assert _SURFACE.value(robot.tip_position(state.q)) > 1e-5  # really off
    impacts = []
    for _ in range(500):
        tau, _ = _push_torque(robot, _SURFACE, state.q, 5.0)
        q_before, qd_before = state.q.copy(), state.qd.copy()
        assert _advance(free, state, tau, truth) == Status.OK
        if truth.impulse[0] > 0.0:
            impacts.append((truth.impulse[0], q_before, qd_before))
        if state.contact[0] == rigid.IN_CONTACT:
            break
    assert state.contact[0] == rigid.IN_CONTACT and len(impacts) == 1
    impulse, q_before, qd_before = impacts[0]
    _, _, J_phi, _, _ = contact.surface_terms(robot.params, _SURFACE.params, q_before, qd_before)
    # the approach speed at the start of the impact sample (1 ms before the impact)
    assert impulse == pytest.approx(_effective_mass(robot, _SURFACE, q_before)
                                    * -(J_phi @ qd_before), rel=0.05)
    _, _, _, phidot, _ = contact.surface_terms(robot.params, _SURFACE.params, state.q, state.qd)
    assert abs(phidot) < 1e-10
    assert abs(_SURFACE.value(robot.tip_position(state.q))) < 1e-12
    assert state.lam[0] > 0.0


def test_impact_impulse_is_the_effective_mass_times_the_normal_speed():
    """A tool flying into a plane at ``v_n = 5 cm/s`` (no gravity, no damping, 10 µs
    steps): one impact with ``Λ = m_eff v_n``, ``m_eff = 1/(J_φ H⁻¹ J_φᵀ)``, and the
    kinetic energy lost is ``Λ² / (2 m_eff)`` (perfectly inelastic along the normal)."""
    robot = load("crs-a465-planar")
    plane = surfaces.Plane(normal=(0, 1, 0), point=(0, 0.09, 0))
    q_on = _on_surface(robot, plane, np.array([1.6, -2.3, -0.85]))
    x0 = robot.forward_kinematics(q_on) + np.array([0.0, 2e-6, 0.0])  # 2 µm above
    q0 = robot.inverse_kinematics(x0, q_on)
    v_n = 0.05
    qd0 = np.linalg.solve(robot.jacobian(q0), np.array([0.03, -v_n, 0.0]))
    plant = _plant(robot, plane, dt=1e-5, damping=np.zeros(3), on_separation=rigid.FREE)
    plant = plant._replace(robot=plant.robot._replace(gravity=np.zeros(3)))
    state = rigid.init(plant, q0, qd0, rigid.FREE_MOTION)
    e0 = rigid.total_energy(plant.robot, state)
    truth = allocate_truth(3)
    impulses = []
    for _ in range(20):
        assert _advance(plant, state, np.zeros(3), truth) == Status.OK
        impulses.append(truth.impulse[0])
    hits = np.flatnonzero(impulses)
    assert hits.size == 1 and state.contact[0] == rigid.IN_CONTACT
    impulse = impulses[hits[0]]
    m_eff = _effective_mass(robot, plane, q0)
    print(f"\nimpact at {v_n} m/s: Λ = {impulse:.6e} N s, m_eff v_n = {m_eff * v_n:.6e} N s")
    assert impulse == pytest.approx(m_eff * v_n, rel=1e-4)
    lost = e0 - rigid.total_energy(plant.robot, state)
    assert lost == pytest.approx(impulse**2 / (2.0 * m_eff), rel=1e-3)


def test_make_starts_in_free_motion_off_the_surface():
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build

    for distance, mode in ((0.0, rigid.IN_CONTACT), (5e-7, rigid.IN_CONTACT),
                           (2e-6, rigid.FREE_MOTION), (0.02, rigid.FREE_MOTION)):
        built = build(load_scenario("paper-simulation", [f"task.start_distance={distance}",
                                                         "controller.startup=\"robust\""]))
        _, data = rigid.make(built)
        assert data.contact[0] == mode
        assert data.phi[0] == pytest.approx(distance, abs=1e-12)
        if mode == rigid.FREE_MOTION:
            assert data.lam[0] == 0.0
