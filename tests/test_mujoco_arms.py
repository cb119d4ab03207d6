"""The 6- and 7-DoF arms on MuJoCo, the drive layer's torque interfaces, the Panda bench row.

* The exported MJCF of ``ur5`` and ``panda`` is the chain: MuJoCo's mass matrix, bias and
  gravity forces, passive damping, forward dynamics and tool frame at random states equal
  palpate's kernels (relative error ``‖a − b‖ / ‖b‖`` ≤ 1e-10, the maximum over the states).
* The MuJoCo plant of a spatial arm whose task is the tool position (``m = 3`` task
  coordinates, ``n = 6`` or 7 joints) reports ``m``-long task coordinates and normal, and
  its contact is the plant's (a static push: MuJoCo's force is the statics of MuJoCo's
  state, penetration ``λ/k``).
* The Franka drive: controller torque → command → applied torque is the torque, and a run in
  free motion with it is the run without it.

The spatial arm with ``task = (x, y, z)`` is made here from the task-less built-in (the
scenario layer does not build one yet). Measured numbers are printed (``pytest -s``).
About 6 s on a warm numba cache.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numba
import numpy as np
import pytest

from helpers import installed, needs_arms
from palpate import bench, loop, reference
from palpate.robots import chain, load
from palpate.robots.model import RobotModel
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build, perturbed_model
from palpate.sim import drive
from palpate.sim import mujoco_plant as mp
from palpate.sim.inputs import allocate_input
from palpate.sim.truth import allocate_truth
from palpate.status import Status
from palpate.surfaces import Plane, Sphere, surface_eval

ARMS = ("ur5", "panda")
N_STATES = 20
TOL = 1e-10


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """Relative error ``‖a − b‖ / ‖b‖``."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def with_position_task(robot: RobotModel) -> RobotModel:
    """The arm with the task rows (x, y, z) of its tool point: ``m = 3 < n``."""
    n = robot.n
    params = robot.params._replace(task_rows=np.array([0, 1, 2], dtype=np.int64),
                                   angle_offset=np.zeros(3), angle_sign=np.zeros((3, n)))
    return dataclasses.replace(robot, params=params, task_names=("x", "y", "z"))


def normal_at(surface, point: np.ndarray) -> np.ndarray:
    """The surface's outward unit normal at a point."""
    return surface_eval(surface.params, point)[1]


@pytest.fixture(scope="module", params=ARMS)
def arm(request: pytest.FixtureRequest) -> RobotModel:
    """Each spatial arm with general armature and damping (the URDFs have none or equal
    ones), so that the export of every parameter is checked."""
    if not installed("example-robot-data"):
        pytest.skip("example-robot-data is not installed (pip install palpate[robots])")
    robot = load(request.param)
    rng = np.random.default_rng(3)
    params = robot.params._replace(armature=rng.uniform(0.01, 0.3, robot.n),
                                   damping=rng.uniform(0.1, 2.0, robot.n))
    return dataclasses.replace(robot, params=params)


@pytest.fixture(scope="module")
def panda_xyz() -> RobotModel:
    """The Panda with the task (x, y, z) of the hand."""
    if not installed("example-robot-data"):
        pytest.skip("example-robot-data is not installed (pip install palpate[robots])")
    return with_position_task(load("panda"))


# --- MJCF export: MuJoCo's dynamics are the chain's ---------------------------------------
def test_exported_mjcf_dynamics_are_the_chains(arm: RobotModel) -> None:
    """``mj_fullM`` is ``H`` (armature included), ``qfrc_bias`` is ``C q̇ + g`` and, at rest,
    ``g``; ``qfrc_passive`` is ``−D q̇``; ``qacc`` is ``H⁻¹(τ − N)``; the ``tip`` site is the
    tool frame. The options that would make these inexact are checked first: an explicit
    integrator (RK4, no implicit damping in the step), no contact, no joint friction loss, no
    limits, the motors' gear 1."""
    m = mujoco.MjModel.from_xml_string(arm.to_mjcf())
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    assert not m.dof_frictionloss.any() and not m.jnt_limited.any()
    np.testing.assert_array_equal(m.actuator_gear[:, 0], 1.0)
    np.testing.assert_array_equal(m.dof_armature, arm.armature)
    np.testing.assert_array_equal(m.dof_damping, arm.damping)
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    rng = np.random.default_rng(5)
    lo, hi = arm.position_limits[:, 0], arm.position_limits[:, 1]
    M = np.zeros((arm.n, arm.n))
    keys = ("H", "bias", "g", "passive", "qacc", "tip", "R")
    errors = dict.fromkeys(keys, 0.0)
    for _ in range(N_STATES):
        q, qd = lo + (hi - lo) * rng.random(arm.n), rng.uniform(-2.0, 2.0, arm.n)
        tau = rng.uniform(-0.5, 0.5, arm.n) * arm.torque_limits
        d.qpos[:], d.qvel[:], d.ctrl[:] = q, qd, tau
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        N = arm.nonlinear_effects(q, qd)
        H = arm.mass_matrix(q)
        found = {"H": (M.copy(), H), "bias": (d.qfrc_bias.copy(), N - arm.damping * qd),
                 "passive": (d.qfrc_passive.copy(), -arm.damping * qd),
                 "qacc": (d.qacc.copy(), np.linalg.solve(H, tau - N)),
                 "tip": (d.site_xpos[site].copy(), arm.tip_position(q)),
                 "R": (d.site_xmat[site].reshape(3, 3).copy(), arm.tip_rotation(q))}
        d.qvel[:] = 0.0  # MuJoCo's arrays above are copies: this forward pass overwrites them
        mujoco.mj_forward(m, d)
        found["g"] = (d.qfrc_bias.copy(), arm.gravity(q))
        for key, (theirs, ours) in found.items():
            errors[key] = max(errors[key], rel(theirs, ours))
    print(f"\n{arm.name}: MuJoCo vs chain, max relative errors over {N_STATES} states: "
          + ", ".join(f"{k} {v:.1e}" for k, v in errors.items()))
    assert max(errors.values()) <= TOL, errors


# --- the MuJoCo plant of a spatial arm (m = 3 task coordinates) --------------------------
def test_task_coordinates_are_the_chains_to_the_bit() -> None:
    """On a 3-DoF arm with an angle row (the CRS: x, y, rz), the plant's m-generic task
    coordinates are :func:`chain.forward_kinematics` to the bit (the logs stay the same)."""
    crs = load("crs-a465-planar")
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, crs.n)
        x = np.empty(mp.task_dim(crs.params))
        mp.task_coordinates_into(crs.params, q, x)
        np.testing.assert_array_equal(x, chain.forward_kinematics(crs.params, q))


def test_spatial_arm_plant_reports_its_task_coordinates(panda_xyz: RobotModel) -> None:
    """``truth.x`` and ``truth.normal`` have ``m = 3`` entries: the hand's position and the
    surface normal there; the plant's mass matrix is still the chain's."""
    q0 = panda_xyz.home
    tip = panda_xyz.tip_position(q0)
    plane = Plane((0.0, 0.6, 0.8), tip)
    plant, data = mp.make_plant(panda_xyz, plane, mp.MujocoSpec(), 1e-3, q0)
    truth = allocate_truth(panda_xyz.n, mp.task_dim(panda_xyz.params))
    mp.truth_into(plant, data, truth)
    assert truth.x.shape == truth.normal.shape == (3,) and truth.q.shape == (7,)
    np.testing.assert_array_equal(truth.q, q0)
    np.testing.assert_array_equal(truth.x, tip)
    np.testing.assert_allclose(truth.normal, [0.0, 0.6, 0.8], atol=1e-15)
    assert abs(truth.phi[0]) < 1e-12
    M = np.zeros((7, 7))
    mujoco.mj_fullM(plant.model, data.mj, M)
    assert rel(M, panda_xyz.mass_matrix(q0)) <= TOL


@pytest.mark.parametrize("kind", ["plane", "sphere"])
def test_spatial_arm_static_push_is_the_statics_of_mujocos_state(panda_xyz: RobotModel,
                                                                 kind: str) -> None:
    """The Panda's hand pushes ``λ0`` on a surface (the plant's defaults, μ = 0.2, any joint
    count): weak joint springs at ``q0`` hold the redundant arm; after 2 s MuJoCo's normal
    force is the normal part of the contact force ``f`` that balances MuJoCo's state,
    ``J_vᵀ f = g(q) − τ``, and the penetration at the tool point is ``λ/k``."""
    lam0, spring = 10.0, 50.0
    robot, q0 = panda_xyz, panda_xyz.home
    tip = robot.tip_position(q0)
    surface = (Plane((0.0, 0.0, 1.0), tip) if kind == "plane"
               else Sphere(tip - np.array([0.0, 0.0, 0.1]), 0.1))
    knobs = mp.MujocoSpec()
    plant, data = mp.make_plant(robot, surface, knobs, 1e-3, q0)
    m, d = plant.model, data.mj
    m.jnt_stiffness[:] = spring
    m.qpos_spring[:] = q0
    m.dof_damping[:] += 0.05 * spring
    J_phi = normal_at(surface, tip) @ robot.geometric_jacobian(q0)[:3]  # nᵀ J_v
    tau0 = robot.gravity(q0) - J_phi * lam0
    d.ctrl[:] = tau0
    for _ in range(round(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    lam, count = plant.normal_force(data.mj)
    q = d.qpos.copy()
    Jv = robot.geometric_jacobian(q)[:3]
    f = np.linalg.lstsq(Jv.T, robot.gravity(q) - (tau0 - spring * (q - q0)), rcond=None)[0]
    normal = normal_at(surface, robot.tip_position(q))
    penetration = -float(surface.value(plant.tip_position(data.mj)))
    print(f"\npanda on a {kind}: MuJoCo λ = {lam:.5f} N, statics nᵀf = {normal @ f:.5f} N "
          f"(tangential {np.linalg.norm(f - (normal @ f) * normal):.3f} N), penetration "
          f"{penetration:.4e} m, λ/k = {lam / knobs.stiffness:.4e} m, "
          f"|q̇| = {np.abs(d.qvel).max():.1e} rad/s")
    assert count == 1
    assert abs(lam - normal @ f) < 1e-3 * lam
    assert abs(lam - lam0) < 0.02 * lam0
    assert abs(penetration - lam / knobs.stiffness) < 0.01 * lam / knobs.stiffness


# --- the drive layer: Franka's torque interface -------------------------------------------
@needs_arms
def test_franka_round_trip_is_the_torque() -> None:
    """Controller torque → command ``τ − g(q)`` → applied ``c + g(q)``: ``τ`` again (to
    round-off) with one model at one ``q``; with a perturbed controller model the applied
    torque differs from ``τ`` by exactly the gravity model error."""
    panda = load("panda")
    rng = np.random.default_rng(7)
    perturbed, _ = perturbed_model(panda.params, 0.02, rng)
    lo, hi = panda.position_limits[:, 0], panda.position_limits[:, 1]
    for _ in range(10):
        q = lo + (hi - lo) * rng.random(panda.n)
        tau = rng.uniform(-1.0, 1.0, panda.n) * panda.torque_limits
        g = panda.gravity(q)
        command = drive.to_drive(drive.FRANKA, g, tau)
        np.testing.assert_array_equal(command, tau - g)
        np.testing.assert_allclose(drive.from_drive(drive.FRANKA, g, command), tau, rtol=0,
                                   atol=1e-13 * np.abs(g).max())
        g_hat = chain.gravity_torque(perturbed, q)
        applied = drive.from_drive(drive.FRANKA, g, drive.to_drive(drive.FRANKA, g_hat, tau))
        np.testing.assert_allclose(applied - tau, g - g_hat, rtol=0, atol=1e-12)
        assert np.abs(g - g_hat).max() > 1e-3  # the model error is there to see
        for convert in (drive.to_drive, drive.from_drive):
            np.testing.assert_array_equal(convert(drive.DIRECT, g, tau), tau)


def test_drive_kernel_is_the_python_composition() -> None:
    """:func:`drive.franka_into` (the compiled loop's Franka code) is
    ``from_drive(g(q), to_drive(ĝ(y), τ))`` to round-off (its O(n) gravity against
    Newton-Euler's), the driver's model at the reading,
    the robot's own at its ``q``; :func:`drive.drive_into` leaves the torque alone for a
    direct drive and with the brakes engaged."""
    crs = load("crs-a465-planar")
    rng = np.random.default_rng(2)
    driver, _ = perturbed_model(crs.params, 0.1, rng)
    franka = drive.FrankaDrive(drive.FRANKA, driver, crs.params)
    work = drive.drive_work(crs.n)
    q = rng.uniform(-2.0, 2.0, crs.n)
    y = q + rng.uniform(-1e-3, 1e-3, crs.n)
    tau = rng.uniform(-20.0, 20.0, crs.n)
    u = allocate_input(crs.n)
    u.tau[:] = tau
    drive.franka_into(franka, work, y, q, u, crs.n)
    want = drive.from_drive(drive.FRANKA, crs.gravity(q),
                            drive.to_drive(drive.FRANKA, chain.gravity_torque(driver, y), tau))
    np.testing.assert_allclose(u.tau, want, rtol=1e-13, atol=1e-12)
    for params, brake in ((drive.DirectDrive(drive.DIRECT), 0), (franka, 1)):
        u.tau[:] = tau
        u.brake[0] = brake
        drive.drive_into(params, work, y, q, u, crs.n)
        np.testing.assert_array_equal(u.tau, tau)


def test_compiled_drive_dispatch_picks_the_drives_code() -> None:
    """The overload of :func:`drive.drive_into` that the compiled loop calls: no code for a
    direct drive, Franka's kernel otherwise, nothing with the brakes engaged."""
    crs = load("crs-a465-planar")
    rng = np.random.default_rng(4)
    driver, _ = perturbed_model(crs.params, 0.1, rng)
    franka = drive.FrankaDrive(drive.FRANKA, driver, crs.params)
    work = drive.drive_work(crs.n)
    q, y = rng.uniform(-2.0, 2.0, crs.n), rng.uniform(-2.0, 2.0, crs.n)
    tau = rng.uniform(-20.0, 20.0, crs.n)

    @numba.njit
    def compiled(D, DW, y, q, u, n):
        drive.drive_into(D, DW, y, q, u, n)

    applied = drive.from_drive(drive.FRANKA, crs.gravity(q),
                               drive.to_drive(drive.FRANKA, chain.gravity_torque(driver, y), tau))
    for params, brake, want in ((drive.DirectDrive(drive.DIRECT), 0, tau), (franka, 1, tau),
                                (franka, 0, applied)):
        u = allocate_input(crs.n)
        u.tau[:] = tau
        u.brake[0] = brake
        compiled(params, work, y, q, u, crs.n)
        np.testing.assert_allclose(u.tau, want, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("plant", ["rigid", "mujoco"])
def test_free_motion_with_the_franka_drive_is_the_run_without(plant: str) -> None:
    """``plant.drive = "franka"`` with the exact model and ideal encoders: the start of
    approach-and-slide (warm-up and approach, in free space) is the direct drive's run to
    round-off; with 5 % model error the applied torques differ by the gravity error.

    The rigid plant runs the loop's uncompiled reference (``palpate.reference``): compiled,
    the Franka drive's loop is a second compilation of the whole loop (about 30 s on an
    empty cache), which this check does not need; its compiled dispatch is tested above,
    and the compiled run gives the same numbers (measured by hand, docs/design.md).
    """
    runner = reference.pure(loop.run_samples) if plant == "rigid" else None
    duration = 0.1 if plant == "rigid" else 0.3
    base = [f"task.duration={duration}", "settle_time_s=0.0", f'plant.type="{plant}"']
    logs = {}
    for error in (0.0, 0.05):
        for name in ("direct", "franka"):
            built = build(load_scenario("approach-and-slide", [
                *base, f"model_error.scale={error}", f'plant.drive="{name}"']))
            status, log = loop.simulate(built, plant, runner)
            assert status == Status.OK and len(log.t) == built.n_samples
            assert np.all(log.lam == 0.0)  # free motion throughout
            logs[error, name] = log
    a, b = logs[0.0, "direct"], logs[0.0, "franka"]
    gap = max(np.abs(a.q - b.q).max(), np.abs(a.tau - b.tau).max())
    moved = float(np.abs(a.q - a.q[0]).max())
    off = np.abs(logs[0.05, "direct"].tau - logs[0.05, "franka"].tau).max()
    print(f"\n{plant}: franka vs direct, exact model: max gap {gap:.1e} (joints moved "
          f"{moved:.2e} rad); 5 % model error: torques differ by up to {off:.3f} N m")
    assert moved > 1e-5
    assert gap <= 1e-12
    assert off > 1e-3


# --- the benchmark's Panda row --------------------------------------------------------------
@needs_arms
def test_bench_times_the_panda_in_contact_and_skips_a_missing_scenario(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench, "PANDA_SCENARIO", "no-such-scenario")
    cfg = dataclasses.replace(bench.QUICK, mujoco_s=0.05, repeats=1)
    results: dict = {}
    notes: dict = {}
    bench.bench_panda(cfg, results, notes)
    assert set(results) == {"panda.mujoco_contact_us_per_step"}
    assert results["panda.mujoco_contact_us_per_step"] > 0
    assert "RK4, timestep 0.001 s" in notes["panda_mujoco"]
    assert "at the end 1 contacts, normal force 10 N" in notes["panda_mujoco"]
    assert notes["panda_rollout"] == "skipped: no built-in scenario 'no-such-scenario' yet"
