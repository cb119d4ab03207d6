"""The MuJoCo plant: geometry, contact physics against palpate's rigid model, closed loops.

Independent physics: MuJoCo's soft-contact solver is compared with palpate's exact
multiplier (``palpate.sim.rigid.init(...).lam``) in a static push and with the rigid
plant along the paper's Sec. 4.1 task; the Sec. 4.2 emulation is checked against the
analytic decay of the normal-estimate error. Measured numbers are printed (``pytest -s``).
Durations (2 cores): the whole file takes about a minute.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from palpate import cli, functional, loop, metrics, run
from palpate.control.controller import controller_buffers, controller_step_into, controller_work
from palpate.errors import InputError
from palpate.metrics import angle_between_deg
from palpate.robots import load
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.scenarios.build import build
from palpate.sim import mujoco_plant as mp
from palpate.sim import rigid
from palpate.sim.contact import surface_terms
from palpate.sim.inputs import PlantInput
from palpate.sim.sensor import sense
from palpate.sim.truth import allocate_truth
from palpate.status import Status
from palpate.surfaces import (
    SPEC_MODELS,
    Circle,
    Cylinder,
    Expression,
    Plane,
    SineWave,
    Sphere,
    from_spec,
)
from palpate.surfaces.registry import mujoco_type_names

TOUCH_START = np.array([0.2, 0.0, 0.06])  # a reachable Touch tool point on z = 0.06


def rms(values: np.ndarray) -> float:
    """Root mean square."""
    return float(np.sqrt(np.mean(np.square(values))))


def touch_plant(surface, q, **knobs):
    """The Touch against ``surface``, at rest at ``q``."""
    return mp.make_plant(load("geomagic-touch"), surface, mp.MujocoSpec(**knobs), 1e-3, q)


def min_contact_distance(plant: mp.MujocoPlant, data: mp.Data) -> float | None:
    """Smallest tool–surface contact distance of the last forward pass (None: no contact)."""
    d = data.mj
    pair = {plant.tip_geom, plant.surface_geom}
    dists = [float(d.contact[i].dist) for i in range(d.ncon)
             if {int(d.contact[i].geom1), int(d.contact[i].geom2)} == pair]
    return min(dists) if dists else None


# --- geometry: the tool *point* touches where φ = 0 ------------------------------------
SURFACES = {
    "plane": (Plane((0.0, 0.6, 0.8), TOUCH_START), 1e-9),
    "circle": (Circle((0.2, 0.0), 0.06, plane="xz"), 1e-7),
    "cylinder": (Cylinder((0.2, 0.0, 0.0), (0.0, 1.0, 0.0), 0.06), 1e-7),
    "sphere": (Sphere((0.2, 0.0, 0.0), 0.06), 1e-9),
    "sine_wave": (SineWave((0.0, 0.0, 0.06), (0.0, 0.0, 1.0),
                           (2 * np.pi / 0.05, 0.0, 0.0), 0.004, 0.3), 2e-6),
}


def _point_on(surface) -> np.ndarray:
    """The surface point above (or at) the Touch start point."""
    if isinstance(surface, Plane):
        return TOUCH_START.copy()
    return surface.project(TOUCH_START + np.array([0.0, 0.0, 0.01]))


@pytest.mark.parametrize("kind", list(SURFACES))
def test_surface_geometry_is_offset_by_the_tool_radius(kind: str) -> None:
    surface, tol = SURFACES[kind]
    robot = load("geomagic-touch")
    p = _point_on(surface)
    n = surface.normal(p)
    for gap in (1e-3, 1e-4, -1e-4, -3e-4):
        q = robot.inverse_kinematics(p + gap * n, robot.home)
        plant, data = touch_plant(surface, q, friction=0.3)
        # p + gap·n lies at distance |gap| from the surface (φ of the sine wave is only a
        # first-order distance)
        assert abs(surface.value(plant.tip_position(data.mj)) - gap) < 0.01 * abs(gap)
        dist = min_contact_distance(plant, data)
        print(f"\n{kind}: φ = {gap:+.0e} m -> MuJoCo contact distance {dist}")
        if gap > 0:
            assert dist is None
        else:
            assert dist is not None and abs(dist - gap) < tol


@pytest.mark.parametrize("name", list(SPEC_MODELS))
def test_every_registered_surface_type_builds_its_geometry_or_is_refused(name: str) -> None:
    """``add_surface`` hands the geom to the kind's builder: it compiles, or InputError."""
    surface = from_spec(SPEC_MODELS[name].example)
    spec = mujoco.MjSpec()
    if name not in mujoco_type_names():
        with pytest.raises(InputError, match="not supported on the mujoco plant"):
            mp.add_surface(spec, surface, mp.TIP_RADIUS_M, 1.0)
        return
    mp.add_surface(spec, surface, mp.TIP_RADIUS_M, 1.0)
    model = spec.compile()
    geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, mp.SURFACE_GEOM)
    assert geom >= 0 and model.geom_contype[geom] == 0 and model.geom_conaffinity[geom] == 0
    G = mujoco.mjtGeom
    expected = {"plane": G.mjGEOM_PLANE, "circle": G.mjGEOM_CYLINDER,
                "cylinder": G.mjGEOM_CYLINDER, "sphere": G.mjGEOM_SPHERE,
                "sine_wave": G.mjGEOM_HFIELD}
    if name in expected:
        assert model.geom_type[geom] == expected[name]


def test_unsupported_surfaces_are_input_errors() -> None:
    q = load("geomagic-touch").inverse_kinematics(TOUCH_START)
    with pytest.raises(InputError, match="not supported on the mujoco plant"):
        touch_plant(Expression("z - 0.06"), q)
    with pytest.raises(InputError, match="inside"):
        touch_plant(Sphere((0.2, 0.0, 0.06), 0.05, side="inside"), q)
    with pytest.raises(InputError, match="whole number"):
        touch_plant(Plane((0, 0, 1), TOUCH_START), q, timestep=3e-4)
    with pytest.raises(InputError, match="time constant"):
        touch_plant(Plane((0, 0, 1), TOUCH_START), q, stiffness=1e9)


def test_joint_friction_torque_limits_and_contact_parameters() -> None:
    robot = load("geomagic-touch")
    q = robot.inverse_kinematics(TOUCH_START)
    plant, data = touch_plant(Plane((0, 0, 1), TOUCH_START), q, joint_coulomb=(0.01, 0.02, 0.03),
                        joint_viscous=(0.1, 0.2, 0.3), stiffness=2e4, damping_ratio=0.8,
                        friction=0.25)
    m, d = plant.model, data.mj
    np.testing.assert_allclose(m.dof_frictionloss, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(m.dof_damping, robot.damping + np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], robot.torque_limits)
    d.ctrl[:] = 10.0 * robot.torque_limits
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.qfrc_actuator, robot.torque_limits)  # saturation
    assert m.pair_friction[0, 0] == 0.25 and m.pair_dim[0] == 3
    s = plant.contact
    omega = 1.0 / (s.timeconst * s.dampratio)
    assert s.dampratio == 0.8
    # the static stiffness m̂ ω² / (1 − d) is the requested one
    assert abs(s.effective_mass * omega**2 / (1.0 - s.impedance) - 2e4) < 1e-6 * 2e4
    assert plant.substeps == round(1e-3 / mp.MujocoSpec().timestep)


# --- static push: MuJoCo's force equals palpate's multiplier ----------------------------
PUSHES = {
    # robot, tool point, plane normal, push λ0 [N], contact stiffness [N/m], holding spring
    "geomagic-touch": (TOUCH_START + np.array([0.0, 0.02, 0.0]), (0.0, 0.0, 1.0), 1.0, 3e4, 2.0),
    "crs-a465-planar": (np.array([0.45, 0.1, -1.2]), (0.3, 1.0, 0.0), 10.0, 1e6, 300.0),
}


@pytest.mark.parametrize("name", list(PUSHES))
@pytest.mark.parametrize("friction", [0.0, 0.5])
def test_static_push_force_equals_the_rigid_multiplier(name: str, friction: float) -> None:
    """A constant torque ``τ0 = g(q0) − J_φᵀ λ0`` pushes the tool against a plane.

    A constant torque alone is an unstable equilibrium under gravity, so weak joint
    springs centred at ``q0`` (MuJoCo ``stiffness``/``springref``, a tip stiffness ≪ the
    contact's) hold the arm; after 2 s the state is static and MuJoCo's normal force is
    compared with the rigid multiplier at MuJoCo's state with the same total torque.
    """
    x0, normal, lam0, stiffness, spring = PUSHES[name]
    robot = load(name)
    q0 = robot.inverse_kinematics(x0, robot.home)
    plane = Plane(normal, robot.tip_position(q0))
    plant, data = mp.make_plant(robot, plane, mp.MujocoSpec(friction=friction, stiffness=stiffness),
                          1e-3, q0)
    m, d = plant.model, data.mj
    m.jnt_stiffness[:] = spring
    m.qpos_spring[:] = q0
    m.dof_damping[:] += 0.05 * spring
    _, _, J_phi, _, _ = surface_terms(robot.params, plane.params, q0, np.zeros(robot.n))
    tau0 = robot.gravity(q0) - J_phi * lam0
    d.ctrl[:] = tau0
    for _ in range(round(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    lam_mj, count = plant.normal_force(data.mj)
    q, qd = d.qpos.copy(), d.qvel.copy()
    P = rigid.Model(robot.params, plane.params, 1e-3, 1, 0.0, 0.0, True, rigid.STOP,
                    np.full(robot.n, np.inf))
    # the multiplier of the rigid plant at a state for a held torque
    lam_rigid = float(rigid.init(P, q, qd, rigid.IN_CONTACT, tau0 - spring * (q - q0)).lam[0])
    lam_nominal = float(rigid.init(P, q0, np.zeros(robot.n), rigid.IN_CONTACT, tau0).lam[0])
    penetration = -plane.value(plant.tip_position(data.mj))
    print(f"\n{name}, μ = {friction}: MuJoCo λ = {lam_mj:.6f} N, rigid λ at MuJoCo's state = "
          f"{lam_rigid:.6f} N, requested {lam_nominal:.6f} N; penetration {penetration:.3e} m "
          f"(λ/k = {lam_mj / stiffness:.3e} m), |q̇| = {np.abs(qd).max():.1e} rad/s")
    assert count >= 1
    assert abs(lam_nominal - lam0) < 1e-9 * lam0
    assert abs(lam_mj - lam_rigid) < 0.01 * lam_rigid
    assert abs(lam_mj - lam0) < 0.01 * lam0
    assert abs(penetration - lam_mj / stiffness) < 0.01 * lam_mj / stiffness


# --- the logged λ is MuJoCo's measured force --------------------------------------------
def test_logged_force_is_mujocos_measured_force() -> None:
    """Replay the loop by hand: every logged λ is the first step's contact force."""
    sc = load_scenario("paper-experiment", ["task.duration=0.5", "settle_time_s=0.1"])
    built = build(sc)
    status, log = loop.simulate(built, "mujoco")
    k = len(log.t)
    assert status == Status.OK and k == built.n_samples
    plant, data = mp.make(built)
    s_state = built.sensor_state
    n = built.robot.n
    W = controller_work(n, built.controller_state.xhat.shape[0] - 2)
    B = controller_buffers(built.controller_state)
    pure_step = functional.pure(controller_step_into)
    for j in range(k):
        s_state, y = sense(built.sensor, s_state, data.mj.qpos.copy(), built.noise[j])
        _, (W, B, _, _) = pure_step(built.controller, W, B, j * sc.controller.T, y)
        np.testing.assert_array_equal(log.y[j], y)
        np.testing.assert_array_equal(log.tau[j], B.tau)
        data.mj.ctrl[:] = B.tau
        for step in range(plant.substeps):
            mujoco.mj_step(plant.model, data.mj)
            if step == 0:
                # independent of mj_contactForce: the solver's normal row of each contact
                d = data.mj
                normal = sum(d.efc_force[d.contact[i].efc_address] for i in range(d.ncon))
                assert log.lam[j] == pytest.approx(normal, rel=1e-9, abs=1e-12)
    result = run_scenario(sc)
    after = result.log.t >= sc.settle_time_s
    assert result.metrics["plant"] == "mujoco"
    np.testing.assert_array_equal(result.log.lam, log.lam)
    assert result.metrics["rms_force_error_N"] == pytest.approx(rms((log.lam - log.lam_d)[after]))
    assert result.metrics["rms_force_estimation_error_N"] == pytest.approx(
        rms((log.lam_hat - log.lam)[after]))
    assert result.metrics["min_contact_force_N"] == pytest.approx(float(log.lam.min()))


def test_no_contact_for_50_ms_is_lost_contact(monkeypatch: pytest.MonkeyPatch) -> None:
    """A controller that lifts the tool ends the run 50 ms after the contact opens."""
    sc = load_scenario("paper-experiment", ["task.duration=1.0", "settle_time_s=0.0"])
    built = build(sc)
    robot = built.robot

    real_step = loop.supervised_step_into

    def lifting(P, W, B, S, SB, t, y, u, r):
        code = real_step(P, W, B, S, SB, t, y, u, r)
        # the command sent (u.tau), and the one the observer reads as sent (B.tau)
        u.tau[:] = B.tau[:] = robot.gravity(y) + robot.jacobian(y).T @ np.array([0.0, 0.0, 0.3])
        return code

    # the MuJoCo loop is run_samples interpreted: it calls the supervised controller through
    # the module's globals
    monkeypatch.setattr(loop, "supervised_step_into", lifting)
    status, log = loop.simulate(built, "mujoco")
    k = len(log.t)
    lost = np.flatnonzero(log.lam == 0.0)
    print(f"\nlifted: status {status.message!r} at t = {log.t[k - 1]:.3f} s, "
          f"first sample without force t = {log.t[lost[0]]:.3f} s")
    assert status == Status.LOST_CONTACT
    assert 0.05 - 1e-9 <= log.t[k - 1] - log.t[lost[0]] <= 0.05 + 2 * sc.controller.T


# --- cross-validation with the rigid plant on the paper's simulation --------------------
def test_paper_simulation_on_mujoco_agrees_with_the_rigid_plant() -> None:
    """Sec. 4.1 (CRS on the circle, 25 s): frictionless, very stiff MuJoCo vs rigid."""
    rigid_run = run_scenario(load_scenario("paper-simulation", ['plant.type="rigid"']))
    mj_run = run_scenario(load_scenario("paper-simulation", [
        'plant.type="mujoco"', "plant.mujoco.friction=0.0", "plant.mujoco.stiffness=1e7"]))
    assert rigid_run.ok and mj_run.ok
    a, b = rigid_run.log, mj_run.log
    after = a.t >= 2.0
    lam_d = float(np.mean(a.lam_d[after]))
    force_err = rms((b.lam - b.lam_d)[after])
    force_gap = rms((b.lam - a.lam)[after])
    path_gap = float(np.linalg.norm((b.x - a.x)[:, :2], axis=1).max())
    print(f"\nrigid vs MuJoCo (k = 1e7 N/m, μ = 0): RMS(λ−λd) {rms((a.lam - a.lam_d)[after]):.4f}"
          f" / {force_err:.4f} N, RMS(λ_mj − λ_rigid) {force_gap:.2e} N, max path gap "
          f"{path_gap * 1e3:.4f} mm, mean penetration "
          f"{mj_run.metrics['mean_penetration_m']:.2e} m, wall "
          f"{rigid_run.metrics['wall_time_s']:.1f} / {mj_run.metrics['wall_time_s']:.1f} s")
    assert force_err < 0.02 * lam_d
    assert abs(force_err - rms((a.lam - a.lam_d)[after])) < 0.02 * lam_d
    assert force_gap < 0.02 * lam_d
    assert path_gap < 1e-3


def test_sine_wave_height_field_agrees_with_the_rigid_plant() -> None:
    """The CRS sliding 5 cm over a sine wave (height field on MuJoCo), 10 s, μ = 0."""
    overrides = [
        'surface={type="sine_wave", origin=[0.0, 0.08, 0.0], up=[0.0, 1.0, 0.0], '
        "wave_vector=[31.41592653589793, 0.0, 0.0], amplitude=0.005}",
        "task.start=[0.1934, 0.08, -1.5707963267948966]", "task.duration=10.0",
        "task.rows.x.segments=[[0.0, 10.0, 0.1934, 0.14]]", "task.initial_normal_rotation_deg=0.0"]
    a = run_scenario(load_scenario("paper-simulation", [*overrides, 'plant.type="rigid"'])).log
    b = run_scenario(load_scenario("paper-simulation", [
        *overrides, 'plant.type="mujoco"', "plant.mujoco.friction=0.0",
        "plant.mujoco.stiffness=1e7"])).log
    assert len(a.t) == len(b.t) == 10000
    after = a.t >= 2.0
    force_gap = rms((b.lam - a.lam)[after])
    path_gap = float(np.linalg.norm((b.x - a.x)[:, :2], axis=1).max())
    print(f"\nsine wave, rigid vs MuJoCo height field: RMS(λ−λd) "
          f"{rms((a.lam - a.lam_d)[after]):.4f} / {rms((b.lam - b.lam_d)[after]):.4f} N, "
          f"RMS(λ_mj − λ_rigid) {force_gap:.4f} N, max path gap {path_gap * 1e3:.4f} mm")
    assert force_gap < 0.02 * 10.0
    assert path_gap < 1e-4


# --- the paper's experiment --------------------------------------------------------------
def test_paper_experiment_ideal_normal_error_halves() -> None:
    """Friction 0, no model error, 45 s: the normal error ends below half of 26.57°."""
    result = run_scenario(load_scenario("paper-experiment", [
        "plant.mujoco.friction=0.0", "model_error.scale=0.0"]))
    m = result.metrics
    theta0 = np.radians(m["initial_normal_angle_error_deg"])
    ideal = np.degrees(2 * np.arctan(np.tan(theta0 / 2) * np.exp(-0.02 * result.log.t[-1])))
    print(f"\nideal experiment: final normal error {m['final_normal_angle_error_deg']:.2f}° "
          f"(2·atan(tan(θ0/2)e^(−γt)) = {ideal:.2f}°), RMS force error "
          f"{m['rms_force_error_N']:.4f} N, estimate error {m['rms_force_estimation_error_N']:.4f}"
          f" N, position {m['rms_position_error_m'] * 1e3:.2f} mm")
    assert result.ok
    assert m["initial_normal_angle_error_deg"] == pytest.approx(26.565, abs=0.01)
    assert m["final_normal_angle_error_deg"] < 26.565 / 2
    assert abs(m["final_normal_angle_error_deg"] - ideal) < 1.0


@pytest.fixture(scope="module")
def default_experiment(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``palpate run paper-experiment`` (default knobs, 45 s, no figures) and its metrics."""
    out = tmp_path_factory.mktemp("paper-experiment")
    code = cli.main(["run", "paper-experiment", "--no-figures", "--out", str(out)])
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["exit_code"] = code
    return metrics


def test_paper_experiment_with_default_knobs_is_reported(default_experiment: dict) -> None:
    m = default_experiment
    print("\npaper-experiment, default knobs: " + ", ".join(
        f"{k} = {m[k]}" for k in (
            "rms_force_error_N", "rms_force_estimation_error_N", "rms_position_error_m",
            "final_normal_angle_error_deg", "mean_penetration_m", "min_contact_force_N",
            "max_torque_fraction_of_limit", "wall_time_s")))
    assert m["exit_code"] == 0 and m["status"] == "ok" and m["plant"] == "mujoco"
    assert m["friction_coefficient"] == 0.2 and m["model_error"] == 0.1
    assert m["mean_penetration_m"] < 0.5e-3
    assert max(m["max_torque_fraction_of_limit"]) < 1.0
    assert m["final_normal_angle_error_deg"] < m["initial_normal_angle_error_deg"]


def test_sliding_with_friction_does_not_chatter() -> None:
    """μ = 0.2 at the default stiffness: the tool stays on the surface while it slides."""
    result = run_scenario(load_scenario("paper-experiment", ["task.duration=15.0"]))
    log = result.log
    after = log.t >= result.built.scenario.settle_time_s
    without = float(np.mean(log.lam[after] <= 0.0))
    spread = float(np.std(log.phi[after]))
    print(f"\nμ = 0.2, k = 3e4 N/m: samples without force {without:.2%}, penetration "
          f"{-np.mean(log.phi[after]) * 1e6:.1f} ± {spread * 1e6:.1f} µm")
    assert without == 0.0
    assert spread < 0.25 * abs(np.mean(log.phi[after]))


def test_force_estimation_error_grows_with_friction_and_model_error() -> None:
    """Same seed, 15 s runs: friction 0 -> 0.2 -> 0.4 and model error 0 -> 0.1 -> 0.2."""
    base = ["task.duration=15.0", "seed=0"]

    def estimate_error(*extra: str) -> float:
        return run_scenario(load_scenario("paper-experiment", base + list(extra))) \
            .metrics["rms_force_estimation_error_N"]

    by_friction = [estimate_error(f"plant.mujoco.friction={mu}") for mu in (0.0, 0.2, 0.4)]
    by_model = [estimate_error(f"model_error.scale={e}") for e in (0.0, 0.1, 0.2)]
    print(f"\nRMS force-estimation error [N]: friction 0/0.2/0.4 -> "
          f"{np.round(by_friction, 4).tolist()}; model error 0/0.1/0.2 -> "
          f"{np.round(by_model, 4).tolist()}")
    assert by_friction[0] < by_friction[1] < by_friction[2]
    assert by_model[0] < by_model[1] < by_model[2]


def test_normal_estimate_decays_like_the_analytic_law() -> None:
    """Friction 0, no model error, 10 s: the angle follows 2·atan(tan(θ0/2)e^(−γt))."""
    result = run_scenario(load_scenario("paper-experiment", [
        "task.duration=10.0", "plant.mujoco.friction=0.0", "model_error.scale=0.0"]))
    log = result.log
    angle = angle_between_deg(log.J_hat, log.normal)
    law = np.degrees(2 * np.arctan(np.tan(np.radians(angle[0]) / 2) * np.exp(-0.02 * log.t)))
    worst = float(np.abs(angle - law)[log.t >= 1.0].max())
    print(f"\nnormal angle vs law over 1..10 s: max deviation {worst:.3f}°")
    assert worst < 1.0


# --- animation ---------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["paper-experiment", "paper-simulation"])
def test_animation_writes_a_gif(tmp_path, scenario: str) -> None:
    from PIL import Image

    from palpate.animate import animate

    result = run_scenario(load_scenario(scenario, ["task.duration=1.0", "settle_time_s=0.5"]))
    path = animate(result, tmp_path / "run.gif", seconds=1.0)
    assert path.exists() and path.stat().st_size > 1000
    with Image.open(path) as im:
        assert im.n_frames == 15


# --- the plant input: brakes, external force; separation and impact ----------------------
def _input(tau, brake=0, f_ext=(0.0, 0.0, 0.0)) -> PlantInput:
    return PlantInput(np.asarray(tau, dtype=float), np.array([brake], dtype=np.int64),
                      np.asarray(f_ext, dtype=float))


def _pressed_touch(force: float = 1.0):
    """The Touch on the plane z = 0.06 at rest, and the torque pushing ``force`` down."""
    robot = load("geomagic-touch")
    plane = Plane((0, 0, 1), TOUCH_START)
    q = robot.inverse_kinematics(TOUCH_START, robot.home)
    plant = touch_plant(plane, q, friction=0.0)
    _, _, J_phi, _, _ = surface_terms(robot.params, plane.params, q, np.zeros(3))
    return robot, plane, plant, robot.gravity(q) - J_phi * force


def test_brakes_hold_the_mujoco_pose_and_still_read_the_force() -> None:
    _, _, (plant, data), tau = _pressed_touch(1.0)
    truth = allocate_truth(3)
    spin = tau + np.array([0.05, -0.05, 0.05])
    for _ in range(30):  # pressing and sliding: the arm moves
        assert mp.advance(plant, data, _input(spin), truth) == Status.OK
    q_lock = data.mj.qpos.copy()
    assert np.abs(data.mj.qvel).max() > 1e-3
    for _ in range(20):
        assert mp.advance(plant, data, _input(spin, brake=1), truth) == Status.OK
        np.testing.assert_array_equal(data.mj.qpos, q_lock)
        np.testing.assert_array_equal(data.mj.qvel, 0.0)
        assert truth.lam[0] > 0.5  # still pressed: the force is evaluated
        assert truth.impulse[0] == pytest.approx(truth.lam[0] * 1e-3)
    assert mp.advance(plant, data, _input(spin), truth) == Status.OK  # released
    assert np.abs(data.mj.qpos - q_lock).max() > 1e-7


def _tip_jacobian_fd(robot, q, h=1e-6):
    return np.array([(robot.tip_position(q + h * e) - robot.tip_position(q - h * e)) / (2 * h)
                     for e in np.eye(robot.n)]).T


def test_external_force_moves_both_plants_alike_in_free_space() -> None:
    """``f_ext`` is ``qfrc_applied = J_vᵀ f``; in free space (gravity compensated, 0.2 s)
    MuJoCo and the rigid plant move the tool the same way under it."""
    robot = load("geomagic-touch")
    far = Plane((0, 0, 1), (0.0, 0.0, -1.0))
    q0 = robot.inverse_kinematics(TOUCH_START + np.array([0.0, 0.0, 0.03]), robot.home)
    tau = robot.gravity(q0)
    f = np.array([0.01, -0.015, 0.02])
    rigid_model = rigid.Model(robot.params, far.params, 5e-4, 2, 20.0, 20.0, True, rigid.FREE,
                              robot.torque_limits)
    ends = {}
    for force in (np.zeros(3), f):
        plant, data = touch_plant(far, q0, friction=0.0)
        truth = allocate_truth(3)
        state = rigid.init(rigid_model, q0, np.zeros(3), rigid.FREE_MOTION, tau)
        for k in range(200):
            q_k = data.mj.qpos.copy()
            assert mp.advance(plant, data, _input(tau, f_ext=force), truth) == Status.OK
            if k == 0:
                np.testing.assert_allclose(data.mj.qfrc_applied,
                                           _tip_jacobian_fd(robot, q_k).T @ force, atol=1e-9)
            assert rigid.advance(rigid_model, state, _input(tau, f_ext=force),
                                 truth) == Status.OK
        ends[bool(force.any())] = (robot.tip_position(data.mj.qpos),
                                   robot.tip_position(state.q))
    (mj0, rg0), (mj1, rg1) = ends[False], ends[True]
    moved = np.linalg.norm(mj1 - mj0)
    gap = np.linalg.norm((mj1 - mj0) - (rg1 - rg0))
    print(f"\nf_ext {f} N for 0.2 s: the tool moves {moved * 1e3:.3f} mm on MuJoCo, "
          f"{np.linalg.norm(rg1 - rg0) * 1e3:.3f} mm on the rigid plant (gap "
          f"{gap * 1e6:.2f} µm)")
    assert moved > 2e-3
    assert gap < 0.02 * moved


def _pull_run(monkeypatch: pytest.MonkeyPatch, on_separation: str):
    """The Touch pressing 1 N down on the plane z = 0.06 with a fixed law (gravity plus
    ``J_vᵀ (0, 0, −1 N)`` at the reading: the paper's controller runs away once the tool
    is off, issue 11), pulled up by 1.6 N during [0.2, 0.23) s (the ``external_pull``
    fault, through the loop), 0.5 s."""
    sc = load_scenario("paper-experiment", [
        "task.duration=0.5", "settle_time_s=0.0", f'plant.on_separation="{on_separation}"',
        'faults=[{type="external_pull", t_s=0.2, duration_s=0.03, force=[0.0, 0.0, 1.6]}]'])
    built = build(sc)
    _press(monkeypatch, built, 1.0)
    return run.simulate(built)


def _press(monkeypatch: pytest.MonkeyPatch, built, push_N: float) -> None:
    """Replace the controller's command in the loop by a fixed law: gravity plus
    ``J_vᵀ (0, 0, −push_N)`` at the reading (the supervised step still runs)."""
    robot = built.robot
    real_step = loop.supervised_step_into

    def pressing(P, W, B, S, SB, t, y, u, r):
        code = real_step(P, W, B, S, SB, t, y, u, r)
        u.tau[:] = robot.gravity(y) + robot.jacobian(y).T @ np.array([0.0, 0.0, -push_N])
        return code

    monkeypatch.setattr(loop, "supervised_step_into", pressing)


def test_external_pull_separates_the_tool_and_free_lets_it_come_back(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """With "stop" the run ends 50 ms into the separation; with "free" it goes on, the tool
    comes back, and the impact's peak force is reported."""
    stop = _pull_run(monkeypatch, "stop")
    assert stop.status == Status.LOST_CONTACT
    off = stop.log.lam <= 0.0
    t_off = stop.log.t[np.flatnonzero(off)[0]]
    assert 0.2 <= t_off < 0.23
    assert 0.05 - 1e-9 <= stop.log.t[-1] - t_off <= 0.05 + 2 * 2e-3
    free = _pull_run(monkeypatch, "free")
    log, m = free.log, free.metrics
    assert free.ok and len(log.t) == 250
    off = log.lam <= 0.0
    back = next(k for k in range(1, len(log.t)) if off[k - 1] and not off[k])
    print(f"\npull: stop at t = {stop.log.t[-1]:.3f} s; free: off at {t_off:.3f} s for "
          f"{off.sum()} samples, back at t = {log.t[back]:.3f} s, impact peak "
          f"{m['impact_peak_force_N']:.3f} N")
    assert off.sum() * 2e-3 >= 0.02  # a real separation: λ = 0 for 20 ms or more
    assert not off[:100].any() and not off[-50:].any()  # in contact before and after
    assert metrics.first_impact(log, impulsive=False) == back
    window = (log.t >= log.t[back]) & (log.t <= log.t[back] + 0.05)
    assert m["impact_peak_force_N"] == float(log.lam[window].max()) > 1.0
    assert m["impact_impulse_Ns"] is None  # MuJoCo's soft contact has no impulse
    # the logged impulse is ∫ λ dt over the sample: about λ T while pressed at rest
    pressed = (log.t > 0.1) & (log.t < 0.2)
    np.testing.assert_allclose(log.impulse[pressed], log.lam[pressed] * 2e-3, rtol=0.02)


def test_a_start_off_the_surface_falls_onto_it_without_a_lost_contact(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``task.start_distance = 5 mm``: MuJoCo starts in free space (no contact, φ = 5 mm),
    the pressing law brings the tool down, and "stop" does not count the time before the
    first touch as a separation."""
    sc = load_scenario("paper-experiment", ["task.duration=0.3", "settle_time_s=0.0",
                                            "task.start_distance=0.005",
                                            'controller.startup="robust"',
                                            'plant.on_separation="stop"'])
    built = build(sc)
    _press(monkeypatch, built, 0.3)
    result = run.simulate(built)
    log = result.log
    assert result.ok and built.scenario.plant.on_separation == "stop"
    assert log.phi[0] == pytest.approx(0.005, abs=1e-9) and log.lam[0] == 0.0
    back = metrics.first_impact(log, impulsive=False)
    print(f"\nstart 5 mm off: first contact at t = {log.t[back]:.3f} s, peak "
          f"{result.metrics['impact_peak_force_N']:.3f} N")
    assert log.t[back] > 0.05  # more than the 50 ms of "stop" in free space first
    assert not (log.lam[back:] <= 0.0).any() and result.metrics["impact_peak_force_N"] > 0.3
