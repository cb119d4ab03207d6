"""Coulomb friction with stick and slip in the rigid plant (sim/coulomb.py, issue 22).

Closed-form cases on a point mass: a planar two-link arm whose only mass sits at the tool
point (massless links, no rotor inertia, no damping), so that the tool point obeys
``m p̈ = m g + λ n + f_t`` exactly, whatever the joints do: a block on an incline.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import installed
from palpate import surfaces
from palpate.robots import chain, load
from palpate.robots.chain import ChainParams
from palpate.sim import coulomb, rigid
from palpate.sim.contact import surface_terms
from palpate.sim.inputs import PlantInput
from palpate.sim.truth import allocate_truth
from palpate.status import Status

G = 9.81
MASS = 2.0
LINK = 0.5
Q0 = np.array([-0.4, 1.3])  # the elbow well away from its singularity


def _point_mass_arm() -> ChainParams:
    """Two revolute joints about z, links of LINK along x, MASS at the tool point only."""
    n = 2
    return chain.specialized(ChainParams(
        joint_xyz=np.array([[0.0, 0.0, 0.0], [LINK, 0.0, 0.0]]),
        joint_rot=np.tile(np.eye(3), (n, 1, 1)), joint_axis=np.tile([0.0, 0.0, 1.0], (n, 1)),
        mass=np.array([0.0, MASS]), com=np.array([[0.0, 0.0, 0.0], [LINK, 0.0, 0.0]]),
        inertia=np.zeros((n, 3, 3)), armature=np.zeros(n), damping=np.zeros(n),
        gravity=np.array([0.0, -G, 0.0]), tip_xyz=np.array([LINK, 0.0, 0.0]),
        tip_rot=np.eye(3), task_rows=np.array([0, 1]), angle_offset=np.zeros(n),
        angle_sign=np.zeros((n, n)), joint_ids=chain.joint_ids_of(n)))


def _tip(params, q):
    W = chain.chain_work(len(q))
    chain.frames_into(params, q, W)
    return W.tip.copy()


def _incline(params, theta):
    """A plane through the tool point at Q0, tilted by ``theta``; its downhill unit vector."""
    normal = (-math.sin(theta), math.cos(theta), 0.0)
    downhill = np.array([-math.cos(theta), -math.sin(theta), 0.0])
    return surfaces.Plane(normal=normal, point=tuple(_tip(params, Q0))), downhill


def _plant(params, surface, mu, dt=1e-3, substeps=1):
    n = len(params.joint_ids)
    return rigid.Model(params, surface.params, dt, substeps, 20.0, 20.0, True, rigid.STOP,
                       np.full(n, np.inf), friction=mu)


def _run(plant, data, seconds, tau=None, f_ext=lambda t: (0.0, 0.0, 0.0)):
    """Advance ``seconds`` of control samples; yields ``(t, data)`` after each."""
    n = len(data.q)
    truth = allocate_truth(n)
    tau = np.zeros(n) if tau is None else tau
    T = plant.dt * plant.substeps
    for k in range(round(seconds / T)):
        u = PlantInput(np.asarray(tau, dtype=float), np.zeros(1, dtype=np.int64),
                       np.asarray(f_ext(k * T), dtype=float))
        assert rigid.advance(plant, data, u, truth) == Status.OK
        yield (k + 1) * T, data


def _tip_velocity(params, data):
    W = chain.chain_work(len(data.q))
    chain.frames_into(params, data.q, W)
    chain.tip_jacobian_into(params, W)
    return W.Jv @ data.qd


def test_zero_friction_is_the_frictionless_plant():
    params = _point_mass_arm()
    surface, _ = _incline(params, 0.3)
    data = rigid.init(_plant(params, surface, 0.0), Q0, np.zeros(2), rigid.IN_CONTACT)
    assert isinstance(data.friction, coulomb.NoFriction)


@pytest.mark.parametrize("mu", [0.2, 0.5])
def test_incline_sticks_below_atan_mu(mu):
    params = _point_mass_arm()
    theta = 0.9 * math.atan(mu)
    surface, _ = _incline(params, theta)
    plant = _plant(params, surface, mu)
    data = rigid.init(plant, Q0, np.zeros(2), rigid.IN_CONTACT)
    for _ in _run(plant, data, 0.5):
        pass
    assert np.linalg.norm(_tip(params, data.q) - _tip(params, Q0)) < 1e-10
    assert np.linalg.norm(_tip_velocity(params, data)) < 1e-10
    assert data.friction.mode[0] == coulomb.STICK
    assert data.lam[0] == pytest.approx(MASS * G * math.cos(theta), rel=1e-9)
    # the stick holds exactly the downhill weight: ‖f_t‖ = m g sin θ ≤ μ λ
    assert np.linalg.norm(data.friction.force) == pytest.approx(MASS * G * math.sin(theta),
                                                                rel=1e-9)


@pytest.mark.parametrize(("mu", "theta"), [(0.2, 0.4), (0.5, 0.6), (0.0, 0.3)])
def test_incline_slides_with_g_sin_minus_mu_cos_above_atan_mu(mu, theta):
    """From rest, ``s(t) = ½ g (sin θ − μ cos θ) t²`` down the incline; friction's work is
    ``−μ λ s`` exactly, the energy balance to round-off."""
    params = _point_mass_arm()
    surface, downhill = _incline(params, theta)
    plant = _plant(params, surface, mu)
    data = rigid.init(plant, Q0, np.zeros(2), rigid.IN_CONTACT)
    E0 = rigid.total_energy(params, data)
    a = G * (math.sin(theta) - mu * math.cos(theta))
    for t, _ in _run(plant, data, 0.3):
        s = (_tip(params, data.q) - _tip(params, Q0)) @ downhill
        assert s == pytest.approx(0.5 * a * t * t, rel=1e-6, abs=1e-12)
    assert _tip_velocity(params, data) @ downhill == pytest.approx(a * 0.3, rel=1e-6)
    assert data.lam[0] == pytest.approx(MASS * G * math.cos(theta), rel=1e-9)
    friction_work = -mu * MASS * G * math.cos(theta) * s
    assert rigid.total_energy(params, data) - E0 == pytest.approx(friction_work, abs=1e-9)


def test_a_slide_uphill_stops_and_sticks_without_chatter():
    """Launched uphill on an incline below atan μ: it decelerates at g(sin θ + μ cos θ),
    stops within one sample of the closed-form time and then stays stuck (no chatter)."""
    mu, theta = 0.4, 0.2
    params = _point_mass_arm()
    surface, downhill = _incline(params, theta)
    plant = _plant(params, surface, mu)
    # the joint velocity giving the tool point 0.3 m/s uphill
    W = chain.chain_work(2)
    chain.frames_into(params, Q0, W)
    chain.tip_jacobian_into(params, W)
    qd0 = np.linalg.solve(W.Jv[:2], -0.3 * downhill[:2])
    data = rigid.init(plant, Q0, qd0, rigid.IN_CONTACT)
    E0 = rigid.total_energy(params, data)
    t_stop = 0.3 / (G * (math.sin(theta) + mu * math.cos(theta)))
    modes = []
    for t, _ in _run(plant, data, 0.4):
        modes.append(int(data.friction.mode[0]))
        if t > t_stop + 1e-3:
            assert np.linalg.norm(_tip_velocity(params, data)) < 1e-9
    switches = int(np.count_nonzero(np.diff(modes)))
    assert switches == 1  # one slip → stick switch, none after
    stop_sample = modes.index(coulomb.STICK)
    assert abs((stop_sample + 1) * plant.dt - t_stop) <= plant.dt
    # no energy created: E − E0 = −(m v0² / 2) + m g Δh ≤ 0
    assert rigid.total_energy(params, data) - E0 < 0.0


def test_a_push_starts_sliding_at_mu_lambda():
    """A tangential push ramped at 10 N/s on a level surface: the point starts to move
    when the push passes μ λ = μ m g (within one sample of the ramp)."""
    mu = 0.3
    params = _point_mass_arm()
    surface, downhill = _incline(params, 0.0)
    plant = _plant(params, surface, mu)
    data = rigid.init(plant, Q0, np.zeros(2), rigid.IN_CONTACT)
    rate = 10.0  # [N/s]
    onset = None
    for t, _ in _run(plant, data, 1.0, f_ext=lambda t: tuple(-rate * t * downhill)):
        if onset is None and np.linalg.norm(_tip_velocity(params, data)) > 1e-9:
            onset = t
    push_at_onset = rate * (onset - plant.dt)  # the push held over the first sliding sample
    assert push_at_onset == pytest.approx(mu * MASS * G, abs=rate * plant.dt)


def _touch_on_plane():
    robot = load("geomagic-touch")
    surface = surfaces.Plane(normal=(0.3, 0.2, 1.0), point=(0.2, 0, 0.07))
    q_guess = np.array([0.1, 0.35, -1.25])
    x = robot.forward_kinematics(q_guess)
    x[:3] = surface.project(robot.tip_position(q_guess))
    return robot, surface, robot.inverse_kinematics(x, q_guess)


@pytest.mark.parametrize(("push", "sticks"), [(0.5, True), (1.5, False)])
def test_spatial_arm_sticks_inside_the_cone_and_slides_outside(push, sticks):
    """A Touch pressing 4 N on a tilted plane with a tangential push ``push × μ λ``: held
    (the point does not move) inside the cone, slides outside; the energy balance
    ``E − E0 − τ·(q − q0) ≤ 0`` (friction and projections only remove energy)."""
    mu, force = 0.3, 4.0
    robot, surface, q = _touch_on_plane()
    params = robot.params._replace(damping=np.zeros(3))
    _, normal, J_phi, _, _ = surface_terms(params, surface.params, q, np.zeros(3))
    tangent = np.cross(normal, [0.0, 1.0, 0.0])
    tangent /= np.linalg.norm(tangent)
    W = chain.chain_work(3)
    chain.frames_into(params, q, W)
    chain.tip_jacobian_into(params, W)
    tau = robot.gravity(q) - J_phi * force + W.Jv.T @ (push * mu * force * tangent)
    plant = _plant(params, surface, mu, dt=5e-4, substeps=2)
    data = rigid.init(plant, q, np.zeros(3), rigid.IN_CONTACT, tau)
    E0 = rigid.total_energy(params, data)
    for _ in _run(plant, data, 0.2, tau=tau):
        balance = rigid.total_energy(params, data) - E0 - tau @ (data.q - q)
        assert balance < 1e-9
    moved = np.linalg.norm(robot.tip_position(data.q) - robot.tip_position(q))
    if sticks:
        assert moved < 1e-10
        assert data.friction.mode[0] == coulomb.STICK
    else:
        assert moved > 1e-3
        assert data.friction.mode[0] == coulomb.SLIP
        assert balance < -1e-4  # friction did work against the slide


# --- against MuJoCo's friction (its no-slip solver for a hard stick) ----------------------
TOUCH_START = np.array([0.2, 0.0, 0.06])


def _touch_push_run(plant_kind, push, noslip=0, seconds=0.3):
    """The Touch pressing 2 N on the plane z = 0.06 (gravity compensated, the press law
    recomputed at every sample) with a tangential push ``push × μ λ`` along x on the tool
    (``u.f_ext``); returns the tool point's displacement after ``seconds``."""
    from palpate.sim import mujoco_plant as mp
    from palpate.sim.mujoco_plant import MujocoSpec

    mu, force = 0.3, 2.0
    robot = load("geomagic-touch")
    plane = surfaces.Plane((0, 0, 1), tuple(TOUCH_START))
    q0 = robot.inverse_kinematics(TOUCH_START, robot.home)

    def law(q):
        _, _, J_phi, _, _ = surface_terms(robot.params, plane.params, q, np.zeros(3))
        return robot.gravity(q) - J_phi * force

    f = np.array([push * mu * force, 0.0, 0.0])
    truth = allocate_truth(3)
    if plant_kind == "mujoco":
        plant, data = mp.make_plant(robot, plane,
                                    MujocoSpec(friction=mu, noslip_iterations=noslip), 1e-3, q0)
        advance, q = mp.advance, data.mj.qpos
    else:
        plant = rigid.Model(robot.params, plane.params, 5e-4, 2, 20.0, 20.0, True, rigid.FREE,
                            robot.torque_limits, friction=mu)
        data = rigid.init(plant, q0, np.zeros(3), rigid.IN_CONTACT, law(q0))
        advance, q = rigid.advance, data.q
    for _ in range(round(seconds / 1e-3)):
        u = PlantInput(law(q.copy()), np.zeros(1, dtype=np.int64), f)
        assert advance(plant, data, u, truth) == Status.OK
    return robot.tip_position(q) - TOUCH_START


@pytest.mark.skipif(not installed("mujoco"), reason="mujoco is not installed")
def test_stick_and_slip_agree_with_mujoco_and_its_no_slip_solver():
    """Inside the cone (push 0.5 μλ) the rigid plant holds the point exactly, MuJoCo with
    ``noslip_iterations = 10`` within 2 µm (without it, its soft friction creeps by tens of
    µm: measured 115 µm in 0.3 s); outside (2 μλ) both slide the same 59 mm to 3 %
    (measured 59.2 against 58.8 mm)."""
    stuck = _touch_push_run("rigid", 0.5)
    assert np.linalg.norm(stuck[:2]) < 1e-9
    assert np.linalg.norm(_touch_push_run("mujoco", 0.5, noslip=10)[:2]) < 2e-6
    assert np.linalg.norm(_touch_push_run("mujoco", 0.5, noslip=0)[:2]) > 2e-5
    slid = _touch_push_run("rigid", 2.0)[0]
    assert slid > 0.03
    assert _touch_push_run("mujoco", 2.0, noslip=10)[0] == pytest.approx(slid, rel=0.03)


# --- keys and metrics ----------------------------------------------------------------------


def test_friction_keys():
    from palpate.errors import InputError
    from palpate.scenarios import load_scenario

    sc = load_scenario("ur5-polish", ["plant.friction=0.3"])
    assert sc.plant.coulomb() == 0.3
    assert load_scenario("ur5-polish", ["plant.type='mujoco'"]).plant.coulomb() == 0.2
    assert load_scenario("ur5-polish").plant.coulomb() == 0.0  # rigid: frictionless
    with pytest.raises(InputError, match=r"plant\.friction and plant\.mujoco\.friction"):
        load_scenario("ur5-polish", ["plant.friction=0.3", "plant.mujoco.friction=0.2"])
    with pytest.raises(InputError, match="noslip_iterations"):
        load_scenario("ur5-polish", ["plant.mujoco.noslip_iterations=-1"])


def test_sliding_and_rest_metrics():
    """A synthetic log: 1 s sliding at 10 mm/s with a 3° error, then 1 s at rest whose
    error rises from 2° to 2.5°, 0.05 s sliding again at 2.5°."""
    from palpate.metrics import friction_angle_metrics, tool_speed

    T = 1e-3
    t = np.arange(2100) * T
    x = np.where(t < 1.0, 0.01 * t, 0.01)[:, None] * np.array([1.0, 0.0, 0.0])
    x[2050:] += 0.01 * (t[2050:] - t[2050])[:, None] * np.array([0.0, 1.0, 0.0])
    angle = np.where(t < 1.0, 3.0, 2.0 + 0.5 * np.clip(t - 1.0, 0.0, 1.0))
    m = friction_angle_metrics(angle, tool_speed(x, [0, 1, 2], T), np.ones(len(t), bool),
                               np.ones(len(t), bool), T)
    assert m["rms_normal_angle_error_sliding_deg"] == pytest.approx(
        math.sqrt((1000 * 3.0**2 + 50 * 2.5**2) / 1050), rel=1e-3)
    assert m["max_normal_angle_error_at_rest_deg"] == pytest.approx(2.5, abs=1e-3)
    assert m["normal_angle_drift_at_rest_deg"] == pytest.approx(0.5, abs=2e-3)


def test_the_normal_estimate_holds_at_rest():
    """At rest the force the estimator reads is its part along the estimate: the rate of
    (24) is zero and the signed force estimate unchanged; sliding, f̂ passes as it is."""
    from palpate.control import estimators
    from palpate.control.rest_hold import held, sliding_fraction

    J_hat = np.array([0.0, 0.0, 1.0])
    f_hat = np.array([0.8, -0.3, 4.0])  # a stuck tool's push inside the cone
    at_rest = held(f_hat, J_hat, sliding_fraction(0.5e-3, 1e-3, 1.0))
    rate = estimators.normal_rate(at_rest, 4.0, J_hat, 0.2, 0.01, estimators.PROJECTED)
    np.testing.assert_allclose(rate, 0.0, atol=1e-15)
    assert J_hat @ at_rest == pytest.approx(J_hat @ f_hat)
    np.testing.assert_array_equal(held(f_hat, J_hat, sliding_fraction(3e-3, 1e-3, 1.0)),
                                  f_hat)
    half = held(f_hat, J_hat, sliding_fraction(1.5e-3, 1e-3, 1.0))
    np.testing.assert_allclose(half, 0.5 * f_hat + 0.5 * at_rest)


def test_at_rest_the_estimate_moves_only_outside_the_cone():
    """At rest (24) turns the estimate toward f̂ at γ (sin θ − sin α) outside the cone of
    half-angle α, not inside; with α = 0 it is the paper's rate; the signed force estimate
    is the unsplit force's part along the estimate (the static friction is tangent)."""
    from palpate.control import estimators
    from palpate.control.rest_hold import CONE_MARGIN, cone_sine, held

    J_hat = np.array([0.0, 0.0, 1.0])
    theta = np.radians(15.0)
    raw = 4.0 * np.array([np.sin(theta), 0.0, np.cos(theta)])
    f_n = np.array([0.1, 0.0, 3.9])  # what the split made of it
    sin_cone = np.sin(np.radians(10.0))
    rest = held(f_n, J_hat, 0.0, raw, sin_cone)
    assert J_hat @ rest == pytest.approx(J_hat @ raw)  # the unsplit force's normal part
    rate = estimators.normal_rate(rest, 4.0, J_hat, 0.5, 0.0, estimators.PROJECTED)
    np.testing.assert_allclose(rate, [0.5 * (np.sin(theta) - sin_cone), 0.0, 0.0],
                               atol=1e-12)
    inside = held(f_n, J_hat, 0.0, raw, np.sin(np.radians(16.0)))
    np.testing.assert_allclose(inside[:2], 0.0, atol=1e-15)
    paper = held(raw, J_hat, 0.0, raw, 0.0)
    np.testing.assert_allclose(paper, raw, atol=1e-12)
    # the cone: the bound before μ̂ is learned, the margin over it after
    assert cone_sine(0.2, False, 0.6) == 0.6
    tan = CONE_MARGIN * 0.2
    assert cone_sine(0.2, True, 0.9) == pytest.approx(tan / np.sqrt(1 + tan * tan))


def test_sliding_takes_the_estimates_component_along_the_motion_out():
    """A lagging estimate (tilted toward −v by 5°) turns onto the tangent plane of the
    motion at the given rate; a velocity far off the estimated tangent plane is ignored;
    the weight grows with speed² up to MOTION_SPEED_FACTOR v_s."""
    from palpate.control.rest_hold import MOTION_SPEED_FACTOR, align_with_motion_into, motion_weight

    lag = np.radians(5.0)
    v = np.array([0.05, 0.0, 0.0])
    J_hat = np.array([-np.sin(lag), 0.0, np.cos(lag)])
    for _ in range(500):  # 0.5 s at 10/s, T = 1 ms
        align_with_motion_into(J_hat, v, 0.01, 3)
    angle = np.degrees(np.arctan2(-J_hat[0], J_hat[2]))
    # each sample shortens the component along the motion by the fraction 0.01
    assert angle == pytest.approx(np.degrees(np.arctan(np.tan(lag) * 0.99**500)), rel=1e-6)
    assert np.linalg.norm(J_hat) == pytest.approx(1.0)
    approach = np.array([0.0, 0.0, -0.01])  # the approach's velocity along the estimate
    J0 = np.array([0.0, 0.0, 1.0])
    align_with_motion_into(J0, approach + np.array([0.001, 0.0, 0.0]), 0.01, 3)
    np.testing.assert_array_equal(J0, [0.0, 0.0, 1.0])
    assert motion_weight(MOTION_SPEED_FACTOR * 1e-3, 1e-3) == 1.0
    assert motion_weight(0.5 * MOTION_SPEED_FACTOR * 1e-3, 1e-3) == pytest.approx(0.25)
