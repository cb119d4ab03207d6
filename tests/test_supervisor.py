"""The safety supervisor (:mod:`palpate.control.supervisor`).

Transparent on the paper runs (the command is the controller's, bit for bit, and nothing
stops); every fault of a reading and every limit ends as stated: survived (a single NaN,
a missing reading, a spike) or a safe stop with its reason (a NaN stream longer than the
watchdog, a stuck encoder, torque, force, velocity and joint limits), never a NaN torque.

The faults are fed to the real-time :class:`palpate.Controller` in a Python servo loop
against the rigid plant (:func:`_servo`), with the brakes taken as an ideal joint lock:
the arm stands still from the sample the brakes engage (the plants do not model the lock
yet), so the tool's travel from the fault to standstill is its travel up to that sample.
``plant.on_separation = "free"``, so that a tool lifted off during a stop is simulated on
instead of ending the run.
"""

from __future__ import annotations

import functools
import inspect
import json
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import palpate
from palpate import loop
from palpate.cli import EXIT_SAFE_STOP, main
from palpate.control.controller import controller_buffers, controller_step_into, controller_work
from palpate.control.supervisor import SupervisorBuffers, SupervisorParams, supervised_step_into
from palpate.errors import InputError
from palpate.run import run_scenario
from palpate.scenarios import load_scenario
from palpate.scenarios.build import Built, build
from palpate.sim import rigid, sensor
from palpate.sim.truth import allocate_truth
from palpate.status import Status

T = 1e-3  # paper-simulation's sample period
FAULT_K = 10_000  # t = 10 s: the tool slides at its fastest (9 mm/s)
MAX_TRAVEL_M = 10e-3  # the design goal: tool travel from the fault to standstill

Fault = Callable[[int, np.ndarray], np.ndarray | None]


@dataclass
class Servo:
    """What a :func:`_servo` run recorded, one row per sample stepped."""

    controller: palpate.Controller
    readings: list  # what the controller was given (None: a missing reading)
    tau: np.ndarray  # (K, n)
    tool: np.ndarray  # (K, 2) true tool position x, y [m]
    lam: np.ndarray  # (K,) true contact force [N]
    reasons: list  # the controller's stop_reason after each step

    @property
    def first_stop(self) -> int | None:
        """The sample of the first violation, or None."""
        return next((k for k, r in enumerate(self.reasons) if r is not None), None)

    def travel_since(self, k: int) -> float:
        """The tool's largest distance from where it was at sample ``k`` up to the last
        sample (standstill, when the brakes engaged there)."""
        return float(np.linalg.norm(self.tool[k:] - self.tool[k], axis=1).max())


@functools.cache
def _built(seconds: float, overrides: tuple[str, ...]) -> Built:
    """paper-simulation for ``seconds``, the plant going on after a lift-off (built once)."""
    return build(load_scenario("paper-simulation", [
        f"task.duration={seconds}", "settle_time_s=0.0", 'plant.on_separation="free"',
        *overrides]))


def _servo(seconds: float, overrides: tuple[str, ...] = (), fault: Fault | None = None,
           supervisor: Callable[[SupervisorParams], SupervisorParams] | None = None) -> Servo:
    """paper-simulation stepped sample by sample through ``palpate.Controller`` against the
    rigid plant, the reading passed through ``fault(k, y)``; ends after the sample where the
    brakes engaged. ``supervisor`` edits the built supervisor parameters."""
    built = _built(seconds, overrides)
    S = built.supervisor if supervisor is None else supervisor(built.supervisor)
    ctrl = palpate.Controller.from_params(built.controller, built.controller_state, S)
    model, plant = rigid.make(built)
    truth = allocate_truth(built.robot.n)
    held = built.sensor_state
    readings, tau, tool, lam, reasons = [], [], [], [], []
    for k in range(built.n_samples):
        rigid.truth_into(model, plant, truth)
        held, y = sensor.sense(built.sensor, held, plant.q, built.noise[k])
        if fault is not None:
            y = fault(k, y)
        readings.append(None if y is None else np.array(y))
        tau.append(ctrl.step(k * T, y).copy())
        tool.append(truth.x[:2].copy())
        lam.append(truth.lam[0])
        reasons.append(ctrl.stop_reason)
        if ctrl.brake:
            break
        rigid.advance(model, plant, ctrl.plant_input, truth)
    return Servo(ctrl, readings, np.array(tau), np.array(tool), np.array(lam), reasons)


def _replayed(readings: list, seconds: float) -> np.ndarray:
    """The commands of a fresh controller of :func:`_servo`'s scenario fed ``readings``."""
    built = _built(seconds, ())
    ctrl = palpate.Controller.from_params(built.controller, built.controller_state,
                                          built.supervisor)
    return np.array([ctrl.step(k * T, y).copy() for k, y in enumerate(readings)])


# --- the paper runs: the supervisor is transparent ---------------------------------------
@pytest.mark.parametrize("name", ["paper-simulation", "paper-experiment"])
def test_paper_runs_send_the_controllers_command_bit_for_bit(name):
    built = build(load_scenario(name))
    status, log = loop.simulate(built, built.scenario.plant.type)
    assert status == Status.OK and len(log.t) == built.n_samples
    assert not log.stop.any() and not log.brake.any() and not log.held.any()
    # the bare controller, fed the logged readings, commands what the plant received
    state = built.controller_state
    W = controller_work(built.robot.n, state.xhat.shape[0] - 2)
    B = controller_buffers(state)
    for k in range(len(log.t)):
        controller_step_into(built.controller, W, B, log.t[k], log.y[k])
        np.testing.assert_array_equal(B.tau, log.tau[k], err_msg=f"sample {k}")


def test_the_supervisor_sees_what_the_controller_sees():
    assert list(inspect.signature(supervised_step_into.py_func).parameters) == [
        "P", "W", "B", "S", "SB", "t", "y", "u", "r"]
    for kind in (SupervisorParams, SupervisorBuffers):
        assert not set(kind._fields) & {"qd", "lam", "normal", "contact", "truth"}


# --- transient reading faults: survived --------------------------------------------------
def _one_bad_reading(value: Callable[[np.ndarray], np.ndarray | None]) -> Fault:
    return lambda k, y: value(y) if k == FAULT_K else y


def _with(joint: int, v: float) -> Callable[[np.ndarray], np.ndarray]:
    def change(y):
        y = y.copy()
        y[joint] = v
        return y
    return change


def _spiked(joint: int, by: float) -> Callable[[np.ndarray], np.ndarray]:
    def change(y):
        y = y.copy()
        y[joint] += by
        return y
    return change


@pytest.mark.parametrize("bad", [
    pytest.param(_with(1, np.nan), id="nan"),
    pytest.param(_with(0, -np.inf), id="inf"),
    pytest.param(lambda y: None, id="missing"),
    pytest.param(_spiked(0, 0.1), id="spike-0.1rad"),
    pytest.param(_spiked(2, -0.1), id="spike-minus-0.1rad"),
])
def test_a_single_bad_reading_is_replaced_by_the_last_valid_one(bad):
    seconds = FAULT_K * T + 0.5
    run = _servo(seconds, fault=_one_bad_reading(bad))
    assert run.first_stop is None and not run.controller.brake
    assert np.all(np.isfinite(run.tau))
    assert run.lam[-1] == pytest.approx(10.0, abs=0.5)  # still pressing with λ_d
    # exactly as if the bad reading had been the one before it
    readings = list(run.readings)
    readings[FAULT_K] = readings[FAULT_K - 1]
    np.testing.assert_array_equal(_replayed(readings, seconds), run.tau)


# --- a NaN stream: survived up to the watchdog, a sensor stop beyond ---------------------
@pytest.mark.parametrize(("samples", "stops"), [(5, False), (30, False), (51, True),
                                                (200, True)])
def test_a_nan_stream_longer_than_the_watchdog_is_a_sensor_stop(samples, stops):
    def fault(k, y):
        if FAULT_K <= k < FAULT_K + samples:
            return None if k % 2 else np.full_like(y, np.nan)
        return y

    run = _servo(FAULT_K * T + 0.5, fault=fault)
    assert np.all(np.isfinite(run.tau))
    if not stops:  # bridged (a stream of 50 is too, but the observer's catch-up on the
        # first reading after it then lifts λ̂ above its limit: a force stop)
        assert run.first_stop is None and run.lam[-1] == pytest.approx(10.0, abs=0.5)
        return
    # the 51st invalid reading stops, with the brakes at once: no valid velocity to damp
    assert run.controller.stop_reason == Status.SAFE_STOP_SENSOR and run.controller.brake
    assert run.first_stop == len(run.tau) - 1 == FAULT_K + 50
    np.testing.assert_array_equal(run.tau[-1], 0.0)
    travel = run.travel_since(FAULT_K)
    print(f"\nNaN stream: brakes {run.first_stop - FAULT_K} ms after the fault, "
          f"tool travel {travel * 1e3:.3f} mm")
    assert travel <= MAX_TRAVEL_M


# --- a stuck encoder during the motion -------------------------------------------------
@pytest.mark.parametrize(("joint", "resolution"), [(0, 0.0), (2, 0.0), (0, 1e-5), (2, 1e-5)])
def test_a_stuck_encoder_during_the_motion_stops_within_10_mm(joint, resolution):
    frozen = {}

    def fault(k, y):
        if k >= FAULT_K:
            y = y.copy()
            y[joint] = frozen.setdefault("reading", y[joint])
        return y

    run = _servo(FAULT_K * T + 1.0, (f"sensor.resolution={resolution}",), fault=fault)
    ctrl = run.controller
    assert ctrl.stop_reason == Status.SAFE_STOP_STUCK_ENCODER and ctrl.brake
    assert np.all(np.isfinite(run.tau))
    window = ctrl.supervisor.stuck_samples
    # within two windows (the count may have stood before the fault), brakes at once
    assert FAULT_K < run.first_stop == len(run.tau) - 1 <= FAULT_K + 2 * window
    if resolution == 0.0:  # unquantized: the count changed at the fault, a window before
        assert run.first_stop == FAULT_K + window
    travel = run.travel_since(FAULT_K)
    print(f"\nstuck encoder on joint {joint} (resolution {resolution}): brakes "
          f"{run.first_stop - FAULT_K} ms after the fault, tool travel {travel * 1e3:.3f} mm")
    assert travel <= MAX_TRAVEL_M


def test_a_robot_at_rest_with_quantized_readings_does_not_stop():
    # held still in contact: the counts stand for far longer than the stuck window
    run = _servo(3.0, ('task.rows.x.type="hold"', "task.initial_normal_rotation_deg=0.0",
                       "sensor.resolution=1e-4"))
    assert run.first_stop is None and np.all(np.isfinite(run.tau))
    y = np.array(run.readings)
    longest = max(max(len(s) for s in np.split(np.arange(len(y)),
                                               np.flatnonzero(np.diff(y[:, j])) + 1))
                  for j in range(y.shape[1]))
    assert longest > 10 * run.controller.supervisor.stuck_samples


# --- every other limit ------------------------------------------------------------------
def test_a_command_at_a_torque_limit_for_too_long_is_a_torque_stop():
    run = _servo(1.0, ("task.force=[[0.0, 1.0, 300.0, 300.0]]",))  # pushes at the limits
    ctrl = run.controller
    assert ctrl.stop_reason == Status.SAFE_STOP_TORQUE and ctrl.brake
    # at the limit from the first sample: the 101st sample is longer than 0.1 s
    assert run.first_stop == ctrl.supervisor.saturation_samples == 100
    assert np.all(np.isfinite(run.tau))
    assert np.all(np.abs(run.tau[run.first_stop:]) <= ctrl.supervisor.torque_limit)


def test_a_non_finite_command_is_a_torque_stop_with_a_finite_torque():
    built = _built(1.0, ())
    state = built.controller_state
    ctrl = palpate.Controller.from_params(built.controller, state, built.supervisor)
    # a zero normal estimate: the pseudo-inverse (31) divides by zero, the law gives NaN;
    # the arm moving at 0.05 rad/s on the shoulder, so that the stop damps it
    xhat = state.xhat.copy()
    xhat[1, 0] = 0.05
    ctrl.state = state._replace(xhat=xhat, J_hat=np.zeros(3))
    bare = controller_buffers(ctrl.state)
    controller_step_into(built.controller, controller_work(3, xhat.shape[0] - 2), bare, 0.0,
                         xhat[0])
    assert not np.all(np.isfinite(bare.tau))  # what the controller alone would send
    tau = ctrl.step(0.0, xhat[0])
    assert ctrl.stop_reason == Status.SAFE_STOP_TORQUE and not ctrl.brake
    assert np.all(np.isfinite(tau)) and tau[0] < 0.0  # damping against the shoulder's motion
    for k in range(1, 200):
        assert np.all(np.isfinite(ctrl.step(k * T, xhat[0])))
    assert ctrl.brake


def test_an_estimated_force_above_its_limit_is_a_force_stop():
    run = _servo(1.0, ("supervisor.max_force_N=15.0",))  # the cold start's λ̂ peaks at 28 N
    ctrl = run.controller
    assert ctrl.stop_reason == Status.SAFE_STOP_FORCE and ctrl.brake
    assert np.all(np.isfinite(run.tau))
    # replayed: λ̂ crosses 15 N at the stop's first sample, and not before
    built = _built(1.0, ())
    replay = palpate.Controller.from_params(built.controller, built.controller_state,
                                            built.supervisor)
    lam_hat = []
    for k in range(run.first_stop + 1):
        replay.step(k * T, run.readings[k])
        lam_hat.append(replay.estimates.lam_hat)
    assert max(lam_hat[:-1]) <= 15.0 < lam_hat[-1]


def test_an_estimated_velocity_above_its_limit_is_a_damped_stop():
    def edit(S: SupervisorParams) -> SupervisorParams:
        limit = S.velocity_limit.copy()
        limit[0] = 0.035  # the shoulder reaches it at 7.1 s, well after the start transient
        return S._replace(velocity_limit=limit)

    run = _servo(12.0, supervisor=edit)
    ctrl = run.controller
    assert ctrl.stop_reason == Status.SAFE_STOP_VELOCITY and ctrl.brake
    k = run.first_stop
    assert 5.0 < k * T < 10.0
    # damped, not braked at once: the brakes engage once the estimate is below 0.01 rad/s
    damped = len(run.tau) - 1 - k
    assert 0 < damped < ctrl.supervisor.stop_samples
    assert np.max(np.abs(ctrl.state.xhat[1])) <= ctrl.supervisor.standstill_speed
    assert np.all(np.isfinite(run.tau))
    travel = run.travel_since(k)
    print(f"\nvelocity stop at {k * T:.3f} s: {damped} ms of damping, tool travel "
          f"{travel * 1e3:.3f} mm")
    assert travel <= MAX_TRAVEL_M


def test_a_reading_beyond_a_position_limit_is_a_joint_limit_stop():
    def edit(S: SupervisorParams) -> SupervisorParams:
        # the shoulder from 1.96 rad at the start past 2.1 rad; the other joints unlimited
        high = np.full(3, np.inf)
        high[0] = 2.1
        return S._replace(joint_limits=True, position_low=np.full(3, -np.inf),
                          position_high=high)

    run = _servo(12.0, supervisor=edit)
    ctrl = run.controller
    assert ctrl.stop_reason == Status.SAFE_STOP_JOINT_LIMIT and ctrl.brake
    k = run.first_stop
    assert run.readings[k][0] > 2.1 >= run.readings[k - 1][0]
    assert np.all(np.isfinite(run.tau))
    assert run.travel_since(k) <= MAX_TRAVEL_M


def test_a_start_outside_the_supervised_joint_limits_is_refused():
    # paper-simulation's elbow is beyond the CRS's published limits (its scenario says so)
    with pytest.raises(InputError, match=r"supervisor\.joint_limits = false"):
        build(load_scenario("paper-simulation", ["supervisor.joint_limits=true"]))


# --- the closed loop, the metrics and the exit code ------------------------------------
def test_a_safe_stop_ends_the_run_with_its_reason(tmp_path):
    sets = ["task.duration=1.0", "settle_time_s=0.0", "supervisor.velocity_factor=0.01"]
    built = build(load_scenario("paper-simulation", [*sets, 'plant.on_separation="free"']))
    status, log = loop.simulate(built, "rigid")
    assert status == Status.SAFE_STOP_VELOCITY
    first = int(np.flatnonzero(log.stop)[0])
    assert np.all(log.stop[first:] == status) and not log.stop[:first].any()
    # the run ends with the sample where the brakes engaged
    assert log.brake[-1] == 1 and not log.brake[:-1].any() and len(log.t) < built.n_samples
    assert np.all(np.isfinite(log.tau)) and np.all(log.tau[-1] == 0.0)
    # on a plant that ends the run when the tool lifts off (here on the stop's first sample,
    # the push withdrawn), the run still ends with the stop's reason
    stop_plant = build(load_scenario("paper-simulation", sets))
    status_stop, log_stop = loop.simulate(stop_plant, "rigid")
    assert status_stop == status and not log_stop.brake.any() and log_stop.stop[-1] == status
    # the interpreted loop (the MuJoCo path) runs the same kernels to the same end
    py_status, py_log = loop.simulate(built, "rigid", loop.run_samples.py_func)
    assert py_status == status
    for name, a, b in zip(loop.Log._fields, log, py_log, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    result = run_scenario(built.scenario)
    assert result.metrics["stop_reason"] == "velocity" and not result.ok
    assert run_scenario(load_scenario("paper-simulation", sets[:2])).metrics["stop_reason"] \
        is None
    out = tmp_path / "run"
    code = main(["run", "paper-simulation", "--out", str(out), "--no-figures",
                 *(f"--set={s}" for s in sets)])
    assert code == EXIT_SAFE_STOP == 4
    assert json.loads((out / "metrics.json").read_text())["stop_reason"] == "velocity"


# --- property: whatever the readings, the torque is finite ------------------------------
_PROPERTY_K = 300
_fault_kinds = st.sampled_from(["ok", "ok", "ok", "nan", "inf", "missing", "spike", "stuck",
                                "huge"])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(schedule=st.lists(st.tuples(_fault_kinds, st.integers(0, 2),
                                   st.floats(-1.0, 1.0, allow_nan=False)),
                         min_size=_PROPERTY_K, max_size=_PROPERTY_K))
def test_the_torque_is_always_finite(schedule):
    stuck: dict[int, float] = {}

    def fault(k, y):
        kind, joint, amount = schedule[k]
        y = y.copy()
        if kind == "missing":
            return None
        if kind == "stuck":
            stuck.setdefault(joint, y[joint])
        for j, v in stuck.items():
            y[j] = v
        if kind == "nan":
            y[joint] = np.nan
        elif kind == "inf":
            y[joint] = np.inf * np.sign(amount or 1.0)
        elif kind == "spike":
            y[joint] += amount
        elif kind == "huge":
            y[joint] = 1e308 * (amount or 1.0)
        return y

    run = _servo(_PROPERTY_K * T, fault=fault)
    assert np.all(np.isfinite(run.tau))
    if run.controller.brake:
        np.testing.assert_array_equal(run.tau[-1], 0.0)
        assert run.controller.stop_reason is not None
