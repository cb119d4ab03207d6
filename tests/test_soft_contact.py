"""Soft surfaces and bouncing impacts on the rigid plant family (palpate.sim.soft_contact).

The plant is driven sample by sample from Python (its compiled ``advance``), with a
constant push ``τ0 = g(q0) − J_φᵀ λ0`` and weak joint springs about ``q0`` (a tip stiffness
far below the contact's: a constant torque alone is no stable equilibrium under gravity),
as in tests/test_mujoco.py's static push.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.robots import load
from palpate.sim import rigid, soft_contact
from palpate.sim.contact import surface_terms
from palpate.sim.inputs import PlantInput
from palpate.sim.truth import allocate_truth
from palpate.status import Status
from palpate.surfaces import Plane

X0 = np.array([0.45, 0.1, -1.2])  # the CRS arm's tool point (x, y, angle), as test_mujoco's
NORMAL = (0.3, 1.0, 0.0)
SPRING = 5.0  # [N m/rad] per joint: a tip stiffness of tens of N/m
T = 1e-3


def _setup(offset: float = 0.0):
    """The CRS arm, a plane through its tool point (moved ``offset`` along −n) and q0."""
    robot = load("crs-a465-planar")
    q0 = robot.inverse_kinematics(X0, robot.home)
    n = np.asarray(NORMAL) / np.linalg.norm(NORMAL)
    plane = Plane(NORMAL, robot.tip_position(q0) - offset * n)
    return robot, plane, q0


def _model(robot, plane, contact, substeps=1, on_separation=rigid.FREE):
    soft = soft_contact.is_soft(contact)
    return rigid.Model(robot.params, plane.params, T / substeps, substeps, 20.0, 20.0,
                       not soft, on_separation, np.full(robot.n, np.inf), contact=contact)


def _kelvin_voigt(k: float, c: float) -> soft_contact.SoftContact:
    return soft_contact.SoftContact(soft_contact.KELVIN_VOIGT, k, c, 1.0,
                                    np.empty(0, np.int64), np.empty(0))


def _hunt_crossley(k: float, alpha: float, e: float = 1.5) -> soft_contact.SoftContact:
    return soft_contact.SoftContact(soft_contact.HUNT_CROSSLEY, k, alpha, e,
                                    np.empty(0, np.int64), np.empty(0))


def _push(robot, plane, q0, lam0):
    J_phi = surface_terms(robot.params, plane.params, q0, np.zeros(robot.n))[2]
    return robot.gravity(q0) - J_phi * lam0, J_phi


def _run(P, robot, q0, qd0, tau0, seconds, mode=rigid.IN_CONTACT):
    """``(phi, lam, vn)`` per sample of ``seconds`` with the push and the springs held."""
    D = rigid.init(P, q0, qd0, mode, tau0)
    truth = allocate_truth(robot.n)
    brake = np.zeros(1, np.int64)
    f_ext = np.zeros(3)
    out = []
    for _ in range(round(seconds / T)):
        tau = tau0 - SPRING * (D.q - q0) - 0.05 * SPRING * D.qd
        assert rigid.advance(P, D, PlantInput(tau, brake, f_ext), truth) == Status.OK
        rigid.truth_into(P, D, truth)
        vn = float(surface_terms(robot.params, P.surface, D.q, D.qd)[3])
        out.append((float(D.phi[0]), float(D.lam[0]), vn))
    return np.array(out).T


@pytest.mark.parametrize("k", [1e4, 1e6])
def test_static_penetration_is_force_over_stiffness(k):
    """Kelvin–Voigt at rest: the tool sits λ/k deep and the surface pushes λ0 back; at
    1e6 N/m with the substeps :func:`soft_contact.substeps_for` chooses at T = 1 ms, the
    integration stays stable."""
    robot, plane, q0 = _setup()
    lam0 = 10.0
    m_eff = soft_contact.effective_mass(robot.params, plane.params, q0)
    C = _kelvin_voigt(k, 2.0 * 0.5 * math.sqrt(k * m_eff))
    substeps = soft_contact.substeps_for(C, k, m_eff, lam0, T, 1)
    P = _model(robot, plane, C, substeps=substeps)
    tau0, _ = _push(robot, plane, q0, lam0)
    phi, lam, _ = _run(P, robot, q0, np.zeros(robot.n), tau0, 1.5)
    delta, force = -phi[-100:].mean(), lam[-100:].mean()
    print(f"\nk = {k:g}: {substeps} substeps, δ = {delta:.6e} m, λ/k = {force / k:.6e} m, "
          f"λ = {force:.4f} N, last 0.1 s: λ in [{lam[-100:].min():.4f}, "
          f"{lam[-100:].max():.4f}] N")
    assert (substeps == 1) == (k < 1e5)  # 4 at 1e6 N/m here (m_eff = 4.6 kg)
    # at rest: no ripple (a growing one shows in the second difference; the springs' slow
    # creep of ~0.1 N/s does not)
    assert np.abs(np.diff(lam[-100:], 2)).max() < 1e-5 * lam0
    assert abs(delta - force / k) < 2e-3 * force / k  # the law itself, at rest
    assert abs(force - lam0) < 0.02 * lam0  # the push balanced (the springs take the rest)
    assert abs(delta - lam0 / k) < 0.02 * lam0 / k


@pytest.mark.parametrize("zeta", [0.2, 0.5])
def test_kelvin_voigt_damping_ratio_on_a_step(zeta):
    """A step push on the surface: the first overshoot is ``exp(−πζ/√(1 − ζ²))`` of the
    static penetration for ``c = 2ζ√(k m_eff)`` (the arm a 1-DoF mass along the normal)."""
    robot, plane, q0 = _setup()
    k, lam0 = 1e4, 10.0
    m_eff = soft_contact.effective_mass(robot.params, plane.params, q0)
    P = _model(robot, plane, _kelvin_voigt(k, 2.0 * zeta * math.sqrt(k * m_eff)))
    tau0, _ = _push(robot, plane, q0, lam0)
    phi, _, _ = _run(P, robot, q0, np.zeros(robot.n), tau0, 1.0)
    delta = -phi
    final = delta[-200:].mean()
    overshoot = delta.max() / final - 1.0
    measured = -math.log(overshoot) / math.sqrt(math.pi**2 + math.log(overshoot) ** 2)
    period = 2.0 * math.pi / math.sqrt(k / m_eff) / math.sqrt(1.0 - zeta**2)
    print(f"\nζ = {zeta}: overshoot {overshoot:.4f}, ζ measured {measured:.4f}, peak at "
          f"{np.argmax(delta) * T:.4f} s (half period {period / 2:.4f} s)")
    assert abs(measured - zeta) < 0.03
    assert abs(np.argmax(delta) * T - period / 2) < 0.1 * period


def test_hunt_crossley_dissipation_on_a_drop():
    """A free tool arriving at v: Hunt–Crossley rebounds at ``e ≈ 1 − (2/3) α v``
    (Hunt & Crossley's small-damping result, α = 3(1 − e)/(2 v)) and loses that energy."""
    robot, plane, q0 = _setup(offset=1e-4)
    v, e_target = 0.05, 0.8
    alpha = 3.0 * (1.0 - e_target) / (2.0 * v)
    P = _model(robot, plane, _hunt_crossley(1e6, alpha), substeps=4)
    tau0, J_phi = _push(robot, plane, q0, 0.0)
    # the velocity along J_φ's mass-weighted direction that moves the tool at −v along n
    H = robot.mass_matrix(q0)
    g = np.linalg.solve(H, J_phi)
    qd0 = -v * g / (J_phi @ g)
    _, lam, vn = _run(P, robot, q0, qd0, tau0, 0.05)
    touching = np.flatnonzero(lam > 0)
    after = vn[touching[-1] + 1]
    e = after / v
    print(f"\nHunt–Crossley: in {vn[0]:.5f} m/s, out {after:.5f} m/s, e = {e:.4f}, "
          f"contact {len(touching)} samples, peak {lam.max():.1f} N")
    assert touching.size and touching[-1] + 1 < len(lam)  # it left again
    assert abs(vn[0] + v) < 0.02 * v
    assert abs(e - e_target) < 0.03


def test_restitution_of_a_free_drop():
    """The rigid impact map with Newton's restitution e: the tool leaves at e v."""
    robot, plane, q0 = _setup(offset=2e-4)
    v, e = 0.05, 0.4
    P = _model(robot, plane, soft_contact.RigidContact(e))
    tau0, J_phi = _push(robot, plane, q0, 0.0)
    H = robot.mass_matrix(q0)
    g = np.linalg.solve(H, J_phi)
    qd0 = -v * g / (J_phi @ g)
    phi, lam, vn = _run(P, robot, q0, qd0, tau0, 0.02, mode=rigid.FREE_MOTION)
    hit = int(np.argmax(vn > 0))
    print(f"\nrestitution {e}: in {vn[hit - 1]:.5f} m/s, out {vn[hit]:.5f} m/s; φ after "
          f"{phi[hit]:.2e} m, {phi[-1]:.2e} m at the end")
    assert hit > 0 and np.all(lam == 0.0)  # it never stays: the rebound is free motion
    assert abs(vn[hit] / -vn[hit - 1] - e) < 0.01
    assert phi[-1] > 0.0


def test_zero_restitution_is_the_inelastic_map():
    """e = 0 (the default) sticks, as the plant always did."""
    robot, plane, q0 = _setup(offset=2e-4)
    P = _model(robot, plane, soft_contact.RIGID)
    tau0, J_phi = _push(robot, plane, q0, 1.0)
    H = robot.mass_matrix(q0)
    g = np.linalg.solve(H, J_phi)
    phi, lam, _ = _run(P, robot, q0, -0.05 * g / (J_phi @ g), tau0, 0.02,
                        mode=rigid.FREE_MOTION)
    hit = int(np.argmax(lam > 0))
    assert hit > 0 and np.all(lam[hit:] > 0) and np.all(np.abs(phi[hit:]) < 1e-12)


def test_mujoco_and_the_soft_rigid_plant_agree_at_rest():
    """The same push on the same stiffness: MuJoCo's soft contact and the Kelvin–Voigt
    surface of the rigid plant family settle to the same penetration and force (1 %)."""
    mujoco = pytest.importorskip("mujoco")
    from palpate.sim import mujoco_plant as mp
    from palpate.sim.mujoco_plant import MujocoSpec

    robot, plane, q0 = _setup()
    k, lam0 = 1e4, 10.0
    tau0, _ = _push(robot, plane, q0, lam0)
    plant, data = mp.make_plant(robot, plane, MujocoSpec(friction=0.0, stiffness=k,
                                                         damping_ratio=1.0), T, q0)
    m, d = plant.model, data.mj
    m.jnt_stiffness[:] = SPRING
    m.qpos_spring[:] = q0
    m.dof_damping[:] += 0.05 * SPRING
    d.ctrl[:] = tau0
    for _ in range(round(1.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    lam_mj = plant.normal_force(d)[0]
    delta_mj = -plane.value(plant.tip_position(d))
    m_eff = soft_contact.effective_mass(robot.params, plane.params, q0)
    P = _model(robot, plane, _kelvin_voigt(k, 2.0 * math.sqrt(k * m_eff)))
    phi, lam, _ = _run(P, robot, q0, np.zeros(robot.n), tau0, 1.5)
    print(f"\nMuJoCo: δ = {delta_mj:.5e} m, λ = {lam_mj:.4f} N; rigid family: "
          f"δ = {-phi[-1]:.5e} m, λ = {lam[-1]:.4f} N")
    assert abs(lam[-1] - lam_mj) < 0.01 * lam_mj
    assert abs(-phi[-1] - delta_mj) < 0.01 * delta_mj


def test_a_scenario_stiffness_reaches_both_plants():
    """``surface.stiffness`` builds the soft law (damping from ζ at the start pose) and
    replaces MuJoCo's stiffness; both set, or an expression on MuJoCo, is an input error."""
    from palpate.errors import InputError
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build

    sets = ["surface.stiffness=1e4", "surface.damping_ratio=0.2"]
    built = build(load_scenario("approach-and-slide", sets))
    plant = rigid.model_of(built)
    C = plant.contact
    m_eff = soft_contact.effective_mass(built.robot.params, built.surface.params, built.q0)
    assert soft_contact.is_soft(C) and C.stiffness == 1e4 and not plant.project
    assert abs(C.damping - 2 * 0.2 * math.sqrt(1e4 * m_eff)) < 1e-9 * C.damping
    knobs = soft_contact.mujoco_knobs(built.scenario.surface, built.scenario.plant.mujoco)
    assert (knobs.stiffness, knobs.damping_ratio) == (1e4, 0.2)
    with pytest.raises(InputError, match=r"plant\.mujoco\.stiffness"):
        sc = load_scenario("approach-and-slide", [*sets, "plant.mujoco.stiffness=2e4"])
        soft_contact.mujoco_knobs(sc.surface, sc.plant.mujoco)
    sc = load_scenario("approach-and-slide", ['surface.stiffness="2e3 + 1e5 * x**2"'])
    with pytest.raises(InputError, match="expression"):
        soft_contact.mujoco_knobs(sc.surface, sc.plant.mujoco)
    with pytest.raises(InputError, match="not both"):
        load_scenario("approach-and-slide", [*sets, "surface.damping=10"])
    field_built = build(sc)
    field = rigid.model_of(field_built).contact
    x = built.robot.tip_position(field_built.q0)
    assert abs(soft_contact.stiffness_at(field, x) - (2e3 + 1e5 * x[0] ** 2)) < 1e-9 * 2e3


def test_stiffness_rls_recovers_k_and_c_and_tracks_a_change():
    """control.stiffness on a Kelvin–Voigt force from a penetration known up to an offset,
    with 2 % force noise: k and c within 2 % and 10 %; a stiffness that doubles at 3 s is
    found again 3 s later (forgetting 0.998 per 1 ms sample: a 0.5 s window)."""
    from palpate.control import stiffness

    rng = np.random.default_rng(0)
    dt, k, c, offset = 1e-3, 1e4, 50.0, 4e-4
    t = np.arange(0.0, 6.0, dt)
    delta = 1e-3 * (1.0 + 0.5 * np.sin(2 * np.pi * 1.5 * t) + 0.2 * np.sin(2 * np.pi * 7 * t))
    rate = np.gradient(delta, dt)
    k_true = np.where(t < 3.0, k, 2 * k)
    force = k_true * delta + c * rate
    force = force + 0.02 * 10.0 * rng.standard_normal(t.size)
    S = stiffness.rls_state(3e3)
    k_hat = np.empty(t.size)
    for i in range(t.size):  # the controller sees δ̂ = δ − offset
        stiffness.rls_update(S, delta[i] - offset, rate[i], force[i], 0.998, 1e12)
        k_hat[i] = S.theta[0]
    before, after = k_hat[t < 3.0][-1], k_hat[-1]
    print(f"\nk̂ = {before:.1f} (true {k:g}), then {after:.1f} (true {2 * k:g}); "
          f"ĉ = {S.theta[1]:.2f} (true {c})")
    assert abs(before - k) < 0.02 * k
    assert abs(after - 2 * k) < 0.02 * 2 * k
    assert abs(S.theta[1] - c) < 0.1 * c


def test_stiffness_stage_estimates_k_from_task_motion_and_schedules_the_integral():
    """The stage reads the tool's motion along −Ĵ_φx (sample to sample, from a touch already
    λ_touch / k deep) and λ̂: k̂ within 1 % after a force ramp with a wobble, and the rate
    factor of (34) is √(k̂ / k_ref), 1 out of contact."""
    from palpate.control import phases, stiffness

    k, c, k_ref, T = 3e3, 20.0, 1e5, 1e-3
    Q = stiffness.StiffnessParams(1.0 - T, 1e9, 1e8, k_ref, 1e2, 1e7, k_ref, 1e-3, 2000, 0.5)
    S = stiffness.stiffness_buffers(3)
    J_hat = np.array([0.6, 0.8, 0.0])
    J = np.eye(3)
    t = np.arange(0.0, 2.0, T)
    delta = 0.5 / k + (10.0 / k) * np.minimum(t, 1.0) + 2e-4 * np.sin(2 * np.pi * 3 * t)
    rate = np.gradient(delta, T)
    scale = 0.0
    for i in range(t.size):
        x = -J_hat * delta[i]
        event = phases.ENTERED_CONTACT if i == 0 else 0
        lam_hat = k * delta[i] + c * rate[i]
        scale = stiffness.stiffness_stage_into(Q, S, J_hat, x, J, -J_hat * rate[i],
                                               phases.CONTACT, event, lam_hat, 3, 3)
    assert abs(S.k_hat[0] - k) / k < 0.01
    assert scale == pytest.approx(np.sqrt(S.k_hat[0] / k_ref))
    off = stiffness.stiffness_stage_into(Q, S, J_hat, x, J, np.zeros(3), phases.FREE, 0,
                                         0.0, 3, 3)
    assert off == 1.0 and np.isnan(S.k_hat[0])


def test_stiffness_field_tracking_follows_a_flat_faces_field_along_a_slide():
    """controller.stiffness_field = "plane" (``StiffnessParams.track``): after the window's
    fit at rest (a force ramp), k̂ is λ̂ over the penetration referenced to the plane found
    at the touch, so it follows a tenfold bump of k along a 1 cm/s slide (within 1 %);
    without tracking k̂ holds the touch's value."""
    from palpate.control import phases, stiffness

    k0, c, T, window = 3e3, 20.0, 1e-3, 2000
    n = np.array([0.6, 0.8, 0.0])  # the face's outward normal (Ĵ_φx, known here)
    tangent = np.array([-0.8, 0.6, 0.0])
    t = np.arange(0.0, 6.0, T)
    slide = np.clip(t - 2.0, 0.0, None) * 0.01  # [m] at 1 cm/s after 2 s at rest
    k = k0 + 9 * k0 * np.exp(-((slide - 0.02) ** 2) / (2 * 0.005**2))
    lam = np.where(t < 1.0, 0.5 + 9.5 * t, 10.0)  # the touch's ramp, then 10 N
    delta = lam / k
    rate = np.gradient(delta, T)
    x = np.outer(slide, tangent) - np.outer(delta, n)
    v = np.gradient(x, T, axis=0)
    held = None
    for track in (1, 0):
        Q = stiffness.StiffnessParams(1.0 - T / 0.5, 1e9, 1e8, 1e5, 1e2, 1e7, 1e5, 0.0,
                                      window, 0.5, track)
        S = stiffness.stiffness_buffers(3)
        k_hat = np.zeros(t.size)
        for i in range(t.size):
            event = phases.ENTERED_CONTACT if i == 0 else 0
            stiffness.stiffness_stage_into(Q, S, n, x[i], np.eye(3), v[i], phases.CONTACT,
                                           event, k[i] * delta[i] + c * rate[i], 3, 3)
            k_hat[i] = S.k_hat[0]
        sliding = t > 2.0
        if track:
            assert np.max(np.abs(k_hat[sliding] / k[sliding] - 1)) < 0.01
        else:
            held = k_hat[sliding]
    assert np.ptp(held) == 0.0 and abs(held[0] / k0 - 1) < 0.01


def test_an_unidentified_stiffness_leaves_the_force_integral_the_paper_s():
    """The rate factor of (34) is √(k̂/k_ref) only for an identified k̂: negative, below
    k_min, above k_max or with a standard deviation above IDENTIFIED_SD_REL of it, it is 1,
    never the slow rate of a clipped k_min; k̂'s variance is P₀₀ times the fit's residual
    variance (a synthetic fit: its residual is the noise put in)."""
    from palpate.control import stiffness

    k_ref = 3e4
    Q = stiffness.StiffnessParams(0.999, 1e9, 1e8, k_ref, 1e2, 1e7, k_ref, 0.0, 1000, 0.5)
    factor = stiffness.stiffness_factor.py_func
    sd = stiffness.IDENTIFIED_SD_REL * 3e3
    assert factor(Q, 3e3, (0.5 * sd) ** 2) == pytest.approx(np.sqrt(0.1))
    assert factor(Q, 3e3, (2.0 * sd) ** 2) == 1.0  # too uncertain
    assert factor(Q, 3e3, np.inf) == 1.0  # fewer samples than parameters
    assert factor(Q, -2e4, 1.0) == 1.0  # negative (an impact on a rigid surface)
    assert factor(Q, 50.0, 1e-6) == 1.0  # below k_min: implausible
    assert factor(Q, 1e8, 1e-6) == 1.0  # above k_max: rigid
    assert factor(Q, 3e5, 1.0) == 1.0  # identified, stiffer than k_ref
    assert stiffness.schedule.py_func(Q, -2e4) == pytest.approx(np.sqrt(1e2 / k_ref))
    rng = np.random.default_rng(1)
    S = stiffness.rls_state(3e3, 0.0, 1e8)  # (a prior off by Δk adds Δk²/p0 to the sum)
    delta = rng.uniform(0.0, 1e-3, 2000)
    for d in delta:
        stiffness.rls_update(S, d, 0.0, 3e3 * d + 0.1 * rng.standard_normal(), 1.0, 1e12)
    residual = S.loss[0] / (S.loss[1] - 3.0)
    assert residual == pytest.approx(0.01, rel=0.1)
    assert stiffness.k_variance.py_func(S) == pytest.approx(S.P[0, 0] * residual)
    assert stiffness.k_variance.py_func(S) ** 0.5 < 0.02 * 3e3  # identified


def test_a_rigid_touch_that_turns_k_hat_negative_keeps_the_paper_s_rate():
    """A rigid touch as the stage sees it (tests/test_realtime.py's offset start): the
    impact's 0.28 mm of δ̂ in 60 ms, then the force ramps on by 10 N while δ̂ shrinks by
    0.06 mm (the arm settling). The fit turns k̂ negative: the factor on (34) is 1 there,
    and above 0.5 at every sample on the way (the clipped k̂ gave √(k_min/k_ref) = 0.058)."""
    from palpate.control import phases, stiffness

    T, k_ref = 1e-3, 3e4
    Q = stiffness.StiffnessParams(1.0 - T, 1e9, 1e8, k_ref, 1e2, 1e7, k_ref, 0.0, 1000, 0.5)
    S = stiffness.stiffness_buffers(3, k_ref, 1e8)
    J_hat, J = np.array([0.0, 1.0, 0.0]), np.eye(3)
    t = np.arange(0.0, 0.6, T)
    impact, settle = np.minimum(t / 0.06, 1.0), np.clip((t - 0.2) / 0.4, 0.0, 1.0)
    delta = 2.8e-4 * impact - 6e-5 * settle
    force = 1.4 + 12.0 * impact + 10.0 * settle
    rate = np.gradient(delta, T)
    factors = []
    for i in range(t.size):
        event = phases.ENTERED_CONTACT if i == 0 else 0
        factors.append(stiffness.stiffness_stage_into(
            Q, S, J_hat, -J_hat * delta[i], J, -J_hat * rate[i], phases.CONTACT, event,
            force[i], 3, 3))
    assert S.k_hat[0] < 0.0, S.k_hat[0]
    assert factors[-1] == 1.0
    assert min(factors) > 0.5, min(factors)


def test_stiffness_adaptation_is_a_stage_off_unless_asked():
    """Off by default (NO_STAGE: the paper's step), the stage's parameters when asked for
    with the robust start-up, and an input error when asked for with the paper's."""
    from palpate.control import stiffness
    from palpate.control.stages import NO_STAGE
    from palpate.errors import InputError
    from palpate.scenarios import load_scenario
    from palpate.scenarios.build import build

    assert build(load_scenario("approach-and-slide")).core.stiffness is NO_STAGE
    assert isinstance(build(load_scenario("approach-and-slide", [
        "controller.stiffness_adaptation=true"])).core.stiffness, stiffness.StiffnessParams)
    assert build(load_scenario("paper-simulation")).core.stiffness is NO_STAGE
    with pytest.raises(InputError, match="stiffness_adaptation"):
        build(load_scenario("paper-simulation", ["controller.stiffness_adaptation=true"]))


def test_median_stiffness_error_reads_contact_samples_from_one_second_after_the_touch():
    """|k̂ − k|/k's median over λ > 0 contact samples from 1 s after the first touch; None on
    a rigid surface."""
    from types import SimpleNamespace

    from palpate.control import phases
    from palpate.metrics import median_stiffness_error

    T, k = 1e-3, 2e3
    C = soft_contact.SoftContact(soft_contact.KELVIN_VOIGT, k, 10.0, 1.0,
                                 np.zeros(0, dtype=np.int64), np.zeros(0))
    n = 4000
    phase = np.full(n, phases.CONTACT)
    phase[:500] = phases.APPROACH
    k_hat = np.full(n, np.nan)
    k_hat[500:1500] = 9e3  # the first second: not counted
    k_hat[1500:] = k * np.where(np.arange(n - 1500) % 2, 1.05, 0.9)
    log = SimpleNamespace(phase=phase, k_hat=k_hat, lam=np.ones(n))
    tip = lambda q: np.zeros(3)  # noqa: E731 (a uniform surface: k anywhere)
    assert median_stiffness_error(C, log, T, tip) == pytest.approx(0.075)
    assert median_stiffness_error(soft_contact.RIGID, log, T, tip) is None
